r"""The exact rewrites of the layers, and the ``fast`` shorthand that sets them.

Each layer of :mod:`torch_unisoma.nn` holds its equation as its readable ``forward``
and its exact rewrites as methods of the same class, behind constructor options named
for what they do; the layer picks its form from those options and its inputs, and the
tests hold every form equal to the readable one, forward and backward:

- :class:`~torch_unisoma.nn.EdgeAugmentedSlice`, ``fold_maps``: the chain
  :math:`\mathbf{W}_s(\mathbf{W}_x \mathbf{x} + \mathbf{b}_x + \mathbf{p}) / \tau` folded
  into one :math:`C \to M` map (:meth:`~torch_unisoma.nn.EdgeAugmentedSlice.folded_slice_map`),
  :math:`\mathbf{W}_f` on the :math:`M` weighted sums instead of the :math:`N` points, the
  edge branch's width-1 input summed before it is widened, and a linear encoder folded
  into the slice map as well (``linear_slice``: rigids and loads). No :math:`N \times C`
  feature or :math:`E \times C` edge tensor is formed.
- :class:`~torch_unisoma.nn.EdgeAugmentedSlice`, ``stack_objects_from``: from this many
  objects of a kind (rigids, loads), all of them are sliced in one pass of batched
  products (``stacked_linear_slices``, weights stacked at run time, segments
  zero-padded); :meth:`~torch_unisoma.nn.EdgeAugmentedSlice.slice_objects` chooses.
- :class:`~torch_unisoma.nn.ContactModule`, ``stack_contacts_from``: from this many
  contact pairs, a processor's contact modules run as one stacked pass
  (``ContactModule.stacked``, with ``TokenAttention.stacked``);
  :meth:`~torch_unisoma.nn.ContactModule.constraints` chooses.
- :class:`~torch_unisoma.nn.FFN`, ``recompute_gelu``: from ``ffn_min_elements`` hidden
  values in training, the GELU is recomputed in the backward pass instead of stored, and
  both passes go through blocks of rows, whose temporaries on CPU are buffers kept
  between calls; ``pad_autocast_rows``: under CPU autocast the rows are zero-padded to a
  multiple of ``autocast_row_bucket``, so that scenes of varying sizes reuse a few bf16
  kernels.

``fast`` is a shorthand, on every layer that has rewrites and on the models, that sets
these options at once: ``True`` (the default) turns each on with the thresholds of the
default :class:`FastPath`, a :class:`FastPath` (or a dict of its fields) with its
thresholds, ``False`` turns every rewrite off (the paper's equations as written). An
option named beside it wins over what ``fast`` says for it. Setting ``layer.fast``
later sets them again. The thresholds, and what each rewrite bought, are measured in
``benchmarks/RESULTS.md``. The stacked forms keep their weights in their own modules, so
the ``state_dict`` keeps the authors' layout; autograd routes each gradient back to its
module. The low-memory form of a deformable's point stage, which spans its encoder,
slice and decoder, is the model's ``memory`` option (:mod:`torch_unisoma.nn.low_memory`).
"""
from __future__ import annotations

import dataclasses
from typing import Iterable, Optional, Union

import torch
from torch import Tensor

__all__ = ["FastPath", "resolve", "FastOption"]


@dataclasses.dataclass(frozen=True)
class FastPath:
    r"""The sizes from which the layers' exact rewrites run: what ``fast`` gives each
    layer's options (see the module's docstring).

    Args:
        stack_min_objects (int, optional): rigid or load objects of a model from which
            their slices run as one stacked pass. (default: ``3``)
        stack_min_contacts (int, optional): contact pairs of a processor from which
            their modules run as one stacked pass. (default: ``3``)
        ffn_min_elements (int, optional): hidden values of an FFN call from which its
            GELU is recomputed in backward and its rows go in blocks (fewer: plain
            autograd, cheaper on the token stage's few rows). (default: ``2**18``)
        ffn_block_elements (int, optional): hidden values per row block on CPU (a
            cache-sized block). (default: ``2**20``)
        ffn_block_elements_accelerator (int, optional): the same on a GPU, where small
            blocks would be bound by kernel launches; not yet measured on a GPU.
            (default: ``2**24``)
        autocast_row_bucket (int, optional): under CPU autocast, FFN rows are padded
            to a multiple of this (oneDNN builds a kernel per new shape). (default: ``256``)
    """

    stack_min_objects: int = 3
    stack_min_contacts: int = 3
    ffn_min_elements: int = 1 << 18
    ffn_block_elements: int = 1 << 20
    ffn_block_elements_accelerator: int = 1 << 24
    autocast_row_bucket: int = 256

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


FastOption = Union[bool, FastPath, dict, None]


def resolve(fast: FastOption) -> Optional[FastPath]:
    """``True`` -> the default :class:`FastPath`, ``False``/``None`` -> ``None`` (the
    readable form), a dict -> its fields."""
    if fast is True:
        return FastPath()
    if fast is False or fast is None:
        return None
    if isinstance(fast, FastPath):
        return fast
    if isinstance(fast, dict):
        return FastPath(**fast)
    raise TypeError(f"fast must be a bool, a FastPath or a dict of its fields, got {type(fast).__name__}")


def describe(fast: Optional[FastPath]):
    """What ``config()`` saves: ``True``/``False``, or the fields when not the default."""
    if fast is None:
        return False
    return True if fast == FastPath() else fast.to_dict()


def stack(tensors: Iterable[Tensor]) -> Tensor:
    """``torch.stack``, as a view for a single tensor."""
    tensors = list(tensors)
    return tensors[0].unsqueeze(0) if len(tensors) == 1 else torch.stack(tensors)
