r"""Scenes from the mesh files CAE users have: solids through meshio (VTU, XDMF,
Abaqus ``.inp``, Gmsh ``.msh``, legacy VTK, ...), rigid tools through trimesh
(STL, OBJ, PLY, including point clouds) or meshio.

What the readers promise, whatever the file:

- a file no reader understands raises a ``ValueError`` naming it (meshio's
  ``sys.exit`` included), never ends the process;
- Abaqus decks with parts, instances and an assembly are read whole
  (:mod:`torch_unisoma.io.abaqus`) or refused naming the keyword;
- points that no cell uses (orphans, reference nodes) are dropped, with a
  warning that gives their count;
- a requested field stored as cell data is averaged onto the points: each node
  takes the plain mean of the values of the cells that contain it (every
  incident cell weighs the same, whatever its size); export writes such a
  field back onto the cells as well (:func:`~torch_unisoma.io.export_scene`);
- coordinates stay float64; scenes subtract a per-scene origin before they
  become float32, and keep it (``data.origin``) so that export puts it back.
"""
from __future__ import annotations

import os
import urllib.parse
import warnings
from dataclasses import dataclass, field
from typing import Mapping, Optional, Sequence

import numpy as np
import torch
from torch_geometric.data import HeteroData

from ..data.scene import make_scene
from ..data.schema import SceneSchema
from .exodus import is_exodus, read_exodus

__all__ = ["SolidMesh", "read_mesh", "read_solid", "read_tool", "scene_from_files", "check_motion",
           "TOOL_SURFACE_FORMATS"]

# Tools in these formats are read with trimesh (surfaces and point clouds); others with meshio.
TOOL_SURFACE_FORMATS = (".stl", ".obj", ".ply", ".off", ".glb", ".gltf")


def _exists(path: str, what: str) -> None:
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{what}: file {path!r} does not exist")
    if os.path.getsize(path) == 0:
        raise ValueError(f"{what}: file {path!r} is empty")


def _field_key(name: str) -> str:
    # legacy VTK writes spaces in array names as %20 ("Nodal Stress" -> "Nodal%20Stress")
    return urllib.parse.unquote(name).strip()


def _components(store: Mapping, name: str) -> Optional[list[Optional[str]]]:
    r"""The keys of a vector written as one scalar per component (Exodus's ``disp_x``,
    ``disp_y``, ``disp_z``; ``dispX`` ...), matched without case; a missing ``z`` is
    ``None`` (a 2-D model)."""
    keys = {_field_key(key).lower(): key for key in store}
    for separator in ("_", ""):
        parts = [keys.get(f"{_field_key(name).lower()}{separator}{axis}") for axis in "xyz"]
        if parts[0] is not None and parts[1] is not None:
            return parts
    return None


def _find(store: Mapping, name: str):
    r"""The key of field ``name`` in ``store`` (exact, or as legacy VTK spells it), or
    its component keys (:func:`_components`), or ``None``."""
    if name in store:
        return name
    for key in store:
        if _field_key(key) == _field_key(name):
            return key
    return _components(store, name)


def _stack(columns: list) -> np.ndarray:
    r"""Components [N] each (``None``: zero) as one [N, 3] field."""
    arrays = [None if c is None else np.asarray(c, dtype=np.float64).reshape(-1) for c in columns]
    zero = np.zeros_like(next(a for a in arrays if a is not None))
    return np.stack([zero if a is None else a for a in arrays], axis=1)


@dataclass
class SolidMesh:
    r"""A solid as its file holds it: every point in the file's numbering (float64),
    every cell block of any type, and the point and cell data.

    ``used`` lists the points that some cell uses (all points of a file without
    cells): the solid's points, in this order, are ``points[used]``.
    """

    path: str
    points: np.ndarray
    cells: list[tuple[str, np.ndarray]]
    point_data: dict[str, np.ndarray] = field(default_factory=dict)
    cell_data: dict[str, list[np.ndarray]] = field(default_factory=dict)
    used: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    excluded: int = 0          # points only cells of unselected blocks use (an Exodus block= choice)
    unread: tuple = ()         # names of fields the file has but were not read (Exodus fields=)
    cell_fields: tuple = ()    # fields the file stores on cells, where cell_data was not kept (a run's export)

    @property
    def num_orphans(self) -> int:
        return len(self.points) - len(self.used) - self.excluded

    def field_names(self) -> list[str]:
        return sorted(set(map(_field_key, self.point_data)) | set(map(_field_key, self.cell_data))
                      | set(self.unread))

    def has_field(self, name: str) -> bool:
        r"""Whether :meth:`field` finds ``name`` (as stored, or joined from components)."""
        return _find(self.point_data, name) is not None or _find(self.cell_data, name) is not None

    def stored_on_cells(self, name: str) -> bool:
        r"""Whether field ``name`` is cell data in the file (and no point field of that
        name exists): :meth:`field` averages it onto points, and export writes it back
        onto the cells too."""
        return name in self.cell_fields or (_find(self.point_data, name) is None
                                            and _find(self.cell_data, name) is not None)

    def _lookup(self, store: Mapping, name: str, cells: bool = False):
        found = _find(store, name)
        if found is None or isinstance(found, str):
            return None if found is None else store[found]
        if not cells:
            return _stack([store[k] if k else None for k in found])
        return [_stack([store[k][b] if k else None for k in found]) for b in range(len(store[found[0]]))]

    def field(self, name: str, what: str = "read_solid") -> np.ndarray:
        r"""Field ``name`` on the solid's points, ``[N, C]`` float64: point data as
        stored, cell data averaged onto the points (see the module docstring)."""
        value = self._lookup(self.point_data, name)
        if value is not None:
            return np.asarray(value, dtype=np.float64).reshape(len(self.points), -1)[self.used]
        blocks = self._lookup(self.cell_data, name, cells=True)
        if blocks is None:
            raise ValueError(f"{what}: {self.path!r} has no point or cell field {name!r} "
                             f"(fields: {self.field_names()})")
        width = int(np.asarray(blocks[0]).reshape(len(blocks[0]), -1).shape[1]) if len(blocks[0]) else 1
        total = np.zeros((len(self.points), width))
        count = np.zeros(len(self.points))
        for (_, cells), values in zip(self.cells, blocks):
            values = np.asarray(values, dtype=np.float64).reshape(len(cells), -1)
            if values.shape[1] != width:
                raise ValueError(f"{what}: {self.path!r}: cell field {name!r} has {values.shape[1]} components "
                                 f"in one cell block and {width} in another")
            nodes = cells.reshape(len(cells), -1)
            np.add.at(total, nodes.reshape(-1), np.repeat(values, nodes.shape[1], axis=0))
            np.add.at(count, nodes.reshape(-1), 1.0)
        covered = count[self.used] > 0
        if not covered.all():
            raise ValueError(f"{what}: {self.path!r}: cell field {name!r} leaves {int((~covered).sum())} point(s) "
                             "without a value")
        return (total / np.maximum(count, 1)[:, None])[self.used]


def cut_short(path: str) -> Optional[str]:
    r"""How ``path`` shows that it ends before its data does, or ``None``: an XML file
    (VTK, XDMF) without its closing tag, a binary STL shorter than its triangle count
    says. A reader's own message for such a file rarely says so."""
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as f:
            head = f.read(84)
            f.seek(max(0, size - 256))
            tail = f.read().rstrip()
    except OSError:
        return None
    text = head.lstrip()
    if text.startswith(b"<"):
        for root in (b"VTKFile", b"Xdmf"):
            if root in head and not tail.endswith(b"</" + root + b">"):
                return f"it ends without the closing </{root.decode()}> tag"
        return None
    if path.lower().endswith(".stl") and not text.lower().startswith(b"solid") and len(head) == 84:
        triangles = int(np.frombuffer(head[80:84], dtype="<u4")[0])
        if size < 84 + 50 * triangles:
            return (f"its header counts {triangles} triangles, {84 + 50 * triangles} bytes, but it has {size}; "
                    "or it is corrupt")
    return None


def unreadable(what: str, path: str, reader: str, detail: str = "") -> ValueError:
    r"""The error for a file that ``reader`` could not read, saying so plainly when the
    file is cut short (a truncated copy, or one still being written)."""
    short = cut_short(path)
    if short:
        return ValueError(f"{what}: {path!r} is cut short ({short}): a truncated copy, or a file still "
                          "being written?")
    ended = any(word in detail.lower() for word in ("eof", "end of file", "unexpected end", "cannot reshape",
                                                     "buffer is smaller", "truncat"))
    return ValueError(f"{what}: {reader} cannot read {path!r}" + (f": {detail}" if detail else "")
                      + (" (the file may be cut short: fewer values than it announces)" if ended else ""))


def _meshio_read(path: str, what: str):
    import contextlib
    import io

    import meshio

    # meshio prints its readers' complaints (stdout) and its verdict (stderr); they belong in the one error
    said, verdict = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(verdict):
            return meshio.read(path)
    except SystemExit:
        # meshio ends the process when no reader accepts the file; a folder of runs must go on
        complaints = [line.strip() for line in said.getvalue().splitlines() if line.strip()]
        detail = "; ".join(complaints[:2]) or "no reader for its format accepted it"
        raise unreadable(what, path, "meshio", " ".join(detail.split())) from None
    except Exception as error:  # meshio raises many types for unreadable files
        raise unreadable(what, path, "meshio", f"{type(error).__name__}: {error}") from None


def read_mesh(path: str, what: str = "read_solid", instance: Optional[str] = None, step: int = 0) -> SolidMesh:
    r"""The whole mesh of ``path`` (see :class:`SolidMesh`). ``instance`` picks one
    ``*Instance`` of an Abaqus deck with an assembly (default: all of them); ``step``
    the time step of an Exodus file whose fields are read (``-1``: the last)."""
    from .abaqus import has_assembly, read_assembly

    _exists(path, what)
    if is_exodus(path):       # meshio would read its first time step only, with a warning
        return exodus_frames(path, what, steps=slice(step, step + 1 if step != -1 else None))[0]
    if step != 0:
        raise ValueError(f"{what}: {path!r}: step={step} applies to Exodus files, which hold every time step; "
                         "a series of other files is read frame by frame (torch_unisoma.io.read_frames)")
    mesh = None
    if path.lower().endswith(".inp"):
        with open(path, errors="replace") as f:
            text = f.read()
        if has_assembly(text):
            mesh = read_assembly(text, path, instance)
    if mesh is None:
        if instance is not None:
            raise ValueError(f"{what}: {path!r}: instance={instance!r} applies only to Abaqus decks with an assembly")
        mesh = _meshio_read(path, what)
    return solid_mesh(mesh, path, what)


def exodus_frames(path: str, what: str = "read_frames", steps: Optional[slice] = None,
                  block=None, fields: Optional[Sequence[str]] = None) -> list[SolidMesh]:
    r"""One :class:`SolidMesh` per time step of an Exodus II file (see
    :mod:`torch_unisoma.io.exodus`), all on the file's one mesh; ``block`` (a name or id,
    or a list) keeps those element blocks, a part of a multi-part file; ``fields`` reads
    only the variables of those names (or their ``_x/_y/_z`` components): an analysis
    file holds dozens of variables at every step, and a model needs a few."""
    import meshio

    points, cells, frames, excluded, unread = read_exodus(path, what, steps, block, fields)
    first = solid_mesh(meshio.Mesh(points, cells), path, what)
    return [SolidMesh(path, first.points, first.cells, point_data, cell_data, first.used, excluded, tuple(unread))
            for _, point_data, cell_data in frames]


def solid_mesh(mesh, path: str = "<meshio.Mesh>", what: str = "read_solid") -> SolidMesh:
    r"""A ``meshio.Mesh`` already in memory as a :class:`SolidMesh` (``path`` names it
    in errors), checked as :func:`read_mesh` checks a file."""
    raw = np.asarray(mesh.points)
    points = raw.astype(np.float64)
    if points.ndim != 2 or len(points) == 0:
        raise ValueError(f"{what}: {path!r} has no points")
    if points.shape[1] == 2:
        points = np.concatenate([points, np.zeros((len(points), 1))], axis=1)
    elif points.shape[1] != 3:
        raise ValueError(f"{what}: {path!r}: points have {points.shape[1]} coordinates, expected 2 or 3")
    cells = [(block.type, np.asarray(block.data, dtype=np.int64)) for block in mesh.cells]
    for kind, index in cells:
        if index.size and (index.min() < 0 or index.max() >= len(points)):
            raise ValueError(f"{what}: {path!r}: {kind} cells refer to point {int(index.max())}, "
                             f"but the file has {len(points)} points")
    used = (np.unique(np.concatenate([c.reshape(-1) for _, c in cells])) if any(c.size for _, c in cells)
            else np.arange(len(points)))
    check_finite_points(points[used], path, what)
    if raw.dtype in (np.float16, np.float32):
        _warn_coarse_points(raw[used], path, what)
    return SolidMesh(path, points, cells, dict(mesh.point_data), dict(mesh.cell_data), used.astype(np.int64))


def _warn_coarse_points(points: np.ndarray, path: str, what: str) -> None:
    r"""A file that stores its points in float32 far from the origin has lost their
    digits before we read them (ccx2paraview's VTU of a model at site coordinates: 10 km
    in mm rounds to a millimetre); say so rather than learn on a coarsened mesh."""
    far = float(np.abs(points).max())
    extent = float(np.ptp(points.astype(np.float64), axis=0).max())
    step = float(np.spacing(points.dtype.type(far)))
    if extent > 0 and step > 1e-4 * extent:
        warnings.warn(f"{what}: {path!r} stores its points as {points.dtype} at {far:.4g} from the origin, where "
                      f"they are rounded to {step:.2g} (the solid spans {extent:.4g}): write them in float64, or "
                      "about a nearer origin", UserWarning, stacklevel=3)


def check_finite_points(points: np.ndarray, path: str, what: str) -> None:
    r"""A ``ValueError`` naming the file when a point it uses has a NaN or infinite coordinate."""
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise ValueError(f"{what}: {path!r}: {int(bad.sum())} point(s) have NaN or infinite coordinates "
                         f"(the first: point {int(np.flatnonzero(bad)[0])} of those its cells use)")


def _warn_orphans(mesh: SolidMesh) -> None:
    if mesh.num_orphans:
        warnings.warn(f"{mesh.path}: {mesh.num_orphans} point(s) used by no cell (orphans or reference nodes) "
                      f"dropped; the solid has {len(mesh.used)} points", stacklevel=3)


def read_solid(path: str, fields: Sequence[str] = (), instance: Optional[str] = None
               ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    r"""Points ``[N, 3]`` (float64) of a solid mesh, orphans dropped, and the named
    fields on them, each ``[N, C]`` (point data, or cell data averaged onto points)."""
    mesh = read_mesh(path, "read_solid", instance)
    _warn_orphans(mesh)
    return mesh.points[mesh.used], {name: mesh.field(name) for name in fields}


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

    _exists(path, what)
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
        _warn_orphans(mesh)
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
