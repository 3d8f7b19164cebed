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
from typing import Callable, Optional

import torch

from ..data.quantity import Quantity
from ..data.schema import SceneSchema
from ..utils.atomic import atomic_path
from .base import SceneDataset, load_processed
from .paper_layout import DISPLACEMENT, Layout, read_frames_sample, read_stamping_sample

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
