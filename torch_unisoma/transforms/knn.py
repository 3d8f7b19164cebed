from __future__ import annotations

import warnings
from typing import Optional

import torch
from torch import Tensor
from torch_geometric.data import HeteroData
from torch_geometric.transforms import BaseTransform

from ..data.validate import MESH_EDGE
from ..ops import knn_graph
from ..utils import release_freed_memory
from ..utils.checks import is_positive_int

__all__ = ["ObjectKNNGraph", "object_knn_graph"]


def object_knn_graph(pos: Tensor, object_id: Tensor, batch: Optional[Tensor], k: int,
                     node_type: str = "deformable") -> Tensor:
    r"""Edges [2, E] joining every point to its ``k`` nearest neighbours among the
    points of the same object and scene (row 0 the neighbour, row 1 the centre).
    An object with ``k`` points or fewer gets all its ordered pairs and a warning
    naming ``node_type`` and the object.
    """
    # One group per (scene, object); kNN needs each group contiguous.
    num_objects = int(object_id.max()) + 1 if object_id.numel() else 0
    if num_objects == 1 and batch is None and pos.size(0) > k:
        return knn_graph(pos, k, loop=False)          # one group: no reordering, no copies
    group = object_id if batch is None else batch * num_objects + object_id
    order = torch.argsort(group, stable=True)
    sorted_group = group[order]
    sizes = torch.bincount(sorted_group, minlength=max(num_objects, 1))
    small = sizes <= k

    edges = []
    big_points = ~small[sorted_group]
    if bool(big_points.any()):
        keep = big_points.nonzero().view(-1)
        local = knn_graph(pos[order[keep]], k, batch=sorted_group[keep], loop=False)
        edges.append(order[keep[local]])
    for g in small.nonzero().view(-1).tolist():
        n = int(sizes[g])
        if n == 0:
            continue
        members = order[sorted_group == g]
        obj = g % num_objects if num_objects else g
        warnings.warn(
            f"ObjectKNNGraph: {node_type} object {obj} has {n} point(s), not more than "
            f"k={k}; connecting all its pairs instead",
            stacklevel=3,
        )
        src, dst = torch.meshgrid(members, members, indexing="ij")
        off_diagonal = src != dst
        edges.append(torch.stack([src[off_diagonal], dst[off_diagonal]]))
    return (
        torch.cat(edges, dim=1) if edges else torch.empty(2, 0, dtype=torch.long, device=pos.device)
    )


def edge_lengths(pos: Tensor, edge_index: Tensor, block: int = 1 << 20) -> Tensor:
    r""":math:`\|\mathbf{p}_j - \mathbf{p}_i\|` [E, 1], in blocks of edges (no [E, 3]
    temporaries for a large scene)."""
    out = pos.new_empty(edge_index.size(1), 1)
    for start in range(0, edge_index.size(1), block):
        ends = edge_index[:, start:start + block]
        torch.linalg.vector_norm(pos[ends[0]] - pos[ends[1]], dim=-1, keepdim=True, out=out[start:start + block])
    return out


class ObjectKNNGraph(BaseTransform):
    r"""Builds the mesh edges of each deformable object from its point positions:
    the ``k`` nearest neighbours of every point among the points of the *same*
    object (``object_id`` serves as ``batch`` of
    :func:`torch_cluster.knn_graph`), without self loops. ``edge_attr`` is the
    edge length :math:`\|\mathbf{p}_j - \mathbf{p}_i\|` [E, 1].

    Points of an object need not be contiguous. An object with ``k`` points or
    fewer gets all its ordered pairs and a warning. Batches of scenes are
    handled scene by scene (edges never join two scenes).

    The edges go to ``data[MESH_EDGE]`` (``('deformable', 'mesh', 'deformable')``), the
    one edge type the models read: the graph baselines build their rigid, load and world
    edges themselves.

    Args:
        k (int, optional): number of neighbours. (default: ``3``, the paper's)
    """

    node_type = MESH_EDGE[0]

    def __init__(self, k: int = 3) -> None:
        if not is_positive_int(k):
            raise ValueError(f"ObjectKNNGraph: k must be a positive integer, got {k!r}")
        self.k = k

    def forward(self, data: HeteroData) -> HeteroData:
        if not isinstance(data, HeteroData) or self.node_type not in data.node_types:
            raise ValueError(f"ObjectKNNGraph: expects a scene (HeteroData) with data[{self.node_type!r}] "
                             f"(torch_unisoma.make_scene builds one), got {type(data).__name__}"
                             + (f" with node types {data.node_types}" if isinstance(data, HeteroData) else ""))
        store = data[self.node_type]
        for field in ("pos", "object_id"):
            if field not in store:
                raise ValueError(f"ObjectKNNGraph: data[{self.node_type!r}].{field} is missing")
        pos, object_id = store.pos, store.object_id
        bad = int((~torch.isfinite(pos)).any(dim=-1).sum()) if pos.numel() else 0   # kNN reads pos anyway
        if bad:     # a NaN point would get no neighbours, and the scene's other edges look fine
            raise ValueError(f"ObjectKNNGraph: data[{self.node_type!r}].pos has {bad} point(s) with NaN or Inf "
                             "coordinates")
        edge_index = object_knn_graph(pos, object_id, getattr(store, "batch", None), self.k, self.node_type)
        data[MESH_EDGE].edge_index = edge_index
        data[MESH_EDGE].edge_attr = edge_lengths(pos, edge_index)
        release_freed_memory(pos.size(0))
        return data

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}(k={self.k})"
