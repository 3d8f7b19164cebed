r"""Whole models with ``forward(data) -> Tensor [N_d, out_channels]``."""
from .unisoma import Unisoma

__all__ = ["Unisoma"]
