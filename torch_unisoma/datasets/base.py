r"""The shared base of every dataset: samples of per-object arrays (see
:mod:`torch_unisoma.datasets.scenes`) served as long-time or rollout items."""
from __future__ import annotations

import bisect
from typing import Callable, Optional

import torch
from torch_geometric.data import Dataset, HeteroData

from ..data.schema import SceneSchema
from ..transforms.knn import ObjectKNNGraph
from .scenes import Quantity, scene_from_frames, trajectory_length

__all__ = ["SceneDataset", "load_processed"]

SPLITS = ("train", "eval", "test")
TASKS = ("longtime", "rollout")


def load_processed(path: str):
    r"""A processed file of a dataset; an unreadable one is a ``ValueError`` naming it."""
    try:
        return torch.load(path, weights_only=True)
    except Exception as error:  # truncated, foreign or from an incompatible version
        raise ValueError(f"processed file {path!r} cannot be read ({type(error).__name__}: {error}); "
                         "delete it and it is rebuilt from the raw files") from None


class SceneDataset(Dataset):
    r"""Items of a multi-solid dataset; subclasses fill ``self.samples``.

    ``task='longtime'``: item ``i`` is sample ``i``, input frame 0, target the
    sample's target frame. ``task='rollout'``: items are single transitions
    (trajectory ``i``, frame ``t`` → ``t + 1``) enumerated trajectory-major, and
    :meth:`trajectory` gives the frames of one trajectory for rollout evaluation.

    Items carry ``trajectory`` and ``frame`` (long scalars) besides the scene contract,
    with mesh edges built by :class:`~torch_unisoma.transforms.ObjectKNNGraph`
    (``k`` neighbours, ``None`` for none).
    """

    schema: SceneSchema
    quantities: tuple[Quantity, ...]
    tasks: tuple[str, ...] = TASKS

    def __init__(self, root: Optional[str], split: str, task: str, k: Optional[int] = 3,
                 transform: Optional[Callable] = None, log: bool = True) -> None:
        name = type(self).__name__
        if split not in SPLITS:
            raise ValueError(f"{name}: split must be one of {SPLITS}, got {split!r}")
        if task not in self.tasks:
            raise ValueError(f"{name}: task must be one of {self.tasks} for this dataset, got {task!r}")
        self.split, self.task = split, task
        self.knn = ObjectKNNGraph(k) if k else None
        self.samples: list[dict] = []
        self._starts: list[int] = []
        super().__init__(root, transform, log=log)

    # -- items --------------------------------------------------------------------
    def _index(self) -> None:
        """Call once ``self.samples`` is filled."""
        starts, total = [], 0
        for sample in self.samples:
            starts.append(total)
            total += trajectory_length(sample) - 1 if self.task == "rollout" else 1
        self._starts, self._len = starts, total

    def len(self) -> int:
        return self._len

    @property
    def in_channels(self) -> dict[str, int]:
        return {"deformable": 3, "rigid": 3, "load": 6}

    @property
    def out_channels(self) -> int:
        return 1 + max(c for q in self.quantities for c in q.columns)

    def target_frame(self, sample: dict) -> int:
        return trajectory_length(sample) - 1

    def get(self, idx: int) -> HeteroData:
        if self.task == "longtime":
            i, t = idx, 0
            target = self.target_frame(self.samples[i])
        else:
            i = bisect.bisect_right(self._starts, idx) - 1
            t = idx - self._starts[i]
            target = t + 1
        data = scene_from_frames(self.schema, self.samples[i], t, target, self.knn)
        data.trajectory = torch.tensor(i)
        data.frame = torch.tensor(t)
        return data

    def trajectory(self, i: int) -> list[HeteroData]:
        """Every transition of trajectory ``i`` in order (frame 0 → 1, 1 → 2, ...)."""
        sample = self.samples[i]
        return [scene_from_frames(self.schema, sample, t, t + 1, self.knn)
                for t in range(trajectory_length(sample) - 1)]

    @property
    def num_trajectories(self) -> int:
        return len(self.samples)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(split={self.split!r}, task={self.task!r}, {len(self)} items)"
