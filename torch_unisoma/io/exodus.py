r"""Exodus II files (``.e``, ``.exo``, ``.ex2``) with every time step.

FE codes built on Exodus (MOOSE, Sierra, Cubit and Abaqus or LS-DYNA converters) write a
whole analysis into one file: the mesh once, and each nodal and element variable at every
time step. meshio reads only the first step (with a warning), which would make a
displacement series all zeros. This reader keeps them all, through netCDF4 (the ``io``
extra):

- points from ``coordx/coordy/coordz`` (or ``coord``), in float64;
- one cell block per ``connect{b}``, in block order, typed by its ``elem_type``;
- per time step, every nodal variable ``vals_nod_var{i}`` under its own name
  (``disp_x``, ``disp_y``, ...; :meth:`~torch_unisoma.io.read.SolidMesh.field` joins
  ``_x/_y/_z`` components into one vector) and every element variable
  ``vals_elem_var{i}eb{b}`` as cell data, NaN in a block that does not define it.
"""
from __future__ import annotations

import re
from typing import Optional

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


def read_exodus(path: str, what: str = "read_exodus", steps: Optional[slice] = None):
    r"""``(points [P, 3], cells [(type, [C, k])], frames)`` of an Exodus II file, where
    ``frames`` holds ``(time, point_data, cell_data)`` per time step in ``steps`` (default
    all; a file without steps gives one frame at time 0 without data)."""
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
        cells = []
        for _, key in blocks:
            connectivity = np.asarray(nc.variables[key][:], dtype=np.int64) - 1
            cells.append((_cell_type(getattr(nc.variables[key], "elem_type", ""), connectivity.shape[1],
                                     f"{what}: {path!r}: element block {key}"), connectivity))
        nodal, elemental = _names(nc, "name_nod_var"), _names(nc, "name_elem_var")
        total = _steps(nc)
        times = (np.asarray(nc.variables["time_whole"][:], dtype=np.float64) if "time_whole" in nc.variables
                 else np.arange(total, dtype=np.float64))
        frames = []
        for step in range(total)[steps or slice(None)]:
            point_data = {}
            for i, name in enumerate(nodal):
                value = _nodal(nc, i, step)
                if value is not None:
                    point_data[name] = value
            cell_data = {}
            for i, name in enumerate(elemental):
                per_block = []
                for number, _ in blocks:
                    key = f"vals_elem_var{i + 1}eb{number}"
                    length = len(cells[len(per_block)][1])
                    per_block.append(np.asarray(nc.variables[key][step], dtype=np.float64) if key in nc.variables
                                     else np.full(length, np.nan))
                cell_data[name] = per_block
            frames.append((float(times[step]), point_data, cell_data))
        if not frames:
            frames = [(0.0, {}, {})]
    return points, cells, frames
