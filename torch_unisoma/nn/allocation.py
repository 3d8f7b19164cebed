from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor, nn

from ..utils.checks import check_tokens
from .init import reset_linear
from .fast import FastOption
from .mlp import FFN

__all__ = ["AdaptiveAllocation"]


class AdaptiveAllocation(nn.Module):
    r"""Merges :math:`K` interactions (loads, or contact constraints) acting on a
    solid into one equivalent interaction
    (`Unisoma <https://arxiv.org/abs/2506.06021>`_, adaptive interaction allocation):

    .. math::
        \boldsymbol{\alpha}_j = \mathrm{softmax}_j(\mathbf{W}\mathbf{s}_j + \mathbf{b}),\qquad
        \bar{\mathbf{s}} = \sum_j \boldsymbol{\alpha}_j \odot \mathbf{s}_j

    per token and per channel; with ``refine`` (the contact case) followed by
    :math:`\bar{\mathbf{s}} + \mathrm{FFN}(\mathrm{LN}(\bar{\mathbf{s}}))`.
    Only built for :math:`K > 1`; with one interaction there is nothing to allocate.

    Args:
        channels (int): token width.
        mlp_ratio (int, optional): hidden width of the refining FFN over ``channels``. (default: ``4``)
        refine (bool, optional): add the refining FFN. (default: ``False``)
        fast (bool or FastPath, optional): the refining FFN's fast form
            (:mod:`torch_unisoma.nn.fast`). (default: ``True``)

    Shapes:
        - **input:** :math:`K` tensors :math:`(S, M, C)`, or one :math:`(K, S, M, C)`
        - **output:** :math:`(S, M, C)`
    """

    def __init__(self, channels: int, mlp_ratio: int = 4, refine: bool = False, fast: FastOption = True) -> None:
        super().__init__()
        self.channels = channels
        self.refine = refine
        self.lin_weight = nn.Linear(channels, channels)
        if refine:
            self.norm = nn.LayerNorm(channels)
            self.ffn = FFN(channels, channels * mlp_ratio, channels, fast=fast)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        reset_linear(self.lin_weight)
        if self.refine:
            self.norm.reset_parameters()
            self.ffn.reset_parameters()

    def forward(self, interactions: Sequence[Tensor]) -> Tensor:
        check_tokens(self.__class__.__name__, self.lin_weight.weight.dtype, self.channels, interactions=interactions)
        stacked = interactions if torch.is_tensor(interactions) else torch.stack(list(interactions))  # [K, S, M, C]
        alpha = self.lin_weight(stacked).softmax(dim=0)            # [K, S, M, C]
        merged = (alpha * stacked).sum(dim=0)                      # [S, M, C]
        if self.refine:
            merged = merged + self.ffn(self.norm(merged))
        return merged

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}({self.channels}, refine={self.refine})"
