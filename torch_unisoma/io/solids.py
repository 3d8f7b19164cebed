r"""Solids from the mesh files CAE users have, through meshio (VTU, XDMF,
Abaqus ``.inp``, Gmsh ``.msh``, legacy VTK, Exodus II, ...).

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

import contextlib
import io
import urllib.parse
import warnings
from dataclasses import dataclass, field
from typing import Mapping, Optional, Sequence

import numpy as np

from .abaqus import has_assembly, read_assembly
from .exodus import is_exodus, read_exodus
from .files import check_file, unreadable

__all__ = ["SolidMesh", "read_mesh", "read_solid", "solid_mesh", "exodus_frames", "check_finite_points",
           "warn_orphans"]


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


def _meshio_read(path: str, what: str):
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
    check_file(path, what)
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


def warn_orphans(mesh: SolidMesh) -> None:
    if mesh.num_orphans:
        warnings.warn(f"{mesh.path}: {mesh.num_orphans} point(s) used by no cell (orphans or reference nodes) "
                      f"dropped; the solid has {len(mesh.used)} points", stacklevel=3)


def read_solid(path: str, fields: Sequence[str] = (), instance: Optional[str] = None
               ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    r"""Points ``[N, 3]`` (float64) of a solid mesh, orphans dropped, and the named
    fields on them, each ``[N, C]`` (point data, or cell data averaged onto points)."""
    mesh = read_mesh(path, "read_solid", instance)
    warn_orphans(mesh)
    return mesh.points[mesh.used], {name: mesh.field(name) for name in fields}
