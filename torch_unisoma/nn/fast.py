r"""Which exact rewrites the layers compute by: :class:`FastPath`.

Every layer of :mod:`torch_unisoma.nn` takes ``fast`` (default ``True``): a
:class:`FastPath`, ``True`` for the default one, or ``False`` for the readable
form, which computes the paper's equations as written. Both compute the same
function; the tests hold them equal, forward and backward. Each rewrite is a method
of the layer it rewrites, beside its readable ``forward``:

- **Slice** (:meth:`EdgeAugmentedSlice.slice_weights <torch_unisoma.nn.EdgeAugmentedSlice.slice_weights>`,
  ``point_sums``, ``edge_sums``): the chain
  :math:`\mathbf{W}_s(\mathbf{W}_x \mathbf{x} + \mathbf{b}_x + \mathbf{p}) / \tau` is
  folded into one :math:`C \to M` map; :math:`\mathbf{W}_f` acts on the :math:`M`
  weighted sums instead of the :math:`N` points; the edge branch's width-1 input is
  summed before it is widened. No :math:`N \times C` feature or :math:`E \times C`
  edge tensor is formed.
- **Linear encoder + slice** (rigids and loads: ``EdgeAugmentedSlice.linear_slice``,
  ``.stacked_linear_slices``): the encoder folds into the slice map as well, and from
  ``stack_min_objects`` objects of a kind all of them are sliced in one pass of batched
  products (weights stacked at run time, segments zero-padded).
- **Contacts** (``ContactModule.stacked``, ``TokenAttention.stacked``): from
  ``stack_min_contacts`` pairs, a processor's contact modules run as one stacked pass.
- **FFN** (``FFN._fast_forward``): the GELU output is recomputed in the backward pass
  instead of stored, and both passes go through blocks of rows (from
  ``ffn_min_elements`` hidden values), whose temporaries on CPU are buffers kept between
  calls (fresh memory costs more to touch than the GELU); under CPU autocast the rows
  are zero-padded to a multiple of ``autocast_row_bucket`` so that scenes of varying
  sizes reuse a few bf16 kernels.

The thresholds are this dataclass's fields; what each rewrite bought, and how the
defaults were chosen, is measured in ``benchmarks/RESULTS.md`` ("The fast form's thresholds").
The stacked modules keep their weights in their own modules, so the ``state_dict``
keeps the authors' layout; autograd routes each gradient back to its module.
"""
from __future__ import annotations

import dataclasses
from typing import Iterable, Optional, Union

import torch
from torch import Tensor

__all__ = ["FastPath", "resolve"]


@dataclasses.dataclass(frozen=True)
class FastPath:
    r"""Which exact rewrites run, and from what size.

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
