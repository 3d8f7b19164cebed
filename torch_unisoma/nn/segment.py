r"""Segment reductions over the object instances of an ``index``, without padding
each instance to the largest.

The layers take an ``index`` [N] naming the object instance of every point, as
PyG's aggregations take ``batch``. Every sum from points to slice tokens is, per
instance :math:`s`, a product :math:`\mathbf{W}_s^\top \mathbf{X}_s` ([M, N_s] @
[N_s, C]); as a scatter of outer products it would build an N × M × C
intermediate (800 MB for 50k points). Here the rows are laid out in blocks of
:math:`B` rows, each block within one instance (an instance of :math:`N_s` rows
takes :math:`\lceil N_s / B \rceil` blocks, the last one zero padded), and one
``bmm`` over the blocks plus one ``index_add`` from blocks to instances gives every
instance's product: a fixed number of operators whatever the number of instances,
and, with :math:`B = \lceil N / S \rceil`, at most about twice the rows.

Host reads: given ``ptr`` on the device or ``dim_size``, nothing is read back to
the host (the ids are trusted, as PyG's scatter trusts ``dim_size``), so a layer
compiles with ``torch.compile(fullgraph=True)``; a ``ptr`` on the CPU is read for
free. Without either, one host read finds the number of instances and checks
the ids. These helpers are internal to :mod:`torch_unisoma.nn`; a user passes
``index`` (and, optionally, ``ptr``/``dim_size``).
"""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

__all__ = ["Segments"]


class Segments:
    r"""The segments of an instance ``index``: which rows belong to which instance.

    Build it with :meth:`of` (or ``Segments(sizes)`` for sorted rows of known sizes).
    Its methods take rows in the caller's order and return rows in that order.

    Args:
        sizes (list[int], optional): rows per instance, in instance order, when known
            on the host (then the index is sorted unless ``perm`` is given).
        perm (Tensor, optional): [N] a stable sort of an unsorted index.
        index (Tensor, optional): [N] the instance of every row (built from ``sizes``
            or ``counts`` when the rows are sorted).
        counts (Tensor, optional): [S] rows per instance, on the device.
        sorted (bool, optional): whether the rows are in index order (``None``: unknown).
    """

    def __init__(self, sizes: Optional[list[int]] = None, perm: Optional[Tensor] = None, *,
                 index: Optional[Tensor] = None, counts: Optional[Tensor] = None,
                 num_segments: Optional[int] = None, num_rows: Optional[int] = None,
                 sorted: Optional[bool] = None) -> None:
        self._sizes = None if sizes is None else [int(n) for n in sizes]
        self.num_segments = len(self._sizes) if sizes is not None else int(num_segments)
        self.num_rows = sum(self._sizes) if sizes is not None else int(num_rows)
        self.perm = perm
        self.sorted = (perm is None) if sorted is None and sizes is not None else sorted
        self._index, self._counts = index, counts
        self._rank: Optional[Tensor] = None
        self._layouts: dict = {}

    @classmethod
    def of(cls, index: Optional[Tensor], ptr: Optional[Tensor] = None, dim_size: Optional[int] = None,
           name: str = "index", num_rows: Optional[int] = None) -> "Segments":
        r"""The segments of ``index`` [N] (instance ids in ``[0, dim_size)``).

        ``index=None`` is one instance of ``num_rows`` rows (or, with ``ptr``, the rows
        in the instances ``ptr`` describes). With ``ptr`` [S + 1] (PyG's CSR pointer of a
        sorted index) or ``dim_size`` the index is trusted and nothing is read from the
        device (a ``ptr`` on the CPU gives the sizes for free). Without them, one host
        read counts the instances and checks that every id is a non-negative integer.
        """
        if index is not None and index.dim() != 1:
            raise ValueError(f"{name} must have shape [N], got {list(index.shape)}")
        if index is not None and (index.dtype.is_floating_point or index.dtype.is_complex
                                  or index.dtype == torch.bool):
            raise ValueError(f"{name} must hold integer instance ids (torch.long), got {index.dtype}")
        if ptr is not None:
            if ptr.device.type == "cpu":                  # free to read: the sizes on the host
                return cls((ptr[1:] - ptr[:-1]).tolist(), index=index)
            return cls(index=index, counts=ptr[1:] - ptr[:-1], num_segments=ptr.numel() - 1,
                       num_rows=index.numel() if index is not None else num_rows, sorted=True)
        if index is None:
            return cls([num_rows])
        if dim_size is not None:                          # trusted: no host read
            counts = torch.zeros(dim_size, dtype=torch.long, device=index.device)
            counts = counts.index_add(0, index, torch.ones_like(index)) if index.numel() else counts
            return cls(index=index, counts=counts, num_segments=dim_size, num_rows=index.numel())
        if index.numel() == 0:
            return cls([])
        try:
            counts = torch.bincount(index)                # [max id + 1]
        except RuntimeError:                              # a negative id
            raise ValueError(f"{name} must hold non-negative instance ids, got {int(index.min())}") from None
        # one host read: the counts, and whether the index is sorted
        stats = torch.cat([counts, (index[1:] < index[:-1]).any().view(1).long()]).tolist()
        perm = torch.argsort(index, stable=True) if stats[-1] else None
        return cls(stats[:-1], perm, index=index, counts=counts)

    # -- what is known of the segments ------------------------------------------------------
    @property
    def sizes(self) -> list[int]:
        """Rows per instance on the host (one host read when only known on the device)."""
        if self._sizes is None:
            self._sizes = self._counts.tolist()
        return self._sizes

    def counts(self, device) -> Tensor:
        """Rows per instance [S], on ``device``."""
        if self._counts is None:
            self._counts = torch.tensor(self._sizes, dtype=torch.long, device=device)
        return self._counts.to(device)

    def index(self, device) -> Tensor:
        """The instance of every row [N], in the caller's order."""
        if self._index is None:
            counts = self.counts(device)
            self._index = torch.repeat_interleave(torch.arange(self.num_segments, device=device), counts,
                                                  output_size=self.num_rows)
        return self._index

    def _order(self, device) -> Tensor:
        """A stable sort of the index (computed once), for rows not in index order."""
        if self.perm is None:
            self.perm = torch.argsort(self.index(device), stable=True)
        return self.perm

    def _equal_sorted(self) -> bool:
        """Sorted rows of instances of one size, known on the host: every product is a view."""
        return self._sizes is not None and self.sorted is True and min(self._sizes) == max(self._sizes)

    def _layout(self, device) -> tuple[int, int, Tensor, Tensor, bool]:
        r"""The block layout: rows per block ``B``, blocks ``nb``, every row's place in the
        padded [nb * B] rows, every block's instance, and whether block ``s`` is instance ``s``."""
        key = str(device)
        if key not in self._layouts:
            S, N = self.num_segments, self.num_rows
            # sizes known and none far above the mean: one block per instance, block s is instance s
            identity = self._sizes is not None and S * max(self._sizes) <= 2 * N + S
            per_block = max(1, max(self._sizes) if identity else -(-N // S))     # else ceil(N / S)
            counts, index = self.counts(device), self.index(device)
            start = counts.cumsum(0) - counts                               # [S] first row, in index order
            if self.sorted:
                rank = torch.arange(N, device=device) - start[index]        # [N] row within its instance
            else:
                order = self._order(device)
                sorted_rank = torch.empty_like(order).scatter_(0, order, torch.arange(N, device=device))
                rank = sorted_rank - start[index]
            if identity:
                num_blocks, block_of = S, torch.arange(S, device=device)
                pos = index * per_block + rank                              # [N] place in the padded rows
            else:
                blocks = (counts + per_block - 1) // per_block              # [S] blocks per instance
                first_block = blocks.cumsum(0) - blocks                     # [S]
                pos = first_block[index] * per_block + rank                 # [N]
                num_blocks = (N + S * (per_block - 1)) // per_block         # an upper bound, known statically
                block_of = torch.searchsorted(blocks.cumsum(0), torch.arange(num_blocks, device=device), right=True)
                block_of = block_of.clamp_(max=S - 1)                       # blocks past the end hold zeros
            self._layouts[key] = (per_block, num_blocks, pos, block_of, identity)
        return self._layouts[key]

    def _pad(self, x: Tensor) -> Tensor:
        """Rows of ``x`` [N, F] in their blocks: [nb, B, F], zero padded."""
        per_block, num_blocks, pos, _, _ = self._layout(x.device)
        padded = x.new_zeros(num_blocks * per_block, x.size(1)).index_copy(0, pos, x)
        return padded.view(num_blocks, per_block, x.size(1))

    # -- the reductions ---------------------------------------------------------------------
    def sort(self, x: Tensor) -> Tensor:
        """Rows of ``x`` in index order."""
        if self.sorted:
            return x
        return x.index_select(0, self._order(x.device))

    def unsort(self, x: Tensor) -> Tensor:
        """Inverse of :meth:`sort`."""
        if self.sorted:
            return x
        if self._rank is None:
            self._rank = torch.empty_like(self.perm)
            self._rank[self.perm] = torch.arange(self.perm.numel(), device=self.perm.device)
        return x.index_select(0, self._rank)

    def sum(self, x: Tensor) -> Tensor:
        r"""Per segment :math:`\sum_{i \in s} \mathbf{x}_i`: [N, F] -> [S, F]."""
        S = self.num_segments
        if S == 0 or x.size(0) == 0:       # still a function of x, so that autograd reaches it
            return x.new_zeros(S, x.size(1)) + x.sum(0)
        if S == 1:
            return x.sum(0, keepdim=True)
        if self._equal_sorted():
            return x.view(S, self._sizes[0], x.size(1)).sum(1)
        return x.new_zeros(S, x.size(1)).index_add(0, self.index(x.device), x)

    def outer(self, w: Tensor, x: Tensor) -> Tensor:
        r"""Per segment :math:`\mathbf{W}_s^\top \mathbf{X}_s = \sum_{i \in s} \mathbf{w}_i \mathbf{x}_i^\top`:
        ``w`` [N, M], ``x`` [N, C] -> [S, M, C]."""
        S, M, C = self.num_segments, w.size(1), x.size(1)
        if S == 0 or w.size(0) == 0:
            return w.new_zeros(S, M, C) + w.transpose(0, 1) @ x
        if S == 1:
            return (w.transpose(0, 1) @ x).unsqueeze(0)
        if self._equal_sorted():
            n = self._sizes[0]
            return torch.bmm(w.view(S, n, M).transpose(1, 2), x.view(S, n, C))
        # (1) rows in blocks (2) one product per block (3) blocks summed into their instance
        _, _, _, block_of, identity = self._layout(w.device)
        products = torch.bmm(self._pad(w).transpose(1, 2), self._pad(x))      # [nb, M, C]
        return products if identity else products.new_zeros(S, M, C).index_add(0, block_of, products)

    def expand(self, w: Tensor, tokens: Tensor) -> Tensor:
        r"""Per row :math:`\sum_m w_{im}\,\mathbf{z}_{s(i), m}` (tokens back to points):
        ``w`` [N, M], ``tokens`` [S, M, C] -> [N, C]."""
        S, C = self.num_segments, tokens.size(2)
        if S == 0 or w.size(0) == 0:
            return w @ tokens.sum(0) if S else w.new_zeros(w.size(0), C) + w.sum() * 0
        if S == 1:
            return w @ tokens[0]
        if self._equal_sorted():
            n = self._sizes[0]
            return torch.bmm(w.view(S, n, w.size(1)), tokens).reshape(S * n, C)
        # (1) rows in blocks (2) each block times its instance's tokens (3) rows back in place
        _, num_blocks, pos, block_of, identity = self._layout(w.device)
        block_tokens = tokens if identity else tokens.index_select(0, block_of)    # [nb, M, C]
        out = torch.bmm(self._pad(w), block_tokens)                                  # [nb, B, C]
        return out.view(-1, C).index_select(0, pos)                                   # [N, C]

    def blocks(self, block_rows: int) -> list[tuple[slice, int, "Segments"]]:
        r"""The rows in contiguous blocks of at most ``block_rows``, for sums taken block
        by block: per block its rows, the first instance it touches, and its own
        segments (the instances it touches, in order). The index must be sorted."""
        if not self.sorted:
            raise ValueError("Segments.blocks needs a sorted index")
        sizes = self.sizes
        ends = torch.tensor(sizes, dtype=torch.long).cumsum(0).tolist()
        total, out, first = (ends[-1] if ends else 0), [], 0
        for start in range(0, total, block_rows):
            stop = min(start + block_rows, total)
            while ends[first] <= start:          # instances that end before the block (or are empty)
                first += 1
            last, parts = first, []
            while True:
                begin = ends[last] - sizes[last]
                parts.append(min(stop, ends[last]) - max(start, begin))
                if ends[last] >= stop:
                    break
                last += 1
            out.append((slice(start, stop), first, Segments(parts)))
        return out

    def __repr__(self) -> str:
        sizes = self._sizes if self._sizes is not None else f"<{self.num_segments} on the device>"
        return f"{self.__class__.__name__}(sizes={sizes}, sorted={self.sorted})"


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
