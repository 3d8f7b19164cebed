r"""Scenes with predictions, targets and per-point error to VTU files ParaView opens.

With the solids' original meshes (:class:`~torch_unisoma.io.solids.SolidMesh`),
the fields go onto every original point and cell (hexahedra, wedges, quadratic
and mixed cells alike) in the file's own numbering and coordinates; points the
scene left out (orphans) get NaN, and a field the file stores on cells is
written on the cells as well. Without them, each solid is written as its
scene points (vertex cells, or the tetrahedra given). Either way, the scene's
origin and length scale (``data.origin``, ``data.length_scale``) are put back.
"""
from __future__ import annotations

import os
import re
from typing import Mapping, Optional, Sequence
from xml.sax.saxutils import quoteattr

import numpy as np
import torch
from torch import Tensor
from torch_geometric.data import HeteroData

from ..data.schema import SceneSchema
from ..data.quantity import Quantity
from ..utils.atomic import atomic_path
from .solids import SolidMesh, read_mesh, solid_mesh

__all__ = ["write_vtu", "write_pvd", "export_scene", "safe_name", "default_quantities"]


def safe_name(name: str) -> str:
    r"""A file-name-safe form of a solid's name (``'part/1'`` → ``'part_1'``)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "solid"


def write_vtu(path: str, points: np.ndarray, point_data: Mapping[str, np.ndarray],
              tets: Optional[np.ndarray] = None, cells: Optional[Sequence[tuple[str, np.ndarray]]] = None,
              cell_data: Optional[Mapping[str, Sequence[np.ndarray]]] = None) -> str:
    r"""One VTU, written through a temporary file: ``cells`` (meshio blocks), or
    tetrahedra ``tets``, or else one vertex cell per point; ``cell_data`` holds one
    array per cell block for each field."""
    import meshio

    points = np.asarray(points, dtype=np.float64)
    if cells is None:
        cells = [("tetra", np.asarray(tets))] if tets is not None else [("vertex", np.arange(len(points))[:, None])]
    for kind, index in cells:
        index = np.asarray(index)
        if index.size and (index.min() < 0 or index.max() >= len(points)):
            raise ValueError(f"write_vtu: {os.path.basename(path)}: {kind} cells refer to point "
                             f"{int(index.max()) if index.max() >= len(points) else int(index.min())}, "
                             f"but there are {len(points)} points")
    # floating fields keep their precision (float32 or float64); others become float64
    data = {k: v if np.issubdtype(v.dtype, np.floating) else v.astype(np.float64)
            for k, v in ((k, np.asarray(v)) for k, v in point_data.items())}
    with atomic_path(path, suffix=".vtu") as tmp:
        meshio.write(tmp, meshio.Mesh(points, list(cells), point_data=data, cell_data=dict(cell_data or {})),
                     file_format="vtu")
    return path


def write_pvd(path: str, frames: Sequence[tuple[float, str]]) -> str:
    r"""A ParaView collection (``.pvd``): ``frames`` are ``(time, file)`` pairs, the
    files (``.vtu`` or ``.vtm``) given relative to the collection's folder. ParaView
    opens it as one dataset whose time slider steps through the files."""
    entries = "".join(f'<DataSet timestep="{time:g}" part="0" file={quoteattr(file)}/>\n' for time, file in frames)
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        f.write('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n<Collection>\n'
                f"{entries}</Collection>\n</VTKFile>\n")
    return path


def default_quantities(width: int) -> tuple[Quantity, ...]:
    r"""The fields export writes when none are named: the package's convention,
    displacement first (columns 0-2), then one field per remaining column."""
    if width < 3:
        return (Quantity("output", tuple(range(width))),)
    return (Quantity("displacement", (0, 1, 2)),) + tuple(Quantity(f"channel_{c}", (c,)) for c in range(3, width))


def _check_quantities(quantities: Sequence[Quantity], width: int) -> None:
    for q in quantities:
        if not q.columns or max(q.columns) >= width or min(q.columns) < 0:
            raise ValueError(f"export_scene: quantity {q.name!r} needs columns {list(q.columns)}, "
                             f"but the prediction/targets have {width}")


def _on_cells(cells: Sequence[tuple[str, np.ndarray]], fields: Mapping[str, np.ndarray],
              quantities: Sequence[str]) -> dict[str, list[np.ndarray]]:
    r"""Cell copies of the quantities' fields: each cell takes the mean of its nodes'
    values (prediction, target and spread; the mean of the nodes' spreads bounds the
    spread of their mean from above), and ``error_*`` is the norm of their difference."""
    out: dict[str, list[np.ndarray]] = {}
    for name in quantities:
        for kind in ("prediction", "target", "std"):
            if f"{kind}_{name}" in fields:
                values = fields[f"{kind}_{name}"]
                out[f"{kind}_{name}"] = [values[index.reshape(len(index), -1)].mean(axis=1) for _, index in cells]
        if f"prediction_{name}" in out and f"target_{name}" in out:
            out[f"error_{name}"] = [np.linalg.norm(p - t, axis=1, keepdims=True)
                                    for p, t in zip(out[f"prediction_{name}"], out[f"target_{name}"])]
    return out


def _scene_frame(data: HeteroData) -> tuple[np.ndarray, float]:
    origin = data.origin.double().view(-1, 3)[0].numpy() if "origin" in data else np.zeros(3)
    scale = float(data.length_scale.view(-1)[0]) if "length_scale" in data else 1.0
    return origin, scale


def _original_mesh(name: str, mesh):
    r"""What ``meshes`` may hold for a solid: a :class:`~torch_unisoma.io.solids.SolidMesh`,
    the path of its file, or a ``meshio.Mesh``."""
    if isinstance(mesh, SolidMesh):
        return mesh
    if isinstance(mesh, (str, os.PathLike)):
        return read_mesh(os.fspath(mesh), "export_scene")
    if hasattr(mesh, "points") and hasattr(mesh, "cells"):
        return solid_mesh(mesh, f"<meshio.Mesh of {name!r}>", "export_scene")
    raise TypeError(f"export_scene: meshes[{name!r}] must be a SolidMesh (torch_unisoma.io.read_mesh), a mesh "
                    f"file's path or a meshio.Mesh, got {type(mesh).__name__}")


def export_scene(data: HeteroData, schema: SceneSchema, directory: str, prediction: Optional[Tensor] = None,
                 quantities: Optional[Sequence[Quantity]] = None, stem: str = "scene",
                 tets: Optional[Sequence[Tensor]] = None, multiblock: bool = True,
                 meshes: Optional[Mapping[str, object]] = None,
                 length_quantities: Sequence[str] = ("displacement",),
                 spread: Optional[Tensor] = None) -> list[str]:
    r"""Writes one scene: per deformable a VTU with fields ``prediction_*`` and,
    where the scene has targets, ``target_*`` and ``error_*`` (absolute, per
    quantity; the norm for vectors; ParaView's *Warp By Vector* on
    ``target_displacement`` shows the deformed solid); per rigid a VTU of its
    points; with ``multiblock`` a ``{stem}.vtm`` that opens them all at once.
    Returns the paths written.

    Args:
        quantities (list[Quantity], optional): which columns form which field;
            default :func:`default_quantities` of the output width.
        tets (list[Tensor], optional): per deformable, tetrahedra indexing its
            points in their order within the object.
        meshes (dict, optional): deformable name → its original mesh: a
            :class:`~torch_unisoma.io.solids.SolidMesh` (:func:`~torch_unisoma.io.read_mesh`),
            the file's path, or a ``meshio.Mesh``; the solid is then written on the
            original points and cells, matched through ``data['deformable'].node_id``.
            A quantity that the file stores as cell data (its targets were averaged
            onto the points) is written on the cells too, under the same names: each
            cell the mean of its nodes' prediction, target and spread, ``error_*`` the
            norm of their difference.
        length_quantities (list[str], optional): quantities that are lengths,
            divided by the scene's length scale to go back to file units.
        spread (Tensor, optional): an ensemble's standard deviation [N, C] beside its
            mean ``prediction``, written as ``std_*`` per quantity (the norm over a
            vector's components), in the prediction's units.
    """
    os.makedirs(directory, exist_ok=True)
    data = data.to("cpu")
    store = data["deformable"]
    width = prediction.size(1) if prediction is not None else (store.y.size(1) if "y" in store else 0)
    quantities = tuple(quantities) if quantities else (default_quantities(width) if width else ())
    _check_quantities(quantities, width)
    if prediction is not None and prediction.size(0) != store.num_nodes:
        raise ValueError(f"export_scene: prediction has {prediction.size(0)} rows, the scene "
                         f"{store.num_nodes} deformable points")
    if tets is not None and len(tets) != schema.num_deformable:
        raise ValueError(f"export_scene: tets needs one array per deformable ({schema.num_deformable}), got {len(tets)}")
    origin, scale = _scene_frame(data)
    unit = {q.name: (1.0 / scale if q.name in length_quantities else 1.0) for q in quantities}
    written = []
    for o, name in enumerate(schema.deformable):
        # one solid: its rows are all rows (no copies of a large scene)
        mask = slice(None) if schema.num_deformable == 1 else store.object_id == o
        count = store.num_nodes if schema.num_deformable == 1 else int(mask.sum())
        fields: dict[str, Tensor] = {}
        y = store.y[mask] if "y" in store else None
        p = prediction.detach().cpu()[mask] if prediction is not None else None
        sd = spread.detach().cpu()[mask] if spread is not None else None
        # computed in float64 (units, differences), written in float32: the model's
        # outputs are float32, and float64 files would only be twice the size
        for q in quantities:
            cols = list(q.columns)
            if y is not None:
                fields[f"target_{q.name}"] = (y[:, cols].double() * unit[q.name]).float()
            if p is not None:
                fields[f"prediction_{q.name}"] = (p[:, cols].double() * unit[q.name]).float()
                if y is not None:
                    error = (p[:, cols].double() - y[:, cols].double()).norm(dim=1, keepdim=True)
                    fields[f"error_{q.name}"] = (error * unit[q.name]).float()
            if sd is not None:
                fields[f"std_{q.name}"] = (sd[:, cols].double().norm(dim=1, keepdim=True) * unit[q.name]).float()
        mesh = _original_mesh(name, meshes[name]) if meshes and meshes.get(name) is not None else None
        path = os.path.join(directory, f"{safe_name(stem)}_{safe_name(name)}.vtu")
        if mesh is not None:
            node_id = store.node_id[mask].numpy() if "node_id" in store else np.arange(count)
            total = len(mesh.points)
            if node_id.size and (node_id.min() < 0 or node_id.max() >= total):
                raise ValueError(f"export_scene: solid {name!r}: node ids reach {int(node_id.max())}, "
                                 f"but its mesh {mesh.path!r} has {total} points")
            full = {}
            for key, value in fields.items():
                out = np.full((total, value.size(1)), np.nan, dtype=np.float32)
                out[node_id] = value.numpy()
                full[key] = out
            on_cells = [q.name for q in quantities if mesh.stored_on_cells(q.name)]
            written.append(write_vtu(path, mesh.points, full, cells=mesh.cells,
                                     cell_data=_on_cells(mesh.cells, full, on_cells) if mesh.cells else None))
        else:
            cells = None
            if tets is not None:
                index = torch.as_tensor(tets[o]).cpu().numpy()
                if index.size and (index.min() < 0 or index.max() >= count):
                    raise ValueError(f"export_scene: solid {name!r}: tets refer to point "
                                     f"{int(index.max() if index.max() >= count else index.min())}, "
                                     f"but the solid has {count} points")
                cells = [("tetra", index)]
            points = store.pos[mask].double().numpy() / scale + origin
            written.append(write_vtu(path, points, {k: v.numpy() for k, v in fields.items()}, cells=cells))
    if schema.num_rigid:
        rigid = data["rigid"]
        for r, name in enumerate(schema.rigid):
            mask = rigid.object_id == r
            path = os.path.join(directory, f"{safe_name(stem)}_{safe_name(name)}.vtu")
            written.append(write_vtu(path, rigid.pos[mask].double().numpy() / scale + origin, {}))
    if multiblock:
        names = list(schema.deformable) + (list(schema.rigid) if schema.num_rigid else [])
        blocks = "".join(f'<DataSet index="{i}" name={quoteattr(n)} file={quoteattr(os.path.basename(p))}/>'
                         for i, (n, p) in enumerate(zip(names, written)))
        vtm = os.path.join(directory, f"{safe_name(stem)}.vtm")
        with atomic_path(vtm) as tmp, open(tmp, "w") as f:
            f.write('<?xml version="1.0"?>\n<VTKFile type="vtkMultiBlockDataSet" version="1.0">'
                    f"<vtkMultiBlockDataSet>{blocks}</vtkMultiBlockDataSet></VTKFile>\n")
        written.append(vtm)
    return written
