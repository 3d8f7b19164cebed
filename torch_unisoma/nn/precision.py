r"""Where autocast is not wanted: the token stage and the slicing between points
and tokens. Their products are small (``N x M x C`` with ``M = 32``, or a few
tokens), so float32 costs little there; softmax weights, their sums and attention
keep their precision; and on CPU, oneDNN builds a bf16 kernel for every new
matrix shape, which with scenes of varying sizes would make every step new."""
from __future__ import annotations

import contextlib
import functools
from typing import Optional

import torch
from torch import Tensor

__all__ = ["autocast_off", "float32", "in_float32"]

LOW_PRECISION = (torch.bfloat16, torch.float16)


def autocast_off(device_type: str):
    """A context with autocast off on ``device_type`` if it is on, else a no-op."""
    if torch.is_autocast_enabled(device_type):
        return torch.autocast(device_type, enabled=False)
    return contextlib.nullcontext()


def float32(t: Optional[Tensor]) -> Optional[Tensor]:
    """``t`` in float32 if it is in a low-precision dtype (float64 stays float64)."""
    return t.float() if t is not None and t.dtype in LOW_PRECISION else t


def in_float32(forward):
    """Decorates a ``forward`` to run with autocast off and its low-precision tensor
    arguments in float32 (integer tensors, such as an ``index``, pass unchanged)."""
    @functools.wraps(forward)
    def wrapper(self, *args, **kwargs):
        device = next((a.device.type for a in args if torch.is_tensor(a)), "cpu")
        args = [float32(a) if torch.is_tensor(a) else a for a in args]
        kwargs = {k: float32(v) if torch.is_tensor(v) else v for k, v in kwargs.items()}
        with autocast_off(device):
            return forward(self, *args, **kwargs)
    return wrapper
