from __future__ import annotations

from typing import Mapping, Optional

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData

from ..data.schema import SceneSchema
from ..nn.interaction import EdgeInteraction, NormedMLP
from .implicit import ImplicitGraphModel

__all__ = ["MeshGraphNet"]


def edge_features(pos: Tensor, edge_index: Tensor, scale: Tensor) -> Tensor:
    """Relative displacement sender − receiver and its norm, divided by ``scale`` [E, 4]."""
    delta = (pos[edge_index[0]] - pos[edge_index[1]]) / scale
    return torch.cat([delta, delta.norm(dim=-1, keepdim=True)], dim=-1)


class MeshGraphNetBlock(nn.Module):
    r"""One processor block: mesh and world edges updated separately, then the
    nodes from the sums of both, each with a residual connection."""

    def __init__(self, hidden_channels: int, mlp_layers: int, world_edges: bool) -> None:
        super().__init__()
        self.mesh = EdgeInteraction(hidden_channels, mlp_layers)
        self.world = EdgeInteraction(hidden_channels, mlp_layers) if world_edges else None
        parts = 3 if world_edges else 2
        self.node = NormedMLP(parts * hidden_channels, hidden_channels, hidden_channels, mlp_layers)

    def reset_parameters(self) -> None:
        for module in (self.mesh, self.world, self.node):
            if module is not None:
                module.reset_parameters()

    def forward(self, x, mesh_index, mesh_attr, world_index, world_attr):
        mesh_sum, mesh_update = self.mesh(x, mesh_index, mesh_attr)
        parts = [x, mesh_sum]
        if self.world is not None:
            world_sum, world_update = self.world(x, world_index, world_attr)
            parts.append(world_sum)
            world_attr = world_attr + world_update
        return x + self.node(torch.cat(parts, dim=-1)), mesh_attr + mesh_update, world_attr


class MeshGraphNet(ImplicitGraphModel):
    r"""MeshGraphNets from `"Learning Mesh-Based Simulation with Graph Networks"
    <https://arxiv.org/abs/2010.03409>`_ (Pfaff et al., ICLR 2021), on a
    multi-solid scene modelled implicitly: all points of all objects in one graph
    (:func:`~torch_unisoma.models.implicit.build_implicit_graph`), with mesh edges
    within objects and world edges between solids rebuilt from the current
    positions.

    .. math::
        \mathbf{e}^{M\prime}_{ij} = \mathbf{e}^M_{ij} + f^M(\mathbf{e}^M_{ij}, \mathbf{x}_j, \mathbf{x}_i),\quad
        \mathbf{e}^{W\prime}_{ij} = \mathbf{e}^W_{ij} + f^W(\mathbf{e}^W_{ij}, \mathbf{x}_j, \mathbf{x}_i),\quad
        \mathbf{x}'_i = \mathbf{x}_i + f^V\big(\mathbf{x}_i, \textstyle\sum_j f^M, \sum_j f^W\big)

    Edge inputs are the relative displacement and its length divided by the
    buffer ``length_scale`` (1 by default; the trainer sets it from the training
    split's mesh edge lengths). Outputs are read at the deformable points.

    Parameter counts on the deforming-plate setting (``in_channels`` 3/3/6,
    ``out_channels=4``): 3,851,140 with world edges; 2,333,060 with
    ``world_edges=False``, the configuration behind the paper's 2.32 M.

    Args:
        schema (SceneSchema): the solids, loads and contacts of the scenes.
        in_channels (dict[str, int]): input widths per node type.
        out_channels (int): output width per deformable point.
        hidden_channels (int, optional): latent width. (default: ``128``)
        num_layers (int, optional): processor blocks. (default: ``15``)
        mlp_layers (int, optional): hidden layers per MLP. (default: ``2``)
        world_radius (float, optional): contact radius in the units of ``pos``;
            ``None`` uses ``world_radius_factor`` × each scene's mean mesh edge
            length. (default: ``None``)
        world_radius_factor (float, optional): see ``world_radius``. (default: ``2.0``)
        world_edges (bool, optional): model contact with world edges. (default: ``True``)
        k (int, optional): neighbours of the kNN mesh edges built for rigid and
            load points. (default: ``3``)
        max_world_neighbors (int, optional): world edges per receiving point at
            most. (default: ``64``)

    Shapes:
        - **input:** ``data`` a ``HeteroData`` scene or batch
        - **output:** [N_d, out_channels], in the order of ``data['deformable']``
    """

    extra_config = ("mlp_layers", "world_edges")

    def __init__(self, schema: SceneSchema, in_channels: Mapping[str, int], out_channels: int,
                 hidden_channels: int = 128, num_layers: int = 15, mlp_layers: int = 2,
                 world_radius: Optional[float] = None, world_radius_factor: float = 2.0,
                 world_edges: bool = True, k: int = 3, max_world_neighbors: int = 64) -> None:
        super().__init__()
        self._setup(schema, in_channels, out_channels, hidden_channels, num_layers, world_radius,
                    world_radius_factor, k, max_world_neighbors)
        self.mlp_layers = mlp_layers
        self.world_edges = world_edges
        H = hidden_channels
        self.register_buffer("length_scale", torch.ones(()))
        self.node_encoder = NormedMLP(self.node_channels, H, H, mlp_layers)
        self.mesh_encoder = NormedMLP(4, H, H, mlp_layers)
        self.world_encoder = NormedMLP(4, H, H, mlp_layers) if world_edges else None
        self.processor = nn.ModuleList([MeshGraphNetBlock(H, mlp_layers, world_edges) for _ in range(num_layers)])
        self.decoder = NormedMLP(H, H, out_channels, mlp_layers, norm=False)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for module in (self.node_encoder, self.mesh_encoder, self.world_encoder, self.decoder, *self.processor):
            if module is not None:
                module.reset_parameters()

    def encode(self, data: HeteroData):
        graph = self.graph(data, self.world_edges)
        x = self.node_encoder(graph.x)
        mesh_attr = self.mesh_encoder(edge_features(graph.pos, graph.mesh_index, self.length_scale))
        world_attr = None
        if self.world_encoder is not None:
            world_attr = self.world_encoder(edge_features(graph.pos, graph.world_index, self.length_scale))
        return graph, x, mesh_attr, world_attr

    def process(self, graph, x, mesh_attr, world_attr) -> Tensor:
        for block in self.processor:
            x, mesh_attr, world_attr = block(x, graph.mesh_index, mesh_attr, graph.world_index, world_attr)
        return x

    def forward(self, data: HeteroData) -> Tensor:
        graph, x, mesh_attr, world_attr = self.encode(data)
        x = self.process(graph, x, mesh_attr, world_attr)
        return self.decoder(x[:graph.num_deformable])
