r"""Rigid tools from their files: surfaces and point clouds through trimesh (STL, OBJ,
PLY, OFF, glTF), any other mesh through meshio; and a tool's motion, checked."""
from __future__ import annotations

from typing import Optional

import numpy as np

from .files import check_file, cut_short, unreadable
from .solids import check_finite_points, read_mesh

__all__ = ["read_tool", "check_motion", "TOOL_SURFACE_FORMATS"]

# Tools in these formats are read with trimesh (surfaces and point clouds); others with meshio.
TOOL_SURFACE_FORMATS = (".stl", ".obj", ".ply", ".off", ".glb", ".gltf")


def _load_trimesh(path: str, what: str = "read_tool"):
    import trimesh

    short = cut_short(path)     # trimesh reads a cut-short binary STL as fewer triangles, without a word
    if short:
        raise unreadable(what, path, "trimesh")
    try:
        loaded = trimesh.load(path)
    except SystemExit:
        raise unreadable(what, path, "trimesh") from None
    except Exception as error:
        raise unreadable(what, path, "trimesh", f"{type(error).__name__}: {error}") from None
    if isinstance(loaded, trimesh.Scene):
        geometries = list(loaded.dump()) if len(loaded.geometry) else []
        meshes = [g for g in geometries if isinstance(g, trimesh.Trimesh)]
        if meshes:
            return trimesh.util.concatenate(meshes)
        clouds = [np.asarray(g.vertices) for g in geometries if len(getattr(g, "vertices", ()))]
        return trimesh.PointCloud(np.concatenate(clouds)) if clouds else trimesh.PointCloud(np.zeros((0, 3)))
    return loaded


def read_tool(path: str, num_points: Optional[int] = None, seed: int = 0, what: str = "read_tool") -> np.ndarray:
    r"""Points ``[M, 3]`` (float64) of a rigid tool.

    Surfaces (STL, OBJ, PLY, ...) give their vertices, or with ``num_points``
    exactly that many points on the surface: trimesh's even sampling, topped up
    by area-weighted sampling where it returns fewer. Point clouds (a PLY of
    vertices only) give their points, or ``num_points`` of them drawn without
    replacement. Other formats are read with meshio (their used points). ``what``
    names the tool in errors.
    """
    import trimesh

    check_file(path, what)
    if num_points is not None and (not isinstance(num_points, (int, np.integer)) or num_points < 1):
        raise ValueError(f"{what}: {path!r}: num_points must be a positive integer, got {num_points!r}")
    if not path.lower().endswith(TOOL_SURFACE_FORMATS):
        mesh = read_mesh(path, what)
        vertices = mesh.points[mesh.used]
        faces = None
    else:
        loaded = _load_trimesh(path, what)
        vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
        faces = getattr(loaded, "faces", None)
        if faces is not None and len(faces) == 0:
            faces = None
    if len(vertices) == 0:
        raise ValueError(f"{what}: {path!r} has no vertices")
    check_finite_points(vertices, path, what)
    if num_points is None:
        return vertices
    rng = np.random.default_rng(seed)
    if faces is None:
        if num_points > len(vertices):
            raise ValueError(f"{what}: {path!r} is a point cloud of {len(vertices)} points; "
                             f"cannot take {num_points}")
        return vertices[np.sort(rng.choice(len(vertices), num_points, replace=False))]
    surface = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    if not surface.area > 0:
        raise ValueError(f"{what}: {path!r}: the surface has zero area; cannot sample points on it")
    points, _ = trimesh.sample.sample_surface_even(surface, num_points, seed=seed)
    points = np.asarray(points, dtype=np.float64)[:num_points]
    if len(points) < num_points:
        extra, _ = trimesh.sample.sample_surface(surface, num_points - len(points), seed=seed + 1)
        points = np.concatenate([points, np.asarray(extra, dtype=np.float64)])
    return points


def check_motion(name: str, motion, num_points: int) -> np.ndarray:
    r"""A tool's motion as ``[M, 3]`` float64: a vector ``[3]`` for all points, or one per point."""
    value = np.asarray(motion, dtype=np.float64)
    if value.shape == (3,):
        return np.broadcast_to(value, (num_points, 3)).copy()
    if value.shape == (num_points, 3):
        return value
    raise ValueError(f"motion of tool {name!r}: expected a vector [3] or one per point [{num_points}, 3], "
                     f"got shape {list(value.shape)}")
