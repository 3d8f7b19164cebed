from __future__ import annotations

from typing import Mapping, Optional

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData

from ..data.schema import SceneSchema
from ..nn.interaction import EdgeInteraction, NormedMLP
from .implicit import ImplicitGraphModel
from .memory import check_graph_fits

__all__ = ["MeshGraphNet"]


def edge_features(pos: Tensor, edge_index: Tensor, scale: Tensor) -> Tensor:
    """Relative displacement sender − receiver and its norm, divided by ``scale`` [E, 4]."""
    delta = (pos[edge_index[0]] - pos[edge_index[1]]) / scale
    return torch.cat([delta, delta.norm(dim=-1, keepdim=True)], dim=-1)


WORLD_EDGE_MODES = ("shared", "separate", "none")


def world_edge_mode(world_edges) -> str:
    r"""``True`` / ``False`` (checkpoints before the modes) are ``'separate'`` / ``'none'``."""
    if world_edges is True:
        return "separate"
    if world_edges is False:
        return "none"
    if world_edges not in WORLD_EDGE_MODES:
        raise ValueError(f"MeshGraphNet: world_edges must be one of {WORLD_EDGE_MODES}, got {world_edges!r}")
    return world_edges


class MeshGraphNetBlock(nn.Module):
    r"""One processor block: mesh and world edges updated separately, then the
    nodes from the sums of both, each with a residual connection."""

    def __init__(self, hidden_channels: int, mlp_layers: int, world_edges: bool) -> None:
        # world_edges: a separate world edge set (DeepMind's two-set variant)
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

    World edges come in one of three ways (``world_edges``): ``'shared'`` (the
    default) puts them into the mesh edge set, marked by a fifth edge feature
    (1 for a world edge), so one set of edge MLPs sees mesh and contact alike;
    ``'separate'`` is DeepMind's two-set variant above, with its own encoder and
    edge MLPs in every block; ``'none'`` leaves contact out.

    Parameter counts on the deforming-plate setting (``in_channels`` 3/3/6,
    ``out_channels=4``): 2,333,188 ``'shared'``, the paper's size (2.32 M; the
    paper matched its baselines' sizes to Unisoma's); 3,851,140 ``'separate'``;
    2,333,060 ``'none'``.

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
        world_edges (str, optional): ``'shared'``, ``'separate'`` or ``'none'``
            (``True`` / ``False`` read as ``'separate'`` / ``'none'``). (default: ``'shared'``)
        k (int, optional): neighbours of the kNN mesh edges built for rigid and
            load points. (default: ``3``)
        max_world_neighbors (int, optional): the neighbour cap of the world-edge
            search; where a point reaches it the search is widened (with a
            warning), so no edge within the radius is dropped. (default: ``64``)

    Shapes:
        - **input:** ``data`` a ``HeteroData`` scene or batch
        - **output:** [N_d, out_channels], in the order of ``data['deformable']``
    """

    extra_config = ("mlp_layers", "world_edges")

    def __init__(self, schema: SceneSchema, in_channels: Mapping[str, int], out_channels: int,
                 hidden_channels: int = 128, num_layers: int = 15, mlp_layers: int = 2,
                 world_radius: Optional[float] = None, world_radius_factor: float = 2.0,
                 world_edges: str = "shared", k: int = 3, max_world_neighbors: int = 64) -> None:
        super().__init__()
        self._setup(schema, in_channels, out_channels, hidden_channels, num_layers, world_radius,
                    world_radius_factor, k, max_world_neighbors)
        self.mlp_layers = mlp_layers
        self.world_edges = world_edge_mode(world_edges)
        separate = self.world_edges == "separate"
        H = hidden_channels
        self.register_buffer("length_scale", torch.ones(()))
        self.node_encoder = NormedMLP(self.node_channels, H, H, mlp_layers)
        self.mesh_encoder = NormedMLP(5 if self.world_edges == "shared" else 4, H, H, mlp_layers)
        self.world_encoder = NormedMLP(4, H, H, mlp_layers) if separate else None
        self.processor = nn.ModuleList([MeshGraphNetBlock(H, mlp_layers, separate) for _ in range(num_layers)])
        self.decoder = NormedMLP(H, H, out_channels, mlp_layers, norm=False)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for module in (self.node_encoder, self.mesh_encoder, self.world_encoder, self.decoder, *self.processor):
            if module is not None:
                module.reset_parameters()

    def encode(self, data: HeteroData):
        graph = self.graph(data, self.world_edges != "none")
        check_graph_fits(self, graph.x.size(0), graph.mesh_index.size(1) + graph.world_index.size(1), graph.x.device)
        x = self.node_encoder(graph.x)
        world_attr = None
        if self.world_edges == "shared":
            # one edge set: mesh edges (flag 0) then world edges (flag 1)
            mesh = edge_features(graph.pos, graph.mesh_index, self.length_scale)
            world = edge_features(graph.pos, graph.world_index, self.length_scale)
            flag = torch.cat([mesh.new_zeros(mesh.size(0), 1), world.new_ones(world.size(0), 1)])
            mesh_attr = self.mesh_encoder(torch.cat([torch.cat([mesh, world]), flag], dim=1))
            graph = graph._replace(mesh_index=torch.cat([graph.mesh_index, graph.world_index], dim=1))
        else:
            mesh_attr = self.mesh_encoder(edge_features(graph.pos, graph.mesh_index, self.length_scale))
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
