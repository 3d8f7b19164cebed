from __future__ import annotations

from typing import Sequence

from torch import Tensor, nn

from ..utils.checks import check_tokens
from .attention import TokenAttention, stacked_layer_norm

__all__ = ["ContactModule"]


class ContactModule(nn.Module):
    r"""The contact constraint between two solids, from their slice tokens
    (`Unisoma <https://arxiv.org/abs/2506.06021>`_, contact module):

    .. math::
        \mathbf{c} = \mathrm{A}\big(\mathrm{LN}_a(\mathbf{g}_a) + \mathrm{LN}_b(\mathbf{g}_b)\big)

    with :math:`\mathrm{A}` a :class:`TokenAttention` of its own.

    Args:
        channels (int): token width.
        heads (int, optional): attention heads. (default: ``8``)

    Shapes:
        - **input:** ``g_a``, ``g_b`` :math:`(B, M, C)`
        - **output:** :math:`(B, M, C)`
    """

    def __init__(self, channels: int, heads: int = 8) -> None:
        super().__init__()
        self.norm_a = nn.LayerNorm(channels)
        self.norm_b = nn.LayerNorm(channels)
        self.attn = TokenAttention(channels, heads)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.norm_a.reset_parameters()
        self.norm_b.reset_parameters()
        self.attn.reset_parameters()

    def forward(self, g_a: Tensor, g_b: Tensor) -> Tensor:
        check_tokens(self.__class__.__name__, self.norm_a.weight.dtype, self.attn.channels, g_a=g_a, g_b=g_b)
        return self.attn(self.norm_a(g_a) + self.norm_b(g_b))

    @staticmethod
    def stacked(contacts: Sequence["ContactModule"], g_a: Tensor, g_b: Tensor) -> Tensor:
        """``contacts[k](g_a[k], g_b[k])`` for every k in one pass (the fast form of a
        processor's contacts): [K, S, M, C] each -> [K, S, M, C]."""
        z = (stacked_layer_norm([c.norm_a for c in contacts], g_a)
             + stacked_layer_norm([c.norm_b for c in contacts], g_b))
        return TokenAttention.stacked([c.attn for c in contacts], z)

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}({self.attn.channels}, heads={self.attn.heads})"
