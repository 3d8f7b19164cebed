from __future__ import annotations

from typing import Optional, Sequence

import torch
from torch import Tensor, nn

from .init import reset_linear, reset_placeholder
from .precision import autocast_off, float32
from .stacked import stack
from .segment import pad_runs, segment_sum, segment_transpose_matmul

__all__ = ["EdgeAugmentedSlice"]

TEMPERATURE_MIN, TEMPERATURE_MAX = 0.01, 5.0
TOKEN_EPS = 1e-5

# From this many objects of a kind, ``stacked_linear`` slices them in one pass; with fewer,
# object by object, whose 2-D products cost less than the batched ones and their views.
# Training steps on the CPU box (one process, in turn), stacked against object by object:
# plate (1 rigid, 1 load) 3.7-6.6 % and grasp (2 and 2) 2.3-5.7 % slower; extruding (4 and
# 4) within +-2 %; unilateral (17 and 16) 0.4-1.3 % faster in float32 and 7-10 % in bf16,
# with 46 % fewer operators per step (what a GPU's kernel launches follow).
STACK_MIN_OBJECTS = 3


class EdgeAugmentedSlice(nn.Module):
    r"""Slices the points of one object into :math:`M` physics-aware tokens, from
    `"Unisoma: A Unified Transformer-based Solver for Multi-Solid Systems"
    <https://arxiv.org/abs/2506.06021>`_ (Eq. 1), after Transolver's slicing.

    Each point spreads over the slices by a softmax; with mesh edges, each edge
    does too, from the slice weights of its two ends:

    .. math::
        w_{i} &= \mathrm{softmax}\big(\mathbf{W}_s(\mathbf{W}_x \mathbf{x}_i + \mathbf{p}) / \tau\big)

        w^e_{pq} &= \mathrm{softmax}\big(\mathbf{W}_{es}\,(w_p + w_q) / \tau_e\big)

        \mathbf{z}_m &= \frac{\sum_i w_{im}\,\mathbf{W}_f \mathbf{x}_i
            + \gamma \sum_e w^e_{em}\,(\mathbf{W}_e l_e + \mathbf{p}_e)}
            {\sum_i w_{im} + \gamma \sum_e w^e_{em} + 10^{-5}},
            \qquad \gamma = N / |E|

    with temperatures clamped to :math:`[0.01, 5]`. Scenes of a batch are sliced
    separately (per-scene :math:`\gamma`), without padding.

    Computed exactly but cheaply (the parameters keep the authors' layout): the
    linear map :math:`\mathbf{W}_f` is applied to the :math:`M` weighted sums
    rather than to the :math:`N` points; :math:`\mathbf{W}_s \mathbf{W}_x` is
    folded into one :math:`C \to M` map at run time; and the edge branch's
    width-1 input is summed before it is widened, so no :math:`N \times C`
    feature or :math:`E \times C` edge tensor is formed.
    Under autocast it computes in float32 (:mod:`torch_unisoma.nn.precision`).

    Args:
        hidden_channels (int): token width :math:`C`.
        num_slices (int): number of slices :math:`M`.
        use_edges (bool, optional): build the edge branch. Without it the
            module has no edge parameters and takes no edges. (default: ``False``)

    Shapes:
        - **input:** ``x`` [N, C] (one object, scene-major), ``sizes`` B ints;
          with edges ``edge_index`` [2, E] (local, scene-major), ``edge_attr`` [E, 1],
          ``edge_sizes`` B ints
        - **output:** tokens [B, M, C], slice weights [N, M]
    """

    def __init__(self, hidden_channels: int, num_slices: int, use_edges: bool = False) -> None:
        super().__init__()
        self.hidden_channels = hidden_channels
        self.num_slices = num_slices
        self.use_edges = use_edges
        self.lin_x = nn.Linear(hidden_channels, hidden_channels)
        self.lin_fx = nn.Linear(hidden_channels, hidden_channels)
        self.lin_slice = nn.Linear(hidden_channels, num_slices)
        self.temperature = nn.Parameter(torch.empty(num_slices))
        self.placeholder = nn.Parameter(torch.empty(hidden_channels))
        if use_edges:
            self.lin_edge = nn.Linear(1, hidden_channels)
            self.lin_edge_slice = nn.Linear(num_slices, num_slices)
            self.temperature_edge = nn.Parameter(torch.empty(num_slices))
            self.placeholder_edge = nn.Parameter(torch.empty(hidden_channels))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for lin in (self.lin_x, self.lin_fx, self.lin_slice):
            reset_linear(lin)
        nn.init.constant_(self.temperature, 0.5)
        reset_placeholder(self.placeholder)
        if self.use_edges:
            reset_linear(self.lin_edge)
            reset_linear(self.lin_edge_slice)
            nn.init.constant_(self.temperature_edge, 0.5)
            reset_placeholder(self.placeholder_edge)

    def _slice_map(self) -> tuple[Tensor, Tensor]:
        """(W_s (W_x x + b_x + p) + b_s) / tau as one C -> M map: weight [M, C], bias [M]."""
        # no N x C x C product and no N x M division pass
        inv_tau = self.temperature.clamp(TEMPERATURE_MIN, TEMPERATURE_MAX).reciprocal()   # [M]
        weight = (self.lin_slice.weight @ self.lin_x.weight) * inv_tau[:, None]             # [M, C]
        bias = (self.lin_slice.weight @ (self.lin_x.bias + self.placeholder) + self.lin_slice.bias) * inv_tau  # [M]
        return weight, bias

    def slice_weights(self, x: Tensor) -> Tensor:
        """[N, C] -> [N, M]: each point's softmax over the slices."""
        weight, bias = self._slice_map()
        return torch.addmm(bias, x, weight.t()).softmax(dim=-1)                              # [N, M]

    @staticmethod
    def stacked_linear(slices: Sequence["EdgeAugmentedSlice"], encoders: Sequence[nn.Linear],
                       inputs: Sequence[Tensor], sizes: list[list[int]]) -> Tensor:
        r"""The tokens ``slices[k](encoders[k](u_k), sizes[k])`` of K objects of one kind, in
        one pass and without the :math:`N \times C` features.

        Each encoder is linear, so it folds into its slice map, and :math:`\mathbf{W}_f`
        and the encoder act on the :math:`M` weighted sums of the raw inputs: the points
        cost an :math:`N \times C_{in} \times M` product instead of
        :math:`N \times C_{in} \times C + N \times C \times M`. All K objects share
        each product (weights stacked, runs zero-padded to the longest), instead of
        a few dozen small operators per object; below ``STACK_MIN_OBJECTS`` objects they
        go one by one. Used for rigid solids and loads, whose encoder is one linear map
        and which have no edges.

        Shapes:
            - **input:** ``inputs`` K tensors [N_k, C_in], each object's points scene-major;
              ``sizes`` K lists of B ints
            - **output:** tokens [K, B, M, C]
        """
        if any(s.use_edges for s in slices):
            raise ValueError("EdgeAugmentedSlice.stacked_linear: an edge-augmented slice needs forward()")
        with autocast_off(inputs[0].device.type):
            inputs = [float32(u) for u in inputs]
            if len(slices) >= STACK_MIN_OBJECTS:
                return _stacked_linear(slices, encoders, torch.cat(inputs), sizes)
            return stack([m._forward_linear(u, e, s) for m, e, u, s in zip(slices, encoders, inputs, sizes)])

    def _weighted_sums(self, w: Tensor, v: Tensor, sizes: list[int], weight: Tensor,
                       bias: Tensor) -> tuple[Tensor, Tensor]:
        """Per scene Σ_i w_im (W v_i + b) = (Σ_i w_im v_i) Wᵀ + (Σ_i w_im) b, and Σ_i w_im:
        the map acts on the M sums, not the N points. [B, M, C] and [B, M, 1]."""
        den = segment_sum(w, sizes).unsqueeze(-1)                                       # [B, M, 1]
        return segment_transpose_matmul(w, v, sizes) @ weight.t() + den * bias, den

    def _forward_linear(self, u: Tensor, encoder: nn.Linear, sizes: list[int]) -> Tensor:
        """Tokens [B, M, C] of one object: ``stacked_linear`` for K = 1, in 2-D products."""
        weight, bias = self._slice_map()
        w = torch.addmm(weight @ encoder.bias + bias, u, (weight @ encoder.weight).t()).softmax(dim=-1)  # [N, M]
        # W_f (W_e u + b_e) + b_f as one C_in -> C map
        num, den = self._weighted_sums(w, u, sizes, self.lin_fx.weight @ encoder.weight,
                                       self.lin_fx.weight @ encoder.bias + self.lin_fx.bias)  # [B, M, C]
        return num / (den + TOKEN_EPS)

    def forward(
        self,
        x: Tensor,
        sizes: list[int],
        edge_index: Optional[Tensor] = None,
        edge_attr: Optional[Tensor] = None,
        edge_sizes: Optional[list[int]] = None,
    ) -> tuple[Tensor, Tensor]:
        with autocast_off(x.device.type):
            return self._forward(float32(x), sizes, edge_index, float32(edge_attr), edge_sizes)

    def _forward(self, x, sizes, edge_index, edge_attr, edge_sizes) -> tuple[Tensor, Tensor]:
        if x.dim() != 2 or x.size(1) != self.hidden_channels:
            raise ValueError(f"EdgeAugmentedSlice: expected x of shape [N, {self.hidden_channels}], got {list(x.shape)}")
        w = self.slice_weights(x)                                                      # [N, M]
        # (1) point slices: Σ_i w_im x_i, then W_f on the M sums. Both factors are
        # saved for backward by the layers that made them, so this stores nothing new.
        num, den = self._weighted_sums(w, x, sizes, self.lin_fx.weight, self.lin_fx.bias)  # [B, M, C]

        if self.use_edges:
            if edge_index is None or edge_attr is None or edge_sizes is None:
                raise ValueError("EdgeAugmentedSlice: built with use_edges=True, so edges are required")
            # (2) edge slices, from the weights of both ends; 1/tau_e folded into W_es
            inv_tau_e = self.temperature_edge.clamp(TEMPERATURE_MIN, TEMPERATURE_MAX).reciprocal()  # [M]
            # index_select rather than w[idx]: its backward is a fast index_add_
            w_pair = w.index_select(0, edge_index[0]) + w.index_select(0, edge_index[1])  # [E, M]
            w_edge = torch.addmm(self.lin_edge_slice.bias, w_pair,
                                 (self.lin_edge_slice.weight * inv_tau_e).t()).softmax(dim=-1)  # [E, M]
            # per scene Σ_e w_em [l_e, 1]: one small product instead of an E x 2M scatter
            stats = segment_transpose_matmul(w_edge, torch.cat([edge_attr, torch.ones_like(edge_attr)], 1),
                                             edge_sizes)                                # [B, M, 2]
            wl, we = stats[..., :1], stats[..., 1:]                                     # [B, M, 1] each
            # Σ_e w_em (W_e l_e + b_e + p_e) = (Σ_e w_em l_e) W_e + (Σ_e w_em)(b_e + p_e)
            edge_num = wl * self.lin_edge.weight[:, 0] + we * (self.lin_edge.bias + self.placeholder_edge)  # [B, M, C]
            n_points = torch.tensor(sizes, dtype=x.dtype, device=x.device)
            n_edges = torch.tensor(edge_sizes, dtype=x.dtype, device=x.device)
            gamma = torch.where(n_edges > 0, n_points / n_edges.clamp(min=1), torch.zeros_like(n_points))
            gamma = gamma[:, None, None]                                                # [B, 1, 1]
            num = num + gamma * edge_num
            den = den + gamma * we

        # (3) tokens
        return num / (den + TOKEN_EPS), w

    def __repr__(self) -> str:
        return (
            f"{self.__class__.__name__}({self.hidden_channels}, num_slices={self.num_slices}, "
            f"use_edges={self.use_edges})"
        )


def _stacked_linear(slices, encoders, u: Tensor, sizes: list[list[int]]) -> Tensor:
    K, B = len(slices), len(sizes[0])
    M, C = slices[0].num_slices, slices[0].hidden_channels
    w_slice = stack(s.lin_slice.weight for s in slices)                            # [K, M, C]
    w_x = stack(s.lin_x.weight for s in slices)                                    # [K, C, C]
    w_f = stack(s.lin_fx.weight for s in slices)                                   # [K, C, C]
    w_e = stack(e.weight for e in encoders)                                        # [K, C, C_in]
    b_e = stack(e.bias for e in encoders).unsqueeze(-1)                            # [K, C, 1]
    inv_tau = stack(s.temperature for s in slices).clamp(TEMPERATURE_MIN, TEMPERATURE_MAX).reciprocal()  # [K, M]
    # (1) maps: the slice logits (W_s (W_x (W_e u + b_e) + b_x + p) + b_s) / tau, and
    # W_f (W_e u + b_e) + b_f, each as one C_in -> M or C_in -> C map per object
    x_bias = w_x @ b_e + stack(s.lin_x.bias + s.placeholder for s in slices).unsqueeze(-1)    # [K, C, 1]
    logit_w = (w_slice @ (w_x @ w_e)) * inv_tau.unsqueeze(-1)                                  # [K, M, C_in]
    logit_b = (w_slice @ x_bias).squeeze(-1) + stack(s.lin_slice.bias for s in slices)         # [K, M]
    logit_b = logit_b * inv_tau
    feat_w = w_f @ w_e                                                                         # [K, C, C_in]
    feat_b = (w_f @ b_e).squeeze(-1) + stack(s.lin_fx.bias for s in slices)                    # [K, C]
    # (2) slice: every (object, scene) run padded to the longest, weights of padding rows zeroed
    u_runs, mask = pad_runs(u, [n for per_object in sizes for n in per_object])              # [K*B, L, C_in]
    L, C_in = u_runs.size(1), u.size(1)
    logits = torch.baddbmm(logit_b.unsqueeze(1), u_runs.view(K, B * L, C_in), logit_w.transpose(1, 2))  # [K, B*L, M]
    w = logits.softmax(dim=-1).view(K * B, L, M)                                               # [K*B, L, M]
    if mask is not None:
        w = w * mask
    den = w.sum(1).view(K, B * M, 1)                                                           # [K, B*M, 1]
    sums = (w.transpose(1, 2) @ u_runs).view(K, B * M, C_in)                                   # [K, B*M, C_in]
    # (3) tokens: the feature map on the M weighted sums
    num = torch.baddbmm(den * feat_b.unsqueeze(1), sums, feat_w.transpose(1, 2))              # [K, B*M, C]
    return (num / (den + TOKEN_EPS)).view(K, B, M, C)
