r"""A scene's design numbers: what a classical surrogate regresses its fields on.

A reduced-order model (:class:`~torch_unisoma.training.rom.ReducedOrderModel`) sees a run
as a short vector of numbers, as a design study's table lists it. Here it is read from
what every scene holds, so that it is the same information a model is given:

- per deformable solid, its bounding box (lowest and highest corner) and the mean of its
  input columns beyond the coordinates (its material constants, where the scenes give
  them);
- per rigid tool, its centroid and its extent at the input frame;
- per load, its mean motion to the target frame.

A scene that carries ``design`` (a run's own numbers, from a manifest's per-run file)
adds them at the end.
"""
from __future__ import annotations

import torch
from torch import Tensor
from torch_geometric.data import HeteroData

from .schema import SceneSchema

__all__ = ["design_vector", "design_names"]


def _box(pos: Tensor) -> Tensor:
    return torch.cat([pos.amin(dim=0), pos.amax(dim=0)]) if len(pos) else torch.zeros(6, dtype=pos.dtype)


def design_vector(data: HeteroData, schema: SceneSchema) -> Tensor:
    r"""The design numbers of one scene (not a batch) as a float64 vector, in the order
    :func:`design_names` names them."""
    parts = []
    store = data["deformable"]
    for o in range(schema.num_deformable):
        mine = store.object_id == o
        parts.append(_box(store.pos[mine].double()))
        if store.x.size(1) > 3:
            parts.append(store.x[mine, 3:].double().mean(dim=0))
    if schema.num_rigid:
        rigid = data["rigid"]
        for r in range(schema.num_rigid):
            pos = rigid.pos[rigid.object_id == r].double()
            parts += [pos.mean(dim=0), pos.amax(dim=0) - pos.amin(dim=0)]
    if schema.num_loads:
        load = data["load"]
        for j in range(schema.num_loads):
            parts.append(load.x[load.object_id == j, 3:6].double().mean(dim=0))
    if getattr(data, "design", None) is not None:
        parts.append(data.design.double().flatten())
    return torch.cat(parts) if parts else torch.zeros(0, dtype=torch.float64)


def design_names(data: HeteroData, schema: SceneSchema) -> list[str]:
    r"""What each number of :func:`design_vector` is, grouped: ``"block bounding box (6)"``."""
    names = []
    width = data["deformable"].x.size(1) - 3
    for solid in schema.deformable:
        names.append(f"{solid} bounding box (6)")
        if width > 0:
            names.append(f"{solid} input columns, mean ({width})")
    for tool in schema.rigid:
        names.append(f"{tool} centroid and extent (6)")
    for tool in schema.loads:
        names.append(f"{tool} motion (3)")
    if getattr(data, "design", None) is not None:
        names.append(f"the run's design numbers ({data.design.numel()})")
    return names
