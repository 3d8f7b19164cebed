from __future__ import annotations

import torch
from torch import Tensor, nn

from .init import reset_placeholder
from .mlp import FFN
from .precision import autocast_off, float32
from .segment import segment_matmul

__all__ = ["SliceDecoder"]


class SliceDecoder(nn.Module):
    r"""Maps the tokens of one deformable solid back to its points and to the
    output quantities (`Unisoma <https://arxiv.org/abs/2506.06021>`_, decoder):

    .. math::
        \mathbf{o}_i &= \textstyle\sum_m w_{im} \mathbf{d}_m + \mathbf{p} + \mathbf{x}_i,\qquad
        \mathbf{o}_i \leftarrow \mathbf{o}_i + \mathrm{FFN}(\mathbf{o}_i)

        \mathbf{y}_i &= \mathrm{FFN}_{out}(\mathbf{o}_i + \mathbf{x}_i)

    with :math:`w` the slice weights of the encoder and :math:`\mathbf{x}` the
    encoded point features.
    Under autocast the token product and the sum run in float32, the FFNs in
    autocast's dtype.

    Args:
        channels (int): token width :math:`C`.
        out_channels (int): output width.
        mlp_ratio (int, optional): FFN hidden width over ``channels``. (default: ``4``)

    Shapes:
        - **input:** ``tokens`` [B, M, C], ``weights`` [N, M], ``x`` [N, C], ``sizes`` B ints
        - **output:** [N, out_channels]
    """

    def __init__(self, channels: int, out_channels: int, mlp_ratio: int = 4) -> None:
        super().__init__()
        self.channels = channels
        self.out_channels = out_channels
        self.placeholder = nn.Parameter(torch.empty(channels))
        self.ffn = FFN(channels, channels * mlp_ratio, channels)
        self.head = FFN(channels, channels * mlp_ratio, out_channels)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        reset_placeholder(self.placeholder)
        self.ffn.reset_parameters()
        self.head.reset_parameters()

    def forward(self, tokens: Tensor, weights: Tensor, x: Tensor, sizes: list[int]) -> Tensor:
        with autocast_off(x.device.type):  # the token products in float32, like the slice
            o = segment_matmul(float32(weights), float32(tokens), sizes) + self.placeholder + float32(x)  # [N, C]
        o = o + self.ffn(o)                                                  # [N, C]
        return self.head(o + x)                                              # [N, C_out]

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}({self.channels}, {self.out_channels})"
