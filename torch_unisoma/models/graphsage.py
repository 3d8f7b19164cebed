from __future__ import annotations

from typing import Mapping, Optional

import torch
from torch import Tensor
from torch_geometric.data import HeteroData
from torch_geometric.nn.models import GraphSAGE as PyGGraphSAGE

from ..data.schema import SceneSchema
from ..nn.interaction import NormedMLP
from .implicit import ImplicitGraphModel
from .memory import check_graph_fits

__all__ = ["GraphSAGE"]


class GraphSAGE(ImplicitGraphModel):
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
        max_world_neighbors (int, optional): the neighbour cap of the world-edge
            search; where a point reaches it the search is widened (with a
            warning), so no edge within the radius is dropped. (default: ``64``)

    Shapes:
        - **input:** ``data`` a ``HeteroData`` scene or batch
        - **output:** [N_d, out_channels], in the order of ``data['deformable']``
    """

    def __init__(self, schema: SceneSchema, in_channels: Mapping[str, int], out_channels: int,
                 hidden_channels: int = 256, num_layers: int = 8, world_radius: Optional[float] = None,
                 world_radius_factor: float = 2.0, k: int = 3, max_world_neighbors: int = 64) -> None:
        super().__init__()
        self._setup(schema, in_channels, out_channels, hidden_channels, num_layers, world_radius,
                    world_radius_factor, k, max_world_neighbors)
        H = hidden_channels
        self.encoder = NormedMLP(self.node_channels, H, H, 1, norm=False)
        self.processor = PyGGraphSAGE(H, H, num_layers, out_channels=H, act="relu")
        self.decoder = NormedMLP(H, H, out_channels, 1, norm=False)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.encoder.reset_parameters()
        self.processor.reset_parameters()
        self.decoder.reset_parameters()

    def forward(self, data: HeteroData) -> Tensor:
        graph = self.graph(data)
        edge_index = torch.cat([graph.mesh_index, graph.world_index], dim=1)
        check_graph_fits(self, graph.x.size(0), edge_index.size(1), graph.x.device)
        x = self.processor(self.encoder(graph.x), edge_index)
        return self.decoder(x[:graph.num_deformable])
