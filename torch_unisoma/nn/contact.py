from __future__ import annotations

from torch import Tensor, nn

from .attention import TokenAttention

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
        return self.attn(self.norm_a(g_a) + self.norm_b(g_b))

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}({self.attn.channels}, heads={self.attn.heads})"
