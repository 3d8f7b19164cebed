from __future__ import annotations

from torch import Tensor, nn
import torch.nn.functional as F

from ..utils.checks import check_positive_ints
from .init import reset_linear

__all__ = ["TokenAttention"]


class TokenAttention(nn.Module):
    r"""Multi-head self-attention over slice tokens with a residual, as in Unisoma:

    .. math::
        \mathrm{A}(\mathbf{z}) = \mathbf{z} + \mathbf{W}_o\,\mathrm{concat}_h\,
        \mathrm{softmax}\!\Big(\frac{\mathbf{q}_h \mathbf{k}_h^\top}{\sqrt{C}}\Big)\mathbf{v}_h
        + \mathbf{b}_o

    with :math:`\mathbf{q}, \mathbf{k}, \mathbf{v}` bias-free projections of three
    separate LayerNorms of :math:`\mathbf{z}`. Note the scale: the authors divide
    by :math:`\sqrt{C}` of the *full* width, not of the head width; it is kept.

    Args:
        channels (int): token width :math:`C`.
        heads (int, optional): number of heads; must divide ``channels``. (default: ``8``)

    Shapes:
        - **input:** :math:`(B, M, C)`
        - **output:** :math:`(B, M, C)`
    """

    def __init__(self, channels: int, heads: int = 8) -> None:
        super().__init__()
        check_positive_ints("TokenAttention", channels=channels, heads=heads)
        if channels % heads:
            raise ValueError(f"TokenAttention: heads={heads} must divide channels={channels}")
        self.channels = channels
        self.heads = heads
        self.norm_q = nn.LayerNorm(channels)
        self.norm_k = nn.LayerNorm(channels)
        self.norm_v = nn.LayerNorm(channels)
        self.lin_q = nn.Linear(channels, channels, bias=False)
        self.lin_k = nn.Linear(channels, channels, bias=False)
        self.lin_v = nn.Linear(channels, channels, bias=False)
        self.lin_out = nn.Linear(channels, channels)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for norm in (self.norm_q, self.norm_k, self.norm_v):
            norm.reset_parameters()
        for lin in (self.lin_q, self.lin_k, self.lin_v, self.lin_out):
            reset_linear(lin)

    def _heads(self, t: Tensor) -> Tensor:
        b, m, c = t.shape
        return t.view(b, m, self.heads, c // self.heads).transpose(1, 2)          # [B, H, M, C/H]

    def forward(self, z: Tensor) -> Tensor:
        q = self._heads(self.lin_q(self.norm_q(z)))                                   # [B, H, M, C/H]
        k = self._heads(self.lin_k(self.norm_k(z)))                                   # [B, H, M, C/H]
        v = self._heads(self.lin_v(self.norm_v(z)))                                   # [B, H, M, C/H]
        out = F.scaled_dot_product_attention(q, k, v, scale=self.channels ** -0.5)  # [B, H, M, C/H]
        out = out.transpose(1, 2).reshape(z.shape)                                    # [B, M, C]
        return z + self.lin_out(out)

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}({self.channels}, heads={self.heads})"
