r"""Training throughput (scenes per second) on many small grasp-sized scenes of different sizes.

Ours trains on batches of scenes of different sizes (no padding); the authors'
code needs equal point counts within a batch, so it takes one scene per step.

    python benchmarks/throughput.py [--reference PATH] [--batch-size 8] [--steps 6]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time

import torch

from speed import PAPER, relative_l2


def grasp_scene(g: torch.Generator):
    n = int(torch.randint(950, 1150, (1,), generator=g))
    rigid = [torch.rand(int(torch.randint(140, 180, (1,), generator=g)), 3, generator=g) + 1.0 for _ in range(2)]
    loads = [torch.cat([r, torch.randn(1, 3, generator=g).expand_as(r)], 1) for r in rigid]
    return torch.rand(n, 3, generator=g), rigid, loads, torch.randn(n, 3, generator=g)


def ours(scenes, batch_size: int, steps: int) -> float:
    from torch_geometric.loader import DataLoader

    from torch_unisoma import SceneSchema, Unisoma, make_scene
    from torch_unisoma.transforms import ObjectKNNGraph

    schema = SceneSchema(deformable=["cavity"], rigid=["jaw1", "jaw2"], loads=["jaw1", "jaw2"],
                         contacts=[("cavity", "jaw1"), ("cavity", "jaw2")])
    knn = ObjectKNNGraph(3)
    data = [knn(make_scene(schema, [d], r, l, targets=[y])) for d, r, l, y in scenes]
    model = Unisoma(schema, {"deformable": 3, "rigid": 3, "load": 6}, out_channels=3)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-4, fused=True)
    loader = DataLoader(data, batch_size=batch_size)
    batches = [b for b in loader][: steps + 1]

    def step(batch):
        pred, y = model(batch), batch["deformable"].y
        scene = batch["deformable"].batch
        # relative L2 per scene, summed, as the per-scene loss of batch-1 training
        err = torch.zeros(batch.num_graphs).index_add_(0, scene, (pred - y).square().sum(1))
        ref = torch.zeros(batch.num_graphs).index_add_(0, scene, y.square().sum(1))
        loss = (err.sqrt() / ref.sqrt()).sum()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    step(batches[0])
    times = []
    for batch in batches[1:]:
        start = time.perf_counter()
        step(batch)
        times.append(time.perf_counter() - start)
    return batch_size / statistics.median(times)


def reference(scenes, steps: int, path: str) -> float:
    sys.path.insert(0, path)
    from model.unisoma import Unisoma as ReferenceUnisoma

    from torch_unisoma.ops import knn_graph

    kwargs = dict(PAPER, output_deformable_dim=3, load_num=2, rigid_num=2, deformable_num=1,
                  contact_id=[[0, 1], [0, 2]])
    model = ReferenceUnisoma(**kwargs)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-4)

    def step(scene):
        d, r, l, y = scene
        ei = knn_graph(d, 3)
        edges = [((d[ei[0]] - d[ei[1]]).norm(dim=1, keepdim=True)[None], ei.t()[None])]
        out = model([t[None] for t in l], [t[None] for t in r], [d[None]], edges)
        loss = relative_l2(out[0][0], y)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    step(scenes[0])
    times = []
    for scene in scenes[1: steps + 1]:
        start = time.perf_counter()
        step(scene)
        times.append(time.perf_counter() - start)
    return 1.0 / statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--steps", type=int, default=6)
    parser.add_argument("--reference", help="path of a local clone of the authors' Unisoma repository")
    args = parser.parse_args()
    g = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    scenes = [grasp_scene(g) for _ in range(args.batch_size * (args.steps + 1))]
    print(f"ours, batches of {args.batch_size} scenes of different sizes: "
          f"{ours(scenes, args.batch_size, args.steps):.1f} scenes/s", flush=True)
    if args.reference:
        print(f"authors' code, one scene per step: {reference(scenes, args.steps * 2, args.reference):.1f} scenes/s")


if __name__ == "__main__":
    main()
