r"""Scenes from the mesh files CAE users have: solids through meshio (VTU, XDMF,
Abaqus ``.inp``, Gmsh ``.msh``, ...), rigid tools through trimesh (STL, OBJ)."""
from __future__ import annotations

import os
from typing import Mapping, Optional, Sequence

import numpy as np
import torch
from torch_geometric.data import HeteroData

from ..data.scene import make_scene
from ..data.schema import SceneSchema

__all__ = ["read_solid", "read_tool", "scene_from_files"]


def _exists(path: str, what: str) -> None:
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{what}: file {path!r} does not exist")
    if os.path.getsize(path) == 0:
        raise ValueError(f"{what}: file {path!r} is empty")


def read_solid(path: str, fields: Sequence[str] = ()) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    r"""Points [N, 3] of a solid mesh and the named point-data fields, each [N, C]."""
    import meshio

    _exists(path, "read_solid")
    try:
        mesh = meshio.read(path)
    except Exception as error:  # meshio raises many types for unreadable files
        raise ValueError(f"read_solid: meshio cannot read {path!r}: {error}") from None
    points = np.asarray(mesh.points, dtype=np.float32)
    if points.ndim != 2 or len(points) == 0:
        raise ValueError(f"read_solid: {path!r} has no points")
    if points.shape[1] == 2:
        points = np.concatenate([points, np.zeros((len(points), 1), np.float32)], axis=1)
    out = {}
    for name in fields:
        if name not in mesh.point_data:
            raise ValueError(f"read_solid: {path!r} has no point field {name!r} (fields: {sorted(mesh.point_data)})")
        value = np.asarray(mesh.point_data[name], dtype=np.float32)
        out[name] = value.reshape(len(points), -1)
    return points, out


def read_tool(path: str, num_points: Optional[int] = None, seed: int = 0) -> np.ndarray:
    r"""Points [M, 3] of a rigid tool: the mesh vertices, or ``num_points`` points
    sampled evenly on its surface."""
    import trimesh

    _exists(path, "read_tool")
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as error:
        raise ValueError(f"read_tool: trimesh cannot read {path!r}: {error}") from None
    if len(mesh.vertices) == 0:
        raise ValueError(f"read_tool: {path!r} has no vertices")
    if num_points is None:
        return np.asarray(mesh.vertices, dtype=np.float32)
    points, _ = trimesh.sample.sample_surface_even(mesh, num_points, seed=seed)
    return np.asarray(points, dtype=np.float32)


def scene_from_files(schema: SceneSchema, solids: Mapping[str, str], tools: Mapping[str, str] = {},
                     motions: Mapping[str, Sequence[float]] = {}, features: Sequence[str] = (),
                     targets: Sequence[str] = (), tool_points: Optional[int] = None) -> HeteroData:
    r"""One scene of ``schema`` from files.

    Args:
        schema (SceneSchema): the scene's solids, loads, contacts.
        solids (dict): deformable name → mesh file (meshio).
        tools (dict): rigid name → surface file (trimesh) or solid mesh (meshio).
        motions (dict): for each load's solid, its motion: a vector [3] or per point [M, 3].
        features (list[str]): point fields appended to the coordinates as input features.
        targets (list[str]): point fields stacked as targets ``y``.
        tool_points (int, optional): sample this many surface points per tool instead
            of taking its vertices.
    """
    for kind, names, given in (("deformable", schema.deformable, solids), ("rigid", schema.rigid, tools)):
        missing = [n for n in names if n not in given]
        if missing:
            raise ValueError(f"scene_from_files: no file for {kind} solid(s) {missing}")
    deformable, ys = [], []
    for name in schema.deformable:
        points, data = read_solid(solids[name], tuple(features) + tuple(targets))
        deformable.append(torch.from_numpy(np.concatenate([points] + [data[f] for f in features], axis=1)))
        if targets:
            ys.append(torch.from_numpy(np.concatenate([data[t] for t in targets], axis=1)))
    rigid = {}
    for name in schema.rigid:
        path = tools[name]
        if path.lower().endswith((".stl", ".obj", ".ply", ".off", ".glb")):
            rigid[name] = read_tool(path, tool_points)
        else:
            rigid[name] = read_solid(path)[0]
    loads = []
    for name in schema.loads:
        if name not in rigid:
            raise ValueError(f"scene_from_files: load from {name!r}, which is not a rigid tool of the schema")
        if name not in motions:
            raise ValueError(f"scene_from_files: no motion given for the load of {name!r}")
        points = rigid[name]
        motion = np.broadcast_to(np.asarray(motions[name], dtype=np.float32), points.shape)
        loads.append(torch.from_numpy(np.concatenate([points, motion], axis=1)))
    positions = [d[:, :3] for d in deformable]
    return make_scene(schema, deformable, [torch.from_numpy(rigid[n]) for n in schema.rigid], loads,
                      deformable_pos=positions, targets=ys or None)
