r"""Built-in multi-solid scenes simulated with MuJoCo: runs with no download.

Samples are generated on first use into ``root`` (one file per sample, written
atomically, so an interrupted generation resumes where it stopped), on all
cores, with a progress bar; the same seed gives the same data. Needs the
``sim`` extra (``pip install torch_unisoma[sim]``, pinning ``mujoco==4.0.1``).
"""
from __future__ import annotations

import json
import os
import os.path as osp
import warnings
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from typing import Callable, Optional

import numpy as np
import torch

from .base import SceneDataset, load_processed
from ..data.quantity import Quantity
from .simulation.families import FAMILIES, tool_points
from .simulation.mujoco_run import run_scene  # imports MuJoCo on the first run only
from ..utils.atomic import atomic_path

__all__ = ["SimulatedScenes", "simulate_sample", "material_inputs", "MATERIAL_KEYS"]

# the material constants a family's solids may have, in the order they become input columns;
# the modulus enters as its logarithm (the families draw it log-uniformly over a decade)
MATERIAL_KEYS = ("young", "poisson", "yield")

_SPLIT_INDEX = {"train": 0, "eval": 1, "test": 2}
_OOD_PARTS = {"train": (0.0, 0.7), "eval": (0.0, 0.7), "test": (0.7, 1.0)}


def simulate_sample(scene: str, seed: int, split: str, index: int, cell: float, steps: int, frames: int,
                    ood: bool) -> dict:
    """Simulates sample ``index`` of ``split``; returns it as a dataset sample (tensors) plus its
    materials and the kinds of warning MuJoCo gave (``solver_warnings``). Raises
    ``RuntimeError`` naming the sample if the simulation diverged (non-finite positions,
    stress or plastic strain)."""
    family = FAMILIES[scene]
    rng = np.random.default_rng(np.random.SeedSequence([seed, _SPLIT_INDEX[split], index]))
    spec, materials = family.build(rng, cell, family.profile, steps, frames, _OOD_PARTS[split] if ood else None)
    out = run_scene(spec)
    tensor = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))  # noqa: E731
    deformable, extra = [], []
    for name in family.schema.deformable:
        solid = out["solids"][name]
        deformable.append(tensor(solid["pos"]))
        if family.extra:
            extra.append(tensor(np.stack([solid[q] for q in family.extra], axis=-1)))
    tools = {t.name: t for t in spec.tools}
    rigid = []
    for name in family.schema.rigid:
        shape = tool_points(tools[name], cell)                                  # [M, 3] about the centre
        rigid.append(tensor(out["tools"][name][:, None, :] + shape[None]))      # [F, M, 3]
    sample = {"deformable": deformable, "rigid": rigid, "loads": [rigid[family.schema.rigid.index(n)]
                                                                   for n in family.schema.loads],
              "extra": extra or None, "materials": materials,
              "tets": [torch.from_numpy(out["solids"][n]["tets"].astype(np.int64))
                       for n in family.schema.deformable],
              "solver_warnings": out["warnings"]}
    _check_finite(scene, seed, split, index, sample)
    return sample


def material_inputs(sample: dict, solids, keys) -> list[torch.Tensor]:
    r"""Each solid's material constants as input columns of its points, one per name of
    ``keys`` (``young`` as :math:`\ln E`; 0 where the solid has no such constant, the
    yield strain of an elastic insert): a list of [F, N, K] tensors, every frame and point
    the same (an expanded view). Stress is the modulus times a strain: without the modulus
    no model can give its size, which a family draws over a decade."""
    materials = sample.get("materials")
    if not materials:
        raise ValueError("SimulatedScenes: a sample has no materials (a cache written by an old version): "
                         "delete the cache folder and it is simulated again")
    out = []
    for name, frames in zip(solids, sample["deformable"]):
        constants = materials[name]
        row = [float(np.log(constants["young"])) if key == "young" else float(constants.get(key, 0.0))
               for key in keys]
        columns = torch.tensor(row, dtype=frames.dtype)
        out.append(columns.expand(frames.size(0), frames.size(1), len(keys)))
    return out


def _check_finite(scene: str, seed: int, split: str, index: int, sample: dict) -> None:
    """A simulation that diverged must not become a sample: it would train on NaN."""
    family = FAMILIES[scene]
    fields = [(f"deformable '{name}' positions", t) for name, t in zip(family.schema.deformable, sample["deformable"])]
    fields += [(f"deformable '{name}' {', '.join(family.extra)}", t)
               for name, t in zip(family.schema.deformable, sample["extra"] or [])]
    for what, t in fields:
        if not torch.isfinite(t).all():
            frame = int((~torch.isfinite(t)).flatten(1).any(1).nonzero()[0])
            raise RuntimeError(f"simulated {scene} sample {split} #{index} (seed {seed}): the simulation "
                               f"diverged, {what} are not finite from frame {frame}; try another "
                               f"seed, a smaller cell or more steps")


def _write_atomic(obj, path: str) -> None:
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def _generate_one(args) -> dict[str, int]:
    path, kwargs = args
    sample = simulate_sample(**kwargs)
    _write_atomic(sample, path)
    return sample["solver_warnings"]


def _warn_once(scene: str, split: str, samples: int, warned: list[dict[str, int]]) -> None:
    """One line for the MuJoCo warnings of a whole split, rather than a few per worker
    process that break the progress bar."""
    counts = Counter(kind for kinds in warned for kind in kinds)       # samples per kind
    if not counts:
        return
    known = all("ill-conditioned" in kind or "singular" in kind for kind in counts)
    listed = "; ".join(f"'{kind}' in {n} of {samples} samples" for kind, n in counts.items())
    warnings.warn(f"MuJoCo warned while simulating {scene} ({split}): {listed}. "
                  + ("This comes with stiff solids under the Newton solver, which then takes a slower path "
                     "for that step; " if known else "")
                  + "every sample was checked for finite results", RuntimeWarning, stacklevel=3)


class SimulatedScenes(SceneDataset):
    r"""Scenes of one built-in family (``'press'``, ``'grasp'``, ``'stamp'``,
    ``'layers'``; see :mod:`torch_unisoma.datasets.simulation.families` for the
    geometry, material and tool ranges), generated with MuJoCo on first use.

    Targets are the displacement and, where the family has them, the von Mises
    stress (Pa) and the equivalent plastic strain per point. Long-time items
    go from frame 0 to the frame of largest load (the tools furthest from their
    start); rollout items are the transitions between recorded frames.

    Args:
        root (str): cache folder (one subfolder per configuration).
        scene (str, optional): the family. (default: ``'press'``)
        split (str, optional): ``'train'``, ``'eval'`` or ``'test'``. (default: ``'train'``)
        task (str, optional): ``'longtime'`` or ``'rollout'``; ``None`` takes the
            family's first. (default: ``None``)
        num_samples (int, optional): samples in this split. (default: ``64``)
        seed (int, optional): the same seed gives the same data. (default: ``0``)
        ood (bool, optional): split by material, as the paper's OOD experiment: the
            first deformable's modulus (the inner layer's for ``layers``) is drawn from
            the lower 70 % of its log range for train/eval and the upper 30 % for test.
            (default: ``False``)
        cell (float, optional): mesh spacing in m. (default: ``0.004``)
        steps (int, optional): simulation steps of 10 ms. (default: ``100``)
        frames (int, optional): recorded frames. (default: ``11``)
        k (int, optional): kNN neighbours of the mesh edges. (default: ``3``)
        materials (bool, optional): give every point its solid's material constants
            (:math:`\ln E`, :math:`\nu`, the yield strain where the family has one) as
            input columns after its coordinates (:func:`material_inputs`); ``False`` gives
            the coordinates alone, as the paper's datasets do. (default: ``True``)
        workers (int, optional): processes; ``None`` uses every core. (default: ``None``)
        progress (bool, optional): show a progress bar. (default: ``True``)
        transform (callable, optional): applied to every item on access.
        pre_transform (callable, optional): applied once to every long-time item (after its
            mesh edges), or per step to rollout items (see :class:`SceneDataset`).
        pre_filter (callable, optional): keeps an item (long-time) or a trajectory
            (rollout, asked of its first frame) when it returns ``True``.
    """

    units = "m"

    def __init__(self, root: str, scene: str = "press", split: str = "train", task: Optional[str] = None,
                 num_samples: int = 64, seed: int = 0, ood: bool = False, cell: float = 0.004, steps: int = 100,
                 frames: int = 11, k: Optional[int] = 3, materials: bool = True, workers: Optional[int] = None,
                 progress: bool = True,
                 transform: Optional[Callable] = None, pre_transform: Optional[Callable] = None,
                 pre_filter: Optional[Callable] = None) -> None:
        if scene not in FAMILIES:
            raise ValueError(f"SimulatedScenes: scene must be one of {sorted(FAMILIES)}, got {scene!r}")
        if num_samples < 1:
            raise ValueError(f"SimulatedScenes: num_samples must be >= 1, got {num_samples}")
        family = FAMILIES[scene]
        self.family = family
        self.schema = family.schema
        self.tasks = family.tasks
        self.quantities = (Quantity("displacement", (0, 1, 2)),) + tuple(
            Quantity(q, (3 + i,)) for i, q in enumerate(family.extra))
        self.scene, self.seed, self.ood = scene, seed, ood
        self.num_samples, self.cell, self.steps, self.frames = num_samples, cell, steps, frames
        self.workers, self.progress = workers, progress
        # log=False: the simulation has its own progress bar (and resumes sample by sample)
        super().__init__(root, split, task or family.tasks[0], k, transform, pre_transform, pre_filter, log=False)
        self.samples = [load_processed(p) for p in self.sample_paths]
        # the constants any solid of the family has, in MATERIAL_KEYS' order
        present = {key for sample in self.samples for m in (sample.get("materials") or {}).values() for key in m}
        self.material_keys = tuple(k for k in MATERIAL_KEYS if k in present) if materials else ()
        if materials:
            for sample in self.samples:
                sample["inputs"] = material_inputs(sample, self.schema.deformable, self.material_keys)
        self._index()

    @property
    def in_channels(self) -> dict[str, int]:
        return {**super().in_channels, "deformable": 3 + len(self.material_keys)}

    @property
    def config_name(self) -> str:
        return (f"{self.scene}_seed{self.seed}_cell{self.cell:g}_steps{self.steps}_frames{self.frames}"
                + ("_ood" if self.ood else ""))

    @property
    def processed_dir(self) -> str:
        return osp.join(self.root, self.config_name)

    @property
    def raw_file_names(self) -> list[str]:
        return []

    @property
    def processed_file_names(self) -> list[str]:
        return [osp.basename(p) for p in self.sample_paths]

    @property
    def sample_paths(self) -> list[str]:
        return [osp.join(self.processed_dir, f"{self.split}_{i:05d}.pt") for i in range(self.num_samples)]

    def download(self) -> None:
        pass

    def process(self) -> None:
        os.makedirs(self.processed_dir, exist_ok=True)
        with open(osp.join(self.processed_dir, "config.json"), "w") as f:
            json.dump({"scene": self.scene, "seed": self.seed, "ood": self.ood, "cell": self.cell,
                       "steps": self.steps, "frames": self.frames}, f, indent=1)
        todo = [(p, dict(scene=self.scene, seed=self.seed, split=self.split, index=i, cell=self.cell,
                         steps=self.steps, frames=self.frames, ood=self.ood))
                for i, p in enumerate(self.sample_paths) if not osp.exists(p)]
        if not todo:
            return
        from tqdm.auto import tqdm

        bar = tqdm(total=len(todo), desc=f"simulating {self.scene} ({self.split})", disable=not self.progress,
                   unit="sample")
        workers = self.workers or os.cpu_count() or 1
        warned = []
        if workers == 1 or len(todo) == 1:
            for item in todo:
                warned.append(_generate_one(item))
                bar.update()
        else:
            with ProcessPoolExecutor(max_workers=min(workers, len(todo))) as pool:
                for kinds in pool.map(_generate_one, todo):
                    warned.append(kinds)
                    bar.update()
        bar.close()
        _warn_once(self.scene, self.split, len(todo), warned)

    def target_frame(self, sample: dict) -> int:
        rigid = sample["rigid"][0]
        distance = (rigid - rigid[:1]).norm(dim=-1).mean(dim=-1)           # [F]
        return int(torch.argmax(distance))

    def __repr__(self) -> str:
        return (f"SimulatedScenes(scene={self.scene!r}, split={self.split!r}, task={self.task!r}, "
                f"{self.num_samples} samples, {len(self)} items"
                + (f", inputs {list(self.material_keys)}" if self.material_keys else "") + ")")
