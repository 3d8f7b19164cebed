from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor, nn

from ..utils.checks import check_positive_ints
from .attention import TokenAttention
from .decoder import SliceDecoder
from .fast import FastOption
from .init import reset_linear
from .slice import EdgeAugmentedSlice

__all__ = ["SliceAttention"]


class SliceAttention(nn.Module):
    r"""Unisoma's slice attention as one layer, points in and points out, usable in
    place of a message-passing layer (`Unisoma <https://arxiv.org/abs/2506.06021>`_):
    every object instance (a graph of a PyG batch) is sliced into :math:`M` tokens,
    the tokens attend to each other, and they are mapped back to the points:

    .. math::
        \mathbf{h}_i &= \mathbf{W}_{in} \mathbf{x}_i + \mathbf{b}_{in}

        \mathbf{z}_s, w &= \mathrm{Slice}(\{\mathbf{h}_i\}_{i \in s}, \{\mathbf{l}_e\}_{e \in s})
        \quad (1)\ \text{slice}

        \mathbf{z}_s &\leftarrow \mathrm{A}(\mathbf{z}_s) \quad (2)\ \text{attend}

        \mathbf{y}_i &= \mathrm{Decoder}(\mathbf{z}_{s(i)}, w_i, \mathbf{h}_i) \quad (3)\ \text{deslice}

    with :class:`EdgeAugmentedSlice`, :class:`TokenAttention` and :class:`SliceDecoder`.
    Each instance attends only within itself, so a batch gives every graph what it
    gets alone.

    Args:
        in_channels (int): input width.
        out_channels (int): output width.
        hidden_channels (int, optional): token width :math:`C`. (default: ``128``)
        num_slices (int, optional): tokens per instance :math:`M`. (default: ``32``)
        heads (int, optional): attention heads. (default: ``8``)
        mlp_ratio (int, optional): decoder FFN hidden width over :math:`C`. (default: ``4``)
        use_edges (bool, optional): slice with the edges too (paper Eq. 1). (default: ``False``)
        edge_channels (int, optional): width of ``edge_attr``. (default: ``1``)
        fast (bool or FastPath, optional): the exact rewrites of
            :mod:`torch_unisoma.nn.fast`. (default: ``True``)

    Shapes:
        - **input:** ``x`` [N, in_channels], ``index`` [N] (PyG's ``batch``; ``None``: one
          instance), with edges ``edge_index`` [2, E] and ``edge_attr`` [E, edge_channels]
        - **output:** [N, out_channels]
    """

    def __init__(self, in_channels: int, out_channels: int, hidden_channels: int = 128, num_slices: int = 32,
                 heads: int = 8, mlp_ratio: int = 4, use_edges: bool = False, edge_channels: int = 1,
                 fast: FastOption = True) -> None:
        super().__init__()
        check_positive_ints("SliceAttention", in_channels=in_channels, out_channels=out_channels,
                            hidden_channels=hidden_channels, num_slices=num_slices, heads=heads,
                            mlp_ratio=mlp_ratio)
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.lin_in = nn.Linear(in_channels, hidden_channels)
        self.slice = EdgeAugmentedSlice(hidden_channels, num_slices, use_edges, edge_channels, fast=fast)
        self.attn = TokenAttention(hidden_channels, heads)
        self.decoder = SliceDecoder(hidden_channels, out_channels, mlp_ratio, fast=fast)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        reset_linear(self.lin_in)
        self.slice.reset_parameters()
        self.attn.reset_parameters()
        self.decoder.reset_parameters()

    def forward(self, x: Tensor, index: Optional[Tensor] = None, edge_index: Optional[Tensor] = None,
                edge_attr: Optional[Tensor] = None, ptr: Optional[Tensor] = None,
                dim_size: Optional[int] = None) -> Tensor:
        self._check(x)
        h = self.lin_in(x)                                                              # [N, C]
        tokens, weights = self.slice(h, index, edge_index, edge_attr, ptr=ptr, dim_size=dim_size)  # [S, M, C], [N, M]
        tokens = self.attn(tokens)                                                      # [S, M, C]
        return self.decoder(tokens, weights, h, index, ptr=ptr)                         # [N, out_channels]

    def _check(self, x: Tensor) -> None:
        if x.dim() != 2 or x.size(1) != self.in_channels:
            raise ValueError(f"{self.__class__.__name__}: expected x of shape [N, {self.in_channels}], "
                             f"got {list(x.shape)}")
        weight = self.lin_in.weight
        # float64 features from numpy meet float32 weights: say so rather than fail inside a matmul
        if x.dtype != weight.dtype and not torch.is_autocast_enabled(x.device.type):
            raise ValueError(f"{self.__class__.__name__}: x is {x.dtype}, the layer's weights are {weight.dtype}: "
                             f"convert one of them (x.to({weight.dtype}) or layer.to({x.dtype}))")

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}({self.in_channels}, {self.out_channels}, "
                f"hidden_channels={self.slice.hidden_channels}, num_slices={self.slice.num_slices}, "
                f"heads={self.attn.heads}, use_edges={self.slice.use_edges})")
