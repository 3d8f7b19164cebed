r"""Constructor arguments checked where they arrive, so that a zero or negative size is
an error naming the module and the argument, not a reshape failure deep in ``forward``."""
from __future__ import annotations

import numbers
from typing import Optional

import torch
from torch import Tensor

__all__ = ["is_positive_int", "check_positive_ints", "check_dtypes", "check_tokens", "check_edges_within"]


def is_positive_int(value) -> bool:
    """An integer >= 1 (numpy's too; ``True`` is not a count)."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool) and value >= 1


def check_positive_ints(owner: str, **values) -> None:
    """Raises ``ValueError`` naming ``owner`` and the argument unless every value is an int >= 1."""
    for name, value in values.items():
        if not is_positive_int(value):
            raise ValueError(f"{owner}: {name} must be a positive integer, got {value!r}")


def check_dtypes(owner: str, expected: torch.dtype, **tensors) -> None:
    """Raises ``ValueError`` naming ``owner`` and the argument for a floating input the layer
    cannot take: one not in its weights' dtype (under autocast on its device, float32 and
    autocast's dtype are taken as well). float64 features from numpy beside float32
    weights would otherwise fail deep inside a matmul. ``None`` arguments are skipped."""
    for name, t in tensors.items():
        if t is None:
            continue
        allowed = {expected}
        if torch.is_autocast_enabled(t.device.type):
            allowed |= {torch.float32, torch.get_autocast_dtype(t.device.type)}
        if t.dtype not in allowed:
            under = " under autocast" if len(allowed) > 1 else ""
            raise ValueError(f"{owner}: {name} is {t.dtype}, the layer's weights are {expected}{under}: "
                             f"convert one of them ({name}.to({expected}) or layer.to({t.dtype}))")


def check_tokens(owner: str, expected: torch.dtype, channels: int, **tokens) -> None:
    """Tokens [..., M, C] (or lists of them, named ``name[k]``): width ``channels`` and a dtype
    :func:`check_dtypes` accepts; raises ``ValueError`` naming ``owner`` and the argument."""
    for name, value in tokens.items():
        items = [(name, value)] if torch.is_tensor(value) else [(f"{name}[{k}]", v) for k, v in enumerate(value)]
        for label, t in items:
            if t.dim() < 2 or t.size(-1) != channels:
                raise ValueError(f"{owner}: expected {label} of shape [S, M, {channels}], got {list(t.shape)}")
            check_dtypes(owner, expected, **{label: t})


def check_edges_within(owner: str, edge_index: Tensor, index: Optional[Tensor], num_points: int) -> None:
    """One host read: every edge joins two points of ``x``, both of one instance of
    ``index``; else ``ValueError`` naming ``owner`` and the first edge that does not."""
    if edge_index.numel() == 0:
        return
    parts = [edge_index.min(), edge_index.max()]
    if index is not None:                                  # one instance: no edge can cross
        inside = edge_index.clamp(0, num_points - 1)       # so that the read below cannot fail
        crossing = (index[inside[0]] != index[inside[1]]).long()
        parts += [crossing.amax(), crossing.argmax()]
    stats = torch.stack(parts).tolist()
    if stats[0] < 0 or stats[1] >= num_points:
        raise ValueError(f"{owner}: edge_index holds point ids outside [0, {num_points}) "
                         f"(got {stats[0]} to {stats[1]}): edges must be in the numbering of x")
    if index is not None and stats[2]:
        e = stats[3]
        p, q = edge_index[:, e].tolist()
        raise ValueError(f"{owner}: edge {e} ({p} -> {q}) joins instance {int(index[p])} to instance "
                         f"{int(index[q])}: edges must stay within one instance (graph) of index")
