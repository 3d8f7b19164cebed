r"""The authors' initialisation, shared by every layer."""
import torch
from torch import nn

__all__ = ["reset_linear", "reset_placeholder"]


def reset_linear(lin: nn.Linear) -> None:
    """Truncated normal weights (std 0.02), zero bias."""
    nn.init.trunc_normal_(lin.weight, std=0.02)
    if lin.bias is not None:
        nn.init.zeros_(lin.bias)


def reset_placeholder(placeholder: torch.Tensor) -> None:
    """Uniform in [0, 1/C) for a learnable [C] offset."""
    with torch.no_grad():
        placeholder.uniform_(0.0, 1.0 / placeholder.numel())
