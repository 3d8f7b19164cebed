r"""The fast form of the layers: exact rewrites of the readable ``forward`` of each layer.

Every layer of :mod:`torch_unisoma.nn` takes ``fast`` (default ``True``): a
:class:`FastPath`, ``True`` for the default one, or ``False`` for the readable
form, which computes the paper's equations as written. Both compute the same
function; the tests hold them equal, forward and backward. The rewrites:

- **Slice** (:class:`~torch_unisoma.nn.EdgeAugmentedSlice`): the chain
  :math:`\mathbf{W}_s(\mathbf{W}_x \mathbf{x} + \mathbf{b}_x + \mathbf{p}) / \tau` is
  folded into one :math:`C \to M` map; :math:`\mathbf{W}_f` acts on the :math:`M`
  weighted sums instead of the :math:`N` points; the edge branch's width-1 input is
  summed before it is widened. No :math:`N \times C` feature or :math:`E \times C`
  edge tensor is formed.
- **Linear encoder + slice** (rigids and loads): the encoder folds into the slice map
  as well, and from ``stack_min_objects`` objects of a kind all of them are sliced in
  one pass of batched products (weights stacked at run time, segments zero-padded).
- **Contacts**: from ``stack_min_contacts`` pairs, a processor's contact modules run
  as one stacked pass.
- **FFN**: the GELU output is recomputed in the backward pass instead of stored, and
  both passes go through blocks of rows (from ``ffn_min_elements`` hidden values);
  under CPU autocast the rows are zero-padded to a multiple of ``autocast_row_bucket``
  so that scenes of varying sizes reuse a few bf16 kernels.

The thresholds are this dataclass's fields; what each rewrite bought, and how the
defaults were chosen, is measured in ``benchmarks/RESULTS.md`` ("The fast form's thresholds").
The stacked modules keep their weights in their own modules, so the ``state_dict``
keeps the authors' layout; autograd routes each gradient back to its module.
"""
from __future__ import annotations

import dataclasses
from typing import Iterable, Optional, Sequence, Union

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .segment import Segments, pad_segments

__all__ = ["FastPath", "resolve"]

TEMPERATURE_MIN, TEMPERATURE_MAX = 0.01, 5.0
TOKEN_EPS = 1e-5


@dataclasses.dataclass(frozen=True)
class FastPath:
    r"""Which exact rewrites run, and from what size.

    Args:
        stack_min_objects (int, optional): rigid or load objects of a model from which
            their slices run as one stacked pass. (default: ``3``)
        stack_min_contacts (int, optional): contact pairs of a processor from which
            their modules run as one stacked pass. (default: ``3``)
        ffn_min_elements (int, optional): hidden values of an FFN call from which its
            GELU is recomputed in backward and its rows go in blocks (fewer: plain
            autograd, cheaper on the token stage's few rows). (default: ``2**18``)
        ffn_block_elements (int, optional): hidden values per row block on CPU (a
            cache-sized block). (default: ``2**20``)
        ffn_block_elements_accelerator (int, optional): the same on a GPU, where small
            blocks would be bound by kernel launches; not yet measured on a GPU.
            (default: ``2**24``)
        autocast_row_bucket (int, optional): under CPU autocast, FFN rows are padded
            to a multiple of this (oneDNN builds a kernel per new shape). (default: ``256``)
    """

    stack_min_objects: int = 3
    stack_min_contacts: int = 3
    ffn_min_elements: int = 1 << 18
    ffn_block_elements: int = 1 << 20
    ffn_block_elements_accelerator: int = 1 << 24
    autocast_row_bucket: int = 256

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


FastOption = Union[bool, FastPath, dict, None]


def resolve(fast: FastOption) -> Optional[FastPath]:
    """``True`` -> the default :class:`FastPath`, ``False``/``None`` -> ``None`` (the
    readable form), a dict -> its fields."""
    if fast is True:
        return FastPath()
    if fast is False or fast is None:
        return None
    if isinstance(fast, FastPath):
        return fast
    if isinstance(fast, dict):
        return FastPath(**fast)
    raise TypeError(f"fast must be a bool, a FastPath or a dict of its fields, got {type(fast).__name__}")


def describe(fast: Optional[FastPath]):
    """What ``config()`` saves: ``True``/``False``, or the fields when not the default."""
    if fast is None:
        return False
    return True if fast == FastPath() else fast.to_dict()


def stack(tensors: Iterable[Tensor]) -> Tensor:
    """``torch.stack``, as a view for a single tensor."""
    tensors = list(tensors)
    return tensors[0].unsqueeze(0) if len(tensors) == 1 else torch.stack(tensors)


# -- slice ------------------------------------------------------------------------------
def inverse_temperature(temperature: Tensor) -> Tensor:
    return temperature.clamp(TEMPERATURE_MIN, TEMPERATURE_MAX).reciprocal()


def slice_map(m) -> tuple[Tensor, Tensor]:
    """(W_s (W_x x + b_x + p) + b_s) / tau as one C -> M map: weight [M, C], bias [M]."""
    inv_tau = inverse_temperature(m.temperature)                                         # [M]
    weight = (m.lin_slice.weight @ m.lin_x.weight) * inv_tau[:, None]                    # [M, C]
    bias = (m.lin_slice.weight @ (m.lin_x.bias + m.placeholder) + m.lin_slice.bias) * inv_tau  # [M]
    return weight, bias


def _weighted_sums(w: Tensor, v: Tensor, points: Segments, weight: Tensor, bias: Tensor) -> tuple[Tensor, Tensor]:
    """Per segment Σ_i w_im (W v_i + b) = (Σ_i w_im v_i) Wᵀ + (Σ_i w_im) b, and Σ_i w_im:
    the map acts on the M sums, not the N points. [S, M, C] and [S, M, 1]."""
    den = points.sum(w).unsqueeze(-1)                                                    # [S, M, 1]
    return points.outer(w, v) @ weight.t() + den * bias, den


def slice_weights(m, x: Tensor) -> Tensor:
    """:meth:`EdgeAugmentedSlice.slice_weights`, rewritten: one folded C -> M map. [N, M]"""
    weight, bias = slice_map(m)
    return torch.addmm(bias, x, weight.t()).softmax(dim=-1)


def point_sums(m, w: Tensor, x: Tensor, points: Segments) -> tuple[Tensor, Tensor]:
    """:meth:`EdgeAugmentedSlice.point_sums`, rewritten: Σ_i w_im x_i first, then W_f on
    the M sums (no N x C feature tensor). [S, M, C], [S, M, 1]."""
    # Both factors of the sum are saved for backward by the layers that made them,
    # so this stores nothing new.
    return _weighted_sums(w, x, points, m.lin_fx.weight, m.lin_fx.bias)


def edge_sums(m, w_pair: Tensor, edge_attr: Tensor, edges: Segments) -> tuple[Tensor, Tensor]:
    """:meth:`EdgeAugmentedSlice.edge_sums`, rewritten: 1/tau_e folded into W_es, and
    the width-F edge input summed before W_e widens it. [S, M, C], [S, M, 1]."""
    w_edge = torch.addmm(m.lin_edge_slice.bias, w_pair,
                         (m.lin_edge_slice.weight * inverse_temperature(m.temperature_edge)).t()).softmax(-1)
    # Σ_e w_em (W_e l_e + b_e + p_e) = (Σ_e w_em l_e) W_eᵀ + (Σ_e w_em)(b_e + p_e)
    return _weighted_sums(w_edge, edge_attr, edges, m.lin_edge.weight, m.lin_edge.bias + m.placeholder_edge)


def linear_slice(m, encoder: nn.Linear, u: Tensor, points: Segments) -> Tensor:
    """Tokens [S, M, C] of ``m(encoder(u))``: the linear encoder folded into the slice map."""
    weight, bias = slice_map(m)
    w = torch.addmm(weight @ encoder.bias + bias, u, (weight @ encoder.weight).t()).softmax(dim=-1)   # [N, M]
    # W_f (W_e u + b_e) + b_f as one C_in -> C map
    num, den = _weighted_sums(w, u, points, m.lin_fx.weight @ encoder.weight,
                              m.lin_fx.weight @ encoder.bias + m.lin_fx.bias)             # [S, M, C]
    return num / (den + TOKEN_EPS)


def stacked_linear_slices(slices: Sequence, encoders: Sequence[nn.Linear], inputs: Sequence[Tensor],
                          points: Sequence[Segments]) -> Tensor:
    r"""Tokens [K, S, M, C] of ``slices[k](encoders[k](u_k))`` for K objects of one kind
    (the same S instances each), in one pass: each object's encoder and
    :math:`\mathbf{W}_f` act on the :math:`M` weighted sums of its raw inputs, and all K
    objects share each batched product (every (object, instance) segment zero-padded to
    the longest)."""
    K, S = len(slices), points[0].num_segments
    M, C = slices[0].num_slices, slices[0].hidden_channels
    u = torch.cat([p.sort(x) for p, x in zip(points, inputs)])
    w_slice = stack(s.lin_slice.weight for s in slices)                                  # [K, M, C]
    w_x = stack(s.lin_x.weight for s in slices)                                          # [K, C, C]
    w_f = stack(s.lin_fx.weight for s in slices)                                         # [K, C, C]
    w_e = stack(e.weight for e in encoders)                                              # [K, C, C_in]
    b_e = stack(e.bias for e in encoders).unsqueeze(-1)                                  # [K, C, 1]
    inv_tau = inverse_temperature(stack(s.temperature for s in slices))                  # [K, M]
    # (1) maps: the slice logits (W_s (W_x (W_e u + b_e) + b_x + p) + b_s) / tau, and
    # W_f (W_e u + b_e) + b_f, each as one C_in -> M or C_in -> C map per object
    x_bias = w_x @ b_e + stack(s.lin_x.bias + s.placeholder for s in slices).unsqueeze(-1)    # [K, C, 1]
    logit_w = (w_slice @ (w_x @ w_e)) * inv_tau.unsqueeze(-1)                                  # [K, M, C_in]
    logit_b = ((w_slice @ x_bias).squeeze(-1) + stack(s.lin_slice.bias for s in slices)) * inv_tau  # [K, M]
    feat_w = w_f @ w_e                                                                         # [K, C, C_in]
    feat_b = (w_f @ b_e).squeeze(-1) + stack(s.lin_fx.bias for s in slices)                    # [K, C]
    # (2) slice: every (object, instance) segment padded to the longest, padding weights zeroed
    u_runs, mask = pad_segments(u, [n for p in points for n in p.sizes])                      # [K*S, L, C_in]
    L, C_in = u_runs.size(1), u.size(1)
    logits = torch.baddbmm(logit_b.unsqueeze(1), u_runs.view(K, S * L, C_in), logit_w.transpose(1, 2))  # [K, S*L, M]
    w = logits.softmax(dim=-1).view(K * S, L, M)                                               # [K*S, L, M]
    if mask is not None:
        w = w * mask
    den = w.sum(1).view(K, S * M, 1)                                                           # [K, S*M, 1]
    sums = (w.transpose(1, 2) @ u_runs).view(K, S * M, C_in)                                   # [K, S*M, C_in]
    # (3) tokens: the feature map on the M weighted sums
    num = torch.baddbmm(den * feat_b.unsqueeze(1), sums, feat_w.transpose(1, 2))              # [K, S*M, C]
    return (num / (den + TOKEN_EPS)).view(K, S, M, C)


# -- attention and contacts -------------------------------------------------------------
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


def stacked_attention(attns: Sequence, z: Tensor) -> Tensor:
    """``attns[k](z[k])`` for every k in one pass: ``z`` [K, S, M, C] -> [K, S, M, C]."""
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
    q, k, v = qkv.view(3, K * S, M, heads, C // heads).transpose(2, 3)                          # [K*S, H, M, C/H] each
    # (2) attend, with the authors' full-width scale
    out = F.scaled_dot_product_attention(q, k, v, scale=C ** -0.5)                            # [K*S, H, M, C/H]
    # (3) merge the heads, map out, residual
    out = out.transpose(1, 2).reshape(K, S * M, C)                                              # [K, S*M, C]
    w_out = stack(a.lin_out.weight for a in attns).transpose(1, 2)                              # [K, C, C]
    b_out = stack(a.lin_out.bias for a in attns).unsqueeze(1)                                   # [K, 1, C]
    return z + torch.baddbmm(b_out, out, w_out).view(K, S, M, C)


def stacked_contacts(contacts: Sequence, g_a: Tensor, g_b: Tensor) -> Tensor:
    """``contacts[k](g_a[k], g_b[k])`` for every k in one pass: [K, S, M, C] each -> [K, S, M, C]."""
    z = stacked_layer_norm([c.norm_a for c in contacts], g_a) + stacked_layer_norm([c.norm_b for c in contacts], g_b)
    return stacked_attention([c.attn for c in contacts], z)


# -- FFN ----------------------------------------------------------------------------------
def _row_blocks(rows: int, width: int, budget: int) -> list[slice]:
    step = max(1, budget // max(1, width))
    return [slice(start, min(start + step, rows)) for start in range(0, rows, step)]


class _LinearGeluLinear(torch.autograd.Function):
    r"""``lin2(gelu(lin1(x)))`` that keeps only ``x`` and the pre-activation for the
    backward pass and recomputes the GELU there: one [N, hidden] tensor less held
    per FFN (the largest activations of a Unisoma step), for one cheap elementwise op.
    Both passes run over blocks of rows, so no [N, hidden] temporary besides the saved
    pre-activation exists at any time; the weight gradients are summed over the blocks."""

    @staticmethod
    def forward(ctx, x, w1, b1, w2, b2, block_elements):
        x2d = x.reshape(-1, x.size(-1))
        h = F.linear(x2d, w1, b1)                                           # [N, H], saved
        out = x2d.new_empty(x2d.size(0), w2.size(0))                        # [N, C_out]
        for rows in _row_blocks(h.size(0), h.size(1), block_elements):
            torch.addmm(b2, F.gelu(h[rows]), w2.t(), out=out[rows])
        ctx.save_for_backward(x2d, h, w1, w2)
        ctx.in_shape, ctx.block_elements = x.shape, block_elements
        return out.view(*x.shape[:-1], w2.size(0))

    @staticmethod
    def backward(ctx, grad_out):
        x, h, w1, w2 = ctx.saved_tensors
        grad_out = grad_out.reshape(-1, grad_out.size(-1))                  # [N, C_out]
        grad_w1, grad_w2 = torch.zeros_like(w1), torch.zeros_like(w2)
        grad_b1 = h.new_zeros(h.size(1))
        # an encoder's input is data: no N x C_in product for a gradient nobody reads
        grad_x = x.new_empty(x.shape) if ctx.needs_input_grad[0] else None
        for rows in _row_blocks(h.size(0), h.size(1), ctx.block_elements):
            g_out, h_rows = grad_out[rows], h[rows]
            grad_w2.addmm_(g_out.t(), F.gelu(h_rows))
            grad_h = torch.ops.aten.gelu_backward(g_out @ w2, h_rows)        # [n, H]
            grad_w1.addmm_(grad_h.t(), x[rows])
            grad_b1 += grad_h.sum(0)
            if grad_x is not None:
                torch.mm(grad_h, w1, out=grad_x[rows])
        grad_x = grad_x.view(ctx.in_shape) if grad_x is not None else None
        return grad_x, grad_w1, grad_b1, grad_w2, grad_out.sum(0), None


def ffn(m, x: Tensor, fast: FastPath) -> Tensor:
    """:meth:`FFN.forward`, rewritten (padded rows under CPU autocast, blocked recomputation)."""
    if x.device.type == "cpu" and torch.is_autocast_enabled("cpu") and x.dim() == 2:
        n, pad = x.size(0), -x.size(0) % fast.autocast_row_bucket
        if pad:
            x = F.pad(x.to(torch.get_autocast_dtype("cpu")), (0, 0, 0, pad))
            return _ffn_blocked(m, x, fast)[:n]
    return _ffn_blocked(m, x, fast)


def _ffn_blocked(m, x: Tensor, fast: FastPath) -> Tensor:
    # Under autocast the plain path lets autocast pick the dtypes of each product;
    # a few rows (the token FFNs) save no memory worth the custom function's overhead.
    rows = x.numel() // max(1, x.size(-1))
    if (torch.is_grad_enabled() and not torch.is_autocast_enabled(x.device.type)
            and rows * m.lin1.out_features > fast.ffn_min_elements):
        budget = fast.ffn_block_elements if x.device.type == "cpu" else fast.ffn_block_elements_accelerator
        return _LinearGeluLinear.apply(x, m.lin1.weight, m.lin1.bias, m.lin2.weight, m.lin2.bias, budget)
    return m.lin2(F.gelu(m.lin1(x)))
