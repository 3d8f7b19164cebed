from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor, nn

from ..utils.checks import check_positive_ints
from . import fast as fast_path
from .init import reset_linear, reset_placeholder
from .precision import in_float32
from .segment import Segments

__all__ = ["EdgeAugmentedSlice"]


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
        fast (bool or FastPath, optional): compute by the exact rewrites of
            :mod:`torch_unisoma.nn.fast` (no :math:`N \times C` feature tensor);
            ``False`` computes the equations above as written. (default: ``True``)

    Shapes:
        - **input:** ``x`` [N, C]; ``index`` [N] the instance of every point (``ptr``
          [S + 1] of a sorted index and ``dim_size`` S optional); with edges
          ``edge_index`` [2, E] in the numbering of ``x``, ``edge_attr`` [E, F]
        - **output:** tokens [S, M, C], slice weights [N, M]
    """

    def __init__(self, hidden_channels: int, num_slices: int, use_edges: bool = False,
                 edge_channels: int = 1, fast: fast_path.FastOption = True) -> None:
        super().__init__()
        check_positive_ints("EdgeAugmentedSlice", hidden_channels=hidden_channels, num_slices=num_slices,
                            edge_channels=edge_channels)
        self.hidden_channels = hidden_channels
        self.num_slices = num_slices
        self.use_edges = use_edges
        self.edge_channels = edge_channels
        self.fast = fast_path.resolve(fast)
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
            gamma = self.edge_weight(points, edges, x)                               # [S, 1, 1]
            num = num + gamma * edge_num
            den = den + gamma * edge_den
        # (3) tokens
        return self.tokens(num, den), w

    def slice_weights(self, x: Tensor) -> Tensor:
        r"""The point weights :math:`w` [N, M] of ``x`` [N, C]."""
        if self.fast is not None:
            return fast_path.slice_weights(self, x)
        tau = self.temperature.clamp(fast_path.TEMPERATURE_MIN, fast_path.TEMPERATURE_MAX)   # [M]
        return (self.lin_slice(self.lin_x(x) + self.placeholder) / tau).softmax(dim=-1)  # [N, M]

    def point_sums(self, x: Tensor, points: Segments) -> tuple[Tensor, Tensor, Tensor]:
        r"""Step (1): per instance :math:`\sum_i w_{im} \mathbf{W}_f \mathbf{x}_i` [S, M, C] and
        :math:`\sum_i w_{im}` [S, M, 1], and the weights :math:`w` [N, M]. Sums over disjoint
        sets of points add up, which lets the low-memory mode take the points in blocks."""
        w = self.slice_weights(x)                                                     # [N, M]
        if self.fast is not None:
            return (*fast_path.point_sums(self, w, x, points), w)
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
        if self.fast is not None:
            return fast_path.edge_sums(self, w_pair, edge_attr, edges)
        tau_e = self.temperature_edge.clamp(fast_path.TEMPERATURE_MIN, fast_path.TEMPERATURE_MAX)  # [M]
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
        return num / (den + fast_path.TOKEN_EPS)

    @staticmethod
    def edge_weight(points: Segments, edges: Segments, x: Tensor) -> Tensor:
        r""":math:`\gamma_s = N_s / |E_s|` per instance (0 where it has no edges): [S, 1, 1]."""
        n_points = torch.tensor(points.sizes, dtype=x.dtype, device=x.device)
        n_edges = torch.tensor(edges.sizes, dtype=x.dtype, device=x.device)
        gamma = torch.where(n_edges > 0, n_points / n_edges.clamp(min=1), torch.zeros_like(n_points))
        return gamma[:, None, None]

    def segments(self, x: Tensor, index: Optional[Tensor], edge_index: Optional[Tensor],
                 edge_attr: Optional[Tensor], ptr: Optional[Tensor] = None,
                 dim_size: Optional[int] = None) -> tuple[Segments, Optional[Segments]]:
        """Checks the inputs; the segments of the points and, with edges, of the edges."""
        name = self.__class__.__name__
        if x.dim() != 2 or x.size(1) != self.hidden_channels:
            raise ValueError(f"{name}: expected x of shape [N, {self.hidden_channels}], got {list(x.shape)}")
        if index is not None and index.shape != (x.size(0),):
            raise ValueError(f"{name}: expected index of shape [{x.size(0)}] (one instance id per point), "
                             f"got {list(index.shape)}")
        points = Segments.of(index, ptr, dim_size, name=f"{name}: index", num_rows=x.size(0))
        if not self.use_edges:
            if edge_index is not None:
                raise ValueError(f"{name}: built with use_edges=False, so it takes no edges")
            return points, None
        if edge_index is None or edge_attr is None:
            raise ValueError(f"{name}: built with use_edges=True, so edge_index [2, E] and "
                             f"edge_attr [E, {self.edge_channels}] are required")
        if edge_index.dim() != 2 or edge_index.size(0) != 2:
            raise ValueError(f"{name}: expected edge_index of shape [2, E], got {list(edge_index.shape)}")
        if edge_attr.shape != (edge_index.size(1), self.edge_channels):
            raise ValueError(f"{name}: expected edge_attr of shape [{edge_index.size(1)}, {self.edge_channels}], "
                             f"got {list(edge_attr.shape)}")
        # an edge belongs to the instance of its target point (edges never join instances)
        edges = Segments.of(None if index is None else index[edge_index[1]], dim_size=points.num_segments,
                            name=f"{name}: edge_index", num_rows=edge_index.size(1))
        return points, edges

    def __repr__(self) -> str:
        edges = f", use_edges=True, edge_channels={self.edge_channels}" if self.use_edges else ""
        return (f"{self.__class__.__name__}({self.hidden_channels}, num_slices={self.num_slices}"
                f"{edges}, fast={self.fast is not None})")
