r"""A dataset of your own FE runs: a folder of runs described by one TOML manifest.

Each run is a folder holding, for every solid, its frames (one file per frame,
a ``.pvd``, an XDMF time series, an Exodus file with every step or a ``.vtm``; see
:mod:`torch_unisoma.io.series`) and, for every tool, its surface and motion.
The manifest says once how to read them all::

    [schema]
    deformable = ["plate"]
    rigid = ["punch"]
    loads = ["punch"]
    contacts = [["plate", "punch"]]

    [runs]
    folders = "run_*"            # run folders, relative to the manifest's folder (a glob or a list)
    eval = 0.125                 # a fraction of the runs, or a list of run names
    test = ["run_007"]
    seed = 0                     # for fractions
    length_scale = 1e-3          # metres per file unit (the files are in mm)

    [samples]
    task = "longtime"            # or "rollout"; or a list of both
    input_frame = 0              # a frame number, as the file names number them
    target_frame = "max_load"    # "last", "max_load" (tools furthest from the input) or a frame number

    [solids.plate]
    file = "plate_{frame:03d}.vtu"   # in each run folder
    displacement = "U"           # point positions of frame t = mesh points + U(t)
    targets = ["S"]              # further targets (point data, or cell data averaged onto points)
    inputs = []                  # further input fields, read at the input frame
    # block = "plate"            # the block of a .vtm, or an Exodus file's element block(s) by
    #                            # name or id; instance = "PLATE-1" for an Abaqus assembly

    [tools.punch]
    file = "punch.stl"           # a surface (trimesh) or mesh (meshio), or a {frame} pattern
    points = 200                 # exactly this many surface points (default: its vertices)
    translation = "punch.csv"    # per frame [T, 3] (row k: the k-th frame): a CSV/NPY in the run folder, or an inline list
    # transform = "punch_rt.npy" # per frame rigid transforms [T, 4, 4] (or [T, 12] / [T, 16] in a CSV)
    # displacement = "U"         # for a tool given as a mesh series with a displacement field

Every key and value is checked when the manifest is read (its type, its range;
unknown keys are errors naming the key), every file where it is read; a bad run
is one error naming the run, the file and the field, and a degenerate run (its
target equals its input, a load that never moves) is refused. Paths are relative
to the manifest's folder (tool and solid files to each run folder). Frames are
numbered as the file names of a ``{frame}`` pattern number them (``plate_001.vtu``
is frame 1); other series (``.pvd``, XDMF, Exodus, ``.vtm``) count their frames from
0 in time order; rows of a motion table are the frames in order.

Runs process into ``processed/<manifest name>/`` next to the manifest (or under
``root``), one file per run, written atomically, each keyed by the manifest's
reading settings and the size and time of every file in its run folder: changing,
adding or removing one run's files reprocesses that run only, in place, and the
processed files of runs no longer matched are removed. An interrupted processing
resumes.

Coordinates are read in float64, and each run's origin (the centre of its
first solid's bounding box at the input frame) is subtracted before the
float32 scene is built; :meth:`FileRuns.export` writes predictions back onto
each solid's original mesh, cells and numbering, in file units and
coordinates: as point data, and a target that the files store on cells also
as cell data (each cell the mean of its nodes).
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import os.path as osp
import shutil
from typing import Callable, Iterator, Optional

import torch
from torch_geometric.data import HeteroData
from tqdm.auto import tqdm

from ..data.units import unit_name
from ..io.write import export_scene
from ..utils.atomic import atomic_path
from ..utils.signals import interrupts_deferred
from .base import SPLITS, SceneDataset, load_processed
from .manifest import processing_key, read_manifest, run_folders, split_runs
from .run_files import original_meshes, with_file_frame
from .run_reader import read_run, target_frame
from ..data.quantity import Quantity

__all__ = ["FileRuns"]

# bumped when the processed form of a run changes, so that older files are rebuilt
_FORMAT = 2
_NOT_RUNS = {"pre_transform.pt", "pre_filter.pt"}       # what PyG keeps beside the runs


def _run_key(folder: str, settings: str) -> str:
    r"""The manifest's reading settings and the relative path, size and time of every file in ``folder``."""
    digest = hashlib.sha1(f"{_FORMAT}:{settings};".encode())
    for dirpath, dirnames, files in os.walk(folder):
        dirnames.sort()
        for name in sorted(files):
            path = osp.join(dirpath, name)
            try:
                stat = os.stat(path)
                record = f"{osp.relpath(path, folder)}:{stat.st_size}:{stat.st_mtime_ns};"
            except OSError:             # a broken link: its reading names it, if the manifest uses it
                record = f"{osp.relpath(path, folder)}:missing;"
            digest.update(record.encode())
    return digest.hexdigest()[:16]


class FileRuns(SceneDataset):
    r"""Scenes from a folder of your own FE runs, described by a TOML manifest
    (see the module docstring for its keys).

    Items follow the scene contract. Targets are the displacement from the
    input frame to the target frame (or the next frame, for rollouts) and the
    manifest's ``targets`` fields; inputs are the coordinates and its ``inputs``
    fields. Items also carry ``origin`` and ``length_scale``, and
    ``data['deformable'].node_id`` (each point's index in its file), which
    :meth:`export` uses.

    Args:
        manifest (str): the TOML manifest.
        split (str, optional): ``'train'``, ``'eval'`` or ``'test'``. (default: ``'train'``)
        task (str, optional): ``'longtime'`` or ``'rollout'``; ``None`` takes the
            manifest's first. (default: ``None``)
        k (int, optional): kNN neighbours of the mesh edges. (default: ``3``)
        root (str, optional): where ``processed/`` goes. (default: the manifest's folder)
        progress (bool, optional): show a progress bar while processing. (default: ``True``)
        transform (callable, optional): applied to every item on access.
        pre_transform (callable, optional): applied once to every long-time item (after its
            mesh edges), or per step to rollout items (see :class:`SceneDataset`).
        pre_filter (callable, optional): keeps an item (long-time) or a run (rollout, asked
            of its first frame) when it returns ``True``.
    """

    def __init__(self, manifest: str, split: str = "train", task: Optional[str] = None, k: Optional[int] = 3,
                 root: Optional[str] = None, progress: bool = True, transform: Optional[Callable] = None,
                 pre_transform: Optional[Callable] = None, pre_filter: Optional[Callable] = None) -> None:
        self.manifest = read_manifest(manifest)
        self.schema = self.manifest["schema"]
        self.tasks = self.manifest["samples"]["task"]
        self.progress = progress
        self._runs = run_folders(self.manifest)
        self._names = [osp.basename(p) for p in self._runs]
        if len(set(self._names)) != len(self._names):
            raise ValueError(f"manifest {self.manifest['path']!r}: run folders must have distinct names")
        self._split_runs = split_runs(self.manifest, self._names)[split] if split in SPLITS else []
        self._refreshed = False
        self._cache_root = osp.abspath(osp.expanduser(root or self.manifest["folder"]))
        with self._writing():         # before PyG makes it, so that a folder that cannot be is named
            os.makedirs(self.processed_dir, exist_ok=True)
        # PyG processes when the index is missing; _refresh() then brings every run up to date
        super().__init__(self._cache_root, split, task or self.tasks[0], k, transform, pre_transform, pre_filter,
                         log=False)
        if not self._refreshed:
            self._refresh()
        if not self._split_runs:
            raise ValueError(f"manifest {self.manifest['path']!r}: the {split} split has no runs "
                             f"(runs: {self._names}; set runs.eval / runs.test)")
        loaded = [load_processed(self._run_path(n)) for n in self._split_runs]
        self.samples = [item["sample"] for item in loaded]
        self._meshes = [item["meshes"] for item in loaded]
        info = loaded[0]["info"]
        self.quantities = tuple(Quantity(name, tuple(cols)) for name, cols in info["quantities"])
        self._in_channels = info["in_channels"]
        self._index()

    # -- PyG's raw / processed pattern, one processed file per run ---------------------
    @property
    def processed_dir(self) -> str:
        return osp.join(self._cache_root, "processed", osp.splitext(osp.basename(self.manifest["path"]))[0])

    @property
    def raw_file_names(self) -> list[str]:
        return []

    @property
    def processed_file_names(self) -> list[str]:
        return ["index.json"]

    def _run_path(self, name: str) -> str:
        return osp.join(self.processed_dir, f"{name}.pt")

    def process(self) -> None:
        self._refresh()

    def _unwritable(self, error: OSError) -> ValueError:
        return ValueError(f"the processed runs cannot be written to {self.processed_dir!r} "
                          f"({error.strerror or error}): set data.cache (FileRuns(root=...)) to a writable folder "
                          "for them")

    def _read_index(self) -> dict:
        path = osp.join(self.processed_dir, "index.json")
        try:
            with open(path) as f:
                index = json.load(f)
            return index if isinstance(index, dict) and index.get("format") == _FORMAT else {}
        except (OSError, ValueError):      # missing or cut short: every run is checked again
            return {}

    def _write_index(self, index: dict) -> None:
        with atomic_path(osp.join(self.processed_dir, "index.json")) as tmp:
            with open(tmp, "w") as f:
                json.dump(index, f, indent=1)

    @contextlib.contextmanager
    def _writing(self) -> Iterator[None]:
        r"""A failure to write the processed files is one error naming the folder (reading
        a run is outside: its own errors name the run)."""
        try:
            yield
        except OSError as error:
            raise self._unwritable(error) from None

    def _refresh(self) -> None:
        r"""Reprocesses the runs whose files or reading settings changed (only those), removes
        what no matched run needs, and checks that every run gives the same fields."""
        self._refreshed = True
        settings = processing_key(self.manifest)
        runs = self._read_index().get("runs", {})
        keys = {name: _run_key(folder, settings) for name, folder in zip(self._names, self._runs)}
        todo = [(name, folder) for name, folder in zip(self._names, self._runs)
                if runs.get(name, {}).get("key") != keys[name] or not osp.exists(self._run_path(name))]
        index = {"format": _FORMAT, "manifest": self.manifest["path"], "runs": runs}
        for name, folder in tqdm(todo, desc="reading runs", unit="run", disable=not (self.progress and todo)):
            item = read_run(self.manifest, name, folder)
            # after every run, its file and the index that lists it: Ctrl-C waits for both,
            # so an interruption loses at most the run being read
            with self._writing(), interrupts_deferred():
                with atomic_path(self._run_path(name)) as tmp:
                    torch.save(item, tmp)
                runs[name] = {"key": keys[name], "info": json.loads(json.dumps(item["info"])),
                              "fields": item["fields"]}
                self._write_index(index)
        with self._writing():
            self._remove_stale(runs)
            self._write_index(index)
        self._check_runs_agree(runs)

    def _remove_stale(self, runs: dict) -> None:
        for name in [n for n in runs if n not in self._names]:
            del runs[name]
        for file in os.listdir(self.processed_dir):
            if file.endswith(".pt") and file not in _NOT_RUNS and file[:-3] not in runs:
                os.remove(osp.join(self.processed_dir, file))
        # the cache layout before one file per run: processed/files_<digest>/ of this manifest
        parent = osp.dirname(self.processed_dir)
        for old in os.listdir(parent):
            record = osp.join(parent, old, "manifest.json")
            if old.startswith("files_") and osp.isfile(record):
                try:
                    with open(record) as f:
                        mine = json.load(f).get("path") == self.manifest["path"]
                except (OSError, ValueError):
                    mine = False
                if mine:
                    shutil.rmtree(osp.join(parent, old), ignore_errors=True)

    def _check_runs_agree(self, runs: dict) -> None:
        r"""Every run must give the same fields and widths; the odd run is the one that
        differs from most (from the first run, on a tie), named with its file."""
        groups: dict[str, list[str]] = {}
        for name in self._names:
            groups.setdefault(json.dumps(runs[name]["info"], sort_keys=True), []).append(name)
        if len(groups) == 1:
            return
        usual = max(groups.values(), key=lambda names: (len(names), -self._names.index(names[0])))
        odd = next(name for name in self._names if name not in usual)
        mine, theirs = runs[odd]["fields"], runs[usual[0]]["fields"]
        for key in sorted(set(mine) | set(theirs)):
            solid, field = key.split(".", 1)
            if key not in mine or key not in theirs or mine[key][0] != theirs[key][0]:
                if key in mine and key in theirs:
                    raise ValueError(f"run {odd!r}: field {field!r} of solid {solid!r} has {mine[key][0]} "
                                     f"component(s) in {mine[key][1]!r}, but {theirs[key][0]} in the other "
                                     f"{len(usual)} run(s) (e.g. {theirs[key][1]!r})")
        raise ValueError(f"run {odd!r}: its fields give {runs[odd]['info']}, but the other {len(usual)} run(s) "
                         f"give {runs[usual[0]]['info']}")

    # -- items -------------------------------------------------------------------
    def target_frame(self, sample: dict) -> int:
        return target_frame(self.manifest, sample)

    @property
    def in_channels(self) -> dict[str, int]:
        return dict(self._in_channels)

    def _decorate(self, data: HeteroData, i: int) -> HeteroData:
        return with_file_frame(data, self.samples[i], self.manifest)

    def get(self, idx: int) -> HeteroData:
        data = super().get(idx)
        return self._decorate(data, int(data.trajectory))

    def trajectory(self, i: int) -> list[HeteroData]:
        return [self._decorate(d, i) for d in super().trajectory(i)]

    def frame(self, i: int, t: int) -> HeteroData:
        return self._decorate(super().frame(i, t), i)

    @property
    def units(self) -> str:
        r"""The files' length unit (from the manifest's ``length_scale``), which errors are reported in."""
        return unit_name(float(self.manifest["runs"]["length_scale"]))

    @property
    def run_names(self) -> list[str]:
        return list(self._split_runs)

    @property
    def cell_fields(self) -> dict[str, list[str]]:
        r"""Per deformable solid, the targets its files store on cells (export writes
        them back onto the cells too; checkpoints keep this for ``predict``)."""
        return {solid: list(m.get("cell_fields", ())) for solid, m in self._meshes[0].items()} if self._meshes else {}

    def meshes(self, i: int) -> dict:
        r"""The original meshes (:class:`~torch_unisoma.io.solids.SolidMesh`) of run ``i`` of this split."""
        return original_meshes(self._meshes[i], self.samples[i], self.schema)

    def export(self, data: HeteroData, prediction: torch.Tensor, directory: str, stem: Optional[str] = None,
               spread: Optional[torch.Tensor] = None) -> list[str]:
        r"""Writes ``prediction`` for item ``data`` onto its run's original meshes
        (every cell, the file's numbering, coordinates and units); see
        :func:`~torch_unisoma.io.export_scene`; ``stem`` names the files (default: the
        run's name and the item's frame, ``run_003_frame000``); ``spread`` an ensemble's
        standard deviation, written as ``std_*``."""
        i = int(data.trajectory)
        stem = stem or f"{self.samples[i]['name']}_frame{int(data.frame):03d}"
        return export_scene(data, self.schema, directory, prediction, self.quantities, stem=stem,
                            meshes=self.meshes(i), spread=spread)

    def __repr__(self) -> str:
        return (f"FileRuns({osp.basename(self.manifest['path'])!r}, split={self.split!r}, task={self.task!r}, "
                f"{len(self.samples)} runs, {len(self)} items)")
