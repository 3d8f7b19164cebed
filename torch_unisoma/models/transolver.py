from __future__ import annotations

from typing import Mapping

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData

from ..data.scene import num_scenes
from ..data.schema import SceneSchema
from ..nn import FFN, SliceAttention
from ..nn.init import reset_linear, scaled_linear
from ..utils.checks import check_positive_ints
from .base import SchemaModel
from .implicit import implicit_node_channels, implicit_points
from .inputs import check_node_inputs

__all__ = ["Transolver", "TransolverBlock"]


class TransolverBlock(nn.Module):
    r"""One Transolver layer (`"Transolver: A Fast Transformer Solver for PDEs on General
    Geometries" <https://arxiv.org/abs/2402.02366>`_, Wu et al., ICML 2024): pre-norm,
    residual physics attention and a residual MLP,

    .. math::
        \mathbf{h} &\leftarrow \mathbf{h} + \mathrm{SliceAttention}(\mathrm{LN}_1(\mathbf{h}))

        \mathbf{h} &\leftarrow \mathbf{h} + \mathrm{MLP}(\mathrm{LN}_2(\mathbf{h}))

    with :class:`~torch_unisoma.nn.SliceAttention` (its own residual and norm off: the
    block holds them) as the physics attention over the points of each scene.

    Args:
        channels (int): width :math:`C`.
        num_slices (int): tokens per scene.
        heads (int): attention heads.
        mlp_ratio (int): MLP hidden width over :math:`C` (the slice decoder's too).

    Shapes:
        - **input:** ``h`` [N, C], ``index`` [N] the scene of every point (sorted), ``ptr``
          [S + 1] its CSR pointer
        - **output:** [N, C]
    """

    def __init__(self, channels: int, num_slices: int, heads: int, mlp_ratio: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(channels)
        self.attn = SliceAttention(channels, channels, hidden_channels=channels, num_slices=num_slices, heads=heads,
                                   mlp_ratio=mlp_ratio, residual=False, norm=None, attention_gain=1.0)
        self.norm2 = nn.LayerNorm(channels)
        self.mlp = FFN(channels, channels * mlp_ratio, channels)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.norm1.reset_parameters()
        self.attn.reset_parameters()
        self.norm2.reset_parameters()
        self.mlp.reset_parameters()

    def forward(self, h: Tensor, index: Tensor, ptr: Tensor) -> Tensor:
        h = h + self.attn(self.norm1(h), index, ptr=ptr)
        return h + self.mlp(self.norm2(h))


class Transolver(SchemaModel):
    r"""Transolver (`Wu et al., ICML 2024 <https://arxiv.org/abs/2402.02366>`_), the
    strongest of the Unisoma paper's baselines, on multi-solid scenes as the paper's
    baselines see them (implicitly): every point of every object in one set per scene,
    features zero-padded to one width with a one-hot of the object, an MLP encoder,
    ``num_layers`` :class:`TransolverBlock` s and a LayerNorm + linear head read at the
    deformable points. No edges: physics attention slices each scene's points by their
    features alone.

    The defaults are Transolver's settings for point clouds (8 layers, width 128, 8
    heads, MLP ratio 1) with Unisoma's 32 slices per set.

    Args:
        schema (SceneSchema): the solids, loads and contacts of the scenes.
        in_channels (dict[str, int]): input widths per node type.
        out_channels (int): output width per deformable point.
        hidden_channels (int, optional): width :math:`C`. (default: ``128``)
        num_layers (int, optional): blocks. (default: ``8``)
        num_slices (int, optional): tokens per scene. (default: ``32``)
        heads (int, optional): attention heads. (default: ``8``)
        mlp_ratio (int, optional): MLP hidden width over :math:`C`. (default: ``1``)

    Shapes:
        - **input:** ``data`` a ``HeteroData`` scene or batch
        - **output:** [N_d, out_channels], in the order of ``data['deformable']``
    """

    config_keys = ("out_channels", "hidden_channels", "num_layers", "num_slices", "heads", "mlp_ratio")

    def __init__(self, schema: SceneSchema, in_channels: Mapping[str, int], out_channels: int,
                 hidden_channels: int = 128, num_layers: int = 8, num_slices: int = 32, heads: int = 8,
                 mlp_ratio: int = 1) -> None:
        super().__init__()
        self._set_schema(schema, in_channels)
        check_positive_ints("Transolver", out_channels=out_channels, hidden_channels=hidden_channels,
                            num_layers=num_layers, num_slices=num_slices, heads=heads, mlp_ratio=mlp_ratio)
        self.out_channels = out_channels
        self.hidden_channels = hidden_channels
        self.num_layers = num_layers
        self.num_slices = num_slices
        self.heads = heads
        self.mlp_ratio = mlp_ratio
        C = hidden_channels
        self.encoder = FFN(implicit_node_channels(self.schema, self.in_channels), 2 * C, C)
        self.processor = nn.ModuleList([TransolverBlock(C, num_slices, heads, mlp_ratio) for _ in range(num_layers)])
        self.decoder = nn.Sequential(nn.LayerNorm(C), nn.Linear(C, out_channels))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # the encoder at the scale of its input (as SliceAttention's "scaled" init): at the
        # authors' std 0.02 its output is so small that the first LayerNorm divides by ~0
        # and multiplies every gradient through it
        for lin in (self.encoder.lin1, self.encoder.lin2):
            scaled_linear(lin)
        for block in self.processor:
            block.reset_parameters()
        # the head starts small (the authors' truncated normal, std 0.02), so that the first
        # relative-L2 losses of a solid that barely moves are not blown up by a full-scale output
        self.decoder[0].reset_parameters()
        reset_linear(self.decoder[1])

    def forward(self, data: HeteroData) -> Tensor:
        check_node_inputs(data, self.in_channels, "Transolver", need_pos=False, dtype=next(self.parameters()).dtype)
        x, scene = implicit_points(data, self.schema, self.in_channels, name="Transolver.forward")
        # the points by scene, once: every block's segment sums then take the sorted path,
        # and the CPU ptr gives them the sizes without a read per block
        order = torch.argsort(scene, stable=True)
        counts = torch.bincount(scene, minlength=num_scenes(data)).cpu()
        ptr = torch.cat([counts.new_zeros(1), counts.cumsum(0)])
        index = scene[order]
        h = self.encoder(x[order])
        for block in self.processor:
            h = block(h, index, ptr)
        rank = torch.empty_like(order).scatter_(0, order, torch.arange(order.numel(), device=order.device))
        return self.decoder(h.index_select(0, rank[:data["deformable"].x.size(0)]))
