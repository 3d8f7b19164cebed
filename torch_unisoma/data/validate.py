r"""Checks that a ``HeteroData`` scene follows the contract of a :class:`SceneSchema`.

Meant to run once per scene (datasets and the trainer call it); it synchronises
with the device and looks at every value, which the model's ``forward`` never does.
"""
from __future__ import annotations

import warnings
from typing import Mapping, Optional

import torch
from torch import Tensor
from torch_geometric.data import HeteroData

from .scene import num_scenes as count_scenes
from .schema import SceneSchema

__all__ = ["validate_scene", "MESH_EDGE"]

MESH_EDGE = ("deformable", "mesh", "deformable")

# Which fields each node type carries, and which names its object_id indexes.
_FIELDS = {"deformable": ("x", "pos", "object_id"), "rigid": ("x", "pos", "object_id"), "load": ("x", "object_id")}


def _object_names(schema: SceneSchema, node_type: str) -> tuple[str, ...]:
    return {"deformable": schema.deformable, "rigid": schema.rigid, "load": schema.loads}[node_type]


def _object_label(schema: SceneSchema, node_type: str, index: int) -> str:
    if node_type == "load":
        return f"load {index} (from {schema.loads[index]!r})"
    return f"{node_type} object {_object_names(schema, node_type)[index]!r}"


def _check_finite(name: str, value: Tensor, object_id: Optional[Tensor], schema: SceneSchema, node_type: str) -> None:
    if not value.is_floating_point():
        raise ValueError(f"{name}: expected a floating-point tensor, got dtype {value.dtype}")
    bad = ~torch.isfinite(value)
    if bad.any():
        row = int(bad.reshape(value.size(0), -1).any(dim=1).nonzero()[0])
        where = ""
        if object_id is not None:
            where = f" in {_object_label(schema, node_type, int(object_id[row]))}"
        raise ValueError(f"{name}: NaN or Inf at row {row}{where}")


# float32 resolves about 6e-8 of a coordinate: an object whose distance from the origin is
# this many times its size keeps its geometry only to ~1e-3 of that size.
FAR_FROM_ORIGIN = 1e4


def _warn_far_from_origin(pos: Tensor, object_id: Tensor, schema: SceneSchema, node_type: str) -> None:
    if pos.dtype != torch.float32 or not pos.numel():
        return
    num_objects = int(object_id.max()) + 1
    index = object_id[:, None].expand(-1, 3)
    lo = pos.new_full((num_objects, 3), float("inf")).scatter_reduce(0, index, pos, "amin")
    hi = pos.new_full((num_objects, 3), float("-inf")).scatter_reduce(0, index, pos, "amax")
    extent = (hi - lo).amax(dim=1)
    reach = torch.maximum(lo.abs(), hi.abs()).amax(dim=1)
    far = ((extent > 0) & (reach > FAR_FROM_ORIGIN * extent)).nonzero()
    if len(far):
        o = int(far[0])
        warnings.warn(f"data[{node_type!r}].pos: {_object_label(schema, node_type, o)} lies "
                      f"{float(reach[o] / extent[o]):.2g} times its size from the origin; float32 keeps its "
                      "geometry only coarsely. Subtract an origin first (scene_from_files and FileRuns do).",
                      stacklevel=3)


def validate_scene(
    data: HeteroData,
    schema: SceneSchema,
    in_channels: Optional[Mapping[str, int]] = None,
    out_channels: Optional[int] = None,
    require_edges: bool = False,
) -> None:
    r"""Raises :class:`ValueError` naming node type, object and field where ``data``
    breaks the scene contract of ``schema``; returns ``None`` when it holds.

    Args:
        data (HeteroData): one scene or a batch of scenes.
        schema (SceneSchema): what the scene should contain.
        in_channels (dict, optional): expected feature widths per node type.
        out_channels (int, optional): expected target width of ``data['deformable'].y``.
        require_edges (bool, optional): whether the deformable mesh edges must be
            present. (default: ``False``)
    """
    if not isinstance(data, HeteroData):
        raise TypeError(f"validate_scene: expected a torch_geometric HeteroData, got {type(data).__name__}")
    needed = ["deformable"]
    if schema.num_rigid:
        needed.append("rigid")
    if schema.num_loads:
        needed.append("load")
    for node_type in needed:
        if node_type not in data.node_types:
            raise ValueError(f"scene has no node type {node_type!r}, which the schema needs ({schema!r})")

    for node_type in needed:
        store = data[node_type]
        for field in _FIELDS[node_type]:
            if field not in store:
                raise ValueError(f"data[{node_type!r}].{field} is missing")
        object_id = store.object_id
        x = store.x
        if object_id.dtype != torch.long or object_id.dim() != 1:
            raise ValueError(
                f"data[{node_type!r}].object_id: expected a long tensor [N], got "
                f"{object_id.dtype} {list(object_id.shape)}"
            )
        if x.dim() != 2 or x.size(0) != object_id.numel():
            raise ValueError(
                f"data[{node_type!r}].x: expected shape [N={object_id.numel()}, C], got {list(x.shape)}"
            )
        if in_channels is not None and node_type in in_channels and x.size(1) != in_channels[node_type]:
            raise ValueError(
                f"data[{node_type!r}].x: expected width {in_channels[node_type]}, got {x.size(1)}"
            )
        num_objects = len(_object_names(schema, node_type))
        if object_id.numel() and (int(object_id.min()) < 0 or int(object_id.max()) >= num_objects):
            raise ValueError(
                f"data[{node_type!r}].object_id: values must lie in [0, {num_objects}) "
                f"(the schema's {node_type} objects), got range "
                f"[{int(object_id.min())}, {int(object_id.max())}]"
            )
        batch = getattr(store, "batch", None)
        num_scenes = count_scenes(data) if batch is not None else 1
        scene = batch if batch is not None else torch.zeros_like(object_id)
        counts = torch.bincount(scene * num_objects + object_id, minlength=num_scenes * num_objects)
        empty = (counts.view(num_scenes, num_objects) == 0).nonzero()
        if len(empty):
            b, o = (int(v) for v in empty[0])
            in_scene = f" in scene {b} of the batch" if num_scenes > 1 else ""
            raise ValueError(f"{_object_label(schema, node_type, o)} has no points{in_scene} (data[{node_type!r}].object_id)")
        _check_finite(f"data[{node_type!r}].x", x, object_id, schema, node_type)
        if "pos" in _FIELDS[node_type]:
            pos = store.pos
            if pos.dim() != 2 or pos.size(0) != x.size(0) or pos.size(1) != 3:
                raise ValueError(
                    f"data[{node_type!r}].pos: expected shape [N={x.size(0)}, 3], got {list(pos.shape)}"
                )
            _check_finite(f"data[{node_type!r}].pos", pos, object_id, schema, node_type)
            _warn_far_from_origin(pos, object_id, schema, node_type)

    deformable = data["deformable"]
    if "y" in deformable:
        y = deformable.y
        if y.dim() != 2 or y.size(0) != deformable.x.size(0):
            raise ValueError(
                f"data['deformable'].y: expected shape [N={deformable.x.size(0)}, C_out], got {list(y.shape)}"
            )
        if out_channels is not None and y.size(1) != out_channels:
            raise ValueError(f"data['deformable'].y: expected width {out_channels}, got {y.size(1)}")
        _check_finite("data['deformable'].y", y, deformable.object_id, schema, "deformable")

    has_edges = MESH_EDGE in data.edge_types and "edge_index" in data[MESH_EDGE]
    if require_edges and not has_edges:
        raise ValueError(
            f"data[{MESH_EDGE!r}].edge_index is missing; build it with "
            "torch_unisoma.transforms.ObjectKNNGraph"
        )
    if has_edges:
        _validate_edges(data, schema)


def _validate_edges(data: HeteroData, schema: SceneSchema) -> None:
    store = data[MESH_EDGE]
    edge_index = store.edge_index
    num_nodes = data["deformable"].x.size(0)
    if edge_index.dim() != 2 or edge_index.size(0) != 2 or edge_index.dtype != torch.long:
        raise ValueError(
            f"data[{MESH_EDGE!r}].edge_index: expected a long tensor [2, E], got "
            f"{edge_index.dtype} {list(edge_index.shape)}"
        )
    if edge_index.numel() and (int(edge_index.min()) < 0 or int(edge_index.max()) >= num_nodes):
        raise ValueError(
            f"data[{MESH_EDGE!r}].edge_index: values must lie in [0, {num_nodes}), got range "
            f"[{int(edge_index.min())}, {int(edge_index.max())}]"
        )
    if "edge_attr" not in store:
        raise ValueError(f"data[{MESH_EDGE!r}].edge_attr (edge length [E, 1]) is missing")
    edge_attr = store.edge_attr
    if edge_attr.dim() != 2 or edge_attr.size(0) != edge_index.size(1) or edge_attr.size(1) != 1:
        raise ValueError(
            f"data[{MESH_EDGE!r}].edge_attr: expected shape [E={edge_index.size(1)}, 1], got {list(edge_attr.shape)}"
        )
    object_id = data["deformable"].object_id
    _check_finite(f"data[{MESH_EDGE!r}].edge_attr", edge_attr, object_id[edge_index[0]], schema, "deformable")
    crossing = (object_id[edge_index[0]] != object_id[edge_index[1]]).nonzero()
    if len(crossing):
        e = int(crossing[0])
        a, b = int(object_id[edge_index[0, e]]), int(object_id[edge_index[1, e]])
        raise ValueError(
            f"data[{MESH_EDGE!r}].edge_index: edge {e} joins {_object_label(schema, 'deformable', a)} "
            f"and {_object_label(schema, 'deformable', b)}; mesh edges must stay within one object"
        )
