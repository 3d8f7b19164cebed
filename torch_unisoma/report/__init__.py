r"""Reports a person can look at: ``report.md``, ``report.json``,
``error_vs_time.png`` (validation error against wall-clock), ``error_vs_steps.png``,
``validation_curves.png`` (per solid and quantity), ``rollout_error.png``
(rollout runs) and ``error_map.png``. One module each: :mod:`.aggregate` (seeds
into rows), :mod:`.tables` (``report.md``), :mod:`.curves` and :mod:`.error_maps`.

``report.json`` has the shape ``{"models": [{"model", "checkpoint" ('best' or
'last'), "best_epoch", "epochs", "params", "wall_seconds", "train_seconds", "step_ms", "infer_ms",
"metrics": {solid: {quantity: value}}, "clocks": {...}, "selection", "curve": [{step,
seconds, wall_seconds, error, smoothed, metrics}, ...]}], "selection" (the rule that
chose ``best.pt``, or ``{label: rule}`` where the runs differ), "comparable", "dataset",
"machine"}``; a row ``"model": "trivial"`` (no motion,
mean stress) shows what doing nothing scores, and a row ``"model": "rom"`` what the
engineer's reduced-order model scores (POD + GP, :mod:`torch_unisoma.training.rom`), its
``wall_seconds`` its fit; ``"rom"`` says what it was, or why there is none. ``clocks`` holds the run's CPU
share and whether it was starved by other work (see
:mod:`torch_unisoma.training.clock`).
"""
from __future__ import annotations

import json
import os
from typing import Sequence

from .aggregate import check_one_dataset, convergence, rom_note, rows_of, selection_of, timings_comparable
from .curves import plot_curves
from .error_maps import error_map_panels, plot_error_maps
from .tables import markdown

__all__ = ["write_report", "plot_error_maps", "error_map_panels", "convergence"]


def write_report(results: Sequence[dict], out_dir: str, dataset: str, machine: dict,
                 error_map: bool = False) -> dict:
    r"""Writes the report files for ``results`` (one dict per model, as
    :func:`torch_unisoma.experiment.run_training` returns) into ``out_dir``;
    ``error_map=True`` links ``error_map.png``, which the caller then writes
    with :func:`plot_error_maps` (the demo does)."""
    check_one_dataset(results)
    os.makedirs(out_dir, exist_ok=True)
    rows = rows_of(results)
    selection = selection_of(rows)
    comparable, starved = timings_comparable(rows)
    report = {"models": rows, "selection": selection, "comparable": comparable, "starved": starved,
              "dataset": dataset, "machine": machine, "rom": rom_note(results),
              "peak_set_by_motion": results[0].get("peak_set_by_motion", []) if results else []}
    with open(os.path.join(out_dir, "report.json"), "w") as f:
        json.dump(report, f, indent=2)
    with open(os.path.join(out_dir, "report.md"), "w") as f:
        f.write(markdown(rows, dataset, machine, selection, error_map, report["rom"], report["peak_set_by_motion"]))
    plot_curves(rows, out_dir)
    return report
