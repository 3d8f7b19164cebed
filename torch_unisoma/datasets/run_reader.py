r"""One run folder read as its manifest says: the solids' frames, the tools and their
motion, checked file by file, as one sample in the scene contract.

Every file is validated where it is read, so that an error names the run, the file
and the field once: NaN or infinite coordinates and fields in any frame used, a
field whose width changes from frame to frame, a frame with another mesh, a motion
table of the wrong width. A run whose sample is degenerate (its target equals its
input, a load that never moves) is refused here, rather than training on it until
an evaluation divides by zero.
"""
from __future__ import annotations

import contextlib
import os.path as osp
import warnings
from typing import Iterator, Optional, Sequence

import numpy as np
import torch

from ..data.validate import validate_scene
from ..io.solids import SolidMesh
from ..io.tools import read_tool
from ..io.series import frame_numbers, read_frames
from .constants import run_constants
from .manifest import per_frame_files
from ..data.quantity import Quantity
from .scenes import scene_from_frames, trajectory_length

__all__ = ["read_run", "target_frame"]

@contextlib.contextmanager
def _file(path: str) -> Iterator[None]:
    r"""Marks a failure while ``path`` is read with it, for the rare one that does not name it."""
    try:
        yield
    except Exception as error:
        if getattr(error, "reading", None) is None:
            error.reading = path
        raise


def _in_run(name: str, error: BaseException) -> str:
    message = str(error)
    if not isinstance(error, (ValueError, FileNotFoundError, ImportError)):
        # a failure no check foresaw (a permission, a reader's TypeError): its type and the file
        message = f"{type(error).__name__}: {getattr(error, 'strerror', None) or message}"
        path = getattr(error, "filename", None) or getattr(error, "reading", None)
        if path and str(path) not in message:
            message = f"{path!r}: {message}"
    prefix = f"run {name!r}: "
    return message if message.startswith(prefix) else prefix + message


def read_run(manifest: dict, name: str, folder: str, design: bool = False) -> dict:
    r"""One run folder read as ``manifest`` (from :func:`~torch_unisoma.datasets.manifest.read_manifest`)
    says: ``{"sample", "meshes", "info", "fields"}``; any failure is one error naming the
    run, the file and the field.

    ``design=True`` reads a new design, a run without results: each solid only at
    the input frame (its ``displacement`` field there where the file has it, else its
    mesh points), no targets, and the frames from the tools' motion; the solids'
    later positions are unknown and stay at the input frame's.
    """
    try:
        return _read_run(manifest, name, folder, design)
    except (KeyboardInterrupt, MemoryError):
        raise
    except FileNotFoundError as error:
        raise FileNotFoundError(_in_run(name, error)) from None
    except ImportError as error:
        raise ImportError(_in_run(name, error)) from None
    except Exception as error:  # bad data must end in one line, whatever a reader raised
        raise ValueError(_in_run(name, error)) from None


# -- solids ------------------------------------------------------------------------
def _series(spec: dict, folder: str, what: str, first: int, design: bool) -> tuple[list[SolidMesh], list[int], int]:
    r"""The frames of a solid from its input frame on (only that one for a design), their
    numbers, and the input frame's position in the whole series."""
    fields = [f for f in [spec["displacement"], *spec["targets"], *spec["inputs"]] if f]
    with _file(osp.join(folder, spec["file"])), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        frames = read_frames(spec["file"], folder, what, spec["block"], spec["instance"], fields=fields)
    _once_per_series(caught)
    numbers = frame_numbers(spec["file"], folder, len(frames))
    if first not in numbers:
        shown = f"{numbers[0]}..{numbers[-1]}" if len(numbers) > 1 else f"{numbers[0]}"
        raise ValueError(f"{what}: samples.input_frame = {first} is not one of its frames: {spec['file']!r} gives "
                         f"frame(s) {shown}" + ("" if "{frame" in spec["file"] else " (counted from 0)"))
    start = numbers.index(first)
    if not design and start + 1 >= len(frames):
        raise ValueError(f"{what}: {spec['file']!r} gives no frame after the input frame {first}: a sample needs "
                         "a later frame (a new design without results is predicted by `predict`)")
    frames, numbers = (frames[start:start + 1], numbers[start:start + 1]) if design else (frames[start:], numbers[start:])
    base = frames[0]
    for frame, number in zip(frames, numbers):
        if len(frame.points) != len(base.points) or not np.array_equal(frame.used, base.used):
            raise ValueError(f"{what}: {frame.path!r} (frame {number}) has {len(frame.used)} points, "
                             f"but frame {first} has {len(base.used)}: every frame needs the same mesh")
    return frames, numbers, start


def _once_per_series(caught: list) -> None:
    r"""A reader's warnings about the frames of one series, each kind once (with how many
    frames it concerns), not once per frame file."""
    kinds: dict = {}
    for w in caught:
        kinds.setdefault((w.category, w.filename, w.lineno), []).append(w)
    for (category, *_), found in kinds.items():
        more = f" (and {len(found) - 1} more of its frames)" if len(found) > 1 else ""
        warnings.warn(f"{found[0].message}{more}", category, stacklevel=4)


def _field(frames: Sequence[SolidMesh], key: str, what: str) -> np.ndarray:
    r"""Field ``key`` of every frame, ``[T, N, C]``: finite, and as wide in every frame."""
    out = []
    for frame in frames:
        with _file(frame.path):
            value = frame.field(key, what)
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{what}: {frame.path!r}: field {key!r} has NaN or Inf")
        if out and value.shape[1] != out[0].shape[1]:
            raise ValueError(f"{what}: {frame.path!r}: field {key!r} has {value.shape[1]} component(s), but "
                             f"{out[0].shape[1]} in {frames[0].path!r}")
        out.append(value)
    return np.stack(out)


def _positions(frames: Sequence[SolidMesh], displacement: Optional[str], what: str) -> np.ndarray:
    r"""[T, N, 3] positions of a series: each frame's points, plus its ``displacement`` field if named."""
    if not displacement:
        return np.stack([f.points[f.used] for f in frames])
    value = _field(frames, displacement, what)
    if value.shape[-1] != 3:
        raise ValueError(f"{what}: {frames[0].path!r}: displacement field {displacement!r} has "
                         f"{value.shape[-1]} component(s), expected 3")
    return np.stack([f.points[f.used] for f in frames]) + value


# -- tools -------------------------------------------------------------------------
def _table(value, folder: str, width: Sequence[int], what: str) -> np.ndarray:
    r"""Per-frame numbers from an inline list or a CSV / NPY file in the run folder."""
    if isinstance(value, str):
        path = osp.join(folder, value)
        if not osp.isfile(path):
            raise FileNotFoundError(f"{what}: file {path!r} does not exist")
        try:
            array = np.load(path) if path.endswith(".npy") else np.loadtxt(path, delimiter=",", ndmin=2,
                                                                            comments="#")
            array = np.asarray(array, dtype=np.float64)
        except Exception as error:
            raise ValueError(f"{what}: cannot read {path!r} as a table of numbers: {error}") from None
        source = repr(path)
    else:
        array, source = np.asarray(value, dtype=np.float64), "the manifest"
    if array.ndim == 1:
        array = array[None]
    if array.size == 0:
        raise ValueError(f"{what}: {source} holds no numbers")
    flat = array.reshape(len(array), -1)
    if flat.shape[1] not in width:
        raise ValueError(f"{what}: {source} gives {flat.shape[1]} numbers per frame, expected "
                         f"{' or '.join(map(str, width))}")
    if not np.isfinite(flat).all():
        row = int(np.flatnonzero(~np.isfinite(flat).all(axis=1))[0])
        raise ValueError(f"{what}: {source} has NaN or Inf (row {row})")
    return flat


def _transforms(flat: np.ndarray, what: str) -> np.ndarray:
    r"""[T, 12] or [T, 16] rows → [T, 3, 4] rigid transforms (rotation checked)."""
    matrices = flat.reshape(len(flat), -1, 4)[:, :3, :]
    rotation = matrices[:, :, :3]
    error = np.abs(rotation @ rotation.transpose(0, 2, 1) - np.eye(3)).max()
    if error > 1e-4:
        raise ValueError(f"{what}: the transforms' 3 x 3 parts are not rotations (R R^T differs from I by {error:.2g})")
    return matrices


def _read_tool(spec: dict, tool: str, folder: str, start: int) -> np.ndarray:
    r"""A tool's points per frame [T, M, 3] from position ``start`` of the series on, or
    [M, 3] for a static tool. Rows of a motion table are the frames in order."""
    what = f"tool {tool!r}"
    if per_frame_files(spec):
        with _file(osp.join(folder, spec["file"])):
            frames = read_frames(spec["file"], folder, what, spec["block"],
                                 fields=[spec["displacement"]] if spec["displacement"] else [])
        if start >= len(frames):
            raise ValueError(f"{what}: {spec['file']!r} gives {len(frames)} frame(s), none at the solids' input frame")
        return _positions(frames[start:], spec["displacement"], what)
    path = osp.join(folder, spec["file"])
    with _file(path):
        surface = read_tool(path, spec["points"], seed=spec["seed"], what=what)
    for key, width in (("translation", (3,)), ("transform", (12, 16))):
        if spec[key] is None:
            continue
        rows = _table(spec[key], folder, width, what)
        if start >= len(rows):
            raise ValueError(f"{what}: its {key} {spec[key]!r} has {len(rows)} row(s), none for the input frame "
                             f"(row {start})")
        rows = rows[start:]
        if key == "translation":
            return surface[None] + rows[:, None, :]
        matrices = _transforms(rows, what)
        return np.einsum("tij,nj->tni", matrices[:, :, :3], surface) + matrices[:, None, :, 3]
    return surface


def _motion_source(spec: dict) -> str:
    for key in ("translation", "transform"):
        if spec[key] is not None:
            return f"its {key} {spec[key]!r}" if isinstance(spec[key], str) else f"its {key} in the manifest"
    return f"its frames {spec['file']!r}"


# -- the run -----------------------------------------------------------------------
def _read_run(manifest: dict, name: str, folder: str, design: bool) -> dict:
    m, schema = manifest, manifest["schema"]
    scale = float(m["runs"]["length_scale"])
    first = m["samples"]["input_frame"]
    solids, meshes, quantities, in_width, numbers, start, fields = {}, {}, None, None, None, 0, {}
    for solid in schema.deformable:
        spec = m["solids"][solid]
        what = f"solid {solid!r}"
        frames, solid_numbers, position = _series(spec, folder, what, first, design)
        base = frames[0]
        if numbers is None:         # the first solid's series numbers the frames of the run
            numbers, start = solid_numbers, position
        elif len(solid_numbers) != len(numbers):
            raise ValueError(f"{what}: {spec['file']!r} gives {len(solid_numbers)} frame(s) from the input frame on, "
                             f"but solid {schema.deformable[0]!r} has {len(numbers)}")
        if base.num_orphans:
            warnings.warn(f"run {name!r}: {base.path}: {base.num_orphans} point(s) used by no cell dropped")
        given = spec["displacement"] if not design or base.has_field(spec["displacement"] or "") else None
        positions = _positions(frames, given, what)
        targets = [] if design else spec["targets"]
        extra = [_field(frames, key, what) for key in targets]
        inputs = [_field(frames, key, what) for key in spec["inputs"]]
        if spec["constants"]:       # per-run numbers, the same at every point and frame
            constants = run_constants(m, solid, name, folder)
            inputs.append(np.broadcast_to(constants, positions.shape[:2] + constants.shape))
        for key, value in zip([*targets, *spec["inputs"]], [*extra, *inputs]):
            fields[f"{solid}.{key}"] = [int(value.shape[-1]), base.path]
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
    num_frames = len(first_positions)
    tools = {tool: _read_tool(m["tools"][tool], tool, folder, start) for tool in schema.rigid}
    if design:
        num_frames = _design_frames(tools)
        numbers = [first + k for k in range(num_frames)]
        frames_of = lambda a: np.broadcast_to(a, (num_frames,) + a.shape[1:])  # noqa: E731
        solids = {solid: (frames_of(positions), extra, [frames_of(v) for v in inputs], base)
                  for solid, (positions, extra, inputs, base) in solids.items()}
    rigid = {}
    for tool, points in tools.items():
        if points.ndim == 2:                                                # a static tool
            points = np.broadcast_to(points, (num_frames,) + points.shape)
        if len(points) != num_frames:
            spec = m["tools"][tool]
            raise ValueError(f"tool {tool!r}: {len(points)} frames from the input frame on ({_motion_source(spec)}), "
                             f"but the solids have {num_frames}")
        rigid[tool] = points

    def to_scene(p: np.ndarray, what: str) -> torch.Tensor:
        out = ((p - centre) * scale).astype(np.float32)
        if not np.isfinite(out).all():
            raise ValueError(f"{what}: its coordinates times length_scale = {scale:g} overflow float32")
        return torch.from_numpy(out)

    sample = {
        "deformable": [to_scene(solids[s][0], f"solid {s!r}") for s in schema.deformable],
        "rigid": [to_scene(rigid[t], f"tool {t!r}") for t in schema.rigid],
        "extra": ([torch.from_numpy(np.concatenate(solids[s][1], axis=-1).astype(np.float32))
                   for s in schema.deformable] if quantities and len(quantities) > 1 else None),
        "inputs": ([torch.from_numpy(np.concatenate(solids[s][2], axis=-1).astype(np.float32))
                    for s in schema.deformable] if in_width > 3 else None),
        "node_id": [torch.from_numpy(solids[s][3].used) for s in schema.deformable],
        "origin": torch.from_numpy(centre),
        "frame_numbers": list(numbers),
        "name": name,
    }
    sample["loads"] = [sample["rigid"][schema.rigid.index(n)] for n in schema.loads]
    for solid in schema.deformable:
        base = solids[solid][3]
        meshes[solid] = {"path": base.path, "points": torch.from_numpy(base.points),
                         "cells": [(kind, torch.from_numpy(index)) for kind, index in base.cells],
                         "cell_fields": [key for key in m["solids"][solid]["targets"] if base.stored_on_cells(key)]}
    info = {"quantities": quantities, "in_channels": {"deformable": in_width, "rigid": 3, "load": 6}}
    item = {"sample": sample, "meshes": meshes, "info": info, "fields": fields}
    if not design:
        _refuse_degenerate(manifest, sample, {s: solids[s][3] for s in schema.deformable})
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


def _refuse_degenerate(manifest: dict, sample: dict, bases: dict[str, SolidMesh]) -> None:
    r"""A load that never moves, or a target that equals the input, leaves nothing to learn
    and a zero to divide by in every relative error."""
    schema = manifest["schema"]
    numbers = sample["frame_numbers"]
    span = f"frames {numbers[0]}..{numbers[-1]}"
    for name, points in zip(schema.loads, sample["loads"]):
        if not (points - points[:1]).abs().amax() > 0:
            spec = manifest["tools"][name]
            raise ValueError(f"tool {name!r} is a load but does not move over {span} ({_motion_source(spec)}): "
                             "a run needs its loads to move")
    tasks = manifest["samples"]["task"]
    moved = lambda t: any((frames[t] - frames[0]).abs().amax() > 0 for frames in sample["deformable"])  # noqa: E731
    if "longtime" in tasks:
        target = target_frame(manifest, sample)
        if not moved(target):
            files = ", ".join(repr(osp.basename(b.path)) for b in bases.values())
            raise ValueError(f"its target frame {numbers[target]} equals its input frame {numbers[0]}: no solid "
                             f"moves ({files}); nothing to learn from this run")
    if "rollout" in tasks and not any(moved(t) for t in range(1, len(numbers))):
        raise ValueError(f"no solid moves over {span}: nothing to learn from this run")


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
    numbers = sample.get("frame_numbers") or list(range(manifest["samples"]["input_frame"],
                                                        manifest["samples"]["input_frame"] + length))
    if setting not in numbers[1:]:
        raise ValueError(f"run {sample['name']!r}: samples.target_frame = {setting} is not one of its frames after "
                         f"the input frame {numbers[0]} ({numbers[1]}..{numbers[-1]})")
    return numbers.index(setting)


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
        numbers = sample["frame_numbers"]
        raise ValueError(f"the scene at frames {numbers[0]} -> {numbers[target]}: {error}") from None
