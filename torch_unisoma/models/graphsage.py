from __future__ import annotations

from typing import Any, Mapping, Optional

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData
from torch_geometric.nn.models import GraphSAGE as PyGGraphSAGE

from ..data.schema import SceneSchema
from ..nn.interaction import NormedMLP
from .implicit import build_implicit_graph, implicit_node_channels
from .inputs import check_node_inputs, needed_node_types

__all__ = ["GraphSAGE"]


class GraphSAGE(nn.Module):
    r"""GraphSAGE from `"Inductive Representation Learning on Large Graphs"
    <https://arxiv.org/abs/1706.02216>`_ (Hamilton et al., 2017) as the paper's
    implicit baseline: all points of all objects in one graph (mesh edges within
    objects and world edges between solids, as for
    :class:`~torch_unisoma.models.MeshGraphNet`, taken together as one edge
    set), an MLP encoder, :class:`torch_geometric.nn.models.GraphSAGE` with mean
    aggregation and ReLU, and an MLP decoder read at the deformable points:

    .. math::
        \mathbf{x}'_i = \mathbf{W}_1 \mathbf{x}_i + \mathbf{W}_2 \cdot
        \mathrm{mean}_{j \in \mathcal{N}(i)} \mathbf{x}_j

    Parameters on the deforming-plate setting (``in_channels`` 3/3/6,
    ``out_channels=4``): 1,185,796 (the paper: 1.18 M).

    Args:
        schema (SceneSchema): the solids, loads and contacts of the scenes.
        in_channels (dict[str, int]): input widths per node type.
        out_channels (int): output width per deformable point.
        hidden_channels (int, optional): latent width. (default: ``256``)
        num_layers (int, optional): SAGE convolutions. (default: ``8``)
        world_radius (float, optional): contact radius; ``None`` is
            ``world_radius_factor`` × each scene's mean mesh edge length.
            (default: ``None``)
        world_radius_factor (float, optional): see ``world_radius``. (default: ``2.0``)
        k (int, optional): kNN neighbours for rigid and load mesh edges. (default: ``3``)
        max_world_neighbors (int, optional): world edges per receiving point at
            most. (default: ``64``)

    Shapes:
        - **input:** ``data`` a ``HeteroData`` scene or batch
        - **output:** [N_d, out_channels], in the order of ``data['deformable']``
    """

    def __init__(self, schema: SceneSchema, in_channels: Mapping[str, int], out_channels: int,
                 hidden_channels: int = 256, num_layers: int = 8, world_radius: Optional[float] = None,
                 world_radius_factor: float = 2.0, k: int = 3, max_world_neighbors: int = 64) -> None:
        super().__init__()
        if isinstance(schema, Mapping):
            schema = SceneSchema.from_dict(schema)
        self.schema = schema
        self.in_channels = {t: int(in_channels[t]) for t in needed_node_types(schema, in_channels, "GraphSAGE")}
        self.out_channels = out_channels
        self.hidden_channels = hidden_channels
        self.num_layers = num_layers
        self.world_radius = world_radius
        self.world_radius_factor = world_radius_factor
        self.k = k
        self.max_world_neighbors = max_world_neighbors
        H = hidden_channels
        self.encoder = NormedMLP(implicit_node_channels(schema, self.in_channels), H, H, 1, norm=False)
        self.processor = PyGGraphSAGE(H, H, num_layers, out_channels=H, act="relu")
        self.decoder = NormedMLP(H, H, out_channels, 1, norm=False)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.encoder.reset_parameters()
        self.processor.reset_parameters()
        self.decoder.reset_parameters()

    def config(self) -> dict[str, Any]:
        return {
            "schema": self.schema.to_dict(), "in_channels": dict(self.in_channels),
            "out_channels": self.out_channels, "hidden_channels": self.hidden_channels,
            "num_layers": self.num_layers, "world_radius": self.world_radius,
            "world_radius_factor": self.world_radius_factor, "k": self.k,
            "max_world_neighbors": self.max_world_neighbors,
        }

    def forward(self, data: HeteroData) -> Tensor:
        check_node_inputs(data, self.in_channels, "GraphSAGE")
        graph = build_implicit_graph(data, self.schema, self.in_channels, self.k, self.world_radius,
                                     self.world_radius_factor, self.max_world_neighbors)
        edge_index = torch.cat([graph.mesh_index, graph.world_index], dim=1)
        x = self.processor(self.encoder(graph.x), edge_index)
        return self.decoder(x[:graph.num_deformable])

    def __repr__(self) -> str:
        radius = "auto" if self.world_radius is None else self.world_radius
        return (
            f"{self.__class__.__name__}(deformable={list(self.schema.deformable)}, rigid={list(self.schema.rigid)}, "
            f"loads={self.schema.num_loads}, in_channels={self.in_channels}, out_channels={self.out_channels}, "
            f"hidden_channels={self.hidden_channels}, num_layers={self.num_layers}, world_radius={radius})"
        )
