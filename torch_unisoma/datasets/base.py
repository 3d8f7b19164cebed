r"""The shared base of every dataset: samples of per-object arrays (see
:mod:`torch_unisoma.datasets.scenes`) served as long-time or rollout items."""
from __future__ import annotations

import bisect
import copy
from typing import Callable, Optional

import torch
from torch_geometric.data import Dataset, HeteroData

from ..data.schema import SceneSchema
from ..io.write import export_scene
from ..transforms.knn import ObjectKNNGraph
from ..data.quantity import Quantity
from .scenes import scene_from_frames, trajectory_length

__all__ = ["SceneDataset", "load_processed"]

SPLITS = ("train", "eval", "test")
TASKS = ("longtime", "rollout")
# every_increment: a frame is a sample once every solid has moved this share of its target-frame displacement
INCREMENT_MIN = 0.05


def load_processed(path: str):
    r"""A processed file of a dataset; an unreadable one is a ``ValueError`` naming it."""
    try:
        return torch.load(path, weights_only=True)
    except Exception as error:  # truncated, foreign or from an incompatible version
        raise ValueError(f"processed file {path!r} cannot be read ({type(error).__name__}: {error}); "
                         "delete it and it is rebuilt from the raw files") from None


class SceneDataset(Dataset):
    r"""Items of a multi-solid dataset; subclasses fill ``self.samples`` and call
    :meth:`_index`.

    ``task='longtime'``: item ``i`` is sample ``i``, input frame 0, target the
    sample's target frame. ``task='rollout'``: items are single transitions
    (trajectory ``i``, frame ``t`` → ``t + 1``) enumerated trajectory-major, and
    :meth:`trajectory` gives the frames of one trajectory for rollout evaluation.

    Items carry ``trajectory`` and ``frame`` (long scalars) besides the scene contract.
    Mesh edges come from a transform, :class:`~torch_unisoma.transforms.ObjectKNNGraph`
    (``k`` neighbours; ``None`` for none), followed by ``pre_transform``:

    - long-time inputs never move, so their items are built, pre-transformed (edges
      included) and filtered once, when the dataset is opened, and then kept;
    - rollout inputs move every step, so their items are built on access and get their
      edges (and ``pre_transform``) per step; ``pre_filter`` is asked of each
      trajectory's first frame.

    ``transform`` is applied to every item on access, as in PyG.
    """

    schema: SceneSchema
    quantities: tuple[Quantity, ...]
    tasks: tuple[str, ...] = TASKS
    units: str = "scene units"      # the length unit that errors are reported in
    _every_increment: bool = False  # long-time items from every frame (every_increment())

    def __init__(self, root: Optional[str], split: str, task: str, k: Optional[int] = 3,
                 transform: Optional[Callable] = None, pre_transform: Optional[Callable] = None,
                 pre_filter: Optional[Callable] = None, log: bool = True) -> None:
        name = type(self).__name__
        if split not in SPLITS:
            raise ValueError(f"{name}: split must be one of {SPLITS}, got {split!r}")
        if task not in self.tasks:
            raise ValueError(f"{name}: task must be one of {self.tasks} for this dataset, got {task!r}")
        self.split, self.task = split, task
        self.mesh_edges = ObjectKNNGraph(k) if k else None
        self.samples: list[dict] = []
        self._starts: list[int] = []
        self._items: Optional[list[HeteroData]] = None
        # not handed to PyG, whose processed files would record them: they act on the
        # items, which are assembled from the processed samples when the dataset opens
        super().__init__(root, transform, log=log)
        self.pre_transform, self.pre_filter = pre_transform, pre_filter

    # -- items --------------------------------------------------------------------
    def _index(self) -> None:
        """Call once ``self.samples`` is filled: applies ``pre_filter`` (and, for long-time
        items, builds and pre-transforms them once)."""
        if self.task == "longtime":
            items = [self._scene(i, 0, target) for i, sample in enumerate(self.samples)
                     for target in (self._loaded_frames(sample) if self._every_increment
                                    else [self.target_frame(sample)])]
            self._items = [item for item in items if self.pre_filter is None or self.pre_filter(item)]
            self._len = len(self._items)
            return
        if self.pre_filter is not None:
            self.samples = [s for i, s in enumerate(self.samples) if self.pre_filter(self._scene(i, 0, 1, s))]
        starts, total = [], 0
        for sample in self.samples:
            starts.append(total)
            total += trajectory_length(sample) - 1
        self._starts, self._len = starts, total

    def every_increment(self) -> "SceneDataset":
        r"""This dataset with long-time items from every recorded frame, not only the
        target frame: frame 0 → frame :math:`k` for each :math:`k \geq 1` (the tools where
        they are at increment :math:`k`, that increment's fields), so that a run of
        :math:`T` frames teaches up to :math:`T - 1` loads; frames at which a solid has not
        yet moved are left out (:meth:`_loaded_frames`). A new dataset over the same samples
        (this one is unchanged); itself for rollout items, for samples stored as two
        frames and when it already is."""
        if self.task != "longtime" or self._every_increment:
            return self
        other = copy.copy(self)
        other._every_increment = True
        other._index()
        return other

    def _loaded_frames(self, sample: dict) -> list[int]:
        r"""The frames :math:`k \geq 1` that :meth:`every_increment` makes items of: those at
        which every solid that the target frame moves has moved at least
        ``INCREMENT_MIN`` of that (L2 over its points). A frame before the tools touch a
        solid teaches nothing (the loss leaves out its zero targets) but costs a step, and
        a barely moved one has a relative error of little more than the simulation's noise."""
        target = self.target_frame(sample)
        frames = sample["deformable"]
        final = [float((f[target] - f[0]).norm()) for f in frames]
        return [k for k in range(1, trajectory_length(sample))
                if k == target or all(float((f[k] - f[0]).norm()) >= INCREMENT_MIN * top
                                      for f, top in zip(frames, final) if top > 0)]

    def _scene(self, i: int, t: int, target: int, sample: Optional[dict] = None) -> HeteroData:
        """Trajectory ``i`` at frame ``t`` with targets at ``target``: edges, then ``pre_transform``."""
        data = scene_from_frames(self.schema, self.samples[i] if sample is None else sample, t, target,
                                 self.mesh_edges)
        data.trajectory = torch.tensor(i)
        data.frame = torch.tensor(t)
        return self.pre_transform(data) if self.pre_transform is not None else data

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
        if self._items is not None:
            # a copy of the tensors too: a caller that edits an item in place leaves the cache intact
            return self._items[idx].clone()
        i = bisect.bisect_right(self._starts, idx) - 1
        t = idx - self._starts[i]
        return self._scene(i, t, t + 1)

    def trajectory(self, i: int) -> list[HeteroData]:
        """Every transition of trajectory ``i`` in order (frame 0 → 1, 1 → 2, ...)."""
        return [self._scene(i, t, t + 1) for t in range(trajectory_length(self.samples[i]) - 1)]

    def frame(self, i: int, t: int) -> HeteroData:
        """Trajectory ``i`` as it is at frame ``t`` (``t`` up to its last frame; targets zero):
        the solids and tools where they are then, for writing a rollout frame by frame."""
        return self._scene(i, t, t)

    def export(self, data: HeteroData, prediction: torch.Tensor, directory: str,
               stem: Optional[str] = None, spread: Optional[torch.Tensor] = None) -> list[str]:
        r"""Writes ``prediction`` for item ``data`` as VTU files ParaView opens
        (:func:`~torch_unisoma.io.export_scene`): the scene points, with the sample's
        tetrahedra where it has them. ``stem`` names the files (default: the split and
        the trajectory, and the frame for a rollout item, ``test003_frame007``); ``spread``
        an ensemble's standard deviation, written as ``std_*``."""
        i = int(data.trajectory)
        if stem is None:
            stem = f"{self.split}{i:03d}"
            if self.task == "rollout" or self._every_increment:
                stem += f"_frame{int(data.frame):03d}"
        return export_scene(data, self.schema, directory, prediction, self.quantities, stem=stem,
                            tets=self.samples[i].get("tets"), spread=spread)

    @property
    def num_trajectories(self) -> int:
        return len(self._items) if self._items is not None else len(self.samples)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(split={self.split!r}, task={self.task!r}, {len(self)} items)"
