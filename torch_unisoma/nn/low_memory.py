r"""The low-memory form of a deformable object's point stage: the same function as
its encoder, :class:`~torch_unisoma.nn.EdgeAugmentedSlice` and
:class:`~torch_unisoma.nn.SliceDecoder`, computed over blocks of points so that
no per-point activation is kept.

Between slicing and deslicing, Unisoma acts on tokens only; per point it needs the
inputs :math:`\mathbf{u}_i`, from which everything else can be recomputed. So:

1. **slice** (:func:`slice_tokens`): each block of points is encoded and sliced,
   and its sums :math:`\sum_i w_{im} \mathbf{W}_f \mathbf{x}_i`, :math:`\sum_i w_{im}`
   are added up (the sums over disjoint blocks add); :class:`_PointSums` recomputes
   each block's encoder and slice in the backward pass from the block's inputs.
2. **edges**: the edge branch needs the point weights :math:`w` [N, M] of both
   ends of every edge, in any block. They are the one per-point tensor kept
   (``4 M`` bytes a point); the edge sums go block by block through
   :class:`_EdgeSums`, which recomputes each block's edge softmax in the backward
   pass and scatters its gradient into one [N, M] buffer.
3. **deslice** (:func:`decode`): each block re-encodes its points, recomputes its
   weights and runs the decoder on the final tokens; :class:`_Decode` recomputes it
   in the backward pass.

Block results are written into (or added to) tensors allocated once: a list of small
per-block tensors would sit between the blocks' large temporaries, and the C allocator
could then neither reuse nor return their memory, so the heap would grow with the
number of blocks.

What it costs: the encoder runs four times per step instead of once (forward and
recomputation, in the slice and in the decoder) and the decoder twice. Without
autograd (prediction) nothing is recomputed, and the memory is that of the inputs,
:math:`w` (dropped after the edge sums) and one block.
"""
from __future__ import annotations

import contextlib
from typing import Optional

import torch
from torch import Tensor, nn

from .precision import autocast_off, float32
from .segment import Segments

__all__ = ["slice_tokens", "decode"]


class _Totals:
    """Per-instance totals [S, ...] that block sums are added into, in place (a list of
    block sums would leave small long-lived allocations between the blocks' large
    temporaries, and the C allocator could not reuse or return their memory)."""

    def __init__(self, num_segments: int) -> None:
        self.num_segments, self.values = num_segments, None

    def add(self, first: int, part: Tensor) -> None:
        if self.values is None:
            self.values = part.new_zeros((self.num_segments,) + part.shape[1:])
        self.values[first:first + part.size(0)] += part


def _encode_and_sum(encoder: nn.Module, slicer: nn.Module, u: Tensor, points: Segments):
    """One block: its point sums [S_b, M, C], [S_b, M, 1] and weights [n, M]."""
    x = encoder(u)                                                        # [n, C]
    with autocast_off(u.device.type):   # the slice computes in float32, as its forward does
        return slicer.point_sums(float32(x), points)


def _autocast_state(device: str) -> tuple[bool, torch.dtype]:
    return torch.is_autocast_enabled(device), torch.get_autocast_dtype(device)


@contextlib.contextmanager
def _recomputing(device: str, state: tuple[bool, torch.dtype]):
    """Autograd on, and autocast as it was in the forward pass (backward runs without it)."""
    enabled, dtype = state
    with torch.enable_grad(), torch.autocast(device, dtype=dtype, enabled=enabled):
        yield


class _ParameterGradients:
    """The gradients of the parameters that need one, summed over blocks; ``result``
    lays them out as ``backward`` returns them (``None`` for the others)."""

    def __init__(self, params, needs) -> None:
        self.needs = needs
        self.trained = [p for p, needed in zip(params, needs) if needed]
        self.totals = [torch.zeros_like(p) for p in self.trained]

    def add(self, grads) -> None:
        for total, g in zip(self.totals, grads):
            if g is not None:
                total += g

    def result(self) -> list:
        totals = iter(self.totals)
        return [next(totals) if needed else None for needed in self.needs]


class _EdgeSums(torch.autograd.Function):
    r"""The edge sums of :meth:`EdgeAugmentedSlice.edge_sums` over blocks of edges,
    from the point weights ``w`` [N, M]. The backward pass recomputes each block's
    edge softmax and scatters its gradient into one [N, M] tensor: no [E, M] tensor
    is kept, and no per-block [N, M] gradient is formed."""

    @staticmethod
    def forward(ctx, slicer, blocks, num_segments, edge_index, edge_attr, w, *params):
        num, den = _Totals(num_segments), _Totals(num_segments)
        with torch.no_grad():
            for rows, first, seg in blocks:
                num_rows, den_rows = slicer.edge_sums(slicer.pair_weights(w, edge_index[:, rows]),
                                                      edge_attr[rows], seg)
                num.add(first, num_rows)
                den.add(first, den_rows)
        ctx.slicer, ctx.blocks = slicer, blocks
        ctx.save_for_backward(edge_index, edge_attr, w, *params)
        return num.values, den.values

    @staticmethod
    def backward(ctx, grad_num, grad_den):
        edge_index, edge_attr, w, *params = ctx.saved_tensors
        grad_params = _ParameterGradients(params, ctx.needs_input_grad[6:])
        grad_w = torch.zeros_like(w)
        for rows, first, seg in ctx.blocks:
            w_pair = ctx.slicer.pair_weights(w, edge_index[:, rows]).requires_grad_()     # [e, M]
            with torch.enable_grad():
                num, den = ctx.slicer.edge_sums(w_pair, edge_attr[rows], seg)
            window = slice(first, first + seg.num_segments)
            grads = torch.autograd.grad((num, den), [w_pair, *grad_params.trained],
                                        (grad_num[window], grad_den[window]), allow_unused=True)
            grad_w.index_add_(0, edge_index[0, rows], grads[0]).index_add_(0, edge_index[1, rows], grads[0])
            grad_params.add(grads[1:])
        return (None, None, None, None, None, grad_w if ctx.needs_input_grad[5] else None, *grad_params.result())


class _PointSums(torch.autograd.Function):
    r"""The point sums of :meth:`EdgeAugmentedSlice.point_sums` of ``encoder(u)`` over
    blocks of points, and the weights ``w`` [N, M] in one tensor. Nothing of a block
    is kept: the backward pass recomputes each block (under the autocast state of the
    forward pass) and takes its gradients, with that block's rows of ``w``'s gradient."""

    @staticmethod
    def forward(ctx, encoder, slicer, blocks, num_segments, u, *params):
        keep_w = slicer.use_edges       # only the edge branch reads the weights of all points
        ctx.autocast = _autocast_state(u.device.type)
        w, num, den = None, _Totals(num_segments), _Totals(num_segments)
        with torch.no_grad():
            for rows, first, seg in blocks:
                num_rows, den_rows, w_rows = _encode_and_sum(encoder, slicer, u[rows], seg)
                if keep_w:
                    if w is None:
                        w = w_rows.new_empty(u.size(0), w_rows.size(1))
                    w[rows] = w_rows
                num.add(first, num_rows)
                den.add(first, den_rows)
                del num_rows, den_rows, w_rows
        ctx.encoder, ctx.slicer, ctx.blocks = encoder, slicer, blocks
        ctx.save_for_backward(u, *params)
        return num.values, den.values, w if keep_w else u.new_empty(0)

    @staticmethod
    def backward(ctx, grad_num, grad_den, grad_w):
        u, *params = ctx.saved_tensors
        needs_u, grad_params = ctx.needs_input_grad[4], _ParameterGradients(params, ctx.needs_input_grad[5:])
        grad_u = torch.zeros_like(u) if needs_u else None
        for rows, first, seg in ctx.blocks:
            u_rows = u[rows].detach().requires_grad_(needs_u)
            with _recomputing(u.device.type, ctx.autocast):
                num, den, w_rows = _encode_and_sum(ctx.encoder, ctx.slicer, u_rows, seg)
            window = slice(first, first + seg.num_segments)
            outputs, grads_out = [num, den], [grad_num[window], grad_den[window]]
            if grad_w is not None and grad_w.numel():
                outputs.append(w_rows)
                grads_out.append(grad_w[rows])
            inputs = ([u_rows] if needs_u else []) + grad_params.trained
            grads = list(torch.autograd.grad(outputs, inputs, grads_out, allow_unused=True))
            if needs_u:
                grad_u[rows] = grads.pop(0)
            grad_params.add(grads)
        return (None, None, None, None, grad_u, *grad_params.result())


def slice_tokens(encoder: nn.Module, slicer: nn.Module, u: Tensor, points: Segments,
                 edge_index: Optional[Tensor], edge_attr: Optional[Tensor], edges: Optional[Segments],
                 block_points: int) -> Tensor:
    r"""Tokens [S, M, C] of ``slicer(encoder(u), ...)``, the points taken ``block_points``
    at a time. ``u`` [N, C_in] has its rows sorted by instance (``points``); the edges,
    in the numbering of ``u``, are sorted by the instance of their target (``edges``)."""
    S = points.num_segments
    params = [p for module in (encoder, slicer) for p in module.parameters()]
    num, den, w = _PointSums.apply(encoder, slicer, points.blocks(block_points), S, u, *params)
    if slicer.use_edges:
        edge_attr = float32(edge_attr)
        with autocast_off(u.device.type):
            edge_num, edge_den = _EdgeSums.apply(slicer, edges.blocks(block_points * 3), S, edge_index,
                                                 edge_attr, w, *slicer.edge_parameters())
            num, den = slicer.add_edge_sums(num, den, edge_num, edge_den, points, edges)
    return slicer.tokens(num, den)


def _decode_block(encoder: nn.Module, slicer: nn.Module, decoder: nn.Module, tokens: Tensor, u: Tensor,
                  ptr: Tensor) -> Tensor:
    x = encoder(u)                                                        # [n, C]
    with autocast_off(u.device.type):
        w = slicer.slice_weights(float32(x))                              # [n, M]
    return decoder(tokens, w, x, ptr=ptr)                                 # [n, C_out]


class _Decode(torch.autograd.Function):
    r"""The decoder's outputs [N, C_out] over blocks of points, written into one tensor;
    each block's features and weights are recomputed from ``u``, and again in the
    backward pass (under the autocast state of the forward pass), which takes that
    block's gradients from its rows of the output's gradient."""

    @staticmethod
    def forward(ctx, encoder, slicer, decoder, blocks, tokens, u, *params):
        ctx.autocast = _autocast_state(u.device.type)
        out = None
        with torch.no_grad():
            for rows, first, seg, ptr in blocks:
                y = _decode_block(encoder, slicer, decoder, tokens[first:first + seg.num_segments], u[rows], ptr)
                if out is None:
                    out = y.new_empty(u.size(0), y.size(1))
                out[rows] = y
                del y
        ctx.modules, ctx.blocks = (encoder, slicer, decoder), blocks
        ctx.save_for_backward(tokens, u, *params)
        return out

    @staticmethod
    def backward(ctx, grad_out):
        tokens, u, *params = ctx.saved_tensors
        needs_tokens, grad_params = ctx.needs_input_grad[4], _ParameterGradients(params, ctx.needs_input_grad[6:])
        grad_tokens = torch.zeros_like(tokens) if needs_tokens else None
        for rows, first, seg, ptr in ctx.blocks:
            window = tokens[first:first + seg.num_segments].detach().requires_grad_(needs_tokens)
            with _recomputing(u.device.type, ctx.autocast):
                y = _decode_block(*ctx.modules, window, u[rows], ptr)
            inputs = ([window] if needs_tokens else []) + grad_params.trained
            grads = list(torch.autograd.grad(y, inputs, grad_out[rows], allow_unused=True))
            if needs_tokens:
                grad_tokens[first:first + seg.num_segments] += grads.pop(0)
            grad_params.add(grads)
        return (None, None, None, None, grad_tokens, None, *grad_params.result())


def decode(encoder: nn.Module, slicer: nn.Module, decoder: nn.Module, tokens: Tensor, u: Tensor,
           points: Segments, block_points: int) -> Tensor:
    r"""``decoder(tokens, w, encoder(u), ...)`` [N, C_out], the points taken
    ``block_points`` at a time, each block's features and weights recomputed from ``u``."""
    blocks = [(rows, first, seg, torch.tensor([0] + seg.sizes).cumsum(0))
              for rows, first, seg in points.blocks(block_points)]
    params = [p for module in (encoder, slicer, decoder) for p in module.parameters()]
    return _Decode.apply(encoder, slicer, decoder, blocks, tokens, u, *params)
