r"""Segment reductions over the object instances of an ``index``, without padding.

The layers take an ``index`` [N] naming the object instance of every point, as
PyG's aggregations take ``batch``. Every sum from points to slice tokens is, per
instance :math:`s`, a product :math:`\mathbf{W}_s^\top \mathbf{X}_s` ([M, N_s] @
[N_s, C]); as a scatter of outer products it would build an N × M × C
intermediate (800 MB for 50k points). Here the rows are taken in index order
(sorted once, when the index is not already sorted, as PyG's ``batch`` is) and
the products run over the CSR segments: one ``bmm`` when all segments are of
equal size, one matmul per segment otherwise. These helpers are internal to
:mod:`torch_unisoma.nn`; a user passes ``index`` (and, optionally, ``ptr``).
"""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

__all__ = ["Segments"]


class Segments:
    r"""The segments of an instance ``index``: how many rows each instance has and,
    when the index is not sorted, the permutation that sorts it.

    Build it with :meth:`of`. Its methods take rows in the caller's order and
    return rows in that order.

    Args:
        sizes (list[int]): rows per instance, in instance order.
        perm (Tensor, optional): [N] a stable sort of the index (``None``: sorted).
    """

    def __init__(self, sizes: list[int], perm: Optional[Tensor] = None) -> None:
        self.sizes = sizes
        self.perm = perm
        self._rank: Optional[Tensor] = None

    @classmethod
    def of(cls, index: Optional[Tensor], ptr: Optional[Tensor] = None, dim_size: Optional[int] = None,
           name: str = "index", num_rows: Optional[int] = None) -> "Segments":
        r"""The segments of ``index`` [N] (instance ids in ``[0, dim_size)``).

        ``index=None`` is one instance of ``num_rows`` rows. With ``ptr`` [S + 1] (PyG's
        CSR pointer of a sorted index, on any device) the sizes are read from it;
        otherwise one host read of the counts (and of whether the index is sorted) is made.
        """
        if ptr is not None:
            return cls((ptr[1:] - ptr[:-1]).tolist())
        if index is None:
            return cls([num_rows])
        if index.dim() != 1:
            raise ValueError(f"{name} must have shape [N], got {list(index.shape)}")
        if index.numel() == 0:
            return cls([0] * (dim_size or 0))
        if dim_size is None:
            dim_size = int(index.max()) + 1
        if index.dtype.is_floating_point or index.dtype.is_complex or index.dtype == torch.bool:
            raise ValueError(f"{name} must hold integer instance ids (torch.long), got {index.dtype}")
        try:
            counts = torch.bincount(index, minlength=dim_size)
        except RuntimeError:                # a negative id
            raise ValueError(f"{name} must hold non-negative instance ids, got {int(index.min())}") from None
        unsorted = (index[1:] < index[:-1]).any().view(1).long()
        stats = torch.cat([counts, unsorted]).tolist()                       # one host read
        if len(stats) - 1 > dim_size:
            raise ValueError(f"{name} holds instance ids outside [0, {dim_size})")
        perm = torch.argsort(index, stable=True) if stats[-1] else None
        return cls(stats[:-1], perm)

    @property
    def num_segments(self) -> int:
        return len(self.sizes)

    def blocks(self, block_rows: int) -> list[tuple[slice, int, "Segments"]]:
        r"""The rows in contiguous blocks of at most ``block_rows``, for sums taken block
        by block: per block its rows, the first instance it touches, and its own
        segments (the instances it touches, in order). The index must be sorted."""
        if self.perm is not None:
            raise ValueError("Segments.blocks needs a sorted index")
        ends = torch.tensor(self.sizes).cumsum(0).tolist()
        total, out, first = (ends[-1] if ends else 0), [], 0
        for start in range(0, total, block_rows):
            stop = min(start + block_rows, total)
            while ends[first] <= start:          # instances that end before the block (or are empty)
                first += 1
            last, sizes = first, []
            while True:
                begin = ends[last] - self.sizes[last]
                sizes.append(min(stop, ends[last]) - max(start, begin))
                if ends[last] >= stop:
                    break
                last += 1
            out.append((slice(start, stop), first, Segments(sizes)))
        return out

    def sort(self, x: Tensor) -> Tensor:
        """Rows of ``x`` in index order."""
        return x if self.perm is None else x.index_select(0, self.perm)

    def unsort(self, x: Tensor) -> Tensor:
        """Inverse of :meth:`sort`."""
        if self.perm is None:
            return x
        if self._rank is None:
            self._rank = torch.empty_like(self.perm)
            self._rank[self.perm] = torch.arange(self.perm.numel(), device=self.perm.device)
        return x.index_select(0, self._rank)

    def sum(self, x: Tensor) -> Tensor:
        r"""Per segment :math:`\sum_{i \in s} \mathbf{x}_i`: [N, F] -> [S, F]."""
        x, sizes = self.sort(x), self.sizes
        if not sizes:                        # no points at all (an empty batch)
            return x.new_zeros(0, x.size(1))
        if len(sizes) == 1:
            return x.sum(0, keepdim=True)
        if min(sizes) == max(sizes):
            return x.view(len(sizes), sizes[0], x.size(1)).sum(1)
        return torch.stack([v.sum(0) for v in x.split(sizes)])

    def outer(self, w: Tensor, x: Tensor) -> Tensor:
        r"""Per segment :math:`\mathbf{W}_s^\top \mathbf{X}_s = \sum_{i \in s} \mathbf{w}_i \mathbf{x}_i^\top`:
        ``w`` [N, M], ``x`` [N, C] -> [S, M, C]."""
        w, x, sizes = self.sort(w), self.sort(x), self.sizes
        if not sizes:
            return w.new_zeros(0, w.size(1), x.size(1))
        if len(sizes) == 1:
            return (w.transpose(0, 1) @ x).unsqueeze(0)
        if min(sizes) == max(sizes):
            n = sizes[0]
            return torch.bmm(w.view(len(sizes), n, w.size(1)).transpose(1, 2), x.view(len(sizes), n, x.size(1)))
        return torch.stack([a.transpose(0, 1) @ b for a, b in zip(w.split(sizes), x.split(sizes))])

    def expand(self, w: Tensor, tokens: Tensor) -> Tensor:
        r"""Per row :math:`\sum_m w_{im}\,\mathbf{z}_{s(i), m}` (tokens back to points):
        ``w`` [N, M], ``tokens`` [S, M, C] -> [N, C]."""
        w, sizes = self.sort(w), self.sizes
        if not sizes:
            return w.new_zeros(0, tokens.size(2))
        if len(sizes) == 1:
            out = w @ tokens[0]
        elif min(sizes) == max(sizes):
            n = sizes[0]
            out = torch.bmm(w.view(len(sizes), n, w.size(1)), tokens).reshape(len(sizes) * n, tokens.size(2))
        else:
            out = torch.cat([a @ z for a, z in zip(w.split(sizes), tokens.unbind(0))])
        return self.unsort(out)

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}(sizes={self.sizes}, sorted={self.perm is None})"


def pad_segments(x: Tensor, sizes: list[int]) -> tuple[Tensor, Optional[Tensor]]:
    r"""The segments of ``x`` (sorted rows) as one tensor of equal-length runs, zero
    padded, and the mask of the real rows (``None`` when they are already equal: then
    it is a view).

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
