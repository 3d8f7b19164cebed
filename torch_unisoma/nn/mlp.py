from __future__ import annotations

import threading
from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

from ..utils.checks import check_dtypes
from . import fast as fast_path
from .init import reset_linear

__all__ = ["FFN"]


def _row_blocks(rows: int, width: int, budget: int) -> list[slice]:
    step = max(1, budget // max(1, width))
    return [slice(start, min(start + step, rows)) for start in range(0, rows, step)]


_workspace = threading.local()


def _scratch(slot: int, like: Tensor) -> Tensor:
    """An uninitialised temporary shaped like ``like``. On CPU it is a view of a buffer
    kept between calls (one per slot and dtype, per thread, as large as the largest
    block so far: at most ``ffn_block_elements`` values): a fresh tensor of a block's
    size is memory the C allocator hands out anew on every call, and its first touch
    costs more than the GELU written into it. Elsewhere (a GPU's caching allocator
    already reuses memory) a fresh tensor. Each slot is used and done with inside one
    pass of :class:`_LinearGeluLinear`, which calls no other FFN meanwhile."""
    if like.device.type != "cpu":
        return torch.empty_like(like, memory_format=torch.contiguous_format)
    buffers = _workspace.__dict__.setdefault("buffers", {})
    buf = buffers.get((slot, like.dtype))
    if buf is None or buf.numel() < like.numel():
        buf = buffers[(slot, like.dtype)] = like.new_empty(like.numel())
    return buf[: like.numel()].view(like.shape)


class _LinearGeluLinear(torch.autograd.Function):
    r"""``lin2(gelu(lin1(x)))`` that keeps only ``x`` and the pre-activation for the
    backward pass and recomputes the GELU there: one [N, hidden] tensor less held
    per FFN (the largest activations of a Unisoma step), for one cheap elementwise op.
    Both passes run over blocks of rows, so no [N, hidden] temporary besides the saved
    pre-activation exists at any time; the weight gradients are summed over the blocks.
    A block's GELU and its gradient are written into :func:`_scratch` buffers. The
    backward pass is not itself differentiable (``once_differentiable``): for a second
    derivative, build the FFN with ``fast=False``."""

    @staticmethod
    def forward(ctx, x, w1, b1, w2, b2, block_elements):
        x2d = x.reshape(-1, x.size(-1))
        h = F.linear(x2d, w1, b1)                                           # [N, H], saved
        out = x2d.new_empty(x2d.size(0), w2.size(0))                        # [N, C_out]
        for rows in _row_blocks(h.size(0), h.size(1), block_elements):
            h_rows = h[rows]
            act = torch._C._nn.gelu(h_rows, out=_scratch(0, h_rows))          # [n, H]
            torch.addmm(b2, act, w2.t(), out=out[rows])
        ctx.save_for_backward(x2d, h, w1, w2)
        ctx.in_shape, ctx.block_elements = x.shape, block_elements
        return out.view(*x.shape[:-1], w2.size(0))

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):
        x, h, w1, w2 = ctx.saved_tensors
        grad_out = grad_out.reshape(-1, grad_out.size(-1))                  # [N, C_out]
        grad_w1, grad_w2 = torch.zeros_like(w1), torch.zeros_like(w2)
        grad_b1 = h.new_zeros(h.size(1))
        # an encoder's input is data: no N x C_in product for a gradient nobody reads
        grad_x = x.new_empty(x.shape) if ctx.needs_input_grad[0] else None
        for rows in _row_blocks(h.size(0), h.size(1), ctx.block_elements):
            g_out, h_rows = grad_out[rows], h[rows]
            grad_w2.addmm_(g_out.t(), torch._C._nn.gelu(h_rows, out=_scratch(0, h_rows)))
            grad_h = torch.mm(g_out, w2, out=_scratch(1, h_rows))                    # [n, H]
            torch.ops.aten.gelu_backward.grad_input(grad_h, h_rows, grad_input=grad_h)  # in place
            if x.size(1) < 16:   # an encoder's few input columns: MKL is 3-4x faster this way round
                grad_w1 += (x[rows].t() @ grad_h).t()
            else:
                grad_w1.addmm_(grad_h.t(), x[rows])
            grad_b1 += grad_h.sum(0)
            if grad_x is not None:
                torch.mm(grad_h, w1, out=grad_x[rows])
        grad_x = grad_x.view(ctx.in_shape) if grad_x is not None else None
        return grad_x, grad_w1, grad_b1, grad_w2, grad_out.sum(0), None


class FFN(nn.Module):
    r"""Two linear maps with an exact GELU between them:

    .. math::
        \mathrm{FFN}(\mathbf{x}) = \mathbf{W}_2\,\mathrm{GELU}(\mathbf{W}_1 \mathbf{x} + \mathbf{b}_1) + \mathbf{b}_2

    Args:
        in_channels (int): input width.
        hidden_channels (int): hidden width.
        out_channels (int): output width.
        recompute_gelu (bool, optional): in training, from ``ffn_min_elements`` hidden
            values, recompute the GELU in the backward pass instead of storing it, both
            passes over blocks of rows (:meth:`_blocked`: one [N, hidden] tensor less held,
            the same function and gradients, but not a second derivative).
            (default: ``True``, or as ``fast`` says)
        pad_autocast_rows (bool, optional): under CPU autocast, pad the rows to a
            multiple of ``autocast_row_bucket`` (:meth:`_fast_forward`: oneDNN builds a
            bf16 kernel per new shape). (default: ``True``, or as ``fast`` says)
        fast (bool or FastPath, optional): the shorthand that sets both options and
            their thresholds (:mod:`torch_unisoma.nn.fast`); ``False`` turns both off.
            (default: ``True``)

    Shapes:
        - **input:** :math:`(*, C_{in})`
        - **output:** :math:`(*, C_{out})`
    """

    def __init__(self, in_channels: int, hidden_channels: int, out_channels: int,
                 fast: fast_path.FastOption = True, recompute_gelu: Optional[bool] = None,
                 pad_autocast_rows: Optional[bool] = None) -> None:
        super().__init__()
        self.fast = fast
        if recompute_gelu is not None:
            self.recompute_gelu = bool(recompute_gelu)
        if pad_autocast_rows is not None:
            self.pad_autocast_rows = bool(pad_autocast_rows)
        if self._fast is None and (self.recompute_gelu or self.pad_autocast_rows):
            self._fast = fast_path.FastPath()        # a rewrite named beside fast=False: the default thresholds
        self.lin1 = nn.Linear(in_channels, hidden_channels)
        self.lin2 = nn.Linear(hidden_channels, out_channels)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        reset_linear(self.lin1)
        reset_linear(self.lin2)

    @property
    def fast(self) -> Optional[fast_path.FastPath]:
        r"""The thresholds of the rewrites, or ``None`` for the readable form. Setting it sets
        ``recompute_gelu`` and ``pad_autocast_rows`` from the shorthand again."""
        return self._fast if self.recompute_gelu or self.pad_autocast_rows else None

    @fast.setter
    def fast(self, value: fast_path.FastOption) -> None:
        self._fast = fast_path.resolve(value)
        self.recompute_gelu = self.pad_autocast_rows = self._fast is not None

    def forward(self, x: Tensor) -> Tensor:
        if x.dim() == 0 or x.size(-1) != self.lin1.in_features:
            raise ValueError(f"{self.__class__.__name__}: expected x of shape [*, {self.lin1.in_features}], "
                             f"got {list(x.shape)}")
        check_dtypes(self.__class__.__name__, self.lin1.weight.dtype, x=x)
        if self.fast is not None:
            return self._fast_forward(x)
        return self.lin2(F.gelu(self.lin1(x)))

    def _fast_forward(self, x: Tensor) -> Tensor:
        """The fast form: under CPU autocast, rows zero-padded to a multiple of
        ``autocast_row_bucket`` (oneDNN builds a bf16 kernel per new shape); in training,
        from ``ffn_min_elements`` hidden values, the GELU recomputed in backward over
        blocks of rows (:class:`_LinearGeluLinear`)."""
        fast = self._fast
        if self.pad_autocast_rows and x.device.type == "cpu" and torch.is_autocast_enabled("cpu") and x.dim() == 2:
            n, pad = x.size(0), -x.size(0) % fast.autocast_row_bucket
            if pad:
                x = F.pad(x.to(torch.get_autocast_dtype("cpu")), (0, 0, 0, pad))
                return self._blocked(x)[:n]
        return self._blocked(x)

    def _blocked(self, x: Tensor) -> Tensor:
        # Under autocast the plain path lets autocast pick the dtypes of each product;
        # a few rows (the token FFNs) save no memory worth the custom function's overhead.
        rows = x.numel() // max(1, x.size(-1))
        fast = self._fast
        if (self.recompute_gelu and torch.is_grad_enabled() and not torch.is_autocast_enabled(x.device.type)
                and rows * self.lin1.out_features > fast.ffn_min_elements):
            budget = fast.ffn_block_elements if x.device.type == "cpu" else fast.ffn_block_elements_accelerator
            return _LinearGeluLinear.apply(x, self.lin1.weight, self.lin1.bias, self.lin2.weight, self.lin2.bias,
                                           budget)
        return self.lin2(F.gelu(self.lin1(x)))

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}({self.lin1.in_features}, {self.lin1.out_features}, "
                f"{self.lin2.out_features}, fast={self.fast is not None})")
