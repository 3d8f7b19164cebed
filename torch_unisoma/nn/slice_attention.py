from __future__ import annotations

from typing import Optional

from torch import Tensor, nn

from ..utils.checks import check_dtypes, check_edges_within, check_positive_ints
from .attention import TokenAttention
from .decoder import SliceDecoder
from .fast import FastOption
from .init import reset_linear, scaled_linear
from .slice import EdgeAugmentedSlice

__all__ = ["SliceAttention"]

# the token attention's gain with the scaled init: over 16 seeds of PyG's GIN example at its
# learning rate, 1 left 4 seeds past 1.5x GINConv's loss and 0.1 one (benchmarks/RESULTS.md)
SCALED_ATTENTION_GAIN = 0.1

INITS = ("scaled", "authors")
NORMS = ("batch_norm", "layer_norm", None)


class SliceAttention(nn.Module):
    r"""Unisoma's slice attention as one layer, points in and points out, usable in
    place of a message-passing layer (`Unisoma <https://arxiv.org/abs/2506.06021>`_):
    every object instance (a graph of a PyG batch) is sliced into :math:`M` tokens,
    the tokens attend to each other, and they are mapped back to the points:

    .. math::
        \mathbf{h}_i &= \mathbf{W}_{in} \mathbf{x}_i + \mathbf{b}_{in}

        \mathbf{z}_s, w &= \mathrm{Slice}(\{\mathbf{h}_i\}_{i \in s}, \{\mathbf{l}_e\}_{e \in s})
        \quad (1)\ \text{slice}

        \mathbf{z}_s &\leftarrow \mathrm{A}(\mathbf{z}_s) \quad (2)\ \text{attend}

        \mathbf{y}_i &= \mathrm{Norm}\big(\mathbf{x}_i + \mathrm{Decoder}(\mathbf{z}_{s(i)}, w_i, \mathbf{h}_i)
        + \mathrm{Conv}(\mathbf{x}, \mathcal{E})_i\big)
        \quad (3)\ \text{deslice}

    with :class:`EdgeAugmentedSlice`, :class:`TokenAttention` and :class:`SliceDecoder`.
    Each instance attends only within itself, so a batch gives every graph what it
    gets alone.

    **Stacking.** As a conv's replacement it is built to stack, as PyG's own
    transformer layer (:class:`torch_geometric.nn.conv.GPSConv`) is: a residual
    :math:`\mathbf{x}_i +` where ``in_channels == out_channels`` (``residual=True``),
    then a normalisation of the output (``norm="batch_norm"``, or ``"layer_norm"``, or
    ``None``), and an initialisation that keeps the output's scale at the input's
    (``init="scaled"``: every linear map :math:`\mathcal{N}(0, 1/\text{fan-in})`,
    truncated at two standard deviations, zero bias, except the token attention's output
    map, zero, so that the attention starts as the identity on the tokens), with the
    attention's branch scaled by ``attention_gain`` (0.1 with the scaled init: at a conv's
    learning rate, attention that trains as fast as the rest holds the pipeline back). ``init="authors", norm=None,
    residual=False`` (gain 1) is the layer as :class:`~torch_unisoma.models.Unisoma` uses its
    stages (truncated normal, std 0.02): its output is about :math:`10^{-3}` of its
    input at initialisation, and five of them stacked do not train. With
    ``norm="batch_norm"`` the graphs of a batch share the norm's statistics in training
    (as in any PyG model with a BatchNorm); in ``eval()`` a batch gives every graph what
    it gets alone. What stacking measures is in ``benchmarks/RESULTS.md``.

    **A local branch.** A point sees the rest of its instance only through the tokens,
    which all its points share, so nothing of its own neighbourhood reaches it: a task
    that turns on local geometry (the shape labels of PyG's DGCNN example) does not
    train on slices alone. ``conv``, a message-passing layer of the user's choice from
    ``in_channels`` to ``out_channels`` (``EdgeConv``, ``GINConv``, ...), adds
    :math:`\mathrm{Conv}(\mathbf{x}, \mathcal{E})` on ``edge_index`` before the
    normalisation, as PyG's :class:`~torch_geometric.nn.conv.GPSConv` sums its local
    layer and its global attention. With the scaled init the slices' branch then starts
    at zero (the decoder's last map), so that the layer starts as its conv (exactly so
    with ``norm=None`` and no residual) and the slices add what they learn. ``None``
    (the default) is the Unisoma layer alone.

    Args:
        in_channels (int): input width.
        out_channels (int): output width.
        hidden_channels (int, optional): token width :math:`C`. (default: ``128``)
        num_slices (int, optional): tokens per instance :math:`M`. (default: ``32``)
        heads (int, optional): attention heads. (default: ``8``)
        mlp_ratio (int, optional): decoder FFN hidden width over :math:`C`. (default: ``4``)
        use_edges (bool, optional): slice with the edges too (paper Eq. 1). (default: ``False``)
        edge_channels (int, optional): width of ``edge_attr``. (default: ``1``)
        residual (bool, optional): add the input to the output where the widths are
            equal. (default: ``True``)
        norm (str, optional): the output's normalisation, ``"batch_norm"``,
            ``"layer_norm"`` or ``None``. (default: ``"batch_norm"``)
        init (str, optional): ``"scaled"`` or ``"authors"`` (see above). (default: ``"scaled"``)
        attention_gain (float, optional): the token attention's ``gain``
            (:class:`TokenAttention`); ``None``: 0.1 with ``init="scaled"``, 1 with
            ``init="authors"``. (default: ``None``)
        fast (bool or FastPath, optional): the exact rewrites of
            :mod:`torch_unisoma.nn.fast`. (default: ``True``)
        conv (torch.nn.Module, optional): a local branch, called as
            ``conv(x, edge_index)`` and giving [N, out_channels] (see above); its
            parameters are its own (``reset_parameters`` resets them, its init is kept).
            (default: ``None``)

    Shapes:
        - **input:** ``x`` [N, in_channels], ``index`` [N] (PyG's ``batch``; ``None``: one
          instance), with edges ``edge_index`` [2, E] and ``edge_attr`` [E, edge_channels];
          ``ptr`` [S + 1] or ``dim_size`` S optional (given either, nothing is read back
          from the device, and ``torch.compile(fullgraph=True)`` takes the layer);
          with ``conv``, ``edge_index`` is required
        - **output:** [N, out_channels]
    """

    def __init__(self, in_channels: int, out_channels: int, hidden_channels: int = 128, num_slices: int = 32,
                 heads: int = 8, mlp_ratio: int = 4, use_edges: bool = False, edge_channels: int = 1,
                 residual: bool = True, norm: Optional[str] = "batch_norm", init: str = "scaled",
                 attention_gain: Optional[float] = None, fast: FastOption = True,
                 conv: Optional[nn.Module] = None) -> None:
        super().__init__()
        check_positive_ints("SliceAttention", in_channels=in_channels, out_channels=out_channels,
                            hidden_channels=hidden_channels, num_slices=num_slices, heads=heads,
                            mlp_ratio=mlp_ratio)
        if norm not in NORMS:
            raise ValueError(f"SliceAttention: norm must be one of {NORMS}, got {norm!r}")
        if init not in INITS:
            raise ValueError(f"SliceAttention: init must be one of {INITS}, got {init!r}")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.residual = bool(residual) and in_channels == out_channels
        self.init = init
        self.norm_name = norm
        self.norm = {"batch_norm": nn.BatchNorm1d, "layer_norm": nn.LayerNorm}[norm](out_channels) if norm else None
        self.lin_in = nn.Linear(in_channels, hidden_channels)
        self.slice = EdgeAugmentedSlice(hidden_channels, num_slices, use_edges, edge_channels, fast=fast)
        if attention_gain is None:
            attention_gain = SCALED_ATTENTION_GAIN if init == "scaled" else 1.0
        self.attn = TokenAttention(hidden_channels, heads, gain=attention_gain)
        self.decoder = SliceDecoder(hidden_channels, out_channels, mlp_ratio, fast=fast)
        self.conv = conv
        self.reset_parameters()

    def reset_parameters(self) -> None:
        if self.norm is not None:
            self.norm.reset_parameters()
        reset_linear(self.lin_in)
        self.slice.reset_parameters()
        self.attn.reset_parameters()
        self.decoder.reset_parameters()
        if self.init == "scaled":
            for module in self._slice_modules():
                if isinstance(module, nn.Linear):
                    scaled_linear(module)
            # the token attention starts as the identity on the tokens (its residual alone):
            # trained at a conv's learning rate (1e-2), attention that starts at full strength
            # stalls the pipeline, as measured in benchmarks/RESULTS.md
            nn.init.zeros_(self.attn.lin_out.weight)
            if self.conv is not None:
                # beside a local branch, the slices' branch starts at zero: the layer starts as
                # its conv, and the slices add what they learn. Started at full scale, they
                # held PyG's DGCNN pipeline at 2.4x EdgeConv's loss (benchmarks/RESULTS.md)
                nn.init.zeros_(self.decoder.head.lin2.weight)
                nn.init.zeros_(self.decoder.head.lin2.bias)
        if self.conv is not None and hasattr(self.conv, "reset_parameters"):
            self.conv.reset_parameters()                # with its own init, not ours

    def _slice_modules(self):
        """The layer's own modules, the local branch's left to its own init."""
        for child in (self.norm, self.lin_in, self.slice, self.attn, self.decoder):
            if child is not None:
                yield from child.modules()

    def forward(self, x: Tensor, index: Optional[Tensor] = None, edge_index: Optional[Tensor] = None,
                edge_attr: Optional[Tensor] = None, ptr: Optional[Tensor] = None,
                dim_size: Optional[int] = None) -> Tensor:
        self._check(x, index)
        h = self.lin_in(x)                                                              # [N, C]
        # the edges go to the slice where it slices with them, else (with a local branch) to the branch alone
        slice_edges = None if self.conv is not None and not self.slice.use_edges else edge_index
        tokens, weights = self.slice(h, index, slice_edges, edge_attr, ptr=ptr, dim_size=dim_size)  # [S, M, C], [N, M]
        tokens = self.attn(tokens)                                                      # [S, M, C]
        out = self.decoder(tokens, weights, h, index, ptr=ptr)                          # [N, out_channels]
        if self.conv is not None:
            out = out + self._local(x, edge_index, index, host_reads=ptr is None and dim_size is None)  # [N, out]
        out = x + out if self.residual else out
        return out if self.norm is None else self.norm(out)

    def _check(self, x: Tensor, index: Optional[Tensor]) -> None:
        name = self.__class__.__name__
        if x.dim() != 2 or x.size(1) != self.in_channels:
            raise ValueError(f"{name}: expected x of shape [N, {self.in_channels}], got {list(x.shape)}")
        if index is not None and index.dim() == 2 and index.size(0) == 2:
            # a conv's call, conv(x, edge_index), put the edges where the batch goes
            raise ValueError(f"{name}: index has the shape of an edge_index {list(index.shape)}; the layer "
                             "takes (x, index, edge_index), with index the instance of every point (PyG's "
                             "batch): pass the edges by name, edge_index=...")
        check_dtypes(name, self.lin_in.weight.dtype, x=x)

    def _local(self, x: Tensor, edge_index: Optional[Tensor], index: Optional[Tensor], host_reads: bool) -> Tensor:
        name = self.__class__.__name__
        if edge_index is None:
            raise ValueError(f"{name}: the local branch conv={self.conv.__class__.__name__} needs edge_index [2, E]")
        if host_reads and not self.slice.use_edges:    # else the slice has checked them
            check_edges_within(name, edge_index, index, x.size(0))
        out = self.conv(x, edge_index)
        if out.shape != (x.size(0), self.out_channels):
            raise ValueError(f"{name}: the local branch conv={self.conv.__class__.__name__} must give "
                             f"[N, {self.out_channels}] = [{x.size(0)}, {self.out_channels}], got {list(out.shape)}")
        return out

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}({self.in_channels}, {self.out_channels}, "
                f"hidden_channels={self.slice.hidden_channels}, num_slices={self.slice.num_slices}, "
                f"heads={self.attn.heads}, use_edges={self.slice.use_edges}, residual={self.residual}, "
                f"norm={self.norm_name!r}, init={self.init!r}, attention_gain={self.attn.gain:g}"
                + (f", conv={self.conv}" if self.conv is not None else "") + ")")
