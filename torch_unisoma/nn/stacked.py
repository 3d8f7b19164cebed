r"""K modules of one kind, each on its own slice of a stacked input, as a few batched
operators instead of K Python calls (which cost more than their arithmetic on the
token stage's few tokens). The weights stay in their modules, so the ``state_dict``
keeps the authors' layout; they are stacked at run time, and autograd routes each
gradient back to its module."""
from __future__ import annotations

from typing import Iterable, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["stack", "shared_eps", "layer_norm"]


def stack(tensors: Iterable[Tensor]) -> Tensor:
    """``torch.stack``, as a view for a single tensor."""
    tensors = list(tensors)
    return tensors[0].unsqueeze(0) if len(tensors) == 1 else torch.stack(tensors)


def shared_eps(norms: Iterable[nn.LayerNorm]) -> float:
    """The one ``eps`` of LayerNorms that are normalised together."""
    eps = {n.eps for n in norms}
    if len(eps) != 1:
        raise ValueError(f"LayerNorms normalised together must share eps, got {sorted(eps)}")
    return eps.pop()


def layer_norm(norms: Sequence[nn.LayerNorm], x: Tensor) -> Tensor:
    """``norms[k](x[k])`` for every k: ``x`` [K, *, C] -> [K, *, C]."""
    shape = (len(norms),) + (1,) * (x.dim() - 2) + (x.size(-1),)
    weight = stack(n.weight for n in norms).view(shape)                      # [K, 1.., C]
    bias = stack(n.bias for n in norms).view(shape)                          # [K, 1.., C]
    return torch.addcmul(bias, F.layer_norm(x, x.shape[-1:], eps=shared_eps(norms)), weight)
