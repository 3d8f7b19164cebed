from __future__ import annotations

from typing import Iterable, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..utils.checks import check_positive_ints, check_tokens
from .fast import stack
from .init import reset_linear

__all__ = ["TokenAttention"]


def shared_eps(norms: Iterable[nn.LayerNorm]) -> float:
    """The one ``eps`` of LayerNorms that are normalised together."""
    eps = {n.eps for n in norms}
    if len(eps) != 1:
        raise ValueError(f"LayerNorms normalised together must share eps, got {sorted(eps)}")
    return eps.pop()


def stacked_layer_norm(norms: Sequence[nn.LayerNorm], x: Tensor) -> Tensor:
    """``norms[k](x[k])`` for every k: ``x`` [K, *, C] -> [K, *, C]."""
    shape = (len(norms),) + (1,) * (x.dim() - 2) + (x.size(-1),)
    weight = stack(n.weight for n in norms).view(shape)                                  # [K, 1.., C]
    bias = stack(n.bias for n in norms).view(shape)                                      # [K, 1.., C]
    return torch.addcmul(bias, F.layer_norm(x, x.shape[-1:], eps=shared_eps(norms)), weight)


class TokenAttention(nn.Module):
    r"""Multi-head self-attention over slice tokens with a residual, as in Unisoma:

    .. math::
        \mathrm{A}(\mathbf{z}) = \mathbf{z} + \gamma\,\Big(\mathbf{W}_o\,\mathrm{concat}_h\,
        \mathrm{softmax}\!\Big(\frac{\mathbf{q}_h \mathbf{k}_h^\top}{\sqrt{C}}\Big)\mathbf{v}_h
        + \mathbf{b}_o\Big)

    with :math:`\mathbf{q}, \mathbf{k}, \mathbf{v}` bias-free projections of three
    separate LayerNorms of :math:`\mathbf{z}`. Note the scale: the authors divide
    by :math:`\sqrt{C}` of the *full* width, not of the head width; it is kept.

    :math:`\gamma` (``gain``) is a fixed factor on the attention's branch, 1 in Unisoma.
    Below 1 it slows the branch's training against the rest of a model under Adam (whose
    steps do not depend on a gradient's scale, so the branch moves :math:`\gamma` times as
    far per step): :class:`SliceAttention` uses 0.1 at a conv's learning rate.

    Args:
        channels (int): token width :math:`C`.
        heads (int, optional): number of heads; must divide ``channels``. (default: ``8``)
        gain (float, optional): :math:`\gamma`. (default: ``1.0``)

    Shapes:
        - **input:** :math:`(B, M, C)`
        - **output:** :math:`(B, M, C)`
    """

    def __init__(self, channels: int, heads: int = 8, gain: float = 1.0) -> None:
        super().__init__()
        check_positive_ints("TokenAttention", channels=channels, heads=heads)
        if channels % heads:
            raise ValueError(f"TokenAttention: heads={heads} must divide channels={channels}")
        if not gain > 0:
            raise ValueError(f"TokenAttention: gain must be positive, got {gain!r}")
        self.channels = channels
        self.heads = heads
        self.gain = float(gain)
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
        if z.dim() != 3:
            raise ValueError(f"{self.__class__.__name__}: expected z of shape [S, M, {self.channels}], "
                             f"got {list(z.shape)}")
        check_tokens(self.__class__.__name__, self.lin_q.weight.dtype, self.channels, z=z)
        q = self._heads(self.lin_q(self.norm_q(z)))                                   # [B, H, M, C/H]
        k = self._heads(self.lin_k(self.norm_k(z)))                                   # [B, H, M, C/H]
        v = self._heads(self.lin_v(self.norm_v(z)))                                   # [B, H, M, C/H]
        out = F.scaled_dot_product_attention(q, k, v, scale=self.channels ** -0.5)  # [B, H, M, C/H]
        out = out.transpose(1, 2).reshape(z.shape)                                    # [B, M, C]
        out = self.lin_out(out)                                                       # [B, M, C]
        return z + out if self.gain == 1.0 else z + self.gain * out

    @staticmethod
    def stacked(attns: Sequence["TokenAttention"], z: Tensor) -> Tensor:
        """``attns[k](z[k])`` for every k in one pass (the fast form of a processor's contacts):
        ``z`` [K, S, M, C] -> [K, S, M, C]. The weights stay in their own modules."""
        K, S, M, C = z.shape
        heads = attns[0].heads
        qkv_norms = [[getattr(a, f"norm_{x}") for a in attns] for x in "qkv"]
        # (1) project: the three LayerNorms of every module share one normalisation
        gamma = torch.stack([stack(n.weight for n in norms) for norms in qkv_norms]).unsqueeze(2)  # [3, K, 1, C]
        beta = torch.stack([stack(n.bias for n in norms) for norms in qkv_norms]).unsqueeze(2)     # [3, K, 1, C]
        weight = torch.stack([stack(getattr(a, f"lin_{x}").weight for a in attns) for x in "qkv"])  # [3, K, C, C]
        eps = shared_eps(n for norms in qkv_norms for n in norms)
        z_hat = F.layer_norm(z.view(K, S * M, C), (C,), eps=eps)                                    # [K, S*M, C]
        inputs = torch.addcmul(beta, z_hat.unsqueeze(0), gamma)                                     # [3, K, S*M, C]
        qkv = torch.bmm(inputs.view(3 * K, S * M, C), weight.view(3 * K, C, C).transpose(1, 2))    # [3K, S*M, C]
        q, k, v = qkv.view(3, K * S, M, heads, C // heads).transpose(2, 3)                   # [K*S, H, M, C/H] each
        # (2) attend, with the authors' full-width scale
        out = F.scaled_dot_product_attention(q, k, v, scale=C ** -0.5)                            # [K*S, H, M, C/H]
        # (3) merge the heads, map out, residual
        out = out.transpose(1, 2).reshape(K, S * M, C)                                              # [K, S*M, C]
        w_out = stack(a.lin_out.weight for a in attns).transpose(1, 2)                              # [K, C, C]
        b_out = stack(a.lin_out.bias for a in attns).unsqueeze(1)                                   # [K, 1, C]
        out = torch.baddbmm(b_out, out, w_out).view(K, S, M, C)                                     # [K, S, M, C]
        gains = [a.gain for a in attns]
        if any(g != 1.0 for g in gains):
            out = out * torch.tensor(gains, dtype=out.dtype, device=out.device).view(K, 1, 1, 1)
        return z + out

    def __repr__(self) -> str:
        gain = "" if self.gain == 1.0 else f", gain={self.gain:g}"
        return f"{self.__class__.__name__}({self.channels}, heads={self.heads}{gain})"
