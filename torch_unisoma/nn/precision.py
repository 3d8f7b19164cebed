r"""Where autocast is not wanted: the token stage and the slicing between points
and tokens. Their products are small (``N x M x C`` with ``M = 32``, or a few
tokens), so float32 costs little there; softmax weights, their sums and attention
keep their precision; and on CPU, oneDNN builds a bf16 kernel for every new
matrix shape, which with scenes of varying sizes would make every step new."""
from __future__ import annotations

import contextlib
from typing import Optional

import torch
from torch import Tensor

__all__ = ["autocast_off", "float32"]

LOW_PRECISION = (torch.bfloat16, torch.float16)


def autocast_off(device_type: str):
    """A context with autocast off on ``device_type`` if it is on, else a no-op."""
    if torch.is_autocast_enabled(device_type):
        return torch.autocast(device_type, enabled=False)
    return contextlib.nullcontext()


def float32(t: Optional[Tensor]) -> Optional[Tensor]:
    """``t`` in float32 if it is in a low-precision dtype (float64 stays float64)."""
    return t.float() if t is not None and t.dtype in LOW_PRECISION else t
