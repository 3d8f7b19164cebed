r"""Reusable Unisoma layers. They take tensors (and per-scene run sizes), never
``HeteroData``; :mod:`torch_unisoma.models` assembles them from a schema."""
from .allocation import AdaptiveAllocation
from .attention import TokenAttention
from .contact import ContactModule
from .decoder import SliceDecoder
from .deformation import DeformationModule
from .interaction import EdgeInteraction, NormedMLP
from .mlp import FFN
from .processor import UnisomaProcessor
from .segment import ObjectPartition, pad_runs, segment_matmul, segment_sum, segment_transpose_matmul
from .slice import EdgeAugmentedSlice

__all__ = [
    "FFN",
    "EdgeAugmentedSlice",
    "TokenAttention",
    "ContactModule",
    "AdaptiveAllocation",
    "DeformationModule",
    "SliceDecoder",
    "UnisomaProcessor",
    "NormedMLP",
    "EdgeInteraction",
    "ObjectPartition",
    "segment_matmul",
    "segment_sum",
    "segment_transpose_matmul",
    "pad_runs",
]
