r"""Implicit modelling: every point of every object in one graph, as the graph
baselines of the paper see a multi-solid scene.

Node order is deformable points (in ``data['deformable']`` order), then rigid
points, then load points, so a model's output is its first ``N_d`` rows.
"""
from __future__ import annotations

import warnings
from typing import Mapping, NamedTuple, Optional

import torch
from torch import Tensor
from torch_geometric.data import HeteroData

from ..data.scene import num_scenes as count_scenes
from ..data.schema import SceneSchema
from ..data.validate import MESH_EDGE
from ..ops import radius, scatter_sum
from ..transforms.knn import object_knn_graph
from ..utils.checks import check_positive_ints
from .base import SchemaModel
from .inputs import check_node_inputs

__all__ = ["ImplicitGraph", "ImplicitGraphModel", "build_implicit_graph", "implicit_node_channels", "implicit_points"]


class ImplicitGraph(NamedTuple):
    x: Tensor            # [N, W + K] padded features and object one-hot
    pos: Tensor          # [N, 3]
    mesh_index: Tensor   # [2, E_mesh] within objects
    world_index: Tensor  # [2, E_world] between different solids
    num_deformable: int  # outputs are rows [0, num_deformable)


def _node_types(schema: SceneSchema) -> list[tuple[str, int]]:
    """(node type, object offset in the one-hot) for each node type the schema has."""
    offsets, first = [], 0
    for node_type in schema.node_types:
        offsets.append((node_type, first))
        first += schema.num_objects(node_type)
    return offsets


def implicit_node_channels(schema: SceneSchema, in_channels: dict[str, int]) -> int:
    """Width of a node of the implicit graph: the widest input plus one slot per object."""
    width = max(in_channels[node_type] for node_type, _ in _node_types(schema))
    return width + schema.num_deformable + schema.num_rigid + schema.num_loads


def implicit_points(data: HeteroData, schema: SceneSchema, in_channels: dict[str, int],
                    name: str = "implicit_points") -> tuple[Tensor, Tensor]:
    r"""Every point of every object as one set: features [N, W + K] (each node type's ``x``
    zero-padded to the widest, then a one-hot of its object: deformables, rigids, loads in
    schema order) and the scene of every point [N], deformable points first."""
    num_objects = schema.num_deformable + schema.num_rigid + schema.num_loads
    width = implicit_node_channels(schema, in_channels) - num_objects
    xs, scenes = [], []
    for node_type, first_object in _node_types(schema):
        store = data[node_type]
        x, object_id = store.x, store.object_id
        batch = getattr(store, "batch", None)
        if x.size(0):   # an id past its type's objects would one-hot as another type's object, silently
            low, high = torch.stack([object_id.min(), object_id.max()]).tolist()
            if low < 0 or high >= schema.num_objects(node_type):
                raise ValueError(f"{name}: data[{node_type!r}].object_id holds object ids outside "
                                 f"[0, {schema.num_objects(node_type)}) (the schema's objects of this node type): "
                                 f"{low if low < 0 else high}")
        one_hot = torch.nn.functional.one_hot(object_id + first_object, num_objects).to(x.dtype)
        xs.append(torch.cat([torch.nn.functional.pad(x, (0, width - x.size(1))), one_hot], dim=1))
        scenes.append(batch if batch is not None else torch.zeros(x.size(0), dtype=torch.long, device=x.device))
    return torch.cat(xs), torch.cat(scenes)


def _solid_of_load(schema: SceneSchema) -> Tensor:
    index = {name: i for i, name in enumerate(schema.solids)}
    return torch.tensor([index[name] for name in schema.loads], dtype=torch.long)


def _world_radius(pos: Tensor, mesh_index: Tensor, scene: Tensor, num_scenes: int, factor: float) -> Tensor:
    """Per scene: ``factor`` × the mean length of its deformable mesh edges [B]."""
    if mesh_index.size(1) == 0:
        return pos.new_zeros(num_scenes)
    length = (pos[mesh_index[0]] - pos[mesh_index[1]]).norm(dim=-1)
    edge_scene = scene[mesh_index[1]]
    total = scatter_sum(length, edge_scene, num_scenes)
    count = scatter_sum(torch.ones_like(length), edge_scene, num_scenes)
    return factor * total / count.clamp(min=1)


def _within_radius(pos: Tensor, queries: Tensor, candidates: Tensor, scene: Tensor, r: Tensor,
                   max_num_neighbors: int) -> tuple[Tensor, Tensor]:
    r"""(receiver, sender): every candidate closer to a query than its scene's radius.

    Positions are divided by their scene's radius, so one search at radius 1
    gives each scene exactly its own neighbourhood, whatever the other scenes of
    a batch. Where a point has ``max_num_neighbors`` neighbours or more, the cap
    could cut true edges: the search is repeated with the cap doubled until none
    is cut (and a warning says so), never dropping an edge silently.
    """
    unit = pos / r[scene].clamp(min=torch.finfo(pos.dtype).tiny)[:, None]
    cap = max_num_neighbors
    while True:
        pair = radius(unit[candidates], unit[queries], 1.0, scene[candidates], scene[queries], cap)
        most = int(torch.bincount(pair[0], minlength=1).max()) if pair.size(1) else 0
        if most < cap or cap >= candidates.numel():
            break
        cap *= 2
    if cap != max_num_neighbors:
        warnings.warn("world edges: some point has max_world_neighbors or more neighbours within the world radius; "
                      "the search was widened so that no edge is dropped (raise max_world_neighbors to save the "
                      "repeated search)", stacklevel=4)
    receiver, sender = queries[pair[0]], candidates[pair[1]]
    close = (pos[receiver] - pos[sender]).norm(dim=-1) < r[scene[receiver]]    # in the scene's own units
    return receiver[close], sender[close]


def _world_edges(pos: Tensor, solid: Tensor, scene: Tensor, num_deformable_nodes: int, num_deformable: int,
                 r: Tensor, max_num_neighbors: int) -> Tensor:
    """Edges sender → receiver between points of different solids closer than ``r[scene]``.

    Every deformable point receives from the nearby points of other solids; a
    rigid or load point also receives from the deformable points near it.
    """
    edges = []
    searched = r[scene] > 0                           # a scene with radius 0 has no world edges
    for d in range(num_deformable):
        queries = ((solid[:num_deformable_nodes] == d) & searched[:num_deformable_nodes]).nonzero().view(-1)
        candidates = ((solid != d) & searched).nonzero().view(-1)
        if queries.numel() == 0 or candidates.numel() == 0:
            continue
        # torch_cluster wants both sides sorted by scene.
        queries = queries[torch.argsort(scene[queries], stable=True)]
        candidates = candidates[torch.argsort(scene[candidates], stable=True)]
        receiver, sender = _within_radius(pos, queries, candidates, scene, r, max_num_neighbors)
        edges.append(torch.stack([sender, receiver]))
        # Deformable-deformable pairs are found again from the other side.
        tool = sender >= num_deformable_nodes
        edges.append(torch.stack([receiver[tool], sender[tool]]))
    if not edges:
        return torch.empty(2, 0, dtype=torch.long, device=pos.device)
    return torch.cat(edges, dim=1)


def build_implicit_graph(data: HeteroData, schema: SceneSchema, in_channels: dict[str, int], k: int = 3,
                         world_radius: Optional[float] = None, world_radius_factor: float = 2.0,
                         max_world_neighbors: int = 64, name: str = "build_implicit_graph") -> ImplicitGraph:
    r"""Merges a scene (or batch) of ``schema`` into one graph.

    Node features are each node type's ``x`` zero-padded to one width, then a
    one-hot of the object (deformables, rigids, loads in schema order). Load
    points sit at ``data['load'].pos`` (which :func:`~torch_unisoma.data.make_scene`
    sets), or at the first three columns of their features if it is absent. Mesh edges are the
    deformable kNN edges of the scene (built with ``k`` if absent) and kNN edges
    within each rigid and load object. World edges join points of different
    solids (a load counts as its solid) closer than ``world_radius``, or, when it
    is ``None``, ``world_radius_factor`` times each scene's mean deformable mesh
    edge length, which keeps the graph the same when a scene is rescaled.
    """
    num_scenes = count_scenes(data)
    features, scene = implicit_points(data, schema, in_channels, name)
    device = data["deformable"].x.device
    poss, solids, mesh = [], [], []
    offset = 0
    load_solid = _solid_of_load(schema).to(device)
    for node_type, first_object in _node_types(schema):
        store = data[node_type]
        object_id, n = store.object_id, store.x.size(0)
        batch = getattr(store, "batch", None)
        # a load without pos: its first three features are its points (unnormalised scenes only)
        pos = store.pos if "pos" in store else store.x[:, :3]
        poss.append(pos)
        solids.append(load_solid[object_id] if node_type == "load" else object_id + first_object)
        if node_type == "deformable" and MESH_EDGE in data.edge_types:
            edge_index = data[MESH_EDGE].edge_index
        else:
            edge_index = object_knn_graph(pos, object_id, batch, k, node_type)
        mesh.append(edge_index + offset)
        offset += n
    pos, solid = torch.cat(poss), torch.cat(solids)
    mesh_index = torch.cat(mesh, dim=1)
    num_deformable_nodes = data["deformable"].x.size(0)
    if world_radius is None:
        r = _world_radius(pos, mesh[0], scene, num_scenes, world_radius_factor)
    else:
        r = pos.new_full((num_scenes,), float(world_radius))
    world_index = _world_edges(pos, solid, scene, num_deformable_nodes, schema.num_deformable, r,
                               max_world_neighbors)
    return ImplicitGraph(features, pos, mesh_index, world_index, num_deformable_nodes)


class ImplicitGraphModel(SchemaModel):
    r"""What the graph baselines share: the settings of the implicit graph and
    :meth:`graph`. A subclass lists its own constructor arguments in ``extra_config``."""

    extra_config: tuple[str, ...] = ()

    @property
    def config_keys(self) -> tuple[str, ...]:
        return ("out_channels", "hidden_channels", "num_layers") + self.extra_config + (
            "world_radius", "world_radius_factor", "k", "max_world_neighbors")

    def _setup(self, schema, in_channels: Mapping[str, int], out_channels: int, hidden_channels: int,
               num_layers: int, world_radius: Optional[float], world_radius_factor: float, k: int,
               max_world_neighbors: int) -> None:
        self._set_schema(schema, in_channels)
        check_positive_ints(type(self).__name__, out_channels=out_channels, hidden_channels=hidden_channels,
                            num_layers=num_layers, k=k, max_world_neighbors=max_world_neighbors)
        self.out_channels = out_channels
        self.hidden_channels = hidden_channels
        self.num_layers = num_layers
        self.world_radius = world_radius
        self.world_radius_factor = world_radius_factor
        self.k = k
        self.max_world_neighbors = max_world_neighbors

    @property
    def node_channels(self) -> int:
        return implicit_node_channels(self.schema, self.in_channels)

    def graph(self, data: HeteroData, world_edges: bool = True) -> ImplicitGraph:
        check_node_inputs(data, self.in_channels, type(self).__name__, dtype=next(self.parameters()).dtype)
        return build_implicit_graph(data, self.schema, self.in_channels, self.k,
                                    self.world_radius if world_edges else 0.0, self.world_radius_factor,
                                    self.max_world_neighbors, name=f"{type(self).__name__}.forward")
