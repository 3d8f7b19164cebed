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
    folders = "run_*"            # run folders, relative to the manifest (a glob or a list)
    eval = 0.125                 # a fraction of the runs, or a list of run names
    test = ["run_007"]
    seed = 0                     # for fractions
    length_scale = 1e-3          # metres per file unit (the files are in mm)

    [samples]
    task = "longtime"            # or "rollout"; or a list of both
    input_frame = 0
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
    translation = "punch.csv"    # per frame [T, 3]: a CSV/NPY in the run folder, or an inline list
    # transform = "punch_rt.npy" # per frame rigid transforms [T, 4, 4] (or [T, 12] / [T, 16] in a CSV)
    # displacement = "U"         # for a tool given as a mesh series with a displacement field

Unknown keys are errors naming the key; a bad run names the run, the file and
the field. Runs process once into ``processed/`` next to the manifest (one file
per run, written atomically: an interrupted processing resumes), keyed by the
manifest and the size and time of every file in the run folders.

Coordinates are read in float64, and each run's origin (the centre of its
first solid's bounding box at the input frame) is subtracted before the
float32 scene is built; :meth:`FileRuns.export` writes predictions back onto
each solid's original mesh, cells and numbering, in file units and
coordinates: as point data, and a target that the files store on cells also
as cell data (each cell the mean of its nodes).
"""
from __future__ import annotations

import glob
import hashlib
import json
import os
import os.path as osp
import sys
import warnings
from typing import Any, Callable, Optional, Sequence

import numpy as np
import torch
from torch_geometric.data import HeteroData

from ..data.schema import SceneSchema
from ..data.validate import validate_scene
from ..io.exodus import is_exodus
from ..io.read import SolidMesh, read_tool
from ..io.series import read_frames
from .base import TASKS, SceneDataset, load_processed
from .scenes import Quantity, scene_from_frames, trajectory_length
from ..utils.atomic import atomic_path

__all__ = ["FileRuns", "read_manifest", "read_run", "target_frame", "with_file_frame", "original_meshes"]

_SECTIONS = {"schema", "runs", "samples", "solids", "tools"}
_RUNS = {"folders": None, "eval": 0.0, "test": 0.0, "seed": 0, "length_scale": 1.0}
_SAMPLES = {"task": "longtime", "input_frame": 0, "target_frame": "last"}
_SOLID = {"file": None, "displacement": None, "targets": [], "inputs": [], "block": None, "instance": None}
_TOOL = {"file": None, "points": None, "translation": None, "transform": None, "displacement": None,
         "block": None, "seed": 0}


def _toml(path: str) -> dict:
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    if not osp.isfile(path):
        raise FileNotFoundError(f"manifest {path!r} does not exist")
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"manifest {path!r}: not valid TOML: {error}") from None


def _section(path: str, where: str, given: Any, defaults: dict) -> dict:
    import difflib

    if not isinstance(given, dict):
        raise ValueError(f"manifest {path!r}: '{where}' must be a table, got {given!r}")
    for key in given:
        if key not in defaults:
            close = difflib.get_close_matches(key, list(defaults), n=1)
            hint = f" (did you mean '{where}.{close[0]}'?)" if close else ""
            raise ValueError(f"manifest {path!r}: unknown key '{where}.{key}'{hint}")
    return {**defaults, **given}


def read_manifest(path: str) -> dict:
    r"""The manifest at ``path``, defaults filled in and every key checked."""
    raw = _toml(path)
    for key in raw:
        if key not in _SECTIONS:
            raise ValueError(f"manifest {path!r}: unknown section '{key}' (sections: {sorted(_SECTIONS)})")
    if "schema" not in raw:
        raise ValueError(f"manifest {path!r}: missing section 'schema'")
    try:
        schema = SceneSchema.from_dict(raw["schema"])
    except (ValueError, TypeError) as error:
        raise ValueError(f"manifest {path!r}: [schema]: {error}") from None
    runs = _section(path, "runs", raw.get("runs", {}), _RUNS)
    if runs["folders"] is None:
        raise ValueError(f"manifest {path!r}: 'runs.folders' is required (a glob such as \"run_*\" or a list)")
    samples = _section(path, "samples", raw.get("samples", {}), _SAMPLES)
    tasks = [samples["task"]] if isinstance(samples["task"], str) else list(samples["task"])
    for task in tasks:
        if task not in TASKS:
            raise ValueError(f"manifest {path!r}: 'samples.task' must be 'longtime' or 'rollout' (or a list), "
                             f"got {task!r}")
    samples["task"] = tuple(tasks)
    target = samples["target_frame"]
    if not (isinstance(target, int) or target in ("last", "max_load")):
        raise ValueError(f"manifest {path!r}: 'samples.target_frame' must be 'last', 'max_load' or a frame "
                         f"number, got {target!r}")
    solids, tools = raw.get("solids", {}), raw.get("tools", {})
    out_solids, out_tools = {}, {}
    for name in schema.deformable:
        if name not in solids:
            raise ValueError(f"manifest {path!r}: no [solids.{name}] for deformable solid {name!r}")
        out_solids[name] = _section(path, f"solids.{name}", solids[name], _SOLID)
        if not out_solids[name]["file"]:
            raise ValueError(f"manifest {path!r}: 'solids.{name}.file' is required")
    for name in schema.rigid:
        if name not in tools:
            raise ValueError(f"manifest {path!r}: no [tools.{name}] for rigid solid {name!r}")
        tool = out_tools[name] = _section(path, f"tools.{name}", tools[name], _TOOL)
        if not tool["file"]:
            raise ValueError(f"manifest {path!r}: 'tools.{name}.file' is required")
        motions = [k for k in ("translation", "transform", "displacement") if tool[k] is not None]
        if len(motions) > 1:
            raise ValueError(f"manifest {path!r}: tools.{name} gives {motions}; give one motion")
    for where, table, known in (("solids", solids, schema.deformable), ("tools", tools, schema.rigid)):
        for name in table:
            if name not in known:
                raise ValueError(f"manifest {path!r}: [{where}.{name}] is not a {'deformable' if where == 'solids' else 'rigid'} "
                                 f"solid of the schema ({list(known)})")
    return {"path": osp.abspath(path), "folder": osp.dirname(osp.abspath(path)), "schema": schema, "runs": runs,
            "samples": samples, "solids": out_solids, "tools": out_tools}


def _run_folders(manifest: dict) -> list[str]:
    folders = manifest["runs"]["folders"]
    base = manifest["folder"]
    if isinstance(folders, str):
        found = sorted(p for p in glob.glob(osp.join(base, folders)) if osp.isdir(p))
        if not found:
            raise FileNotFoundError(f"manifest {manifest['path']!r}: no run folder matches "
                                    f"{osp.join(base, folders)!r}")
        return found
    out = []
    for name in folders:
        path = osp.join(base, name)
        if not osp.isdir(path):
            raise FileNotFoundError(f"manifest {manifest['path']!r}: run folder {path!r} does not exist")
        out.append(path)
    return out


def _split(manifest: dict, names: list[str]) -> dict[str, list[str]]:
    runs = manifest["runs"]
    order = np.random.default_rng(runs["seed"]).permutation(len(names))
    taken: dict[str, list[str]] = {}
    shuffled = [names[i] for i in order]
    for split in ("test", "eval"):
        value = runs[split]
        if isinstance(value, (list, tuple)):
            unknown = [v for v in value if v not in names]
            if unknown:
                raise ValueError(f"manifest {manifest['path']!r}: runs.{split} names unknown run(s) {unknown} "
                                 f"(runs: {names})")
            taken[split] = [v for v in names if v in value]
        elif isinstance(value, (int, float)) and not isinstance(value, bool) and 0 <= value < 1:
            claimed = set(sum(taken.values(), []))
            taken[split] = [v for v in shuffled if v not in claimed][:int(round(value * len(names)))]
        else:
            raise ValueError(f"manifest {manifest['path']!r}: runs.{split} must be a fraction in [0, 1) or a "
                             f"list of run names, got {value!r}")
    overlap = set(taken["test"]) & set(taken["eval"])
    if overlap:
        raise ValueError(f"manifest {manifest['path']!r}: run(s) {sorted(overlap)} are in both eval and test")
    used = set(taken["test"]) | set(taken["eval"])
    taken["train"] = [n for n in names if n not in used]
    for split in ("train", "eval", "test"):
        taken[split] = sorted(taken[split])
    return taken


def _table(value, folder: str, width: Sequence[int], what: str) -> np.ndarray:
    r"""Per-frame numbers from an inline list or a CSV / NPY file in the run folder."""
    if isinstance(value, str):
        path = osp.join(folder, value)
        if not osp.isfile(path):
            raise FileNotFoundError(f"{what}: file {path!r} does not exist")
        try:
            array = np.load(path) if path.endswith(".npy") else np.loadtxt(path, delimiter=",", ndmin=2,
                                                                            comments="#")
        except Exception as error:
            raise ValueError(f"{what}: cannot read {path!r}: {error}") from None
        source = path
    else:
        array, source = value, "the manifest"
    array = np.asarray(array, dtype=np.float64)
    if array.ndim == 1:
        array = array[None]
    flat = array.reshape(len(array), -1)
    if flat.shape[1] not in width:
        raise ValueError(f"{what}: {source} gives {flat.shape[1]} numbers per frame, expected "
                         f"{' or '.join(map(str, width))}")
    return flat


def _finite_field(frame: SolidMesh, key: str, what: str) -> np.ndarray:
    value = frame.field(key, what)
    if not np.all(np.isfinite(value)):
        raise ValueError(f"{what}: {frame.path!r}: field {key!r} has NaN or Inf")
    return value


def _frame_positions(frames: Sequence[SolidMesh], displacement: Optional[str], what: str) -> np.ndarray:
    r"""[T, N, 3] positions of a series: each frame's points, plus its ``displacement`` field if named."""
    if not displacement:
        return np.stack([f.points[f.used] for f in frames])
    out = []
    for frame in frames:
        value = _finite_field(frame, displacement, what)
        if value.shape[1] != 3:
            raise ValueError(f"{what}: {frame.path!r}: displacement field {displacement!r} has "
                             f"{value.shape[1]} components, expected 3")
        out.append(frame.points[frame.used] + value)
    return np.stack(out)


def _transforms(flat: np.ndarray, what: str) -> np.ndarray:
    r"""[T, 12] or [T, 16] rows → [T, 3, 4] rigid transforms (rotation checked)."""
    matrices = flat.reshape(len(flat), -1, 4)[:, :3, :]
    rotation = matrices[:, :, :3]
    error = np.abs(rotation @ rotation.transpose(0, 2, 1) - np.eye(3)).max()
    if error > 1e-4:
        raise ValueError(f"{what}: the transforms' 3 x 3 parts are not rotations (R R^T differs from I by {error:.2g})")
    return matrices


def target_frame(manifest: dict, sample: dict) -> int:
    r"""The frame (counted from the input frame) that a long-time item of ``sample`` predicts."""
    setting = manifest["samples"]["target_frame"]
    length = trajectory_length(sample)
    if setting == "last":
        return length - 1
    if setting == "max_load":
        if not sample["loads"]:
            return length - 1
        moved = torch.stack([(p - p[:1]).norm(dim=-1).mean(dim=-1) for p in sample["loads"]]).sum(0)
        return int(torch.argmax(moved))
    first = manifest["samples"]["input_frame"]
    frame = setting - first
    if not 0 < frame < length:
        raise ValueError(f"run {sample['name']!r}: target_frame {setting} is outside frames "
                         f"{first + 1}..{first + length - 1}")
    return frame


def with_file_frame(data: HeteroData, sample: dict, manifest: dict) -> HeteroData:
    r"""``data`` with what export needs to go back to the files: each point's index in
    its file (``node_id``), the run's ``origin`` and the manifest's ``length_scale``."""
    data["deformable"].node_id = torch.cat(sample["node_id"])
    data.origin = sample["origin"].view(1, 3)
    data.length_scale = torch.tensor([float(manifest["runs"]["length_scale"])], dtype=torch.float64)
    return data


def original_meshes(meshes: dict, sample: dict, schema: SceneSchema,
                    cell_fields: Optional[dict] = None) -> dict[str, SolidMesh]:
    r"""Per deformable solid, its original mesh as :func:`read_run` kept it (``item["meshes"]``);
    ``cell_fields`` (solid → names, as a checkpoint keeps them) says which targets are
    cell data where the files cannot (a new design has no results)."""
    out = {}
    for solid, m in meshes.items():
        cells = [(kind, index.numpy()) for kind, index in m["cells"]]
        used = sample["node_id"][schema.deformable.index(solid)].numpy()
        names = cell_fields.get(solid, ()) if cell_fields is not None else m.get("cell_fields", ())
        out[solid] = SolidMesh(m["path"], m["points"].numpy(), cells, used=used, cell_fields=tuple(names))
    return out


def read_run(manifest: dict, name: str, folder: str, design: bool = False) -> dict:
    r"""One run folder read as ``manifest`` (from :func:`read_manifest`) says:
    ``{"sample", "meshes", "info"}``; an error names the run, the file and the field.

    ``design=True`` reads a new design, a run without results: each solid only at
    the input frame (its ``displacement`` field there where the file has it, else its
    mesh points), no targets, and the frames from the tools' motion; the solids'
    later positions are unknown and stay at the input frame's.
    """
    try:
        return _read_run_unchecked(manifest, name, folder, design)
    except FileNotFoundError as error:
        raise FileNotFoundError(f"run {name!r}: {error}") from None
    except ValueError as error:
        raise ValueError(f"run {name!r}: {error}") from None


def _read_solid_frames(spec: dict, folder: str, what: str, first: int, design: bool) -> list[SolidMesh]:
    fields = [f for f in [spec["displacement"], *spec["targets"], *spec["inputs"]] if f]
    frames = read_frames(spec["file"], folder, what, spec["block"], spec["instance"], fields=fields)
    needed = first + 1 if design else first + 2
    if len(frames) < needed:
        raise ValueError(f"{what}: {spec['file']!r} gives {len(frames)} frame(s); "
                         + (f"a design needs its input frame {first}" if design
                            else f"a sample needs frames {first} and later (a new design without results "
                                 "is predicted by `predict`)"))
    frames = frames[first:first + 1] if design else frames[first:]
    base = frames[0]
    for t, frame in enumerate(frames):
        if len(frame.points) != len(base.points) or not np.array_equal(frame.used, base.used):
            raise ValueError(f"{what}: {frame.path!r} (frame {first + t}) has {len(frame.used)} points, "
                             f"but frame {first} has {len(base.used)}: every frame needs the same mesh")
    return frames


def _read_run_unchecked(manifest: dict, name: str, folder: str, design: bool) -> dict:
    m, schema = manifest, manifest["schema"]
    scale = float(m["runs"]["length_scale"])
    first = m["samples"]["input_frame"]
    solids, meshes, quantities, in_width = {}, {}, None, None
    for solid in schema.deformable:
        spec = m["solids"][solid]
        what = f"solid {solid!r}"
        frames = _read_solid_frames(spec, folder, what, first, design)
        base = frames[0]
        if base.num_orphans:
            warnings.warn(f"run {name!r}: {base.path}: {base.num_orphans} point(s) used by no cell dropped")
        given = spec["displacement"] if not design or base.has_field(spec["displacement"] or "") else None
        positions = _frame_positions(frames, given, what)
        targets = [] if design else spec["targets"]
        extra = [np.stack([_finite_field(f, key, what) for f in frames]) for key in targets]
        inputs = [np.stack([_finite_field(f, key, what) for f in frames]) for key in spec["inputs"]]
        q = [("displacement", [0, 1, 2])]
        column = 3
        for key, value in zip(targets, extra):
            q.append((key, list(range(column, column + value.shape[-1]))))
            column += value.shape[-1]
        if quantities is None:
            quantities = q
        elif [cols for _, cols in q] != [cols for _, cols in quantities]:
            raise ValueError(f"{what}: its targets {spec['targets']} give columns {q}, but the first solid's "
                             f"give {quantities}: every solid needs the same target widths")
        width = 3 + sum(v.shape[-1] for v in inputs)
        if in_width is not None and width != in_width:
            raise ValueError(f"{what}: its inputs give {width} channels, the first solid's {in_width}")
        in_width = width
        solids[solid] = (positions, extra, inputs, base)
    first_positions = solids[schema.deformable[0]][0]            # [T, N, 3]
    centre = (first_positions[0].min(0) + first_positions[0].max(0)) / 2
    to_scene = lambda p: torch.from_numpy(((p - centre) * scale).astype(np.float32))  # noqa: E731
    num_frames = len(first_positions)
    for solid, (positions, *_) in solids.items():
        if len(positions) != num_frames:
            raise ValueError(f"solid {solid!r}: {len(positions)} frames, but solid "
                             f"{schema.deformable[0]!r} has {num_frames}")
    tools = {tool: _read_tool(m, tool, folder, first) for tool in schema.rigid}
    if design:
        num_frames = _design_frames(tools)
        frames_of = lambda a: np.broadcast_to(a, (num_frames,) + a.shape[1:])  # noqa: E731
        solids = {solid: (frames_of(positions), extra, [frames_of(v) for v in inputs], base)
                  for solid, (positions, extra, inputs, base) in solids.items()}
    rigid = {}
    for tool, points in tools.items():
        if points.ndim == 2:                                                # a static tool
            points = np.broadcast_to(points, (num_frames,) + points.shape)
        if len(points) != num_frames:
            spec = m["tools"][tool]
            per_frame = _tool_per_frame(spec)
            raise ValueError(f"tool {tool!r}: {len(points)} frames (from {spec['file']!r}"
                             + (" and its motion" if not per_frame else "") + f"), but the solids have {num_frames}")
        rigid[tool] = points
    sample = {
        "deformable": [to_scene(solids[s][0]) for s in schema.deformable],
        "rigid": [to_scene(rigid[t]) for t in schema.rigid],
        "extra": ([torch.from_numpy(np.concatenate(solids[s][1], axis=-1).astype(np.float32))
                   for s in schema.deformable] if quantities and len(quantities) > 1 else None),
        "inputs": ([torch.from_numpy(np.concatenate(solids[s][2], axis=-1).astype(np.float32))
                    for s in schema.deformable] if in_width > 3 else None),
        "node_id": [torch.from_numpy(solids[s][3].used) for s in schema.deformable],
        "origin": torch.from_numpy(centre),
        "name": name,
    }
    sample["loads"] = [sample["rigid"][schema.rigid.index(n)] for n in schema.loads]
    for solid in schema.deformable:
        base = solids[solid][3]
        meshes[solid] = {"path": base.path, "points": torch.from_numpy(base.points),
                         "cells": [(kind, torch.from_numpy(index)) for kind, index in base.cells],
                         "cell_fields": [key for key in m["solids"][solid]["targets"] if base.stored_on_cells(key)]}
    info = {"quantities": quantities, "in_channels": {"deformable": in_width, "rigid": 3, "load": 6}}
    item = {"sample": sample, "meshes": meshes, "info": info}
    _check(manifest, item, design)
    return item


def _design_frames(tools: dict) -> int:
    r"""A design's frames: those of its tools' motion, on which every moving tool agrees."""
    lengths = {tool: len(points) for tool, points in tools.items() if points.ndim == 3}
    if not lengths:
        raise ValueError("a design's frames come from its tools' motion, but no tool moves "
                         "(give a tool a translation, transform or frame files)")
    if len(set(lengths.values())) > 1:
        raise ValueError(f"the tools' motions have different numbers of frames: {lengths}")
    return next(iter(lengths.values()))


def _tool_per_frame(spec: dict) -> bool:
    return "{frame" in spec["file"] or spec["file"].lower().endswith((".pvd", ".xdmf", ".xmf")) \
        or is_exodus(spec["file"])


def _read_tool(manifest: dict, tool: str, folder: str, first: int) -> np.ndarray:
    r"""A tool's points per frame [T, M, 3] from the input frame on, or [M, 3] for a static tool."""
    spec = manifest["tools"][tool]
    what = f"tool {tool!r}"
    if _tool_per_frame(spec):
        if spec["points"] is not None:
            raise ValueError(f"{what}: 'points' samples a single surface; frames from files give their own points")
        frames = read_frames(spec["file"], folder, what, spec["block"],
                             fields=[spec["displacement"]] if spec["displacement"] else [])[first:]
        return _frame_positions(frames, spec["displacement"], what)
    surface = read_tool(osp.join(folder, spec["file"]), spec["points"], seed=spec["seed"])
    if spec["translation"] is not None:
        offsets = _table(spec["translation"], folder, (3,), what)[first:]
        return surface[None] + offsets[:, None, :]
    if spec["transform"] is not None:
        matrices = _transforms(_table(spec["transform"], folder, (12, 16), what), what)[first:]
        return np.einsum("tij,nj->tni", matrices[:, :, :3], surface) + matrices[:, None, :, 3]
    if spec["displacement"]:
        raise ValueError(f"{what}: 'displacement' needs the tool's frames as files (a {{frame}} pattern, "
                         ".pvd, XDMF or Exodus)")
    return surface


def _check(manifest: dict, item: dict, design: bool = False) -> None:
    info = item["info"]
    sample = item["sample"]
    quantities = [Quantity(n, tuple(c)) for n, c in info["quantities"]]
    out_channels = None if design else 1 + max(c for q in quantities for c in q.columns)
    target = target_frame(manifest, sample)
    data = scene_from_frames(manifest["schema"], sample, 0, target)
    if design:
        del data["deformable"].y
    try:
        validate_scene(data, manifest["schema"], info["in_channels"], out_channels)
    except ValueError as error:
        raise ValueError(f"the scene at frames 0 -> {target}: {error}") from None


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
        self._runs = _run_folders(self.manifest)
        self._names = [osp.basename(p) for p in self._runs]
        if len(set(self._names)) != len(self._names):
            raise ValueError(f"manifest {self.manifest['path']!r}: run folders must have distinct names")
        self._key = self._fingerprint()        # the manifest and every file's size and time
        self._split_runs = _split(self.manifest, self._names)[split] if split in ("train", "eval", "test") else []
        # PyG processes when a run's file is missing; process() then reads only the missing runs
        super().__init__(root or self.manifest["folder"], split, task or self.tasks[0], k, transform,
                         pre_transform, pre_filter, log=False)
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

    # -- PyG's raw / processed pattern ---------------------------------------------
    def _fingerprint(self) -> str:
        digest = hashlib.sha1(open(self.manifest["path"], "rb").read())
        for folder in self._runs:
            for dirpath, _, files in sorted(os.walk(folder)):
                for name in sorted(files):
                    stat = os.stat(osp.join(dirpath, name))
                    digest.update(f"{osp.relpath(osp.join(dirpath, name), folder)}:{stat.st_size}:"
                                  f"{stat.st_mtime_ns};".encode())
        return digest.hexdigest()[:12]

    @property
    def processed_dir(self) -> str:
        return osp.join(self.root, "processed", f"files_{self._key}")

    @property
    def raw_file_names(self) -> list[str]:
        return []

    @property
    def processed_file_names(self) -> list[str]:
        return [f"{name}.pt" for name in self._names]

    def _run_path(self, name: str) -> str:
        return osp.join(self.processed_dir, f"{name}.pt")

    def download(self) -> None:
        pass

    def process(self) -> None:
        from tqdm.auto import tqdm

        os.makedirs(self.processed_dir, exist_ok=True)
        todo = [(n, p) for n, p in zip(self._names, self._runs) if not osp.exists(self._run_path(n))]
        info = None
        for name, folder in tqdm(todo, desc="reading runs", unit="run", disable=not self.progress):
            item = read_run(self.manifest, name, folder)
            if info is not None and item["info"] != info:
                raise ValueError(f"run {name!r}: its fields give {item['info']}, but other runs give {info}")
            info = item["info"]
            with atomic_path(self._run_path(name)) as tmp:
                torch.save(item, tmp)
        with open(osp.join(self.processed_dir, "manifest.json"), "w") as f:
            json.dump({k: v for k, v in self.manifest.items() if k != "schema"} | {"schema": self.schema.to_dict()},
                      f, indent=1, default=str)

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
    def run_names(self) -> list[str]:
        return list(self._split_runs)

    @property
    def cell_fields(self) -> dict[str, list[str]]:
        r"""Per deformable solid, the targets its files store on cells (export writes
        them back onto the cells too; checkpoints keep this for ``predict``)."""
        return {solid: list(m.get("cell_fields", ())) for solid, m in self._meshes[0].items()} if self._meshes else {}

    def meshes(self, i: int) -> dict:
        r"""The original meshes (:class:`~torch_unisoma.io.read.SolidMesh`) of run ``i`` of this split."""
        return original_meshes(self._meshes[i], self.samples[i], self.schema)

    def export(self, data: HeteroData, prediction: torch.Tensor, directory: str, stem: Optional[str] = None) -> list[str]:
        r"""Writes ``prediction`` for item ``data`` onto its run's original meshes
        (every cell, the file's numbering, coordinates and units); see
        :func:`~torch_unisoma.io.export_scene`."""
        from ..io.write import export_scene

        i = int(data.trajectory)
        stem = stem or f"{self.samples[i]['name']}_frame{int(data.frame):03d}"
        return export_scene(data, self.schema, directory, prediction, self.quantities, stem=stem,
                            meshes=self.meshes(i))

    def __repr__(self) -> str:
        return (f"FileRuns({osp.basename(self.manifest['path'])!r}, split={self.split!r}, task={self.task!r}, "
                f"{len(self.samples)} runs, {len(self)} items)")
