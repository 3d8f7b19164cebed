r"""The manifest of a folder of FE runs: read, every value checked, the run folders
found and split.

Every key's type and range is checked when the manifest is read, so that a bad
value is one ``ValueError`` naming the file, the key and what was expected, never
a failure deep in the reading of a run. Paths in the manifest are relative to the
manifest's own folder; frame numbers are the numbers in the file names (a series
without numbers, such as a ``.pvd`` or an Exodus file, counts its frames from 0).
See :mod:`torch_unisoma.datasets.files` for the keys.
"""
from __future__ import annotations

import difflib
import glob
import hashlib
import json
import math
import numbers
import os
import os.path as osp
import sys
from typing import Any, Callable

import numpy as np

from ..data.schema import SceneSchema
from ..io.decks import DECK_CONSTANTS
from ..io.exodus import is_exodus
from .base import TASKS

__all__ = ["read_manifest", "manifest_reference", "run_folders", "split_runs", "processing_key", "per_frame_files",
           "design_table_path"]

_SECTIONS = {"schema", "runs", "samples", "solids", "tools"}
_RUNS = {"folders": None, "eval": 0.0, "test": 0.0, "seed": 0, "length_scale": 1.0, "design": None}
_SAMPLES = {"task": "longtime", "input_frame": 0, "target_frame": "last"}
_SOLID = {"file": None, "displacement": None, "targets": [], "inputs": [], "constants": [], "deck": None,
          "block": None, "instance": None}
_TOOL = {"file": None, "points": None, "translation": None, "transform": None, "displacement": None,
         "block": None, "seed": 0}


# -- value checks: each is (test, what was expected) ----------------------------------
def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def _is_name(v) -> bool:
    return isinstance(v, str) and v.strip() != ""


def _is_names(v) -> bool:
    return isinstance(v, list) and all(_is_name(x) for x in v) and len(set(v)) == len(v)


def _is_block(v) -> bool:
    one = lambda x: _is_name(x) or (_is_int(x) and x >= 0)  # noqa: E731
    return one(v) or (isinstance(v, list) and len(v) > 0 and all(one(x) for x in v))


def _is_table(v) -> bool:
    r"""A file name, or an inline list of numbers (one row, or one row per frame)."""
    if _is_name(v):
        return True
    if not isinstance(v, list) or not v:
        return False
    rows = v if isinstance(v[0], list) else [v]
    return all(isinstance(r, list) and r and all(_is_number(x) for x in r) for r in rows)


_CHECKS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "runs.folders": (lambda v: _is_name(v) or (isinstance(v, list) and v and _is_names(v)),
                     'a glob such as "run_*", or a list of folder names'),
    "runs.eval": (lambda v: (_is_number(v) and 0 <= v < 1) or _is_names(v),
                  "a fraction in [0, 1) of the runs, or a list of run names"),
    "runs.seed": (_is_int, "an integer"),
    "runs.length_scale": (lambda v: _is_number(v) and v > 0, "a number > 0: metres per file unit (1e-3 for mm)"),
    "runs.design": (lambda v: v is None or _is_name(v),
                    "a file of each run's numbers: a JSON object in each run folder (\"design.json\"), or a CSV "
                    "beside the manifest with a 'run' column and a row per run"),
    "samples.input_frame": (lambda v: _is_int(v) and v >= 0, "a frame number >= 0, as the files number them"),
    "samples.target_frame": (lambda v: v in ("last", "max_load") or (_is_int(v) and v >= 0),
                             "'last', 'max_load' or a frame number, as the files number them"),
    "file": (_is_name, "a file name or pattern (a string)"),
    "displacement": (lambda v: v is None or _is_name(v), "a field name (a string)"),
    "targets": (_is_names, "a list of distinct field names"),
    "inputs": (_is_names, "a list of distinct field names"),
    "constants": (_is_names, "a list of distinct names of per-run numbers, given to every point as inputs: "
                             "young, poisson, yield, hardening from the deck, others from runs.design"),
    "deck": (lambda v: v is None or _is_name(v), "the solver's input deck (.inp) in each run folder, whose "
                                                 "*MATERIAL gives the solid's young, poisson, yield, hardening"),
    "block": (lambda v: v is None or _is_block(v), "a block name or id, or a list of them"),
    "instance": (lambda v: v is None or _is_name(v), "an Abaqus instance name (a string)"),
    "points": (lambda v: v is None or (_is_int(v) and v >= 1), "a positive number of surface points"),
    "translation": (lambda v: v is None or _is_table(v), "a CSV / NPY file name, or an inline list of numbers"),
    "transform": (lambda v: v is None or _is_table(v), "a CSV / NPY file name, or an inline list of numbers"),
    "seed": (_is_int, "an integer"),
}
_CHECKS["runs.test"] = _CHECKS["runs.eval"]
_CHECKS["samples.task"] = (lambda v: (v in TASKS) or (isinstance(v, list) and len(v) > 0 and all(t in TASKS for t in v)
                                                     and len(set(v)) == len(v)),
                           "'longtime' or 'rollout', or a list of both")
# [schema] is checked by SceneSchema itself; what each key is, for the reference
_SCHEMA = {"deformable": (None, "a list of distinct solid names: the deformable solids"),
           "rigid": ([], "a list of distinct solid names: the rigid tools"),
           "loads": ([], "a list of rigid names, one per load: the solid each load comes from"),
           "contacts": ([], "a list of [name, name] pairs of solids in contact")}


def manifest_reference() -> list[dict]:
    r"""Every key of a manifest: ``{"section", "key", "default", "expected"}`` per key, as
    :func:`read_manifest` checks them (the manual's manifest reference is generated from
    this, so that it says what the code accepts). A default of ``None`` under ``[runs]``
    or for ``file`` means the key is required."""
    rows = [{"section": "schema", "key": k, "default": d, "expected": e} for k, (d, e) in _SCHEMA.items()]
    for section, defaults in (("runs", _RUNS), ("samples", _SAMPLES), ("solids.NAME", _SOLID), ("tools.NAME", _TOOL)):
        for key, default in defaults.items():
            check = f"{section}.{key}" if f"{section}.{key}" in _CHECKS else key
            rows.append({"section": section, "key": key, "default": default, "expected": _CHECKS[check][1]})
    return rows


def _fail(path: str, message: str) -> ValueError:
    return ValueError(f"manifest {path!r}: {message}")


def _check(path: str, key: str, value: Any, check: str) -> None:
    test, expected = _CHECKS[check]
    if not test(value):
        raise _fail(path, f"'{key}' must be {expected}, got {value!r}")


def _toml(path: str) -> dict:
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    if osp.isdir(path):
        raise ValueError(f"manifest {path!r} is a folder, not a TOML file")
    if not osp.isfile(path):
        raise FileNotFoundError(f"manifest {path!r} does not exist")
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as error:
        raise _fail(path, f"not valid TOML: {error}") from None
    except UnicodeDecodeError as error:
        raise _fail(path, f"not a text file ({error})") from None
    except OSError as error:
        raise _fail(path, f"cannot be read ({error.strerror or error})") from None


def _section(path: str, where: str, given: Any, defaults: dict) -> dict:
    if not isinstance(given, dict):
        raise _fail(path, f"'{where}' must be a table, got {given!r}")
    for key in given:
        if key not in defaults:
            close = difflib.get_close_matches(key, list(defaults), n=1)
            hint = f" (did you mean '{where}.{close[0]}'?)" if close else ""
            raise _fail(path, f"unknown key '{where}.{key}'{hint}")
    return {**defaults, **given}


def _object(path: str, where: str, given: Any, defaults: dict) -> dict:
    r"""A ``[solids.NAME]`` or ``[tools.NAME]`` table: its keys known, its file given, every value checked."""
    spec = _section(path, where, given, defaults)
    if spec["file"] is None:
        raise _fail(path, f"'{where}.file' is required")
    for key in defaults:
        _check(path, f"{where}.{key}", spec[key], key)
    return spec


def _solid(path: str, name: str, given: Any) -> dict:
    where = f"solids.{name}"
    spec = _object(path, where, given, _SOLID)
    fields = [f for f in [spec["displacement"], *spec["targets"], *spec["inputs"]] if f]
    twice = sorted({f for f in fields if fields.count(f) > 1})
    if twice:
        raise _fail(path, f"[{where}] names field(s) {twice} more than once (displacement, targets, inputs)")
    return spec


def per_frame_files(spec: dict) -> bool:
    r"""Whether a tool's ``file`` is a series, one surface or mesh per frame."""
    file = spec["file"]
    return "{frame" in file or file.lower().endswith((".pvd", ".xdmf", ".xmf")) or is_exodus(file)


def _tool(path: str, name: str, given: Any, schema: SceneSchema) -> dict:
    where = f"tools.{name}"
    spec = _object(path, where, given, _TOOL)
    motions = [k for k in ("translation", "transform", "displacement") if spec[k] is not None]
    if len(motions) > 1:
        raise _fail(path, f"{where} gives {motions}; give one motion")
    if per_frame_files(spec):
        if spec["points"] is not None:
            raise _fail(path, f"'{where}.points' samples a single surface; frames from files give their own points")
        if spec["translation"] is not None or spec["transform"] is not None:
            raise _fail(path, f"{where}: its file {spec['file']!r} gives a surface per frame, which is its motion; "
                              f"'{motions[0]}' would be a second one")
    elif spec["displacement"] is not None:
        raise _fail(path, f"'{where}.displacement' needs the tool's frames as files (a {{frame}} pattern, "
                          ".pvd, XDMF or Exodus)")
    elif not motions and name in schema.loads:
        # a load that never moves has no load to give; training on it ends in a division by zero
        raise _fail(path, f"tool {name!r} is a load (schema.loads) but [{where}] gives it no motion: give a "
                          "'translation', a 'transform', or its frames as files")
    return spec


def read_manifest(path: str) -> dict:
    r"""The manifest at ``path``, defaults filled in and every key and value checked."""
    raw = _toml(path)
    for key in raw:
        if key not in _SECTIONS:
            raise _fail(path, f"unknown section '{key}' (sections: {sorted(_SECTIONS)})")
    if "schema" not in raw:
        raise _fail(path, "missing section 'schema'")
    if not isinstance(raw["schema"], dict):
        raise _fail(path, f"'schema' must be a table, got {raw['schema']!r}")
    try:
        schema = SceneSchema.from_dict(raw["schema"])
    except (ValueError, TypeError) as error:
        raise _fail(path, f"[schema]: {error}") from None
    runs = _section(path, "runs", raw.get("runs", {}), _RUNS)
    if runs["folders"] is None:
        raise _fail(path, "'runs.folders' is required (a glob such as \"run_*\" or a list)")
    for key in ("folders", "eval", "test", "seed", "length_scale", "design"):
        _check(path, f"runs.{key}", runs[key], f"runs.{key}")
    samples = _section(path, "samples", raw.get("samples", {}), _SAMPLES)
    _check(path, "samples.task", samples["task"], "samples.task")
    samples["task"] = (samples["task"],) if isinstance(samples["task"], str) else tuple(samples["task"])
    _check(path, "samples.input_frame", samples["input_frame"], "samples.input_frame")
    _check(path, "samples.target_frame", samples["target_frame"], "samples.target_frame")
    if _is_int(samples["target_frame"]) and samples["target_frame"] <= samples["input_frame"]:
        raise _fail(path, f"'samples.target_frame' = {samples['target_frame']} must come after "
                          f"'samples.input_frame' = {samples['input_frame']}")
    solids, tools = raw.get("solids", {}), raw.get("tools", {})
    for where, table in (("solids", solids), ("tools", tools)):
        if not isinstance(table, dict):
            raise _fail(path, f"'{where}' must be a table of [{where}.NAME] tables, got {table!r}")
    out_solids, out_tools = {}, {}
    for name in schema.deformable:
        if name not in solids:
            raise _fail(path, f"no [solids.{name}] for deformable solid {name!r}")
        out_solids[name] = _solid(path, name, solids[name])
    for name in schema.rigid:
        if name not in tools:
            raise _fail(path, f"no [tools.{name}] for rigid solid {name!r}")
        out_tools[name] = _tool(path, name, tools[name], schema)
    for name, spec in out_solids.items():
        unread = [c for c in spec["constants"] if not (spec["deck"] and c in DECK_CONSTANTS)]
        if unread and runs["design"] is None:
            deck = "" if spec["deck"] else f", or 'solids.{name}.deck' for {', '.join(DECK_CONSTANTS)}"
            raise _fail(path, f"'solids.{name}.constants' names {unread}, which no file gives: set 'runs.design' "
                              f"(a file of each run's numbers){deck}")
    for where, table, known in (("solids", solids, schema.deformable), ("tools", tools, schema.rigid)):
        for name in table:
            if name not in known:
                kind = "deformable" if where == "solids" else "rigid"
                raise _fail(path, f"[{where}.{name}] is not a {kind} solid of the schema ({list(known)})")
    return {"path": osp.abspath(path), "folder": osp.dirname(osp.abspath(path)), "schema": schema, "runs": runs,
            "samples": samples, "solids": out_solids, "tools": out_tools}


def processing_key(manifest: dict) -> str:
    r"""A digest of what the reading of a run depends on: everything but the splits."""
    relevant = {"schema": manifest["schema"].to_dict(), "samples": manifest["samples"],
                "solids": manifest["solids"], "tools": manifest["tools"],
                "length_scale": manifest["runs"]["length_scale"], "design": manifest["runs"]["design"]}
    table = design_table_path(manifest)
    if table is not None and osp.isfile(table):     # a table beside the manifest: its rows are read into every run
        with open(table, "rb") as f:
            relevant["design_table"] = hashlib.sha1(f.read()).hexdigest()
    return hashlib.sha1(json.dumps(relevant, sort_keys=True, default=str).encode()).hexdigest()[:16]


def design_table_path(manifest: dict):
    r"""The path of a ``runs.design`` CSV beside the manifest (``None`` for a per-run file or none)."""
    design = manifest["runs"]["design"]
    return osp.join(manifest["folder"], design) if design and design.lower().endswith(".csv") else None


def _usable_folder(path: str, manifest: dict) -> bool:
    r"""Whether ``path`` (matched by the manifest) is a run folder; a match that should be one
    but cannot be read is an error, never skipped."""
    where = f"manifest {manifest['path']!r}"
    if osp.islink(path) and not osp.exists(path):
        raise FileNotFoundError(f"{where}: run folder {path!r} is a broken link (to {os.readlink(path)!r})")
    if not osp.isdir(path):
        return False
    try:
        os.scandir(path).close()
    except OSError as error:
        raise ValueError(f"{where}: run folder {path!r} cannot be read ({error.strerror or error})") from None
    return True


def run_folders(manifest: dict) -> list[str]:
    r"""The run folders the manifest names, in sorted order (a glob's plain files are not runs)."""
    folders = manifest["runs"]["folders"]
    base = manifest["folder"]
    if isinstance(folders, str):
        matched = sorted(glob.glob(osp.join(base, folders)))
        found = [p for p in matched if _usable_folder(p, manifest)]
        if not found:
            raise FileNotFoundError(f"manifest {manifest['path']!r}: no run folder matches "
                                    f"{osp.join(base, folders)!r}")
        return found
    out = []
    for name in folders:
        path = osp.join(base, name)
        if not _usable_folder(path, manifest):
            raise FileNotFoundError(f"manifest {manifest['path']!r}: run folder {path!r} does not exist")
        out.append(path)
    return out


def split_runs(manifest: dict, names: list[str]) -> dict[str, list[str]]:
    r"""``{"train", "eval", "test"}``: the run names of each split, sorted."""
    runs = manifest["runs"]
    order = np.random.default_rng(runs["seed"]).permutation(len(names))
    taken: dict[str, list[str]] = {}
    shuffled = [names[i] for i in order]
    for split in ("test", "eval"):
        value = runs[split]
        if isinstance(value, list):
            unknown = [v for v in value if v not in names]
            if unknown:
                raise _fail(manifest["path"], f"runs.{split} names unknown run(s) {unknown} (runs: {names})")
            taken[split] = [v for v in names if v in value]
        else:
            claimed = set(sum(taken.values(), []))
            taken[split] = [v for v in shuffled if v not in claimed][:int(round(value * len(names)))]
    overlap = set(taken["test"]) & set(taken["eval"])
    if overlap:
        raise _fail(manifest["path"], f"run(s) {sorted(overlap)} are in both eval and test")
    used = set(taken["test"]) | set(taken["eval"])
    taken["train"] = [n for n in names if n not in used]
    return {split: sorted(taken[split]) for split in ("train", "eval", "test")}
