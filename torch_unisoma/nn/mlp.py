from __future__ import annotations

import torch
from torch import Tensor, nn
import torch.nn.functional as F

from .init import reset_linear

__all__ = ["FFN"]


class _LinearGeluLinear(torch.autograd.Function):
    r"""``lin2(gelu(lin1(x)))`` that keeps only ``x`` and the pre-activation for the
    backward pass and recomputes the GELU there: one [N, hidden] tensor less held
    per FFN (the largest activations of a Unisoma step), for one cheap elementwise op."""

    @staticmethod
    def forward(ctx, x, w1, b1, w2, b2):
        h = F.linear(x, w1, b1)
        ctx.save_for_backward(x, h, w1, w2)
        return F.linear(F.gelu(h), w2, b2)

    @staticmethod
    def backward(ctx, grad_out):
        x, h, w1, w2 = ctx.saved_tensors
        g = F.gelu(h)
        grad_out2d = grad_out.reshape(-1, grad_out.size(-1))
        grad_w2 = grad_out2d.t() @ g.reshape(-1, g.size(-1))
        grad_b2 = grad_out2d.sum(0)
        grad_h = torch.ops.aten.gelu_backward(grad_out @ w2, h)
        grad_h2d = grad_h.reshape(-1, grad_h.size(-1))
        grad_w1 = grad_h2d.t() @ x.reshape(-1, x.size(-1))
        grad_b1 = grad_h2d.sum(0)
        # an encoder's input is data: no N x C_in product for a gradient nobody reads
        grad_x = grad_h @ w1 if ctx.needs_input_grad[0] else None
        return grad_x, grad_w1, grad_b1, grad_w2, grad_b2


class FFN(nn.Module):
    r"""Two linear maps with an exact GELU between them:

    .. math::
        \mathrm{FFN}(\mathbf{x}) = \mathbf{W}_2\,\mathrm{GELU}(\mathbf{W}_1 \mathbf{x} + \mathbf{b}_1) + \mathbf{b}_2

    In training (outside autocast) the GELU output is recomputed in the backward
    pass instead of being stored, which lowers peak memory; the function and its
    gradients are the same.

    Args:
        in_channels (int): input width.
        hidden_channels (int): hidden width.
        out_channels (int): output width.

    Shapes:
        - **input:** :math:`(*, C_{in})`
        - **output:** :math:`(*, C_{out})`
    """

    def __init__(self, in_channels: int, hidden_channels: int, out_channels: int) -> None:
        super().__init__()
        self.lin1 = nn.Linear(in_channels, hidden_channels)
        self.lin2 = nn.Linear(hidden_channels, out_channels)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        reset_linear(self.lin1)
        reset_linear(self.lin2)

    def forward(self, x: Tensor) -> Tensor:
        # Under autocast the plain path lets autocast pick the dtypes of each product.
        if torch.is_grad_enabled() and not torch.is_autocast_enabled(x.device.type):
            return _LinearGeluLinear.apply(x, self.lin1.weight, self.lin1.bias, self.lin2.weight, self.lin2.bias)
        return self.lin2(F.gelu(self.lin1(x)))

    def __repr__(self) -> str:
        return (
            f"{self.__class__.__name__}({self.lin1.in_features}, {self.lin1.out_features}, "
            f"{self.lin2.out_features})"
        )
