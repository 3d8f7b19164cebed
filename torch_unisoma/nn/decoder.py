from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor, nn

from ..utils.checks import check_dtypes, check_positive_ints
from .fast import FastOption
from .init import reset_placeholder
from .mlp import FFN
from .precision import autocast_off, float32
from .segment import Segments

__all__ = ["SliceDecoder"]


class SliceDecoder(nn.Module):
    r"""Maps the tokens of each object instance back to its points and to the output
    quantities (`Unisoma <https://arxiv.org/abs/2506.06021>`_, decoder): for point
    :math:`i` of instance :math:`s`,

    .. math::
        \mathbf{o}_i &= \textstyle\sum_m w_{im} \mathbf{d}_{s,m} + \mathbf{p} + \mathbf{x}_i,\qquad
        \mathbf{o}_i \leftarrow \mathbf{o}_i + \mathrm{FFN}(\mathbf{o}_i)

        \mathbf{y}_i &= \mathrm{FFN}_{out}(\mathbf{o}_i + \mathbf{x}_i)

    with :math:`w` the slice weights of the :class:`EdgeAugmentedSlice` that made the
    tokens and :math:`\mathbf{x}` the point features it sliced.
    Under autocast the token product and the sum run in float32, the FFNs in
    autocast's dtype.

    Args:
        channels (int): token width :math:`C`.
        out_channels (int): output width.
        mlp_ratio (int, optional): FFN hidden width over ``channels``. (default: ``4``)
        fast (bool or FastPath, optional): the FFNs' fast form
            (:mod:`torch_unisoma.nn.fast`). (default: ``True``)

    Shapes:
        - **input:** ``tokens`` [S, M, C], ``weights`` [N, M], ``x`` [N, C], ``index`` [N]
          (``ptr`` [S + 1] of a sorted index optional)
        - **output:** [N, out_channels]
    """

    def __init__(self, channels: int, out_channels: int, mlp_ratio: int = 4, fast: FastOption = True) -> None:
        super().__init__()
        check_positive_ints("SliceDecoder", channels=channels, out_channels=out_channels, mlp_ratio=mlp_ratio)
        self.channels = channels
        self.out_channels = out_channels
        self.placeholder = nn.Parameter(torch.empty(channels))
        self.ffn = FFN(channels, channels * mlp_ratio, channels, fast=fast)
        self.head = FFN(channels, channels * mlp_ratio, out_channels, fast=fast)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        reset_placeholder(self.placeholder)
        self.ffn.reset_parameters()
        self.head.reset_parameters()

    def forward(self, tokens: Tensor, weights: Tensor, x: Tensor, index: Optional[Tensor] = None,
                ptr: Optional[Tensor] = None) -> Tensor:
        name = self.__class__.__name__
        if (tokens.dim() != 3 or tokens.size(2) != self.channels or weights.shape != (x.size(0), tokens.size(1))
                or x.dim() != 2 or x.size(-1) != self.channels):
            raise ValueError(f"{name}: expected tokens [S, M, {self.channels}], weights [N, M] "
                             f"and x [N, {self.channels}], got {list(tokens.shape)}, {list(weights.shape)} and "
                             f"{list(x.shape)}")
        # low-precision inputs are taken in float32 (see below); float64 beside float32 weights is refused
        check_dtypes(name, self.placeholder.dtype, tokens=float32(tokens), weights=float32(weights), x=float32(x))
        # the tokens say how many instances there are: the index is trusted (no host read)
        points = Segments.of(index, ptr, tokens.size(0), name=f"{name}: index", num_rows=x.size(0))
        with autocast_off(x.device.type):  # the token product in float32, like the slice
            o = points.expand(float32(weights), float32(tokens)) + self.placeholder + float32(x)  # [N, C]
        o = o + self.ffn(o)                                                  # [N, C]
        return self.head(o + x)                                              # [N, C_out]

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}({self.channels}, {self.out_channels}, fast={self.ffn.fast is not None})"
