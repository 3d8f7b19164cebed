r"""The points of a node type of a ``HeteroData`` batch, grouped by object and, within
an object, by scene: what :class:`~torch_unisoma.models.Unisoma` hands each object's
layers (``x``, the scene ``index`` and its ``ptr``, edges in that object's numbering)."""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

__all__ = ["ObjectPartition"]


class ObjectPartition:
    r"""The points of one node type, grouped by object, and within an object by scene.

    Computing it reads the run sizes back to the host once (one device
    synchronisation); everything else stays on the device.

    Args:
        object_id (Tensor): [N] object index of every point.
        batch (Tensor, optional): [N] scene index of every point (``None``: one scene).
        num_objects (int): number of objects of this node type.
        num_scenes (int): number of scenes in the batch.
        name (str, optional): how errors name ``object_id``. (default: ``'object_id'``)
    """

    def __init__(self, object_id: Tensor, batch: Optional[Tensor], num_objects: int, num_scenes: int,
                 name: str = "object_id") -> None:
        self.num_objects = num_objects
        self.num_scenes = num_scenes
        self.object_id = object_id
        self.batch = batch
        key = object_id * num_scenes + batch if batch is not None else object_id
        try:
            counts = torch.bincount(key, minlength=num_objects * num_scenes)
        except RuntimeError:                 # a negative id
            raise ValueError(f"{name} holds a negative object id") from None
        unsorted = (key[1:] < key[:-1]).any().view(1).long()
        stats = torch.cat([counts, unsorted]).tolist()                       # one host read
        if len(stats) - 1 > num_objects * num_scenes:     # read anyway: the check costs no extra sync
            raise ValueError(f"{name} holds object ids outside [0, {num_objects}) (the schema's objects of "
                             f"this node type)")
        self.sizes: list[list[int]] = [stats[o * num_scenes:(o + 1) * num_scenes] for o in range(num_objects)]
        self.object_sizes = [sum(s) for s in self.sizes]
        # points already grouped (one object of one scene, or data stored in that order)
        # are handed out as views: no copy of a large scene
        self.perm: Optional[Tensor] = torch.argsort(key, stable=True) if stats[-1] else None
        self.rank: Optional[Tensor] = None      # rank[i]: where point i sits in the grouped order
        if self.perm is not None:
            self.rank = torch.empty_like(self.perm)
            self.rank[self.perm] = torch.arange(self.perm.numel(), device=self.perm.device)

    def split(self, x: Tensor) -> list[Tensor]:
        """Rows of ``x`` (in data order) as one tensor per object, scene-major inside."""
        return list((x if self.perm is None else x[self.perm]).split(self.object_sizes))

    def merge(self, parts: list[Tensor]) -> Tensor:
        """Inverse of :meth:`split`: per-object rows back into data order."""
        rows = parts[0] if len(parts) == 1 else torch.cat(parts)
        return rows if self.rank is None else rows.index_select(0, self.rank)

    def scene_index(self) -> list[Optional[Tensor]]:
        """Per object, the [N_o] scene of each of its points (sorted, as :meth:`split` orders
        them); ``None`` for a single scene (the layers read ``None`` as one instance)."""
        if self.batch is None:
            return [None] * self.num_objects
        return self.split(self.batch)

    def scene_ptr(self, o: int) -> Tensor:
        """The CSR pointer [S + 1] of object ``o``'s scene index, on the host: layers read
        the segment sizes from it without a device synchronisation."""
        return torch.tensor([0] + self.sizes[o]).cumsum(0)

    def local_index(self) -> Tensor:
        """[N] position of every point within its object's run (in :meth:`split` order)."""
        device = self.object_id.device
        offsets = torch.tensor([0] + self.object_sizes[:-1], device=device).cumsum(0)
        rank = self.rank if self.rank is not None else torch.arange(self.object_id.numel(), device=device)
        return rank - offsets[self.object_id]

    def split_edges(self, edge_index: Tensor, edge_attr: Tensor) -> list[tuple[Tensor, Tensor]]:
        r"""The edges of each object, in that object's numbering (of :meth:`split`),
        scene-major: per object ``(edge_index [2, E_o], edge_attr [E_o, F])``; the edges of
        each object per scene go to :attr:`edge_sizes`.
        Edges are assumed to stay within one object (``validate_scene`` checks it).
        """
        if self.num_objects * self.num_scenes == 1:        # one group: the numbering is the object's
            self.edge_sizes = [[edge_index.size(1)]]
            return [(edge_index, edge_attr)]
        src = edge_index[0]
        key = self.object_id[src] * self.num_scenes
        if self.batch is not None:
            key = key + self.batch[src]
        order = torch.argsort(key, stable=True)
        counts = torch.bincount(key, minlength=self.num_objects * self.num_scenes).tolist()
        self.edge_sizes = [counts[o * self.num_scenes:(o + 1) * self.num_scenes] for o in range(self.num_objects)]
        per_object = [sum(sizes) for sizes in self.edge_sizes]
        local = self.local_index()[edge_index[:, order]]
        return list(zip(local.split(per_object, dim=1), edge_attr[order].split(per_object)))
