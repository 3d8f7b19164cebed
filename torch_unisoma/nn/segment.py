r"""Grouping points by object and scene, and per-scene products without padding.

A batch of scenes concatenates their points. Every layer that maps points to
slice tokens needs, per scene, a product ``wᵀ x`` ([M, N_b] @ [N_b, C]); done
naively with a gather this builds an N × M × C intermediate (800 MB for 50k
points). Here points are sorted so that each (object, scene) is one contiguous
run, and the products are taken run by run: one ``bmm`` when the runs are of
equal size, one matmul per run otherwise.
"""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

__all__ = ["ObjectPartition", "segment_sum", "segment_transpose_matmul", "segment_matmul", "pad_runs"]


def segment_transpose_matmul(weights: Tensor, x: Tensor, sizes: list[int]) -> Tensor:
    r"""Per run :math:`b`: :math:`\mathbf{W}_b^\top \mathbf{X}_b`.

    Shapes:
        - **input:** ``weights`` [N, M], ``x`` [N, C], ``sizes`` B ints summing to N
        - **output:** [B, M, C]
    """
    num_runs = len(sizes)
    if num_runs == 1:
        return (weights.transpose(0, 1) @ x).unsqueeze(0)
    if min(sizes) == max(sizes):
        n = sizes[0]
        return torch.bmm(weights.view(num_runs, n, weights.size(1)).transpose(1, 2), x.view(num_runs, n, x.size(1)))
    return torch.stack([w.transpose(0, 1) @ v for w, v in zip(weights.split(sizes), x.split(sizes))])


def segment_sum(x: Tensor, sizes: list[int]) -> Tensor:
    r"""Per run :math:`b`: the column sums :math:`\mathbf{1}^\top \mathbf{X}_b`.

    Shapes:
        - **input:** ``x`` [N, C], ``sizes`` B ints summing to N
        - **output:** [B, C]
    """
    num_runs = len(sizes)
    if num_runs == 1:
        return x.sum(0, keepdim=True)
    if min(sizes) == max(sizes):
        return x.view(num_runs, sizes[0], x.size(1)).sum(1)
    return torch.stack([v.sum(0) for v in x.split(sizes)])


def segment_matmul(weights: Tensor, tokens: Tensor, sizes: list[int]) -> Tensor:
    r"""Per run :math:`b`: :math:`\mathbf{W}_b \mathbf{Z}_b` (tokens back to points).

    Shapes:
        - **input:** ``weights`` [N, M], ``tokens`` [B, M, C], ``sizes`` B ints
        - **output:** [N, C]
    """
    num_runs = len(sizes)
    if num_runs == 1:
        return weights @ tokens[0]
    if min(sizes) == max(sizes):
        n = sizes[0]
        return torch.bmm(weights.view(num_runs, n, weights.size(1)), tokens).reshape(num_runs * n, tokens.size(2))
    return torch.cat([w @ z for w, z in zip(weights.split(sizes), tokens.unbind(0))])


def pad_runs(x: Tensor, sizes: list[int]) -> tuple[Tensor, Optional[Tensor]]:
    r"""The runs of ``x`` as one tensor of equal-length runs, zero padded, and the mask of
    the real rows (``None`` when the runs are already equal: then it is a view).

    Shapes:
        - **input:** ``x`` [N, F], ``sizes`` R ints summing to N
        - **output:** [R, L, F] with L the longest run, mask [R, L, 1]
    """
    num_runs, longest = len(sizes), max(sizes)
    if min(sizes) == longest:
        return x.view(num_runs, longest, x.size(1)), None
    counts = torch.tensor(sizes, device=x.device)
    run = torch.repeat_interleave(torch.arange(num_runs, device=x.device), counts, output_size=x.size(0))  # [N]
    start = counts.cumsum(0) - counts                                                 # [R]
    row = torch.arange(x.size(0), device=x.device) - start[run] + run * longest      # [N] padded position
    padded = x.new_zeros(num_runs * longest, x.size(1)).index_copy(0, row, x)
    mask = x.new_zeros(num_runs * longest, 1).index_fill_(0, row, 1.0)
    return padded.view(num_runs, longest, x.size(1)), mask.view(num_runs, longest, 1)


class ObjectPartition:
    r"""The points of one node type, grouped by object, and within an object by scene.

    Computing it reads the run sizes back to the host once (one device
    synchronisation); everything else stays on the device.

    Args:
        object_id (Tensor): [N] object index of every point.
        batch (Tensor, optional): [N] scene index of every point (``None``: one scene).
        num_objects (int): number of objects of this node type.
        num_scenes (int): number of scenes in the batch.
    """

    def __init__(self, object_id: Tensor, batch: Optional[Tensor], num_objects: int, num_scenes: int) -> None:
        self.num_objects = num_objects
        self.num_scenes = num_scenes
        self.object_id = object_id
        self.batch = batch if batch is not None else torch.zeros_like(object_id)
        key = object_id * num_scenes + self.batch
        self.perm = torch.argsort(key, stable=True)
        # rank[i]: where point i sits in the sorted order (inverse of perm)
        self.rank = torch.empty_like(self.perm)
        self.rank[self.perm] = torch.arange(self.perm.numel(), device=self.perm.device)
        counts = torch.bincount(key, minlength=num_objects * num_scenes)
        self.sizes: list[list[int]] = counts.view(num_objects, num_scenes).tolist()
        self.object_sizes = [sum(s) for s in self.sizes]

    def split(self, x: Tensor) -> list[Tensor]:
        """Rows of ``x`` (in data order) as one tensor per object, scene-major inside."""
        return list(x[self.perm].split(self.object_sizes))

    def merge(self, parts: list[Tensor]) -> Tensor:
        """Inverse of :meth:`split`: per-object rows back into data order."""
        return torch.cat(parts).index_select(0, self.rank)

    def local_index(self) -> Tensor:
        """[N] position of every point within its object's run (in :meth:`split` order)."""
        offsets = torch.tensor([0] + self.object_sizes[:-1], device=self.perm.device).cumsum(0)
        return self.rank - offsets[self.object_id]

    def split_edges(self, edge_index: Tensor, edge_attr: Tensor) -> list[tuple[Tensor, Tensor, list[int]]]:
        r"""The edges of each object, in that object's local numbering, scene-major.

        Returns per object ``(edge_index_local [2, E_o], edge_attr [E_o, F], sizes)``
        with ``sizes`` the edge count per scene.
        Edges are assumed to stay within one object (``validate_scene`` checks it).
        """
        src = edge_index[0]
        key = self.object_id[src] * self.num_scenes + self.batch[src]
        order = torch.argsort(key, stable=True)
        counts = torch.bincount(key, minlength=self.num_objects * self.num_scenes)
        sizes = counts.view(self.num_objects, self.num_scenes).tolist()
        local = self.local_index()[edge_index[:, order]]
        attr = edge_attr[order]
        per_object = [sum(s) for s in sizes]
        return list(zip(local.split(per_object, dim=1), attr.split(per_object), sizes))
