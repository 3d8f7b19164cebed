r"""Training scenes turned or mirrored as a whole about the vertical axis, or jittered.

Turning every solid, tool, load and displacement of a scene together is a rigid
motion: the physics does not change, so the turned scene is as true a sample as
the one on file. A model is not invariant to it by construction; with tens of
runs it otherwise learns where on the mesh the punch happened to be, and
overfits. Each scene turns by its own angle about the vertical (:math:`z`) axis
through the centroid of its deformable points, which keeps gravity and a press's
stroke where they are. A mirror through the vertical planes there is as exact for
isotropic materials (a reflection changes no length and no angle's size).

What is rotated: every position (``x[:, :3]`` and ``pos`` of each node type), the
loads' motion (``load.x[:, 3:6]``) and the displacement targets (``y[:, :3]``).
Other inputs and targets are taken as scalars (a stress's von Mises value, a
PEEQ), and mesh edges by their lengths: :func:`check_turnable` refuses wider
fields, which would need rotating too.

The rollout trains on positions jittered by a little noise (:func:`jitter_positions`),
with the target corrected so that it still reaches the true next positions.
"""
from __future__ import annotations

import copy
import math
from typing import Optional

import torch
from torch_geometric.data import HeteroData

from ..data.scene import num_scenes

__all__ = ["turn_about_z", "mirror_xy", "turn_and_mirror", "map_about_z", "check_turnable", "jitter_positions",
           "AUGMENTS"]


def check_turnable(quantities, edge_width: Optional[int]) -> None:
    r"""A ``ValueError`` naming what a turn would get wrong: a target or input field with
    more than one component besides the displacement, or mesh edges with more than a length."""
    wide = [q.name for q in quantities[1:] if len(q.columns) > 1]
    if wide:
        raise ValueError(f"train.augment turns and mirrors the displacement only, but target(s) {wide} have several "
                         "components (a tensor or vector would have to turn too): unset train.augment")
    if edge_width not in (None, 0, 1):
        raise ValueError(f"train.augment keeps mesh edges as lengths, but they carry {edge_width} features")


def _apply(v: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    r"""``v`` [N, 3] with its horizontal part mapped by the per-node 2 x 2 matrices ``m`` [N, 2, 2]."""
    xy = torch.einsum("nij,nj->ni", m, v[:, :2])           # [N, 2]
    return torch.cat([xy, v[:, 2:3]], dim=1)


def _turns(count: int, generator: Optional[torch.Generator]) -> torch.Tensor:
    angle = (torch.rand(count, generator=generator) * (2 * math.pi)).double()
    cos, sin = torch.cos(angle), torch.sin(angle)
    return torch.stack([torch.stack([cos, -sin], 1), torch.stack([sin, cos], 1)], 1)     # [S, 2, 2]


def _mirrors(count: int, generator: Optional[torch.Generator]) -> torch.Tensor:
    signs = torch.randint(0, 2, (count, 2), generator=generator).double() * 2 - 1       # [S, 2]: x and y
    return torch.diag_embed(signs)                                                       # [S, 2, 2]


def turn_about_z(data: HeteroData, generator: Optional[torch.Generator] = None) -> HeteroData:
    r"""``data`` (one scene or a batch) with each scene turned by a uniform random angle
    about the vertical axis through its deformable points' centroid; new stores and
    tensors, the original untouched."""
    return map_about_z(data, _turns(num_scenes(data), generator))


def mirror_xy(data: HeteroData, generator: Optional[torch.Generator] = None) -> HeteroData:
    r"""``data`` with each scene mirrored in :math:`x`, in :math:`y`, in both or in neither
    (each with probability 1/4), through the vertical planes at its deformable points'
    centroid: for isotropic solids and tools mirrored with them, an exact symmetry."""
    return map_about_z(data, _mirrors(num_scenes(data), generator))


def turn_and_mirror(data: HeteroData, generator: Optional[torch.Generator] = None) -> HeteroData:
    r"""``data`` with each scene mirrored (:func:`mirror_xy`) and then turned
    (:func:`turn_about_z`): every orthogonal map of the horizontal plane."""
    count = num_scenes(data)
    return map_about_z(data, _turns(count, generator) @ _mirrors(count, generator))


def map_about_z(data: HeteroData, matrices: torch.Tensor) -> HeteroData:
    r"""``data`` with scene :math:`s`'s horizontal coordinates mapped by the orthogonal
    ``matrices[s]`` (2 x 2) about its deformable points' centroid: positions, the loads'
    motion and the displacement targets; heights, scalars and edge lengths unchanged."""
    store = data["deformable"]
    count_scenes = num_scenes(data)             # a batch's num_graphs: no read of the device
    matrices = matrices.to(store.pos.device, torch.float64)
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
        m, c = matrices[b], centre[b]
        dtype = source.pos.dtype
        place = lambda p: (_apply(p.double() - c, m) + c).to(dtype)  # noqa: E731
        target = out[kind]
        target.pos = place(source.pos)
        x = source.x.clone()
        x[:, :3] = place(source.x[:, :3])
        if kind == "load":
            x[:, 3:6] = _apply(source.x[:, 3:6].double(), m).to(dtype)
        target.x = x
        if kind == "deformable" and getattr(source, "y", None) is not None:
            y = source.y.clone()
            y[:, :3] = _apply(source.y[:, :3].double(), m).to(y.dtype)
            target.y = y
    return out


def jitter_positions(data: HeteroData, noise_std: float, scale: torch.Tensor,
                     generator: Optional[torch.Generator] = None) -> HeteroData:
    r"""``data`` with Gaussian noise on its deformable points' positions (``x[:, :3]`` and
    ``pos``): ``noise_std`` in normalised units, times ``scale`` [N, 3] (each point's
    position std), and the next-step displacement target ``y[:, :3]`` corrected by as much,
    so that it still reaches the true next positions (the rollout's training noise). New
    stores; the original's tensors untouched."""
    store = data["deformable"]
    noise = torch.randn(store.x.size(0), 3, generator=generator).to(store.x.device) * noise_std
    physical = noise * scale
    out = copy.copy(data)
    jittered = out["deformable"]
    jittered.x = torch.cat([store.x[:, :3] + physical, store.x[:, 3:]], dim=1)
    jittered.pos = store.pos + physical
    y = store.y.clone()
    y[:, :3] = y[:, :3] - physical
    jittered.y = y
    return out


AUGMENTS = {"rotate_z": turn_about_z, "mirror_xy": mirror_xy, "rotate_mirror_z": turn_and_mirror}
