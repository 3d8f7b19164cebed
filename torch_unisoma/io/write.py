r"""Scenes with predictions, targets and per-point error to VTU files ParaView opens."""
from __future__ import annotations

import os
from typing import Optional, Sequence
from xml.sax.saxutils import quoteattr

import numpy as np
from torch import Tensor
from torch_geometric.data import HeteroData

from ..data.schema import SceneSchema

__all__ = ["write_vtu", "export_scene"]


def write_vtu(path: str, points: np.ndarray, point_data: dict[str, np.ndarray],
              tets: Optional[np.ndarray] = None) -> str:
    r"""One VTU: tetrahedra when ``tets`` is given, else one vertex cell per point."""
    import meshio

    points = np.asarray(points, dtype=np.float64)
    cells = [("tetra", np.asarray(tets))] if tets is not None else [("vertex", np.arange(len(points))[:, None])]
    data = {k: np.asarray(v, dtype=np.float64) for k, v in point_data.items()}
    tmp = path + ".tmp.vtu"
    meshio.write(tmp, meshio.Mesh(points, cells, point_data=data), file_format="vtu")
    os.replace(tmp, path)
    return path


def _named_fields(prefix: str, values: Tensor, quantities) -> dict[str, np.ndarray]:
    out = {}
    for q in quantities:
        out[f"{prefix}_{q.name}"] = values[:, list(q.columns)].numpy()
    return out


def export_scene(data: HeteroData, schema: SceneSchema, directory: str, prediction: Optional[Tensor] = None,
                 quantities: Sequence = (), stem: str = "scene", tets: Optional[Sequence[Tensor]] = None,
                 multiblock: bool = True) -> list[str]:
    r"""Writes one scene: per deformable a VTU of its input points with fields ``target_*``,
    ``prediction_*`` and ``error_*`` (absolute, per quantity; the norm for
    vectors; ParaView's *Warp By Vector* on ``target_displacement`` shows the
    deformed solid); per rigid a VTU of its points; and with ``multiblock`` a
    ``{stem}.vtm`` that opens them all at once. Returns the paths written.
    """
    os.makedirs(directory, exist_ok=True)
    data = data.to("cpu")
    written = []
    store = data["deformable"]
    for o, name in enumerate(schema.deformable):
        mask = store.object_id == o
        pos = store.pos[mask].double()
        fields: dict[str, np.ndarray] = {}
        if "y" in store:
            y = store.y[mask].double()
            fields.update(_named_fields("target", y, quantities))
        if prediction is not None:
            p = prediction.detach().cpu()[mask].double()
            fields.update(_named_fields("prediction", p, quantities))
            if "y" in store:
                for q in quantities:
                    diff = (p[:, list(q.columns)] - y[:, list(q.columns)]).norm(dim=1)
                    fields[f"error_{q.name}"] = diff.numpy()
        cells = None
        if tets is not None:
            # tets index the object's points in their order within the object
            cells = tets[o].cpu().numpy()
        path = os.path.join(directory, f"{stem}_{name}.vtu")
        written.append(write_vtu(path, pos.numpy(), fields, cells))
    if schema.num_rigid:
        rigid = data["rigid"]
        for r, name in enumerate(schema.rigid):
            mask = rigid.object_id == r
            path = os.path.join(directory, f"{stem}_{name}.vtu")
            written.append(write_vtu(path, rigid.pos[mask].numpy(), {}))
    if multiblock:
        blocks = "".join(
            f'<DataSet index="{i}" name={quoteattr(os.path.basename(p)[len(stem) + 1:-4])} '
            f'file={quoteattr(os.path.basename(p))}/>' for i, p in enumerate(written))
        vtm = os.path.join(directory, f"{stem}.vtm")
        with open(vtm, "w") as f:
            f.write('<?xml version="1.0"?>\n<VTKFile type="vtkMultiBlockDataSet" version="1.0">'
                    f"<vtkMultiBlockDataSet>{blocks}</vtkMultiBlockDataSet></VTKFile>\n")
        written.append(vtm)
    return written
