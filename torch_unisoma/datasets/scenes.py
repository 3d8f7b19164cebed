r"""A dataset of multi-solid scenes held as per-object arrays, assembled into
``HeteroData`` items on access. The paper loaders and the simulated scenes
both store their samples this way, so long-time and rollout items (and whole
trajectories for rollout evaluation) are built by one piece of code.

One *sample* is a dict of float32 tensors:

- ``deformable``: list of ``[T, N_i, 3]`` positions per frame (``T = 2`` for a
  long-time sample stored as input and target frame);
- ``rigid``: list of ``[T, M_j, 3]`` positions per frame;
- ``extra``: list of ``[T, N_i, Q]`` per-point target quantities besides
  displacement (stress, PEEQ), or ``None``;
- ``loads``: for each load of the schema, ``[T, L_j, 3]`` positions of its points
  and optionally ``load_motion`` ``[T, L_j, 3]`` when the motion is not the
  difference of consecutive frames (the stamping sets' ``p + c``);
- ``inputs`` (optional): list of ``[T, N_i, F]`` per-point input fields besides
  the coordinates, appended to the features at the input frame.
"""
from __future__ import annotations

from typing import Optional, Sequence

import torch
from torch import Tensor
from torch_geometric.data import HeteroData

from ..data.scene import make_scene
from ..data.schema import SceneSchema
from ..transforms.knn import ObjectKNNGraph

__all__ = ["scene_from_frames", "trajectory_length"]


def trajectory_length(sample: dict) -> int:
    return int(sample["deformable"][0].size(0))


def _load_features(sample: dict, j: int, t: int, target: int) -> Tensor:
    points = sample["loads"][j]
    p = points[t]
    motion = sample.get("load_motion")
    if motion is not None and motion[j] is not None:
        return torch.cat([p, motion[j][t]], dim=1)
    return torch.cat([p, points[target] - p], dim=1)


def scene_from_frames(schema: SceneSchema, sample: dict, t: int, target: int,
                      knn: Optional[ObjectKNNGraph] = None) -> HeteroData:
    r"""The scene at frame ``t`` with targets at frame ``target``: inputs are the
    positions at ``t``; loads ``[p_t, p_target − p_t]`` (or the stored motion);
    targets the displacement ``x_target − x_t`` and the extra quantities at
    ``target``.
    """
    deformable = [frames[t] for frames in sample["deformable"]]
    if sample.get("inputs") is not None:
        deformable = [torch.cat([pos, fields[t]], dim=1) for pos, fields in zip(deformable, sample["inputs"])]
    targets = []
    extras = sample.get("extra") or [None] * len(deformable)
    for frames, extra in zip(sample["deformable"], extras):
        parts = [frames[target] - frames[t]]
        if extra is not None:
            parts.append(extra[target])
        targets.append(torch.cat(parts, dim=1))
    rigid = [frames[t] for frames in sample["rigid"]]
    loads = [_load_features(sample, j, t, target) for j in range(schema.num_loads)]
    positions = [frames[t] for frames in sample["deformable"]]
    data = make_scene(schema, deformable, rigid, loads, deformable_pos=positions, targets=targets)
    return knn(data) if knn is not None else data


def frame_pairs(lengths: Sequence[int]) -> list[tuple[int, int]]:
    """(trajectory, frame) of every transition t → t+1, trajectory-major."""
    return [(i, t) for i, n in enumerate(lengths) for t in range(n - 1)]
