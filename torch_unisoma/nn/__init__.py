r"""Unisoma's layers, for PyG pipelines. They take what a PyG pipeline has: point
features ``x`` [N, C], an ``index`` [N] naming the object instance of every point
(PyG's ``batch``), and, where edges are used, ``edge_index`` [2, E] and ``edge_attr``;
they return tokens [S, M, C] and what the next layer needs. Never ``HeteroData``:
:mod:`torch_unisoma.models` assembles them from a schema.

In the paper's order: :class:`EdgeAugmentedSlice` (Eq. 1), :class:`TokenAttention`,
:class:`ContactModule`, :class:`AdaptiveAllocation`, :class:`DeformationModule`,
:class:`UnisomaProcessor`, :class:`SliceDecoder`; :class:`SliceAttention` is slice →
attention → deslice in one call. Each layer's ``forward`` is its equation as written;
its exact rewrites are methods of the same class behind options named for what they do
(``EdgeAugmentedSlice(fold_maps=, stack_objects_from=)``,
``ContactModule(stack_contacts_from=)``, ``FFN(recompute_gelu=, pad_autocast_rows=)``),
and the layer picks its form from them. ``fast`` is the shorthand that sets them all
(:mod:`.fast`): on by default, the equations as written with ``fast=False``.
"""
from .allocation import AdaptiveAllocation
from .attention import TokenAttention
from .contact import ContactModule
from .decoder import SliceDecoder
from .deformation import DeformationModule
from .fast import FastPath
from .interaction import EdgeInteraction, NormedMLP
from .mlp import FFN
from .processor import UnisomaProcessor
from .slice import EdgeAugmentedSlice
from .slice_attention import SliceAttention

__all__ = [
    "EdgeAugmentedSlice",
    "TokenAttention",
    "ContactModule",
    "AdaptiveAllocation",
    "DeformationModule",
    "UnisomaProcessor",
    "SliceDecoder",
    "SliceAttention",
    "FFN",
    "FastPath",
    "NormedMLP",
    "EdgeInteraction",
]
