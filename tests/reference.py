r"""The authors' golden fixture as batched ``HeteroData`` (shared by tests and benchmarks)."""
from __future__ import annotations

from pathlib import Path

import torch
from torch_geometric.data import Batch, HeteroData

from torch_unisoma.compat import schema_from_reference_kwargs
from torch_unisoma.data import MESH_EDGE, make_scene

FIXTURE = Path(__file__).parent / "fixtures" / "reference_unisoma.pt"


def load_cases() -> dict[str, dict]:
    cases = torch.load(FIXTURE, weights_only=False)["cases"]
    return {case["name"]: case for case in cases}


def case_scenes(case: dict) -> list[HeteroData]:
    """One HeteroData per scene of the case, mesh edges as in the fixture."""
    schema = schema_from_reference_kwargs(case["reference_kwargs"])
    num_scenes = case["deformable"][0].size(0)
    scenes = []
    for b in range(num_scenes):
        data = make_scene(
            schema,
            deformable=[t[b] for t in case["deformable"]],
            rigid=[t[b] for t in case["rigid"]],
            loads=[t[b] for t in case["loads"]],
            targets=[t[b] for t in case["output"]],
        )
        offsets = [0]
        for t in case["deformable"][:-1]:
            offsets.append(offsets[-1] + t.size(1))
        # fixture columns: 0 the neighbour (source), 1 the centre (target)
        data[MESH_EDGE].edge_index = torch.cat(
            [idx[b].t() + off for idx, off in zip(case["edge_index"], offsets)], dim=1
        )
        data[MESH_EDGE].edge_attr = torch.cat([attr[b] for attr in case["edge_attr"]])
        scenes.append(data)
    return scenes


def case_batch(case: dict) -> Batch:
    return Batch.from_data_list(case_scenes(case))
