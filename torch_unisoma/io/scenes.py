r"""One scene of a schema from files: the solids' meshes, the tools' surfaces and
their motions, in float64 until the scene subtracts its origin (kept, with the
length scale, so that export puts them back)."""
from __future__ import annotations

from typing import Mapping, Optional, Sequence

import numpy as np
import torch
from torch_geometric.data import HeteroData

from ..data.scene import make_scene
from ..data.schema import SceneSchema
from .solids import read_mesh, warn_orphans
from .tools import check_motion, read_tool

__all__ = ["scene_from_files"]


def scene_from_files(schema: SceneSchema, solids: Mapping[str, str], tools: Mapping[str, str] = {},
                     motions: Mapping[str, Sequence[float]] = {}, features: Sequence[str] = (),
                     targets: Sequence[str] = (), tool_points: Optional[int] = None,
                     origin: Optional[Sequence[float]] = None, length_scale: float = 1.0,
                     length_targets: Sequence[str] = (), step: int = 0) -> HeteroData:
    r"""One scene of ``schema`` from files.

    Coordinates are read in float64; the scene's positions are ``(points -
    origin) * length_scale`` in float32, and the scene keeps ``data.origin``
    ([1, 3] float64, in file units) and ``data.length_scale`` for export.
    ``data['deformable'].node_id`` gives each point's index in its file.

    Args:
        schema (SceneSchema): the scene's solids, loads, contacts.
        solids (dict): deformable name → mesh file (meshio).
        tools (dict): rigid name → surface file (trimesh) or solid mesh (meshio).
        motions (dict): for each load's solid, its motion (file units): a vector [3]
            or per point [M, 3].
        features (list[str]): fields appended to the coordinates as input features.
        targets (list[str]): fields stacked as targets ``y``.
        tool_points (int, optional): sample exactly this many surface points per tool
            instead of taking its vertices.
        origin (list[float], optional): subtracted from every coordinate; default the
            centre of the first deformable's bounding box.
        length_scale (float, optional): metres (or the unit you train in) per file
            unit; it scales coordinates, motions and the ``length_targets``.
            (default: ``1.0``)
        length_targets (list[str], optional): the targets that are lengths
            (a displacement field), scaled with the coordinates. (default: ``()``)
        step (int, optional): the time step of the solids' Exodus files at which
            ``features`` and ``targets`` are read (``-1``: the last; the points are
            the mesh's either way). (default: ``0``)
    """
    for kind, names, given in (("deformable", schema.deformable, solids), ("rigid", schema.rigid, tools)):
        missing = [n for n in names if n not in given]
        if missing:
            raise ValueError(f"scene_from_files: no file for {kind} solid(s) {missing}")
    meshes = {name: read_mesh(solids[name], "scene_from_files", step=step) for name in schema.deformable}
    for mesh in meshes.values():
        warn_orphans(mesh)
    first = meshes[schema.deformable[0]]
    points0 = first.points[first.used]
    centre = np.asarray(origin, dtype=np.float64) if origin is not None else (points0.min(0) + points0.max(0)) / 2
    to_scene = lambda p: torch.from_numpy(((p - centre) * length_scale).astype(np.float32))  # noqa: E731
    deformable, positions, ys, node_ids = [], [], [], []
    for name in schema.deformable:
        mesh = meshes[name]
        pos = to_scene(mesh.points[mesh.used])
        extra = [torch.from_numpy(mesh.field(f, "scene_from_files").astype(np.float32)) for f in features]
        deformable.append(torch.cat([pos] + extra, dim=1))
        positions.append(pos)
        node_ids.append(torch.from_numpy(mesh.used))
        if targets:
            columns = [mesh.field(t, "scene_from_files") * (length_scale if t in length_targets else 1.0)
                       for t in targets]
            ys.append(torch.from_numpy(np.concatenate(columns, axis=1).astype(np.float32)))
    rigid = {}
    for name in schema.rigid:
        rigid[name] = read_tool(tools[name], tool_points)
    loads = []
    for name in schema.loads:
        if name not in rigid:
            raise ValueError(f"scene_from_files: load from {name!r}, which is not a rigid tool of the schema")
        if name not in motions:
            raise ValueError(f"scene_from_files: no motion given for the load of {name!r}")
        motion = check_motion(name, motions[name], len(rigid[name])) * length_scale
        loads.append(torch.cat([to_scene(rigid[name]), torch.from_numpy(motion.astype(np.float32))], dim=1))
    data = make_scene(schema, deformable, [to_scene(rigid[n]) for n in schema.rigid], loads,
                      deformable_pos=positions, targets=ys or None)
    data["deformable"].node_id = torch.cat(node_ids)
    data.origin = torch.from_numpy(centre).view(1, 3)
    data.length_scale = torch.tensor([float(length_scale)], dtype=torch.float64)
    return data
