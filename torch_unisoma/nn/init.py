r"""The authors' initialisation, shared by every layer, and the scale-keeping one of the
layers built to stack (:class:`~torch_unisoma.nn.SliceAttention`)."""
import math

import torch
from torch import nn

__all__ = ["reset_linear", "reset_placeholder", "scaled_linear"]


def reset_linear(lin: nn.Linear) -> None:
    """Truncated normal weights (std 0.02), zero bias."""
    nn.init.trunc_normal_(lin.weight, std=0.02)
    if lin.bias is not None:
        nn.init.zeros_(lin.bias)


def reset_placeholder(placeholder: torch.Tensor) -> None:
    """Uniform in [0, 1/C) for a learnable [C] offset."""
    with torch.no_grad():
        placeholder.uniform_(0.0, 1.0 / placeholder.numel())


def scaled_linear(lin: nn.Linear) -> None:
    """Weights N(0, 1/fan-in) truncated at two standard deviations, zero bias: the output
    keeps the input's scale."""
    std = 1.0 / math.sqrt(lin.in_features)
    nn.init.trunc_normal_(lin.weight, std=std, a=-2 * std, b=2 * std)
    if lin.bias is not None:
        nn.init.zeros_(lin.bias)
