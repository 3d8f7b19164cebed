r"""Building scenes from per-object arrays, and random scenes for smoke runs."""
from __future__ import annotations

from typing import Optional, Sequence

import torch
from torch import Tensor
from torch_geometric.data import HeteroData

from ..utils.memory import release_freed_memory
from .schema import SceneSchema

__all__ = ["make_scene", "random_scene", "num_scenes"]


def num_scenes(data) -> int:
    """Scenes in ``data``: a collated batch's ``num_graphs``, else 1."""
    return int(getattr(data, "num_graphs", None) or 1)


def _stack(parts: Sequence[Tensor], node_type: str, field: str, expected: int) -> tuple[Tensor, Tensor]:
    if len(parts) != expected:
        raise ValueError(f"make_scene: {node_type} {field} needs {expected} arrays (one per object), got {len(parts)}")
    tensors = [torch.as_tensor(p) for p in parts]
    object_id = torch.cat(
        [torch.full((t.size(0),), i, dtype=torch.long, device=t.device) for i, t in enumerate(tensors)]
    )
    return torch.cat(tensors), object_id


def make_scene(
    schema: SceneSchema,
    deformable: Sequence[Tensor],
    rigid: Sequence[Tensor] = (),
    loads: Sequence[Tensor] = (),
    deformable_pos: Optional[Sequence[Tensor]] = None,
    rigid_pos: Optional[Sequence[Tensor]] = None,
    targets: Optional[Sequence[Tensor]] = None,
) -> HeteroData:
    r"""One scene as ``HeteroData`` from lists of per-object arrays, in schema order.

    ``pos`` defaults to the first three feature columns (the paper's inputs are
    coordinates; a load's features are ``[points, motion]``, so its ``pos`` is its
    points). Mesh edges are not built here: apply
    :class:`torch_unisoma.transforms.ObjectKNNGraph`.
    """
    data = HeteroData()
    x, oid = _stack(deformable, "deformable", "features", schema.num_deformable)
    data["deformable"].x, data["deformable"].object_id = x, oid
    pos = x[:, :3] if deformable_pos is None else _stack(deformable_pos, "deformable", "pos", schema.num_deformable)[0]
    data["deformable"].pos = pos
    if targets is not None:
        data["deformable"].y = _stack(targets, "deformable", "targets", schema.num_deformable)[0]
    if schema.num_rigid:
        x, oid = _stack(rigid, "rigid", "features", schema.num_rigid)
        data["rigid"].x, data["rigid"].object_id = x, oid
        data["rigid"].pos = x[:, :3] if rigid_pos is None else _stack(rigid_pos, "rigid", "pos", schema.num_rigid)[0]
    if schema.num_loads:
        x, oid = _stack(loads, "load", "features", schema.num_loads)
        data["load"].x, data["load"].object_id = x, oid
        # where the load's points are, kept when normalisation rescales the features
        data["load"].pos = x[:, :3].clone()
    return data


def random_scene(
    schema: SceneSchema,
    num_points: int | Sequence[int] = 64,
    num_rigid_points: int | Sequence[int] = 16,
    out_channels: int = 3,
    generator: Optional[torch.Generator] = None,
    shuffle: bool = True,
) -> HeteroData:
    r"""A random scene of ``schema``: each deformable a blob of points, each rigid a
    tool above it moving down, loads the moving solid's points and motion
    (``[pos, motion]``, 6 channels). Targets are a smooth function of the tool
    motion and the distance to it, so that a model can learn them.

    With ``shuffle`` the points of different objects are interleaved, which the
    contract allows and models must handle.
    """
    g = generator

    def sizes(n, count):
        return [n] * count if isinstance(n, int) else list(n)

    deformable, targets = [], []
    rigid, rigid_motion = [], []
    for i, n in enumerate(sizes(num_rigid_points, schema.num_rigid)):
        centre = torch.tensor([0.3 * i, 0.0, 1.2]) + 0.1 * torch.randn(3, generator=g)
        rigid.append(centre + 0.2 * torch.randn(n, 3, generator=g))
        rigid_motion.append(torch.tensor([0.0, 0.0, -0.2]) * (1 + torch.rand(1, generator=g)))
    for i, n in enumerate(sizes(num_points, schema.num_deformable)):
        pts = torch.rand(n, 3, generator=g) * torch.tensor([1.0, 1.0, 0.3]) + torch.tensor([0.0, 0.0, 0.4 * i])
        push = torch.zeros(n, 3)
        for tool, motion in zip(rigid, rigid_motion):
            # in blocks of rows: one N x N_tool distance matrix would not fit for large scenes
            d = torch.cat([torch.cdist(rows, tool).min(dim=1).values for rows in pts.split(1 << 13)])
            push = push + torch.exp(-4 * d)[:, None] * motion
        extra = [push.norm(dim=1, keepdim=True)] * max(0, out_channels - 3)
        targets.append(torch.cat([push] + extra, dim=1)[:, :out_channels])
        deformable.append(pts)
    rigid_index = {name: j for j, name in enumerate(schema.rigid)}
    deformable_index = {name: j for j, name in enumerate(schema.deformable)}
    loads = []
    for name in schema.loads:
        if name in rigid_index:
            pts, motion = rigid[rigid_index[name]], rigid_motion[rigid_index[name]]
        else:
            pts, motion = deformable[deformable_index[name]], torch.zeros(3)
        loads.append(torch.cat([pts, motion.expand(pts.size(0), 3)], dim=1))
    data = make_scene(schema, deformable, rigid, loads, targets=targets)
    if shuffle:
        for node_type in data.node_types:
            perm = torch.randperm(data[node_type].num_nodes, generator=g)
            for key, value in data[node_type].items():
                data[node_type][key] = value[perm]
    release_freed_memory(sum(p.size(0) for p in deformable))     # the distance blocks of a large scene
    return data
