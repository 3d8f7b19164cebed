r"""A run's constants: the per-run numbers a manifest gives a solid as inputs.

A solid's ``constants`` (its material's modulus and yield stress, a design study's
parameters) are read per run, from the solver's deck (``deck``: ``young``, ``poisson``,
``yield``, ``hardening`` of its ``*MATERIAL``) or from the run's design numbers
(``runs.design``: a JSON object in each run folder, or a CSV beside the manifest with a
``run`` column), and given to every point of the solid as input columns, as the simulated
scenes give their materials. Without them no model can give a stress its size: for the
same indentation it scales with the modulus.
"""
from __future__ import annotations

import csv
import json
import numbers
import os.path as osp

import numpy as np

from ..io.decks import DECK_CONSTANTS, solid_material
from .manifest import design_table_path

__all__ = ["run_constants", "design_numbers"]


def _flatten(table: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, f"{name}."))
        else:
            out[name] = value
    return out


def design_numbers(manifest: dict, run: str, folder: str) -> tuple[dict, str]:
    r"""``({name: value}, where)``: the run's design numbers (``runs.design``) and the file
    they came from; nested JSON objects are named ``outer.inner``."""
    table = design_table_path(manifest)
    if table is not None:
        if not osp.isfile(table):
            raise FileNotFoundError(f"runs.design {table!r} does not exist")
        with open(table, newline="") as f:
            rows = [r for r in csv.DictReader(f) if r.get("run") == run]
        if len(rows) != 1:
            raise ValueError(f"{table!r}: needs one row whose 'run' column is {run!r}, has {len(rows)}")
        values = {}
        for key, text in rows[0].items():
            try:
                values[key] = float(text)
            except (TypeError, ValueError):
                values[key] = text
        return values, table
    path = osp.join(folder, manifest["runs"]["design"])
    if not osp.isfile(path):
        raise FileNotFoundError(f"{path!r} (runs.design) does not exist")
    with open(path) as f:
        try:
            table = json.load(f)
        except json.JSONDecodeError as error:
            raise ValueError(f"{path!r}: not valid JSON ({error})") from None
    if not isinstance(table, dict):
        raise ValueError(f"{path!r}: runs.design must be a JSON object of named numbers")
    return _flatten(table), path


def run_constants(manifest: dict, solid: str, run: str, folder: str) -> np.ndarray:
    r"""The solid's ``constants`` of one run, in their order, as float64 [K]."""
    spec = manifest["solids"][solid]
    names = spec["constants"]
    deck = None
    if spec["deck"] and any(n in DECK_CONSTANTS for n in names):
        path = osp.join(folder, spec["deck"])
        if not osp.isfile(path):
            raise FileNotFoundError(f"solid {solid!r}: its deck {path!r} does not exist")
        deck = (solid_material(path, solid, spec["block"]), path)
    design = None
    values = []
    for name in names:
        if deck is not None and name in DECK_CONSTANTS:
            table, where = deck
        else:
            design = design or design_numbers(manifest, run, folder)
            table, where = design
        if name not in table:
            raise ValueError(f"solid {solid!r}: constant {name!r} is not in {where!r} "
                             f"(it has {sorted(table)})")
        value = table[name]
        if not isinstance(value, numbers.Real) or isinstance(value, bool) or not np.isfinite(value):
            raise ValueError(f"solid {solid!r}: constant {name!r} in {where!r} must be a finite number, got {value!r}")
        values.append(float(value))
    return np.asarray(values, dtype=np.float64)
