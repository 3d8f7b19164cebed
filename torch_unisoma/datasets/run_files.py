r"""The way back from a run's sample to its files: each point's index in its file, the
run's origin and length scale on a scene, and each solid's original mesh, so that
predictions are written onto the cells the solver wrote."""
from __future__ import annotations

from typing import Optional

import torch
from torch_geometric.data import HeteroData

from ..data.schema import SceneSchema
from ..io.solids import SolidMesh

__all__ = ["with_file_frame", "original_meshes"]


def with_file_frame(data: HeteroData, sample: dict, manifest: dict) -> HeteroData:
    r"""``data`` with what export needs to go back to the files: each point's index in
    its file (``node_id``), the run's ``origin`` and the manifest's ``length_scale``."""
    data["deformable"].node_id = torch.cat(sample["node_id"])
    data.origin = sample["origin"].view(1, 3)
    data.length_scale = torch.tensor([float(manifest["runs"]["length_scale"])], dtype=torch.float64)
    return data


def original_meshes(meshes: dict, sample: dict, schema: SceneSchema,
                    cell_fields: Optional[dict] = None) -> dict[str, SolidMesh]:
    r"""Per deformable solid, its original mesh as :func:`~torch_unisoma.datasets.run_reader.read_run` kept it (``item["meshes"]``);
    ``cell_fields`` (solid → names, as a checkpoint keeps them) says which targets are
    cell data where the files cannot (a new design has no results)."""
    out = {}
    for solid, m in meshes.items():
        cells = [(kind, index.numpy()) for kind, index in m["cells"]]
        used = sample["node_id"][schema.deformable.index(solid)].numpy()
        names = cell_fields.get(solid, ()) if cell_fields is not None else m.get("cell_fields", ())
        out[solid] = SolidMesh(m["path"], m["points"].numpy(), cells, used=used, cell_fields=tuple(names))
    return out
