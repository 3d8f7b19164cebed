r"""The paper's seven datasets, read from a user's local copy of the published
pickles (``{root}/{name}_dataset_{split}.pkl`` or ``{root}/raw/...``).

One shared loader (:class:`PaperDataset`) reads every layout from a declarative
:class:`Layout`; the seven public classes only name theirs. Values equal the
authors' loaders up to float32 rounding: the same inputs, rigid points, load
features (the stamping sets' ``[p, p + c]``, the plate's stress ÷ 1e3), targets
and target frame.
"""
from __future__ import annotations

import hashlib
import os
import os.path as osp
import pickle
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np
import torch

from ..data.schema import SceneSchema
from .base import SceneDataset, load_processed
from ..data.quantity import Quantity
from ..io.pickles import write_frames_pickle
from ..utils.atomic import atomic_path

__all__ = [
    "Layout",
    "PaperDataset",
    "DeformingPlate",
    "CavityGrasping",
    "TissueManipulation",
    "RiceGrip",
    "BilateralStamping",
    "UnilateralStamping",
    "CavityExtruding",
    "PAPER_DATASETS",
]

DISPLACEMENT = Quantity("displacement", (0, 1, 2))


@dataclass(frozen=True)
class Layout:
    r"""How one published pickle stores its scenes.

    ``kind='frames'``: each solid has a key holding its positions per frame;
    loads are ``[p_t, p_target − p_t]`` of the moving solid. ``static`` rigids
    hold one ``(M, 3)`` array and a zero-motion load. ``kind='stamping'``:
    deformables have ``init_{s}_pos``/``final_{s}_pos``/``final_{s}_stress``/
    ``final_{s}_peeq``; a die ``(M, 6)`` is ``[p, c]`` (rigid ``p``, load
    ``[p, p + c]``), a die ``(M, 3)`` is static with no load.
    """

    name: str
    schema: SceneSchema
    keys: dict                        # solid name -> pickle key
    kind: str = "frames"
    tasks: tuple[str, ...] = ("longtime",)
    target: str = "last"              # 'last' | 'max_load' (long-time target frame)
    frames: Optional[int] = None      # frames the paper uses per trajectory
    static: tuple[str, ...] = ()      # rigids stored once, not per frame
    stress: Optional[tuple[str, float]] = None   # (key, scale) of a per-frame stress
    quantities: tuple[Quantity, ...] = (DISPLACEMENT,)

    def write(self, samples, path: str) -> str:
        r"""Writes samples of this package (``{'deformable', 'rigid', 'extra'}`` lists of
        per-frame tensors, as :class:`~torch_unisoma.datasets.SimulatedScenes` holds
        them) as a published pickle of this ``'frames'`` layout, the inverse of
        :func:`read_frames_sample`: see :func:`torch_unisoma.io.write_frames_pickle`."""
        if self.kind != "frames":
            raise ValueError(f"write_frames_pickle: layout {self.name!r} is {self.kind!r}, not 'frames'")
        return write_frames_pickle(path, samples, [self.keys[s] for s in self.schema.deformable],
                                   [self.keys[s] for s in self.schema.rigid],
                                   static=[self.keys[s] for s in self.static], stress=self.stress)


def _where(path: str, i: int, key: str) -> str:
    return f"{path}: sample {i}, key {key!r}"


def _get(sample, path: str, i: int, key: str):
    if not isinstance(sample, dict):
        raise ValueError(f"{path}: sample {i} is a {type(sample).__name__}, expected a dict of arrays")
    if key not in sample:
        raise ValueError(f"{_where(path, i, key)} is missing (the sample has {sorted(sample)})")
    return sample[key]


def _points(value, path: str, i: int, key: str, width: int = 3) -> np.ndarray:
    array = np.asarray(value, dtype=np.float32)
    if array.ndim != 2 or array.shape[1] != width:
        raise ValueError(f"{_where(path, i, key)}: expected shape (N, {width}), got {array.shape}")
    return array


def _frames(value, path: str, i: int, key: str) -> np.ndarray:
    try:
        frames = [_points(frame, path, i, f"{key}[{t}]") for t, frame in enumerate(value)]
    except TypeError as error:
        raise ValueError(f"{_where(path, i, key)}: expected a sequence of (N, 3) frames ({error})") from None
    if not frames:
        raise ValueError(f"{_where(path, i, key)}: has no frames")
    sizes = {f.shape[0] for f in frames}
    if len(sizes) > 1:
        raise ValueError(f"{_where(path, i, key)}: point count changes between frames ({sorted(sizes)})")
    return np.stack(frames)


def _per_point(value, n: int, path: str, i: int, key: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float32)
    if array.ndim == 2 and array.shape[1] == 1:
        array = array[:, 0]
    if array.shape != (n,):
        raise ValueError(f"{_where(path, i, key)}: expected shape ({n},) or ({n}, 1), got {array.shape}")
    return array


def _max_load_frame(rigid: np.ndarray) -> int:
    """The frame where the rigid's points are furthest (mean distance) from frame 0; first on ties."""
    distance = np.sqrt(((rigid - rigid[:1]) ** 2).sum(-1)).mean(-1)
    return int(np.argmax(distance))


def read_frames_sample(layout: Layout, sample, path: str, i: int, task: str, frames: Optional[int]) -> dict:
    schema = layout.schema
    deformable = {s: _frames(_get(sample, path, i, layout.keys[s]), path, i, layout.keys[s])
                  for s in schema.deformable}
    rigid = {}
    for s in schema.rigid:
        key = layout.keys[s]
        if s in layout.static:
            rigid[s] = _points(np.asarray(_get(sample, path, i, key)).reshape(-1, 3), path, i, key)
        else:
            rigid[s] = _frames(_get(sample, path, i, key), path, i, key)
    lengths = {s: f.shape[0] for s, f in deformable.items()}
    lengths.update({s: f.shape[0] for s, f in rigid.items() if s not in layout.static})
    length = min(lengths.values())
    if len(set(lengths.values())) > 1:
        raise ValueError(f"{path}: sample {i}: solids have different frame counts {lengths}")
    stress = None
    if layout.stress is not None:
        key, scale = layout.stress
        values = _get(sample, path, i, key)
        n = deformable[schema.deformable[0]].shape[1]
        stress = np.stack([_per_point(v, n, path, i, f"{key}[{t}]") for t, v in enumerate(values)]) * scale
        if stress.shape[0] != length:
            raise ValueError(f"{_where(path, i, key)}: {stress.shape[0]} frames, positions have {length}")
    if task == "rollout":
        wanted = frames or layout.frames or length
        if length < wanted:
            raise ValueError(f"{path}: sample {i}: trajectory has {length} frames, fewer than the {wanted} asked")
        keep = np.arange(wanted)
    else:
        moving = [s for s in schema.loads if s not in layout.static]
        target = _max_load_frame(rigid[moving[0]]) if layout.target == "max_load" else length - 1
        keep = np.array([0, target])
    tensor = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))  # noqa: E731
    rigid_frames = {s: (np.broadcast_to(r, (len(keep),) + r.shape) if s in layout.static else r[keep])
                    for s, r in rigid.items()}
    out = {
        "deformable": [tensor(deformable[s][keep]) for s in schema.deformable],
        "rigid": [tensor(rigid_frames[s]) for s in schema.rigid],
        "loads": [tensor(rigid_frames[s]) for s in schema.loads],
        "extra": None,
    }
    if stress is not None:
        out["extra"] = [tensor(stress[keep][:, :, None])]
    return out


def read_stamping_sample(layout: Layout, sample, path: str, i: int) -> dict:
    schema = layout.schema
    deformable, extra = [], []
    for s in schema.deformable:
        key = layout.keys[s]
        init = _points(_get(sample, path, i, f"init_{key}_pos"), path, i, f"init_{key}_pos")
        final = _points(_get(sample, path, i, f"final_{key}_pos"), path, i, f"final_{key}_pos")
        if final.shape != init.shape:
            raise ValueError(f"{_where(path, i, f'final_{key}_pos')}: shape {final.shape}, init has {init.shape}")
        n = init.shape[0]
        quantities = [_per_point(_get(sample, path, i, f"final_{key}_{q}"), n, path, i, f"final_{key}_{q}")
                      for q in ("stress", "peeq")]
        deformable.append(np.stack([init, final]))
        final_extra = np.stack(quantities, axis=1)
        extra.append(np.stack([np.zeros_like(final_extra), final_extra]))
    rigid, loads, motion = {}, {}, {}
    for s in schema.rigid:
        key = layout.keys[s]
        die = np.asarray(_get(sample, path, i, key), dtype=np.float32)
        width = 3 if s in layout.static else 6
        die = _points(die, path, i, key, width)
        p = die[:, :3]
        rigid[s] = np.stack([p, p])
        if s in schema.loads:
            loads[s] = np.stack([p, p])
            motion[s] = np.stack([p + die[:, 3:], p + die[:, 3:]])
    tensor = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))  # noqa: E731
    return {
        "deformable": [tensor(d) for d in deformable],
        "rigid": [tensor(rigid[s]) for s in schema.rigid],
        "loads": [tensor(loads[s]) for s in schema.loads],
        "load_motion": [tensor(motion[s]) for s in schema.loads],
        "extra": [tensor(e) for e in extra],
    }


class PaperDataset(SceneDataset):
    r"""A published dataset of the paper, read from ``root`` (see the module doc).

    Follows PyG's raw/processed pattern: the pickle is the raw file; the
    processed cache (``root/processed``) is keyed by the raw file's size and
    modification time, so it is rebuilt when the raw file changes. Nothing is
    downloaded: a missing file raises :class:`FileNotFoundError` saying where to
    put it.

    Args:
        root (str): folder holding ``{name}_dataset_{split}.pkl`` (or ``raw/`` with it).
        split (str, optional): ``'train'``, ``'eval'`` or ``'test'``. (default: ``'train'``)
        task (str, optional): ``'longtime'`` or ``'rollout'`` where the paper uses
            it; ``None`` takes the dataset's first. (default: ``None``)
        k (int, optional): kNN neighbours of the mesh edges; ``None`` for none. (default: ``3``)
        frames (int, optional): frames per rollout trajectory; ``None`` is the
            paper's. (default: ``None``)
        transform (callable, optional): applied to every item on access.
        pre_transform (callable, optional): applied once to every long-time item (after its
            mesh edges), or per step to rollout items (see :class:`SceneDataset`).
        pre_filter (callable, optional): keeps an item (long-time) or a trajectory
            (rollout, asked of its first frame) when it returns ``True``.
    """

    layout: Layout

    def __init__(self, root: str, split: str = "train", task: Optional[str] = None, k: Optional[int] = 3,
                 frames: Optional[int] = None, transform: Optional[Callable] = None,
                 pre_transform: Optional[Callable] = None, pre_filter: Optional[Callable] = None) -> None:
        self.schema = self.layout.schema
        self.quantities = self.layout.quantities
        self.tasks = self.layout.tasks
        self.frames = frames
        self._split_name = split
        super().__init__(root, split, task or self.layout.tasks[0], k, transform, pre_transform, pre_filter)
        self.samples = load_processed(self.processed_paths[0])
        self._index()

    @property
    def _raw_name(self) -> str:
        return f"{self.layout.name}_dataset_{self._split_name}.pkl"

    @property
    def raw_dir(self) -> str:
        nested = osp.join(self.root, "raw")
        return nested if osp.exists(osp.join(nested, self._raw_name)) else self.root

    @property
    def raw_file_names(self) -> list[str]:
        return [self._raw_name]

    @property
    def processed_dir(self) -> str:
        return osp.join(self.root, "processed")

    @property
    def processed_file_names(self) -> list[str]:
        path = osp.join(self.raw_dir, self._raw_name)
        stat = os.stat(path) if osp.exists(path) else None
        stamp = f"{stat.st_size}-{stat.st_mtime_ns}" if stat else "missing"
        digest = hashlib.sha1(stamp.encode()).hexdigest()[:10]
        return [f"{self.layout.name}_{self._split_name}_{self.task}_{self.frames or 'all'}_{digest}.pt"]

    def download(self) -> None:
        raise FileNotFoundError(
            f"{type(self).__name__}: {self._raw_name} not found in {self.root!r} or {osp.join(self.root, 'raw')!r}. "
            f"Nothing is downloaded: put the published pickle there (see the README's dataset section)."
        )

    def process(self) -> None:
        path = self.raw_paths[0]
        try:
            with open(path, "rb") as f:
                samples = pickle.load(f)
        except Exception as error:  # a corrupt pickle raises anything from ValueError to KeyError
            raise ValueError(f"{path}: not a readable pickle ({type(error).__name__}: {error})") from None
        if not hasattr(samples, "__len__") or len(samples) == 0:
            raise ValueError(f"{path}: expected a non-empty list of samples")
        if self.layout.kind == "stamping":
            out = [read_stamping_sample(self.layout, s, path, i) for i, s in enumerate(samples)]
        else:
            out = [read_frames_sample(self.layout, s, path, i, self.task, self.frames) for i, s in enumerate(samples)]
        os.makedirs(self.processed_dir, exist_ok=True)
        with atomic_path(self.processed_paths[0]) as tmp:
            torch.save(out, tmp)


def _schema(deformable, rigid, loads, contacts) -> SceneSchema:
    return SceneSchema(deformable=deformable, rigid=rigid, loads=loads, contacts=contacts)


_STAMP_QUANTITIES = (DISPLACEMENT, Quantity("stress", (3,)), Quantity("peeq", (4,)))
_DIES = [f"die2_{i}" for i in range(1, 17)]
_GRIPPERS = [f"gripper{i}" for i in range(1, 5)]

LAYOUTS = {
    "deforming_plate": Layout(
        "deforming_plate", _schema(["plate"], ["actuator"], ["actuator"], [("plate", "actuator")]),
        {"plate": "deformable_solid_pos", "actuator": "rigid_solid_pos"},
        target="max_load", stress=("deformable_solid_stress", 1e-3),
        quantities=(DISPLACEMENT, Quantity("stress", (3,)))),
    "cavity_grasping": Layout(
        "cavity_grasping",
        _schema(["cavity"], ["jaw1", "jaw2"], ["jaw1", "jaw2"], [("cavity", "jaw1"), ("cavity", "jaw2")]),
        {"cavity": "tissue_mesh_positions", "jaw1": "gripper_position_1", "jaw2": "gripper_position_2"},
        tasks=("longtime", "rollout"), frames=105),
    "tissue_manipulation": Layout(
        "tissue_manipulation",
        _schema(["tissue"], ["gripper", "grasp_point"], ["gripper", "grasp_point"],
                [("tissue", "gripper"), ("tissue", "grasp_point")]),
        {"tissue": "tissue_mesh_positions", "gripper": "gripper_position", "grasp_point": "grasping_position"},
        tasks=("longtime", "rollout"), frames=105, static=("grasp_point",)),
    "rice_grip": Layout(
        "rice_grip",
        _schema(["rice"], ["gripper1", "gripper2"], ["gripper1", "gripper2"],
                [("rice", "gripper1"), ("rice", "gripper2")]),
        {"rice": "rice_positions", "gripper1": "gripper_1_positions", "gripper2": "gripper_2_positions"},
        tasks=("rollout",), frames=41),
    "bilateral_stamping": Layout(
        "bilateral_stamping",
        _schema(["metal", "rubber"], ["die1", "die2"], ["die1", "die2"],
                [("metal", "rubber"), ("metal", "die1"), ("metal", "die2"), ("rubber", "die1"), ("rubber", "die2")]),
        {"metal": "metal", "rubber": "rubber", "die1": "die_1_pos", "die2": "die_2_pos"},
        kind="stamping", quantities=_STAMP_QUANTITIES),
    "unilateral_stamping": Layout(
        "unilateral_stamping",
        _schema(["metal", "rubber"], ["die1"] + _DIES, _DIES,
                [("metal", "rubber"), ("metal", "die1")] + [("metal", d) for d in _DIES]),
        {"metal": "metal", "rubber": "rubber", "die1": "die_1_pos",
         **{d: f"die_2-{i}_pos" for i, d in enumerate(_DIES, 1)}},
        kind="stamping", static=("die1",), quantities=_STAMP_QUANTITIES),
    "cavity_extruding": Layout(
        "cavity_extruding",
        _schema(["outer", "middle", "inner"], _GRIPPERS, _GRIPPERS,
                [("outer", "middle"), ("middle", "inner")] + [("outer", g) for g in _GRIPPERS]),
        {"outer": "cavity_1_pos", "middle": "cavity_2_pos", "inner": "cavity_3_pos",
         **{g: f"gripper_{i}_pos" for i, g in enumerate(_GRIPPERS, 1)}},
        tasks=("rollout",), frames=121),
}


class DeformingPlate(PaperDataset):
    r"""The paper's Deforming Plate (``deforming_plate``): a plate pressed by an actuator;
    long-time prediction of displacement and stress. See :class:`PaperDataset` for the
    arguments."""

    layout = LAYOUTS["deforming_plate"]


class CavityGrasping(PaperDataset):
    r"""The paper's Cavity Grasping (``cavity_grasping``): a cavity grasped by two jaws;
    long-time prediction and rollout. See :class:`PaperDataset` for the arguments."""

    layout = LAYOUTS["cavity_grasping"]


class TissueManipulation(PaperDataset):
    r"""The paper's Tissue Manipulation (``tissue_manipulation``): tissue pulled by a
    gripper at a grasp point; long-time prediction and rollout. See :class:`PaperDataset`
    for the arguments."""

    layout = LAYOUTS["tissue_manipulation"]


class RiceGrip(PaperDataset):
    r"""The paper's Rice Grip (``rice_grip``): rice squeezed by two grippers; rollout.
    See :class:`PaperDataset` for the arguments."""

    layout = LAYOUTS["rice_grip"]


class BilateralStamping(PaperDataset):
    r"""The paper's Bilateral Stamping (``bilateral_stamping``): a metal sheet and a
    rubber pad between two dies; long-time prediction of displacement, stress and PEEQ.
    See :class:`PaperDataset` for the arguments."""

    layout = LAYOUTS["bilateral_stamping"]


class UnilateralStamping(PaperDataset):
    r"""The paper's Unilateral Stamping (``unilateral_stamping``): a metal sheet and a
    rubber pad stamped by one die and 16 die segments; long-time prediction of
    displacement, stress and PEEQ. See :class:`PaperDataset` for the arguments."""

    layout = LAYOUTS["unilateral_stamping"]


class CavityExtruding(PaperDataset):
    r"""The paper's Cavity Extruding (``cavity_extruding``): three nested cavities
    squeezed by four grippers; rollout. See :class:`PaperDataset` for the arguments."""

    layout = LAYOUTS["cavity_extruding"]


# every paper dataset by the name a configuration gives it (data.scene)
PAPER_DATASETS = {
    "deforming_plate": DeformingPlate,
    "cavity_grasping": CavityGrasping,
    "tissue_manipulation": TissueManipulation,
    "rice_grip": RiceGrip,
    "bilateral_stamping": BilateralStamping,
    "unilateral_stamping": UnilateralStamping,
    "cavity_extruding": CavityExtruding,
}
