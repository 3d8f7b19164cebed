r"""Exodus II files (``.e``, ``.exo``, ``.ex2``) with every time step.

FE codes built on Exodus (MOOSE, Sierra, SEACAS tools, and converters from other codes)
write a whole analysis into one file: the mesh once, and each nodal and element variable
at every time step. meshio reads only the first step (with a warning), which would make a
displacement series all zeros. This reader keeps them all, through netCDF4 (the ``io``
extra):

- points from ``coordx/coordy/coordz`` (or ``coord``), in float64;
- one cell block per ``connect{b}``, in block order, typed by its ``elem_type``;
- per time step, every nodal variable ``vals_nod_var{i}`` under its own name
  (``disp_x``, ``disp_y``, ...; :meth:`~torch_unisoma.io.solids.SolidMesh.field` joins
  ``_x/_y/_z`` components into one vector) and every element variable
  ``vals_elem_var{i}eb{b}`` as cell data, NaN in a block that does not define it;
- ``block`` keeps some element blocks (a part of a multi-part file) by name or id, and
  ``fields`` reads only the variables named (an analysis holds dozens at every step).
"""
from __future__ import annotations

import re
from typing import Optional, Sequence

import numpy as np

__all__ = ["EXODUS_SUFFIXES", "is_exodus", "read_exodus"]

EXODUS_SUFFIXES = (".e", ".exo", ".ex2")


def is_exodus(path: str) -> bool:
    return path.lower().endswith(EXODUS_SUFFIXES)


# Exodus element families; the node count picks the meshio type (TETRA4 and TET10 alike:
# meshio's own table maps TETRA4 to "tetra4", a type it does not have)
_FAMILIES = {"TET": "tetra", "TETRA": "tetra", "HEX": "hexahedron", "HEXAHEDRON": "hexahedron", "WEDGE": "wedge",
             "PRISM": "wedge", "PYRAMID": "pyramid", "PYRA": "pyramid", "QUAD": "quad", "SHELL": "quad",
             "TRI": "triangle", "TRIANGLE": "triangle", "TRISHELL": "triangle", "BEAM": "line", "BAR": "line",
             "TRUSS": "line", "EDGE": "line", "SPHERE": "vertex", "CIRCLE": "vertex"}


def _cell_type(elem_type: str, nodes: int, where: str) -> str:
    from meshio._common import num_nodes_per_cell

    family = _FAMILIES.get(re.sub(r"\d+$", "", elem_type.strip().upper()))
    if family is not None:
        for name in (family, f"{family}{nodes}"):
            if num_nodes_per_cell.get(name) == nodes:
                return name
    raise ValueError(f"{where} has element type {elem_type!r} with {nodes} nodes, which has no meshio cell type")


def _names(nc, key: str) -> list[str]:
    if key not in nc.variables:
        return []
    value = nc.variables[key]
    value.set_auto_mask(False)
    return [b"".join(row).decode("utf-8", errors="replace").strip("\x00 ") for row in value[:]]


def _steps(nc) -> int:
    return len(nc.dimensions["time_step"]) if "time_step" in nc.dimensions else 0


def _nodal(nc, index: int, step: int) -> Optional[np.ndarray]:
    key = f"vals_nod_var{index + 1}"
    if key in nc.variables:
        return np.asarray(nc.variables[key][step], dtype=np.float64)
    if "vals_nod_var" in nc.variables:                    # the older layout: [T, V, N]
        return np.asarray(nc.variables["vals_nod_var"][step, index], dtype=np.float64)
    return None


def _selected(nc, blocks: list[tuple[int, str]], block, where: str) -> list[int]:
    r"""Indices into ``blocks`` of the element blocks ``block`` names: a block's name
    (``eb_names``) or id (``eb_prop1``), or a list of them; ``None``: all."""
    if block is None:
        return list(range(len(blocks)))
    wanted = [block] if isinstance(block, (str, int)) else list(block)
    names = _names(nc, "eb_names")
    ids = [int(v) for v in nc.variables["eb_prop1"][:]] if "eb_prop1" in nc.variables else []
    labels = [(names[k] if k < len(names) else "", str(ids[k]) if k < len(ids) else str(number))
              for k, (number, _) in enumerate(blocks)]
    chosen = [k for k, (name, ident) in enumerate(labels) if name in map(str, wanted) or ident in map(str, wanted)]
    if not chosen:
        raise ValueError(f"{where} has no element block {block!r} (blocks: "
                         + ", ".join(f"{name or '?'} (id {ident})" for name, ident in labels) + ")")
    return chosen


def _wanted(name: str, fields: Optional[Sequence[str]]) -> bool:
    if fields is None:
        return True
    key = name.strip().lower()
    return any(key == f.lower() or re.fullmatch(re.escape(f.lower()) + r"_?[xyz]", key) for f in fields)


def read_exodus(path: str, what: str = "read_exodus", steps: Optional[slice] = None, block=None,
                fields: Optional[Sequence[str]] = None):
    r"""``(points [P, 3], cells [(type, [C, k])], frames, excluded, unread)`` of an Exodus II file:
    ``frames`` holds ``(time, point_data, cell_data)`` per time step in ``steps``
    (default all; a file without steps gives one frame at time 0 without data);
    ``block`` (a name, an id, or a list of them) keeps those element blocks only, and
    ``excluded`` counts the points only the other blocks use (points keep the file's
    numbering either way); ``fields`` reads only the variables of those names or their
    ``_x/_y/_z`` components (default all), and ``unread`` names the others."""
    try:
        import netCDF4
    except ImportError as error:
        raise ImportError(f"{what}: {path!r} is an Exodus file, which needs netCDF4: "
                          f"pip install 'torch_unisoma[io]' ({error})") from None
    try:
        nc = netCDF4.Dataset(path)
    except OSError as error:
        raise ValueError(f"{what}: {path!r} is not a readable Exodus (netCDF) file: {error}") from None
    with nc:
        if "num_nodes" not in nc.dimensions:
            raise ValueError(f"{what}: {path!r} is a netCDF file but not an Exodus mesh (no num_nodes)")
        count = len(nc.dimensions["num_nodes"])
        if "coord" in nc.variables:
            points = np.asarray(nc.variables["coord"][:], dtype=np.float64).T
        else:
            points = np.stack([np.asarray(nc.variables[f"coord{axis}"][:], dtype=np.float64)
                               if f"coord{axis}" in nc.variables else np.zeros(count) for axis in "xyz"], axis=1)
        if points.shape[1] == 2:
            points = np.concatenate([points, np.zeros((count, 1))], axis=1)
        blocks = sorted((int(m.group(1)), key) for key in nc.variables
                        if (m := re.fullmatch(r"connect(\d+)", key)))
        keep = _selected(nc, blocks, block, f"{what}: {path!r}")
        cells, others = [], []
        for k, (_, key) in enumerate(blocks):
            connectivity = np.asarray(nc.variables[key][:], dtype=np.int64) - 1
            if k not in keep:
                others.append(connectivity.reshape(-1))
                continue
            cells.append((_cell_type(getattr(nc.variables[key], "elem_type", ""), connectivity.shape[1],
                                     f"{what}: {path!r}: element block {key}"), connectivity))
        mine = np.unique(np.concatenate([c.reshape(-1) for _, c in cells])) if cells else np.zeros(0, np.int64)
        excluded = len(np.setdiff1d(np.concatenate(others), mine)) if others else 0
        nodal, elemental = _names(nc, "name_nod_var"), _names(nc, "name_elem_var")
        total = _steps(nc)
        times = (np.asarray(nc.variables["time_whole"][:], dtype=np.float64) if "time_whole" in nc.variables
                 else np.arange(total, dtype=np.float64))
        frames = []
        for step in range(total)[steps or slice(None)]:
            point_data = {}
            for i, name in enumerate(nodal):
                if not _wanted(name, fields):
                    continue
                value = _nodal(nc, i, step)
                if value is not None:
                    point_data[name] = value
            cell_data = {}
            for i, name in enumerate(elemental):
                if not _wanted(name, fields):
                    continue
                stored = [nc.variables.get(f"vals_elem_var{i + 1}eb{blocks[k][0]}") for k in keep]
                if all(v is None for v in stored):         # defined on other blocks only
                    continue
                # a block the truth table leaves out of this variable: NaN, not zero
                cell_data[name] = [np.asarray(v[step], dtype=np.float64) if v is not None
                                   else np.full(len(nc.variables[blocks[k][1]]), np.nan)
                                   for k, v in zip(keep, stored)]
            frames.append((float(times[step]), point_data, cell_data))
        if not frames and total and steps is not None:
            raise ValueError(f"{what}: {path!r} has {total} time step(s) (0..{total - 1}); "
                             f"steps {steps.start}..{steps.stop} select none")
        if not frames:
            frames = [(0.0, {}, {})]
    unread = [name for name in nodal + elemental if not _wanted(name, fields)]
    return points, cells, frames, excluded, unread
