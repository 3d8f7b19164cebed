r"""Constructor arguments checked where they arrive, so that a zero or negative size is
an error naming the module and the argument, not a reshape failure deep in ``forward``."""
from __future__ import annotations

import numbers

import torch

__all__ = ["is_positive_int", "check_positive_ints", "check_dtypes", "check_tokens"]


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
