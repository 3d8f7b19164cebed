from __future__ import annotations

import torch
from torch import Tensor, nn
import torch.nn.functional as F

from .init import reset_linear

__all__ = ["FFN"]


# Rows per block of the point-wise passes: about 1M hidden values (4 MiB in
# float32, 2,048 rows of a 512-wide layer), so the block-sized temporaries stay
# small and cache-friendly and are reused by the allocator rather than mapped
# afresh, while the products stay large enough to run near the matmul peak.
# Measured on the 2-core CPU box: 1 << 22 and 1 << 19 were both slower.
BLOCK_ELEMENTS = 1 << 20

# On a GPU a 2,048-row block is a few-microsecond kernel, so the loop would be bound by
# kernel launches, while an [N, 512] temporary is small beside its memory: blocks of
# 16M values (one block up to 32k rows). Not yet measured: no GPU has been lent.
ACCELERATOR_BLOCK_ELEMENTS = 1 << 24

# At most this many hidden values (512 rows of 512: the token FFNs), the plain autograd
# path: about 230 us faster per call on the CPU box than the blocked function.
SMALL_ELEMENTS = 1 << 18

# Under CPU autocast, rows are padded to a multiple of this: oneDNN builds a kernel
# for every new matrix shape (about 2 ms for a [8500, 128] x [128, 512] bf16 product,
# more than the product itself), and scenes of varying sizes would make every step new.
AUTOCAST_ROW_BUCKET = 256


def _row_blocks(rows: int, width: int, device_type: str) -> list[slice]:
    budget = BLOCK_ELEMENTS if device_type == "cpu" else ACCELERATOR_BLOCK_ELEMENTS
    step = max(1, budget // max(1, width))
    return [slice(start, min(start + step, rows)) for start in range(0, rows, step)]


class _LinearGeluLinear(torch.autograd.Function):
    r"""``lin2(gelu(lin1(x)))`` that keeps only ``x`` and the pre-activation for the
    backward pass and recomputes the GELU there: one [N, hidden] tensor less held
    per FFN (the largest activations of a Unisoma step), for one cheap elementwise op.

    Both passes run over blocks of rows, so no [N, hidden] temporary besides the
    saved pre-activation exists at any time; the weight gradients are summed over
    the blocks."""

    @staticmethod
    def forward(ctx, x, w1, b1, w2, b2):
        x2d = x.reshape(-1, x.size(-1))
        h = F.linear(x2d, w1, b1)                                           # [N, H], saved
        out = x2d.new_empty(x2d.size(0), w2.size(0))                        # [N, C_out]
        for rows in _row_blocks(h.size(0), h.size(1), h.device.type):
            torch.addmm(b2, F.gelu(h[rows]), w2.t(), out=out[rows])
        ctx.save_for_backward(x2d, h, w1, w2)
        ctx.in_shape = x.shape
        return out.view(*x.shape[:-1], w2.size(0))

    @staticmethod
    def backward(ctx, grad_out):
        x, h, w1, w2 = ctx.saved_tensors
        grad_out = grad_out.reshape(-1, grad_out.size(-1))                  # [N, C_out]
        grad_w1, grad_w2 = torch.zeros_like(w1), torch.zeros_like(w2)
        grad_b1 = h.new_zeros(h.size(1))
        # an encoder's input is data: no N x C_in product for a gradient nobody reads
        grad_x = x.new_empty(x.shape) if ctx.needs_input_grad[0] else None
        for rows in _row_blocks(h.size(0), h.size(1), h.device.type):
            g_out, h_rows = grad_out[rows], h[rows]
            grad_w2.addmm_(g_out.t(), F.gelu(h_rows))
            grad_h = torch.ops.aten.gelu_backward(g_out @ w2, h_rows)        # [n, H]
            grad_w1.addmm_(grad_h.t(), x[rows])
            grad_b1 += grad_h.sum(0)
            if grad_x is not None:
                torch.mm(grad_h, w1, out=grad_x[rows])
        grad_x = grad_x.view(ctx.in_shape) if grad_x is not None else None
        return grad_x, grad_w1, grad_b1, grad_w2, grad_out.sum(0)


class FFN(nn.Module):
    r"""Two linear maps with an exact GELU between them:

    .. math::
        \mathrm{FFN}(\mathbf{x}) = \mathbf{W}_2\,\mathrm{GELU}(\mathbf{W}_1 \mathbf{x} + \mathbf{b}_1) + \mathbf{b}_2

    In training (outside autocast, on more than ``SMALL_ELEMENTS`` hidden values) the
    GELU output is recomputed in the backward pass instead of being stored, and both passes work through blocks of rows,
    which lowers peak memory; the function and its gradients are the same. Under
    CPU autocast the rows are zero-padded to a multiple of ``AUTOCAST_ROW_BUCKET``
    and cut back, so that scenes of varying sizes reuse a few bf16 kernels instead
    of building new ones.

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
        if x.device.type == "cpu" and torch.is_autocast_enabled("cpu") and x.dim() == 2:
            n, pad = x.size(0), -x.size(0) % AUTOCAST_ROW_BUCKET
            if pad:
                x = F.pad(x.to(torch.get_autocast_dtype("cpu")), (0, 0, 0, pad))
                return self._ffn(x)[:n]
        return self._ffn(x)

    def _ffn(self, x: Tensor) -> Tensor:
        # Under autocast the plain path lets autocast pick the dtypes of each product;
        # a few rows (the token FFNs) save no memory worth the custom function's overhead.
        rows = x.numel() // max(1, x.size(-1))
        if (torch.is_grad_enabled() and not torch.is_autocast_enabled(x.device.type)
                and rows * self.lin1.out_features > SMALL_ELEMENTS):
            return _LinearGeluLinear.apply(x, self.lin1.weight, self.lin1.bias, self.lin2.weight, self.lin2.bias)
        return self.lin2(F.gelu(self.lin1(x)))

    def __repr__(self) -> str:
        return (
            f"{self.__class__.__name__}({self.lin1.in_features}, {self.lin1.out_features}, "
            f"{self.lin2.out_features})"
        )
