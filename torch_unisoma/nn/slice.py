from __future__ import annotations

from typing import Optional, Sequence

import torch
from torch import Tensor, nn

from ..utils.checks import check_dtypes, check_edges_within, check_positive_ints
from . import fast as fast_path
from .init import reset_linear, reset_placeholder
from .precision import autocast_off, float32, in_float32
from .segment import Segments, pad_segments

__all__ = ["EdgeAugmentedSlice", "TEMPERATURE_MIN", "TEMPERATURE_MAX", "TOKEN_EPS"]

TEMPERATURE_MIN, TEMPERATURE_MAX = 0.01, 5.0     # the clamp of the slice temperatures
TOKEN_EPS = 1e-5                                 # in a token's weighted mean: no division by zero


def inverse_temperature(temperature: Tensor) -> Tensor:
    return temperature.clamp(TEMPERATURE_MIN, TEMPERATURE_MAX).reciprocal()


def map_sums(sums: Tensor, den: Tensor, weight: Tensor, bias: Tensor) -> Tensor:
    """(Σ_i w_im v_i) Wᵀ + (Σ_i w_im) b = Σ_i w_im (W v_i + b): a linear map applied to the
    M weighted sums instead of the N points. One map (``weight`` [C, C_in], ``bias`` [C])
    on ``sums`` [S, M, C_in], ``den`` [S, M, 1]; or one per stacked object (``weight``
    [K, C, C_in], ``bias`` [K, C]) on ``sums`` [K, R, C_in], ``den`` [K, R, 1]."""
    if weight.dim() == 2:
        return sums @ weight.t() + den * bias                                            # [S, M, C]
    return torch.baddbmm(den * bias.unsqueeze(1), sums, weight.transpose(1, 2))          # [K, R, C]


def fold_linear(weight: Tensor, bias: Tensor, w_in: Tensor, b_in: Tensor) -> tuple[Tensor, Tensor]:
    """``W (W_in u + b_in) + b`` as one map of ``u``: weight [..., C, C_in], bias [..., C]
    (leading dims broadcast: one map per stacked object)."""
    shift = weight @ b_in if b_in.dim() == 1 else (weight @ b_in.unsqueeze(-1)).squeeze(-1)        # [..., C]
    return weight @ w_in, shift + bias


def weighted_sums(w: Tensor, v: Tensor, points: Segments, weight: Tensor, bias: Tensor) -> tuple[Tensor, Tensor]:
    """Per segment Σ_i w_im (W v_i + b) and Σ_i w_im (:func:`map_sums` of the segment
    sums): [S, M, C] and [S, M, 1]."""
    den = points.sum(w).unsqueeze(-1)                                                    # [S, M, 1]
    return map_sums(points.outer(w, v), den, weight, bias), den


def fold_slice_map(w_slice: Tensor, b_slice: Tensor, w_x: Tensor, b_x: Tensor, placeholder: Tensor,
                   temperature: Tensor) -> tuple[Tensor, Tensor]:
    r"""The slice logits :math:`(\mathbf{W}_s(\mathbf{W}_x \mathbf{x} + \mathbf{b}_x + \mathbf{p})
    + \mathbf{b}_s) / \tau` as one :math:`C \to M` map: weight [..., M, C], bias [..., M].
    The parameters may carry a leading dim (one map per stacked object)."""
    inv_tau = inverse_temperature(temperature)                                                    # [..., M]
    weight, bias = fold_linear(w_slice, b_slice, w_x, b_x + placeholder)                          # [..., M, C]
    return weight * inv_tau.unsqueeze(-1), bias * inv_tau


class EdgeAugmentedSlice(nn.Module):
    r"""Slices the points of each object instance into :math:`M` physics-aware tokens,
    from `"Unisoma: A Unified Transformer-based Solver for Multi-Solid Systems"
    <https://arxiv.org/abs/2506.06021>`_ (Eq. 1), after Transolver's slicing.

    Each point spreads over the slices by a softmax; with mesh edges, each edge
    does too, from the slice weights of its two ends. For the points :math:`i` and
    edges :math:`e = (p, q)` of instance :math:`s`:

    .. math::
        w_{i} &= \mathrm{softmax}\big(\mathbf{W}_s(\mathbf{W}_x \mathbf{x}_i + \mathbf{p}) / \tau\big)

        w^e_{e} &= \mathrm{softmax}\big(\mathbf{W}_{es}\,(w_p + w_q) / \tau_e\big)

        \mathbf{z}_{s,m} &= \frac{\sum_i w_{im}\,\mathbf{W}_f \mathbf{x}_i
            + \gamma_s \sum_e w^e_{em}\,(\mathbf{W}_e \mathbf{l}_e + \mathbf{p}_e)}
            {\sum_i w_{im} + \gamma_s \sum_e w^e_{em} + 10^{-5}},
            \qquad \gamma_s = N_s / |E_s|

    with temperatures clamped to :math:`[0.01, 5]`. Instances are sliced separately
    (each its own :math:`\gamma_s`), without padding. Under autocast it computes in
    float32 (:mod:`torch_unisoma.nn.precision`).

    Args:
        hidden_channels (int): point and token width :math:`C`.
        num_slices (int): number of slices :math:`M`.
        use_edges (bool, optional): build the edge branch. Without it the module has
            no edge parameters and takes no edges. (default: ``False``)
        edge_channels (int, optional): width of ``edge_attr`` (the paper: 1, the edge
            length). (default: ``1``)
        fold_maps (bool, optional): compute by the exact rewrites that form no
            :math:`N \times C` feature tensor: the chain
            :math:`\mathbf{W}_s(\mathbf{W}_x \mathbf{x} + \mathbf{b}_x + \mathbf{p}) / \tau`
            folded into one :math:`C \to M` map (:meth:`folded_slice_map`),
            :math:`\mathbf{W}_f` on the :math:`M` weighted sums instead of the :math:`N`
            points, the edge input summed before it is widened, and a linear encoder folded
            into the map as well (:meth:`linear_slice`). ``False`` computes the equations
            above as written; the tests hold the two equal, forward and backward.
            (default: ``True``, or as ``fast`` says)
        stack_objects_from (int, optional): in :meth:`slice_objects`, from this many
            objects of a kind (with linear encoders: rigids, loads), all of them are sliced
            in one pass of batched products (:meth:`stacked_linear_slices`); ``False``:
            never. (default: ``3``, or as ``fast`` says)
        fast (bool or FastPath, optional): the shorthand that sets the two options above
            (:mod:`torch_unisoma.nn.fast`): ``True`` both on with the default thresholds,
            a :class:`~torch_unisoma.nn.FastPath` with its thresholds, ``False`` both off.
            (default: ``True``)

    Shapes:
        - **input:** ``x`` [N, C]; ``index`` [N] the instance of every point (``ptr``
          [S + 1] of a sorted index and ``dim_size`` S optional); with edges
          ``edge_index`` [2, E] in the numbering of ``x``, ``edge_attr`` [E, F]
        - **output:** tokens [S, M, C], slice weights [N, M]
    """

    def __init__(self, hidden_channels: int, num_slices: int, use_edges: bool = False,
                 edge_channels: int = 1, fast: fast_path.FastOption = True, fold_maps: Optional[bool] = None,
                 stack_objects_from: Optional[int] = None) -> None:
        super().__init__()
        check_positive_ints("EdgeAugmentedSlice", hidden_channels=hidden_channels, num_slices=num_slices,
                            edge_channels=edge_channels)
        self.hidden_channels = hidden_channels
        self.num_slices = num_slices
        self.use_edges = use_edges
        self.edge_channels = edge_channels
        self.fast = fast
        if fold_maps is not None:
            self.fold_maps = bool(fold_maps)
        if stack_objects_from is not None:
            self.stack_objects_from = stack_objects_from
        self.lin_x = nn.Linear(hidden_channels, hidden_channels)
        self.lin_fx = nn.Linear(hidden_channels, hidden_channels)
        self.lin_slice = nn.Linear(hidden_channels, num_slices)
        self.temperature = nn.Parameter(torch.empty(num_slices))
        self.placeholder = nn.Parameter(torch.empty(hidden_channels))
        if use_edges:
            self.lin_edge = nn.Linear(edge_channels, hidden_channels)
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

    @property
    def fast(self) -> Optional[fast_path.FastPath]:
        r"""The thresholds of the rewrites, or ``None`` for the readable form. Setting it sets
        ``fold_maps`` and ``stack_objects_from`` from the shorthand again."""
        return self._fast if self.fold_maps else None

    @fast.setter
    def fast(self, value: fast_path.FastOption) -> None:
        self._fast = fast_path.resolve(value)
        self.fold_maps = self._fast is not None
        self.stack_objects_from = self._fast.stack_min_objects if self._fast is not None else False

    @in_float32
    def forward(self, x: Tensor, index: Optional[Tensor] = None, edge_index: Optional[Tensor] = None,
                edge_attr: Optional[Tensor] = None, ptr: Optional[Tensor] = None,
                dim_size: Optional[int] = None) -> tuple[Tensor, Tensor]:
        points, edges = self.segments(x, index, edge_index, edge_attr, ptr, dim_size)
        # (1) point slices
        num, den, w = self.point_sums(x, points)                                      # [S, M, C], [S, M, 1]
        if self.use_edges:
            # (2) edge slices, from the weights of both ends
            w_pair = self.pair_weights(w, edge_index)                                # [E, M]
            edge_num, edge_den = self.edge_sums(w_pair, edge_attr, edges)             # [S, M, C], [S, M, 1]
            num, den = self.add_edge_sums(num, den, edge_num, edge_den, points, edges)
        # (3) tokens
        return self.tokens(num, den), w

    @classmethod
    def add_edge_sums(cls, num: Tensor, den: Tensor, edge_num: Tensor, edge_den: Tensor, points: Segments,
                      edges: Segments) -> tuple[Tensor, Tensor]:
        r"""Step (2)'s end: the point sums plus :math:`\gamma_s` times the edge sums, per instance."""
        gamma = cls.edge_weight(points, edges, num)                                   # [S, 1, 1]
        return num + gamma * edge_num, den + gamma * edge_den

    def slice_weights(self, x: Tensor) -> Tensor:
        r"""The point weights :math:`w` [N, M] of ``x`` [N, C]."""
        if self.fold_maps:                            # one folded C -> M map
            weight, bias = self.folded_slice_map()
            return torch.addmm(bias, x, weight.t()).softmax(dim=-1)
        tau = self.temperature.clamp(TEMPERATURE_MIN, TEMPERATURE_MAX)                     # [M]
        return (self.lin_slice(self.lin_x(x) + self.placeholder) / tau).softmax(dim=-1)  # [N, M]

    def folded_slice_map(self) -> tuple[Tensor, Tensor]:
        r""":math:`(\mathbf{W}_s(\mathbf{W}_x \mathbf{x} + \mathbf{b}_x + \mathbf{p}) + \mathbf{b}_s) / \tau`
        as one :math:`C \to M` map: weight [M, C], bias [M] (the fast form)."""
        return fold_slice_map(self.lin_slice.weight, self.lin_slice.bias, self.lin_x.weight, self.lin_x.bias,
                              self.placeholder, self.temperature)                               # [M, C], [M]

    def point_sums(self, x: Tensor, points: Segments) -> tuple[Tensor, Tensor, Tensor]:
        r"""Step (1): per instance :math:`\sum_i w_{im} \mathbf{W}_f \mathbf{x}_i` [S, M, C] and
        :math:`\sum_i w_{im}` [S, M, 1], and the weights :math:`w` [N, M]. Sums over disjoint
        sets of points add up, which lets the low-memory mode take the points in blocks."""
        w = self.slice_weights(x)                                                     # [N, M]
        if self.fold_maps:
            # Σ_i w_im x_i first, then W_f on the M sums; both factors are saved for
            # backward by the layers that made them, so this stores nothing new
            return (*weighted_sums(w, x, points, self.lin_fx.weight, self.lin_fx.bias), w)
        return points.outer(w, self.lin_fx(x)), points.sum(w).unsqueeze(-1), w      # [S, M, C], [S, M, 1]

    @staticmethod
    def pair_weights(w: Tensor, edge_index: Tensor) -> Tensor:
        r""":math:`w_p + w_q` [E, M] for every edge :math:`(p, q)`, what :meth:`edge_sums` takes."""
        # index_select rather than w[idx]: its backward is a fast index_add_
        return w.index_select(0, edge_index[0]) + w.index_select(0, edge_index[1])

    def edge_sums(self, w_pair: Tensor, edge_attr: Tensor, edges: Segments) -> tuple[Tensor, Tensor]:
        r"""Step (2): per instance :math:`\sum_e w^e_{em} (\mathbf{W}_e \mathbf{l}_e + \mathbf{p}_e)`
        [S, M, C] and :math:`\sum_e w^e_{em}` [S, M, 1], from ``w_pair`` [E, M], the sum
        :math:`w_p + w_q` of the point weights of both ends of every edge."""
        if self.fold_maps:
            # 1/tau_e folded into W_es, and the width-F edge input summed before W_e widens it:
            # Σ_e w_em (W_e l_e + b_e + p_e) = (Σ_e w_em l_e) W_eᵀ + (Σ_e w_em)(b_e + p_e)
            scaled = (self.lin_edge_slice.weight * inverse_temperature(self.temperature_edge)).t()
            w_edge = torch.addmm(self.lin_edge_slice.bias, w_pair, scaled).softmax(-1)            # [E, M]
            return weighted_sums(w_edge, edge_attr, edges, self.lin_edge.weight,
                                 self.lin_edge.bias + self.placeholder_edge)
        tau_e = self.temperature_edge.clamp(TEMPERATURE_MIN, TEMPERATURE_MAX)                 # [M]
        w_edge = self.lin_edge_slice(w_pair / tau_e).softmax(dim=-1)                           # [E, M]
        f_edge = self.lin_edge(edge_attr) + self.placeholder_edge                               # [E, C]
        return edges.outer(w_edge, f_edge), edges.sum(w_edge).unsqueeze(-1)

    def edge_parameters(self) -> list[nn.Parameter]:
        """The parameters :meth:`edge_sums` reads."""
        return [self.lin_edge_slice.weight, self.lin_edge_slice.bias, self.temperature_edge,
                self.lin_edge.weight, self.lin_edge.bias, self.placeholder_edge]

    @staticmethod
    def tokens(num: Tensor, den: Tensor) -> Tensor:
        """Step (3): the weighted means [S, M, C]."""
        return num / (den + TOKEN_EPS)

    @staticmethod
    def edge_weight(points: Segments, edges: Segments, x: Tensor) -> Tensor:
        r""":math:`\gamma_s = N_s / |E_s|` per instance (0 where it has no edges): [S, 1, 1]."""
        n_points = points.counts(x.device).to(x.dtype)
        n_edges = edges.counts(x.device).to(x.dtype)
        gamma = torch.where(n_edges > 0, n_points / n_edges.clamp(min=1), torch.zeros_like(n_points))
        return gamma[:, None, None]

    def segments(self, x: Tensor, index: Optional[Tensor], edge_index: Optional[Tensor],
                 edge_attr: Optional[Tensor], ptr: Optional[Tensor] = None,
                 dim_size: Optional[int] = None) -> tuple[Segments, Optional[Segments]]:
        """Checks the inputs; the segments of the points and, with edges, of the edges.
        Given ``ptr`` or ``dim_size``, nothing is read from the device (see
        :mod:`torch_unisoma.nn.segment`); without them, one host read checks the index and
        another that every edge stays within one instance."""
        name = self.__class__.__name__
        if x.dim() != 2 or x.size(1) != self.hidden_channels:
            raise ValueError(f"{name}: expected x of shape [N, {self.hidden_channels}], got {list(x.shape)}")
        if index is not None and index.shape != (x.size(0),):
            raise ValueError(f"{name}: expected index of shape [{x.size(0)}] (one instance id per point), "
                             f"got {list(index.shape)}")
        check_dtypes(name, self.lin_x.weight.dtype, x=x, edge_attr=edge_attr)
        points = Segments.of(index, ptr, dim_size, name=f"{name}: index", num_rows=x.size(0))
        if not self.use_edges:
            if edge_index is not None:
                raise ValueError(f"{name}: built with use_edges=False, so it takes no edges")
            return points, None
        if edge_index is None or edge_attr is None:
            raise ValueError(f"{name}: built with use_edges=True, so edge_index [2, E] and "
                             f"edge_attr [E, {self.edge_channels}] are required")
        if edge_index.dim() != 2 or edge_index.size(0) != 2 or edge_index.dtype.is_floating_point:
            raise ValueError(f"{name}: expected edge_index of shape [2, E] holding point ids (torch.long), "
                             f"got {list(edge_index.shape)} of {edge_index.dtype}")
        if edge_attr.shape != (edge_index.size(1), self.edge_channels):
            raise ValueError(f"{name}: expected edge_attr of shape [{edge_index.size(1)}, {self.edge_channels}], "
                             f"got {list(edge_attr.shape)}")
        if ptr is None and dim_size is None:
            check_edges_within(name, edge_index, index, x.size(0))
        # an edge belongs to the instance of its target point (edges never join instances)
        edges = Segments.of(None if index is None else index[edge_index[1]], dim_size=points.num_segments,
                            name=f"{name}: edge_index", num_rows=edge_index.size(1))
        return points, edges

    # -- objects with linear encoders (rigids and loads) ------------------------------------
    @classmethod
    def slice_objects(cls, slices: Sequence["EdgeAugmentedSlice"], encoders: Sequence[nn.Linear],
                      inputs: Sequence[Tensor], index: Sequence[Tensor], ptr: Sequence[Tensor]) -> list[Tensor]:
        r"""Tokens [S, M, C] of ``slices[k](encoders[k](inputs[k]), index[k], ptr=ptr[k])``
        for K objects of one kind whose encoders are linear (rigids and loads), in the
        form the slices' options choose: as written without ``fold_maps``; with it each
        encoder folded into its slice map (:meth:`linear_slice`), and from
        ``stack_objects_from`` objects all K in one pass (:meth:`stacked_linear_slices`)."""
        first = slices[0]
        if not first.fold_maps:
            return [s(e(u), i, ptr=p)[0] for s, e, u, i, p in zip(slices, encoders, inputs, index, ptr)]
        segments = [Segments.of(i, p) for i, p in zip(index, ptr)]
        with autocast_off(inputs[0].device.type):       # the slice computes in float32, as its forward does
            us = [float32(u) for u in inputs]
            if first.stack_objects_from and len(slices) >= first.stack_objects_from:
                return list(cls.stacked_linear_slices(slices, encoders, us, segments).unbind(0))
            return [s.linear_slice(e, u, seg) for s, e, u, seg in zip(slices, encoders, us, segments)]

    def linear_slice(self, encoder: nn.Linear, u: Tensor, points: Segments) -> Tensor:
        """Tokens [S, M, C] of ``self(encoder(u))``, the linear encoder folded into the slice map."""
        weight, bias = fold_linear(*self.folded_slice_map(), encoder.weight, encoder.bias)            # [M, C_in]
        w = torch.addmm(bias, u, weight.t()).softmax(dim=-1)                                          # [N, M]
        # W_f (W_e u + b_e) + b_f as one C_in -> C map, on the M weighted sums
        num, den = weighted_sums(w, u, points, *fold_linear(self.lin_fx.weight, self.lin_fx.bias,
                                                             encoder.weight, encoder.bias))          # [S, M, C]
        return self.tokens(num, den)

    @staticmethod
    def stacked_linear_slices(slices: Sequence["EdgeAugmentedSlice"], encoders: Sequence[nn.Linear],
                              inputs: Sequence[Tensor], points: Sequence[Segments]) -> Tensor:
        r"""Tokens [K, S, M, C] of ``slices[k](encoders[k](u_k))`` for K objects of one kind
        (the same S instances each), in one pass: :meth:`linear_slice`'s folded maps for all
        K objects at once, from their stacked weights, and all K objects sharing each
        batched product (every (object, instance) segment zero-padded to the longest). The
        weights stay in their own modules (stacked at run time), so the ``state_dict``
        keeps the authors' layout and autograd routes each gradient back."""
        stack = fast_path.stack
        K, S = len(slices), points[0].num_segments
        M, C = slices[0].num_slices, slices[0].hidden_channels
        u = torch.cat([p.sort(x) for p, x in zip(points, inputs)])
        w_e = stack(e.weight for e in encoders)                                                    # [K, C, C_in]
        b_e = stack(e.bias for e in encoders)                                                      # [K, C]
        # (1) maps: the folded slice logits and W_f (W_e u + b_e) + b_f, one C_in -> M and
        # one C_in -> C map per object, as linear_slice folds them
        slice_map = fold_slice_map(stack(s.lin_slice.weight for s in slices), stack(s.lin_slice.bias for s in slices),
                                   stack(s.lin_x.weight for s in slices), stack(s.lin_x.bias for s in slices),
                                   stack(s.placeholder for s in slices), stack(s.temperature for s in slices))
        logit_w, logit_b = fold_linear(*slice_map, w_e, b_e)                                      # [K, M, C_in], [K, M]
        feat_w, feat_b = fold_linear(stack(s.lin_fx.weight for s in slices), stack(s.lin_fx.bias for s in slices),
                                     w_e, b_e)                                                     # [K, C, C_in], [K, C]
        # (2) slice: every (object, instance) segment padded to the longest, padding weights zeroed
        u_runs, mask = pad_segments(u, [n for p in points for n in p.sizes])                      # [K*S, L, C_in]
        L, C_in = u_runs.size(1), u.size(1)
        logits = torch.baddbmm(logit_b.unsqueeze(1), u_runs.view(K, S * L, C_in), logit_w.transpose(1, 2))
        w = logits.softmax(dim=-1).view(K * S, L, M)                                               # [K*S, L, M]
        if mask is not None:
            w = w * mask
        den = w.sum(1).view(K, S * M, 1)                                                           # [K, S*M, 1]
        sums = (w.transpose(1, 2) @ u_runs).view(K, S * M, C_in)                                   # [K, S*M, C_in]
        # (3) tokens: the feature map on the M weighted sums
        return EdgeAugmentedSlice.tokens(map_sums(sums, den, feat_w, feat_b), den).view(K, S, M, C)

    def __repr__(self) -> str:
        edges = f", use_edges=True, edge_channels={self.edge_channels}" if self.use_edges else ""
        stacking = self._fast.stack_min_objects if self._fast is not None and self.fold_maps else False
        named = f", stack_objects_from={self.stack_objects_from}" if self.stack_objects_from != stacking else ""
        return (f"{self.__class__.__name__}({self.hidden_channels}, num_slices={self.num_slices}"
                f"{edges}, fast={self.fast is not None}{named})")
