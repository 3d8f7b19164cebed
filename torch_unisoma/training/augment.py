r"""Training scenes turned as a whole about the vertical axis.

Turning every solid, tool, load and displacement of a scene together is a rigid
motion: the physics does not change, so the turned scene is as true a sample as
the one on file. A model is not invariant to it by construction; with tens of
runs it otherwise learns where on the mesh the punch happened to be, and
overfits. Each scene turns by its own angle about the vertical (:math:`z`) axis
through the centroid of its deformable points, which keeps gravity and a press's
stroke where they are.

What is rotated: every position (``x[:, :3]`` and ``pos`` of each node type), the
loads' motion (``load.x[:, 3:6]``) and the displacement targets (``y[:, :3]``).
Other inputs and targets are taken as scalars (a stress's von Mises value, a
PEEQ), and mesh edges by their lengths: :func:`check_turnable` refuses wider
fields, which would need rotating too.
"""
from __future__ import annotations

import copy
import math
from typing import Optional

import torch
from torch_geometric.data import HeteroData

from ..data.scene import num_scenes

__all__ = ["turn_about_z", "check_turnable"]


def check_turnable(quantities, edge_width: Optional[int]) -> None:
    r"""A ``ValueError`` naming what a turn would get wrong: a target or input field with
    more than one component besides the displacement, or mesh edges with more than a length."""
    wide = [q.name for q in quantities[1:] if len(q.columns) > 1]
    if wide:
        raise ValueError(f"augment 'rotate_z' turns the displacement only, but target(s) {wide} have several "
                         "components (a tensor or vector would have to turn too): unset train.augment")
    if edge_width not in (None, 0, 1):
        raise ValueError(f"augment 'rotate_z' keeps mesh edges as lengths, but they carry {edge_width} features")


def _turn(v: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    x, y = v[:, 0], v[:, 1]
    return torch.stack([cos * x - sin * y, sin * x + cos * y, v[:, 2]], dim=1)


def turn_about_z(data: HeteroData, generator: Optional[torch.Generator] = None) -> HeteroData:
    r"""``data`` (one scene or a batch) with each scene turned by a uniform random angle
    about the vertical axis through its deformable points' centroid; new stores and
    tensors, the original untouched."""
    store = data["deformable"]
    count_scenes = num_scenes(data)             # a batch's num_graphs: no read of the device
    angle = torch.rand(count_scenes, generator=generator) * (2 * math.pi)
    angle = angle.to(store.pos.device, torch.float64)
    scene = lambda s: getattr(s, "batch", None) if getattr(s, "batch", None) is not None \
        else torch.zeros(s.pos.size(0), dtype=torch.long, device=s.pos.device)  # noqa: E731
    index = scene(store)
    count = torch.zeros(count_scenes, dtype=torch.float64, device=store.pos.device).index_add_(
        0, index, torch.ones_like(index, dtype=torch.float64))
    centre = torch.zeros(count_scenes, 3, dtype=torch.float64, device=store.pos.device).index_add_(
        0, index, store.pos.double()) / count.clamp(min=1)[:, None]
    out = copy.copy(data)
    for kind in ("deformable", "rigid", "load"):
        if kind not in data.node_types or data[kind].num_nodes == 0:
            continue
        source = data[kind]
        b = scene(source)
        cos, sin, c = torch.cos(angle)[b], torch.sin(angle)[b], centre[b]
        dtype = source.pos.dtype
        place = lambda p: (_turn(p.double() - c, cos, sin) + c).to(dtype)  # noqa: E731
        target = out[kind]
        target.pos = place(source.pos)
        x = source.x.clone()
        x[:, :3] = place(source.x[:, :3])
        if kind == "load":
            x[:, 3:6] = _turn(source.x[:, 3:6].double(), cos, sin).to(dtype)
        target.x = x
        if kind == "deformable" and getattr(source, "y", None) is not None:
            y = source.y.clone()
            y[:, :3] = _turn(source.y[:, :3].double(), cos, sin).to(y.dtype)
            target.y = y
    return out
