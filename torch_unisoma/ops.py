r"""The one door to the compiled graph extensions.

``torch_scatter`` and ``torch_cluster`` are used when they import; otherwise (many
GPU images lack them) every op falls back to pure torch. The two paths compute the
same thing, and the tests check that they agree. Set the environment variable
``TORCH_UNISOMA_PURE_TORCH=1``, or use :func:`use_pure_torch`, to force the
fallback.
"""
from __future__ import annotations

import contextlib
import os
from typing import Iterator, Optional

import torch
from torch import Tensor

try:  # pragma: no cover - depends on the machine
    import torch_scatter as _torch_scatter
except (ImportError, OSError):  # OSError: a wheel built against another torch
    _torch_scatter = None

try:  # pragma: no cover - depends on the machine
    import torch_cluster as _torch_cluster
except (ImportError, OSError):
    _torch_cluster = None

__all__ = [
    "HAS_TORCH_SCATTER",
    "HAS_TORCH_CLUSTER",
    "use_pure_torch",
    "pure_torch_enabled",
    "active_path",
    "scatter_sum",
    "knn_graph",
    "radius",
]

HAS_TORCH_SCATTER: bool = _torch_scatter is not None
HAS_TORCH_CLUSTER: bool = _torch_cluster is not None

_force_pure = os.environ.get("TORCH_UNISOMA_PURE_TORCH", "") not in ("", "0")

# Elements of one distance block in the kNN fallback (64 Mi floats = 256 MB in fp32).
_KNN_BLOCK_ELEMENTS = 1 << 26


def pure_torch_enabled() -> bool:
    """Whether the pure-torch fallbacks are forced on."""
    return _force_pure


@contextlib.contextmanager
def use_pure_torch(enabled: bool = True) -> Iterator[None]:
    """Context manager forcing (or un-forcing) the pure-torch fallbacks."""
    global _force_pure
    previous, _force_pure = _force_pure, enabled
    try:
        yield
    finally:
        _force_pure = previous


def active_path() -> str:
    """Which path the ops take, in words (what ``python -m torch_unisoma info`` prints)."""
    if _force_pure:
        return "pure torch (forced by TORCH_UNISOMA_PURE_TORCH or use_pure_torch)"
    if HAS_TORCH_SCATTER and HAS_TORCH_CLUSTER:
        return "compiled extensions (torch-scatter, torch-cluster)"
    missing = [n for n, ok in (("torch-scatter", HAS_TORCH_SCATTER), ("torch-cluster", HAS_TORCH_CLUSTER)) if not ok]
    return (f"pure torch for {' and '.join(missing)}: install the [fast] extra "
            "(pip install --no-build-isolation 'torch_unisoma[fast]') for the compiled ops")


def _scatter_ext() -> bool:
    return HAS_TORCH_SCATTER and not _force_pure


def _cluster_ext() -> bool:
    return HAS_TORCH_CLUSTER and not _force_pure


def scatter_sum(src: Tensor, index: Tensor, dim_size: int) -> Tensor:
    r"""Sums rows of ``src`` [E, ...] into ``dim_size`` rows by ``index`` [E]."""
    if _scatter_ext():
        return _torch_scatter.scatter(src, index, dim=0, dim_size=dim_size, reduce="sum")
    out = src.new_zeros((dim_size,) + tuple(src.shape[1:]))
    return out.index_add_(0, index, src)


def _segment_sizes(batch: Optional[Tensor], num_nodes: int) -> list[int]:
    if batch is None:
        return [num_nodes]
    if batch.numel() and bool((batch[1:] < batch[:-1]).any()):
        raise ValueError("knn_graph: 'batch' must be sorted (non-decreasing)")
    return torch.bincount(batch).tolist() if batch.numel() else []


def _knn_pure(x: Tensor, k: int, batch: Optional[Tensor], loop: bool) -> Tensor:
    sources, targets = [], []
    start = 0
    for size in _segment_sizes(batch, x.size(0)):
        if size == 0:
            continue
        points = x[start:start + size]
        kk = min(k, size if loop else size - 1)
        if kk > 0:
            rows = max(1, _KNN_BLOCK_ELEMENTS // size)
            for first in range(0, size, rows):
                block = points[first:first + rows]                      # [R, D]
                dist = torch.cdist(block, points)                       # [R, n]
                if not loop:
                    centre = torch.arange(first, first + block.size(0), device=x.device)
                    dist[torch.arange(block.size(0), device=x.device), centre] = float("inf")
                nbr = dist.topk(kk, dim=1, largest=False).indices       # [R, kk]
                centre = torch.arange(first, first + block.size(0), device=x.device)
                sources.append(nbr.reshape(-1) + start)
                targets.append(centre.repeat_interleave(kk) + start)
        start += size
    if not sources:
        return torch.empty(2, 0, dtype=torch.long, device=x.device)
    return torch.stack([torch.cat(sources), torch.cat(targets)])


def knn_graph(x: Tensor, k: int, batch: Optional[Tensor] = None, loop: bool = False) -> Tensor:
    r"""The ``k`` nearest neighbours of every point within its ``batch`` segment.

    Same convention as :func:`torch_cluster.knn_graph` (``flow='source_to_target'``):
    row 0 holds the neighbour, row 1 the centre. ``batch`` must be sorted.
    A segment with ``n <= k`` points yields ``n - 1`` neighbours per point.

    Shapes:
        - **input:** ``x`` [N, D], ``batch`` [N]
        - **output:** ``edge_index`` [2, E]
    """
    if _cluster_ext():
        return _torch_cluster.knn_graph(x, k, batch=batch, loop=loop, flow="source_to_target")
    return _knn_pure(x, k, batch, loop)


def _radius_pure(x: Tensor, y: Tensor, r: float, batch_x: Optional[Tensor], batch_y: Optional[Tensor],
                 max_num_neighbors: int) -> Tensor:
    if batch_x is None:
        batch_x = torch.zeros(x.size(0), dtype=torch.long, device=x.device)
    if batch_y is None:
        batch_y = torch.zeros(y.size(0), dtype=torch.long, device=y.device)
    rows, cols = [], []
    block = max(1, _KNN_BLOCK_ELEMENTS // max(1, x.size(0)))
    for first in range(0, y.size(0), block):
        query = y[first:first + block]                                            # [R, D]
        near = torch.cdist(query, x) < r                                          # [R, N_x]
        near &= batch_y[first:first + block, None] == batch_x[None, :]
        near &= near.cumsum(dim=1) <= max_num_neighbors
        row, col = near.nonzero(as_tuple=True)
        rows.append(row + first)
        cols.append(col)
    if not rows:
        return torch.empty(2, 0, dtype=torch.long, device=x.device)
    return torch.stack([torch.cat(rows), torch.cat(cols)])


def radius(x: Tensor, y: Tensor, r: float, batch_x: Optional[Tensor] = None, batch_y: Optional[Tensor] = None,
           max_num_neighbors: int = 32) -> Tensor:
    r"""For every point of ``y``, the points of ``x`` closer than ``r`` (strictly) in
    the same ``batch`` segment, at most ``max_num_neighbors`` of them, as
    :func:`torch_cluster.radius`: row 0 indexes ``y``, row 1 ``x``. ``batch_x`` and
    ``batch_y`` must be sorted. When more than ``max_num_neighbors`` points lie
    within ``r``, which ones are kept differs between paths (the fallback keeps
    the first in index order, the extension follows its kd-tree).

    Shapes:
        - **input:** ``x`` [N_x, D], ``y`` [N_y, D], ``batch_x`` [N_x], ``batch_y`` [N_y]
        - **output:** ``edge_index`` [2, E]
    """
    if x.size(0) == 0 or y.size(0) == 0:
        return torch.empty(2, 0, dtype=torch.long, device=x.device)
    if _cluster_ext():
        return _torch_cluster.radius(x, y, r, batch_x, batch_y, max_num_neighbors=max_num_neighbors)
    return _radius_pure(x, y, r, batch_x, batch_y, max_num_neighbors)
