r"""Property checks shared by the model tests (e3nn style: a property, not one number)."""
from __future__ import annotations

from typing import Callable

import torch
from torch_geometric.data import Batch, HeteroData

from torch_unisoma import SceneSchema, random_scene
from torch_unisoma.data import MESH_EDGE
from torch_unisoma.transforms import ObjectKNNGraph

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])

PLATE = SceneSchema(deformable=["plate"], rigid=["indenter"], loads=["indenter"], contacts=[("plate", "indenter")])
STAMP = SceneSchema(
    deformable=["metal", "rubber"],
    rigid=["die1", "die2"],
    loads=["die1", "die2"],
    contacts=[("metal", "rubber"), ("metal", "die1"), ("metal", "die2"), ("rubber", "die1"), ("rubber", "die2")],
)
IN_CHANNELS = {"deformable": 3, "rigid": 3, "load": 6}


def scene(schema: SceneSchema, seed: int = 0, num_points=40, num_rigid_points=12, out_channels: int = 3) -> HeteroData:
    g = torch.Generator().manual_seed(seed)
    data = random_scene(schema, num_points, num_rigid_points, out_channels=out_channels, generator=g)
    return ObjectKNNGraph(k=3)(data)


def to(data: HeteroData, device: str, dtype: torch.dtype = torch.float32) -> HeteroData:
    data = data.to(device)
    for store in data.stores:
        for key, value in store.items():
            if torch.is_tensor(value) and value.is_floating_point():
                store[key] = value.to(dtype)
    return data


def assert_batch_matches_alone(model: Callable, scenes: list[HeteroData], atol: float = 1e-5) -> None:
    """A batch gives every scene exactly the output it gets alone (no cross-talk)."""
    batch = Batch.from_data_list(scenes)
    together = model(batch)
    alone = torch.cat([model(s) for s in scenes])
    torch.testing.assert_close(together, alone, atol=atol, rtol=1e-4)


def permute_scene(data: HeteroData, generator: torch.Generator) -> tuple[HeteroData, torch.Tensor]:
    """The same scene with every node type's points shuffled; returns the deformable permutation."""
    out = data.clone()
    perms = {}
    for node_type in data.node_types:
        n = data[node_type].num_nodes
        perm = torch.randperm(n, generator=generator).to(data[node_type].object_id.device)
        perms[node_type] = perm
        for key, value in data[node_type].items():
            out[node_type][key] = value[perm]
    if MESH_EDGE in data.edge_types:
        perm = perms["deformable"]
        inverse = torch.empty_like(perm)
        inverse[perm] = torch.arange(perm.numel(), device=perm.device)
        out[MESH_EDGE].edge_index = inverse[data[MESH_EDGE].edge_index]
    return out, perms["deformable"]


def assert_permutation_equivariant(model: Callable, data: HeteroData, seed: int = 0, atol: float = 1e-5) -> None:
    """Shuffling points (and relabelling edges) shuffles the output alike."""
    permuted, perm = permute_scene(data, torch.Generator().manual_seed(seed))
    torch.testing.assert_close(model(permuted), model(data)[perm], atol=atol, rtol=1e-4)


def assert_every_parameter_gets_gradient(model: torch.nn.Module, data: HeteroData) -> None:
    model.zero_grad()
    model(data).square().mean().backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing, f"parameters without a finite gradient: {missing}"
    zero = [n for n, p in model.named_parameters() if p.grad.abs().sum() == 0]
    assert not zero, f"parameters with an all-zero gradient: {zero}"


def benchmark_module(name: str):
    """A script of ``benchmarks/`` as a module: the suite runs the very code a benchmark reports."""
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"benchmarks_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
