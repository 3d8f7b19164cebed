r"""Reports a person can look at: ``report.md``, ``report.json``,
``error_vs_time.png`` (validation error against wall-clock), ``error_vs_steps.png``,
``validation_curves.png`` (per solid and quantity), ``rollout_error.png``
(rollout runs) and ``error_map.png``.

``report.json`` has the shape ``{"models": [{"model", "checkpoint" ('best' or
'last'), "best_epoch", "epochs", "params", "wall_seconds", "train_seconds", "step_ms", "infer_ms",
"metrics": {solid: {quantity: value}}, "clocks": {...}, "selection", "curve": [{step,
seconds, wall_seconds, error, smoothed, metrics}, ...]}], "selection" (the rule that
chose ``best.pt``, or ``{label: rule}`` where the runs differ), "comparable", "dataset",
"machine"}``; a row ``"model": "trivial"`` (no motion,
mean stress) shows what doing nothing scores. ``clocks`` holds the run's CPU
share and whether it was starved by other work (see
:mod:`torch_unisoma.training.clock`).
"""
from __future__ import annotations

import json
import os
import textwrap
from typing import Callable, Optional, Sequence

import torch

from .data.validate import MESH_EDGE
from .training.convergence import verdict
from .training.engineering import is_paper_metric
from .training.threads import describe_change
from .training.train_config import RECIPES

__all__ = ["write_report", "plot_error_maps", "error_map_panels", "convergence"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _curve(r: dict) -> list[dict]:
    # result files written before the two clocks hold [[seconds, error], ...]
    return [c if isinstance(c, dict) else {"seconds": c[0], "wall_seconds": c[0], "step": None, "error": c[1],
                                            "metrics": {}} for c in (r.get("curve") or [])]


def _mean_std(values: list[float]) -> tuple[float, Optional[float]]:
    mean = sum(values) / len(values)
    if len(values) < 2:
        return mean, None
    return mean, (sum((v - mean) ** 2 for v in values) / (len(values) - 1)) ** 0.5


def _merge_metrics(runs: list[dict]) -> tuple[dict, Optional[dict]]:
    r"""Mean and standard deviation over seeds of {solid: {quantity: value}}."""
    if len(runs) == 1:
        return runs[0], None
    mean, std = {}, {}
    for solid, quantities in runs[0].items():
        mean[solid], std[solid] = {}, {}
        for q in quantities:
            values = [r[solid][q] for r in runs if q in r.get(solid, {})]
            mean[solid][q], std[solid][q] = _mean_std(values)
    return mean, std


def _medians(runs: list[dict]) -> Optional[dict]:
    r"""The per-scene medians, averaged over seeds (``None`` for result files written before them)."""
    if any("median_metrics" not in r for r in runs):
        return None
    return _merge_metrics([r["median_metrics"] for r in runs])[0]


def _merge_clocks(runs: list[Optional[dict]]) -> Optional[dict]:
    if any(c is None for c in runs):
        return None
    out = dict(runs[0])
    for key in ("cpu_share", "others_share", "wall_seconds", "train_seconds"):
        if all(key in c for c in runs):
            out[key] = _mean_std([c[key] for c in runs])[0]
    out["starved"] = any(c.get("starved") for c in runs)
    out["starved_reason"] = "; ".join(f"seed {i}: {c['starved_reason']}" for i, c in enumerate(runs)
                                      if c.get("starved"))
    out["thread_changes"] = [c.get("thread_changes") or [] for c in runs]     # per run, in seed order
    return out


# settings that do not make a run another experiment: its seed, its folder, how it shows progress
_NOT_THE_EXPERIMENT = ("out", "train.seed", "train.progress", "train.checkpoint_every")


def _flat(config: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in config.items():
        out.update(_flat(value, f"{prefix}{key}.") if isinstance(value, dict) else {f"{prefix}{key}": value})
    return out


def _settings(result: dict) -> dict:
    r"""The settings that make a run the experiment it is (empty for result files written
    before runs recorded their configuration)."""
    settings = {k: v for k, v in _flat(result.get("config") or {}).items() if k not in _NOT_THE_EXPERIMENT}
    if settings.get("data.source") == "simulated":
        settings.pop("data.root", None)        # only where the scenes are cached: the same scenes anywhere
    return settings


def _check_one_dataset(results: Sequence[dict]) -> None:
    r"""A report compares models on one dataset: runs on different data are refused."""
    data = [({k: v for k, v in _settings(r).items() if k.startswith("data.")}, r) for r in results if r.get("config")]
    differing = sorted({k for d, _ in data for k in d if any(e.get(k) != d.get(k) for e, _ in data)})
    if differing:
        where = "; ".join(f"{k}: " + ", ".join(f"{d.get(k)!r} in {r['config'].get('out')}" for d, r in data)
                          for k in differing)
        raise ValueError(f"report: the runs were trained on different data ({where}); a report compares "
                         "models on one dataset, so report each dataset's runs on their own")


def _group(results: Sequence[dict]) -> list[tuple[str, list[dict]]]:
    r"""Runs of one experiment (one model with the same settings, its seeds) together, in
    first-seen order, each group with the label that tells its rows apart: the model, and
    the settings in which runs of the same model differ."""
    # a result file written before runs kept their configuration (a demo resumed across the
    # upgrade) cannot be told apart by settings: then every run groups by its model alone
    settings = _settings if all(r.get("config") for r in results) else (lambda r: {})
    groups: dict[str, list[dict]] = {}
    for r in results:
        groups.setdefault(json.dumps([r["model"], settings(r)], sort_keys=True, default=str), []).append(r)
    out = []
    for runs in groups.values():
        mine = settings(runs[0])
        others = [settings(o[0]) for o in groups.values() if o[0]["model"] == runs[0]["model"] and o is not runs]
        differing = sorted({k for o in others for k in set(o) | set(mine) if o.get(k) != mine.get(k)})
        differing = [k for k in differing if not _from_recipe(k, [mine] + others)]
        label = ", ".join(f"{k.split('.')[-1]}={mine.get(k)}" for k in differing)
        out.append((runs[0]["model"] + (f" ({label})" if label else ""), runs))
    return out


def _from_recipe(key: str, settings: Sequence[dict]) -> bool:
    r"""Whether ``key`` differs between runs only because their ``train.recipe`` does: each
    run has the value its recipe gives, so the label names the recipe alone."""
    name = key[len("train."):] if key.startswith("train.") else None
    recipes = [s.get("train.recipe") for s in settings]
    if name is None or len(set(recipes)) < 2 or any(r not in RECIPES for r in recipes):
        return False
    return all(s.get(key) in (None, RECIPES[r].get(name, object())) for s, r in zip(settings, recipes))


def _rows(results: Sequence[dict]) -> list[dict]:
    rows = []
    for label, runs in _group(results):
        first = runs[0]
        base = {"model": first["model"], "label": label, "params": first.get("params"),
                "selection": first.get("selection"),
                "seeds": [r.get("seed") for r in runs] if len(runs) > 1 else None,
                "clocks": _merge_clocks([r.get("clocks") for r in runs]), "units": first.get("units"),
                "budget": ((first.get("config") or {}).get("train") or {}).get("budget"),
                "wall_max": max((r.get("wall_seconds") or 0.0 for r in runs), default=None)}
        for key in ("wall_seconds", "train_seconds", "step_ms", "infer_ms"):
            values = [r.get(key) for r in runs]
            base[key] = None if any(v is None for v in values) else _mean_std(values)[0]
        base["best_epoch"] = [r.get("best_epoch") for r in runs] if len(runs) > 1 else first.get("best_epoch")
        base["epochs"] = [r.get("epochs") for r in runs] if len(runs) > 1 else first.get("epochs")
        metrics, std = _merge_metrics([r["metrics"] for r in runs])
        row = dict(base, checkpoint="best", metrics=metrics, metrics_std=std, median_metrics=_medians(runs),
                   curve=_curve(first), curves=[_curve(r) for r in runs],
                   convergence=[convergence(_curve(r)) for r in runs])
        if "rollout" in first:
            values = [r["rollout"]["rmse_all"] for r in runs]
            row["rollout"] = {"rmse_all": _mean_std(values)[0], "rmse_all_std": _mean_std(values)[1],
                              "rmse_per_step": first["rollout"]["rmse_per_step"]}
        rows.append(row)
        if all("last" in r for r in runs):
            metrics, std = _merge_metrics([r["last"]["metrics"] for r in runs])
            last = dict(base, checkpoint="last", metrics=metrics, metrics_std=std,
                        median_metrics=_medians([r["last"] for r in runs]), curve=[], curves=[])
            if "rollout" in first["last"]:
                values = [r["last"]["rollout"]["rmse_all"] for r in runs]
                last["rollout"] = {"rmse_all": _mean_std(values)[0], "rmse_all_std": _mean_std(values)[1],
                                   "rmse_per_step": first["last"]["rollout"]["rmse_per_step"]}
            rows.append(last)
    if results and "trivial" in results[0]:
        trivial = results[0]["trivial"]
        row = {"model": "trivial", "label": "trivial", "checkpoint": None, "seeds": None, "params": 0,
               "wall_seconds": 0.0, "train_seconds": 0.0, "step_ms": None, "infer_ms": None, "clocks": None,
               "metrics": trivial["metrics"], "metrics_std": None, "median_metrics": trivial.get("median_metrics"),
               "curve": [], "curves": []}
        if "rollout" in trivial:
            row["rollout"] = {"rmse_all": trivial["rollout"]["rmse_all"],
                              "rmse_per_step": trivial["rollout"]["rmse_per_step"]}
        rows.append(row)
    return rows


def convergence(curve: list[dict]) -> dict:
    r"""The verdict of :func:`~torch_unisoma.training.convergence.verdict` on a run's
    validation curve: its displacement error (the mean over solids), where the
    evaluations hold it, else its validation error; ``"of"`` says which."""
    value, name = _curve_measure([curve])
    out = verdict([(c["wall_seconds"], value(c)) for c in curve if c.get("wall_seconds") is not None])
    out["of"] = name
    return out


def _curve_measure(curves: Sequence[list[dict]]) -> tuple[Callable[[dict], float], str]:
    r"""What validation curves are read by, and its name: the displacement's own error (the
    mean over solids) where every evaluation holds it (long-time runs), else the
    evaluation's error."""
    points = [c for curve in curves for c in curve]
    if points and all(_displacement_error(c.get("metrics")) is not None for c in points):
        return (lambda c: _displacement_error(c["metrics"])), "validation displacement error"
    return (lambda c: c["error"]), "validation error"


def _budget_lines(rows: list[dict]) -> list[str]:
    r"""Which runs kept to their wall-clock budget (evaluation included), naming the overruns:
    a run checks the budget between steps, so one step or one evaluation may pass it."""
    budgeted = [r for r in rows if r.get("budget") and r.get("wall_max") is not None and r["checkpoint"] == "best"]
    if not budgeted:
        return []
    over = [r for r in budgeted if r["wall_max"] > 1.05 * r["budget"]]
    if not over:
        return [f"Budget: every run kept to its {budgeted[0]['budget']:g} s of wall-clock (within 5 %), "
                "evaluation included.", ""]
    named = "; ".join(f"{r['label']} ran up to {r['wall_max']:.3g} s of its {r['budget']:g} s" for r in over)
    return [f"Budget: {named} (a run checks its budget between steps and evaluations, so one long step "
            "or evaluation passes it); the others kept to theirs within 5 %.", ""]


def _thread_lines(rows: list[dict]) -> list[str]:
    r"""What ``train.threads = 'auto'`` did where other work took cores (nothing on a quiet machine)."""
    said = []
    for r in rows:
        if r["checkpoint"] != "best":
            continue
        cpus = (r.get("clocks") or {}).get("cpus") or 0
        for i, changes in enumerate((r.get("clocks") or {}).get("thread_changes") or []):
            if changes:
                said.append(f"{r['label']}, run {i + 1}: " + ", then ".join(describe_change(c, cpus) for c in changes))
    if not said:
        return []
    return ["Threads: other work took cores while these ran, so they trained on fewer threads (and back): "
            + "; ".join(said) + ".", ""]


def _comparable(rows: list[dict]) -> tuple[Optional[bool], list[str]]:
    r"""Whether the runs' timings can be compared (``None``: a run did not record its clocks)."""
    trained = [r for r in rows if r.get("checkpoint") == "best"]
    starved = [f"{r['model']}: {r['clocks']['starved_reason']}" for r in trained
               if r.get("clocks") and r["clocks"].get("starved")]
    if starved:
        return False, starved
    return (None if any(not r.get("clocks") for r in trained) else True), []


def _fmt(value, digits: int = 4) -> str:
    if value is None:
        return "–"
    if isinstance(value, int):
        return f"{value:,}"
    return f"{value:.{digits}g}"


def _pm(value, std) -> str:
    r"""``mean ± std`` over seeds, or the value alone."""
    if std is None or value is None:
        return _fmt(value)
    return f"{_fmt(value, 3)} ± {std:.2g}"


def _label(r: dict) -> str:
    r"""``unisoma (best, epoch 7 of 12)``, with every seed's ``best/epochs`` when there are
    several; ``unisoma (last)``; the trivial row as it is."""
    if r.get("checkpoint") != "best" or r.get("best_epoch") is None or r.get("epochs") is None:
        return r["label"] if not r.get("checkpoint") else f"{r['label']} ({r['checkpoint']})"
    if isinstance(r["best_epoch"], list):
        if None in r["best_epoch"] or None in r["epochs"]:
            return f"{r['label']} (best)"
        return f"{r['label']} (best, epochs " + ", ".join(f"{b}/{n}" for b, n in zip(r["best_epoch"], r["epochs"])) + ")"
    return f"{r['label']} (best, epoch {r['best_epoch']} of {r['epochs']})"


def _same_result(a: dict, b: dict) -> bool:
    return all(a.get(key) == b.get(key) for key in ("metrics", "metrics_std", "median_metrics", "rollout"))


def _shown(rows: list[dict]) -> list[tuple[str, dict]]:
    r"""The rows of the tables, labelled: a ``last`` row that scores exactly what the
    ``best`` row above it scores (best.pt was the final weights, in every seed) joins it as
    ``(best = last)`` rather than repeat it."""
    shown = []
    for r in rows:
        if r.get("checkpoint") == "last" and shown and shown[-1][1].get("checkpoint") == "best" \
                and shown[-1][1]["label"] == r["label"] and _same_result(shown[-1][1], r):
            shown[-1] = (f"{r['label']} (best = last)", shown[-1][1])
            continue
        shown.append((_label(r), r))
    return shown


def _selection(rows: list[dict]):
    r"""How each run chose its ``best.pt``: one rule, or ``{label: rule}`` where runs differ."""
    rules = {r["label"]: r["selection"] for r in rows if r.get("checkpoint") == "best" and r.get("selection")}
    distinct = list(dict.fromkeys(rules.values()))
    return None if not distinct else distinct[0] if len(distinct) == 1 else rules


def _header(solid: str, name: str, units: Optional[str]) -> str:
    if name == "displacement_max":
        return f"{solid} displacement max error [{units or 'scene units'}]"
    if name == "geometry":
        return f"{solid} geometry (paper)"
    return f"{solid} {name.replace('_at_peak', ' at its peak').replace('_peak', ' peak')}"


def _markdown(rows: list[dict], dataset: str, machine: dict, selection, error_map: bool) -> str:
    columns = [(solid, q) for solid, quantities in rows[0]["metrics"].items() for q in quantities]
    units = next((r["units"] for r in rows if r.get("units")), None)
    head = ["model", "params", "wall s", "s in steps", "ms/step", "CPU share", "infer ms/scene"] + [
        _header(s, q, units) for s, q in columns]
    has_rollout = any("rollout" in r for r in rows)
    if has_rollout:
        head.append("rollout RMSE-all")
    comparable, starved = _comparable(rows)
    lines = [f"# Report: {dataset}", "",
             f"Machine: {machine.get('platform')}, {machine.get('cpus')} CPUs, torch {machine.get('torch')}, "
             f"device {machine.get('device')}" + (f" ({machine['gpu']})" if machine.get("gpu") else ""), "",
             "Test error per solid, lower is better, in the engineer's terms first: *displacement* is the "
             "relative L2 of the displacement itself over every node of the test scenes, *displacement max "
             f"error* the largest nodal displacement error in the data's units ({units or 'scene units'}), "
             "*displacement peak* the relative error of each scene's peak displacement; each target (stress, "
             "PEEQ) has its relative L2 and its relative error at the node where it peaks. *geometry (paper)* "
             "is the paper's metric, the relative L2 of absolute positions, which the coordinates dominate: "
             "compare it with the paper's tables, not with a tolerance. `trivial` predicts no motion and the "
             "training mean of every other quantity. *wall s* is the whole training loop (what `train.budget` "
             "counts), *s in steps* "
             "the compute inside training steps; *CPU share* the CPU time the run got over what its threads "
             "asked for (and, on a GPU with NVML, the GPU's mean utilisation).", ""]
    if isinstance(selection, dict):
        lines += ["Checkpoints, by run:"] + [f"- {label}: {rule}." for label, rule in selection.items()] + [""]
    elif selection:
        lines += [f"Checkpoints: {selection}.", ""]
    seeds = next((r["seeds"] for r in rows if r.get("seeds")), None)
    if seeds:
        lines += [f"Every number is the mean ± standard deviation over seeds {seeds} (training seed: "
                  "initialisation, data order); every seed's curve is plotted.", ""]
    lines += _budget_lines(rows)
    lines += _thread_lines(rows)
    if comparable:
        lines += ["Timings: no run was starved by other work on the machine, so the timings are comparable.", ""]
    elif comparable is None:
        lines += ["Timings: some runs did not record their CPU share (older result files); whether they "
                  "were starved by other work is unknown.", ""]
    else:
        lines += ["**Timings are not comparable across models:** " + "; ".join(starved) +
                  ". Rerun on a quiet machine before reading the ranking.", ""]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, r in _shown(rows):
        clocks = r.get("clocks") or {}
        share = _fmt(clocks.get("cpu_share"), 2) + (" ⚠ starved" if clocks.get("starved") else "")
        if clocks.get("gpu_utilisation") is not None:
            share += f" (GPU {clocks['gpu_utilisation']:.0f} %)"
        std = r.get("metrics_std") or {}
        cells = [label, _fmt(r["params"]), _fmt(r.get("wall_seconds"), 3), _fmt(r["train_seconds"], 3),
                 _fmt(r["step_ms"], 3), share if clocks else "–", _fmt(r["infer_ms"], 3)] + [
            _pm(r["metrics"].get(s, {}).get(q), std.get(s, {}).get(q)) for s, q in columns]
        if has_rollout:
            rollout = r.get("rollout", {})
            cells.append(_pm(rollout.get("rmse_all"), rollout.get("rmse_all_std")))
        lines.append("| " + " | ".join(cells) + " |")
    medians = [r for r in rows if r.get("median_metrics")]
    if medians:
        lines += ["", "The typical scene: the median over test scenes of the same relative L2 (the table above "
                  "is their mean, which scenes with little of a quantity, a solid barely stressed, can "
                  "dominate).", "",
                  "| " + " | ".join(["model"] + [_header(s, q, units) for s, q in columns]) + " |",
                  "|" + "---|" * (1 + len(columns))]
        for label, r in _shown(medians):
            cells = [_fmt(r["median_metrics"].get(s, {}).get(q)) for s, q in columns]
            lines.append("| " + " | ".join([label] + cells) + " |")
    judged = [(label, r) for label, r in _shown(rows) if r.get("convergence")]
    if judged:
        lines += ["", "Convergence: is each run's validation curve still falling at the end? (the slope of its "
                  "log error over the last fifth of training, against the curve's noise)", ""]
        for label, r in judged:
            seeds = r.get("seeds") or [None] * len(r["convergence"])
            for seed, c in zip(seeds, r["convergence"]):
                lines.append(f"- {label}" + (f", seed {seed}" if seed is not None else "") + f", {c['of']}: {c['text']}.")
    lines += ["", "![validation error against wall-clock](error_vs_time.png)",
              "![validation error against steps](error_vs_steps.png)",
              "![validation error per solid and quantity](validation_curves.png)", ""]
    if has_rollout:
        lines += ["![rollout error against step](rollout_error.png)", ""]
    if error_map:
        lines += ["![error maps](error_map.png)", ""]
    return "\n".join(lines)


def write_report(results: Sequence[dict], out_dir: str, dataset: str, machine: dict,
                 error_map: bool = False) -> dict:
    r"""Writes the report files for ``results`` (one dict per model, as
    :func:`torch_unisoma.experiment.run_training` returns) into ``out_dir``;
    ``error_map=True`` links ``error_map.png``, which the caller then writes
    with :func:`plot_error_maps` (the demo does)."""
    _check_one_dataset(results)
    os.makedirs(out_dir, exist_ok=True)
    rows = _rows(results)
    selection = _selection(rows)
    comparable, starved = _comparable(rows)
    report = {"models": rows, "selection": selection, "comparable": comparable, "starved": starved,
              "dataset": dataset, "machine": machine}
    with open(os.path.join(out_dir, "report.json"), "w") as f:
        json.dump(report, f, indent=2)
    with open(os.path.join(out_dir, "report.md"), "w") as f:
        f.write(_markdown(rows, dataset, machine, selection, error_map))
    plt = _plt()
    trained = [r for r in rows if r["curve"]]
    value, measure = _curve_measure([curve for r in trained for curve in (r.get("curves") or [r["curve"]])])
    by_displacement = measure == "validation displacement error"
    ylabel = ("validation displacement error (rel. L2)" if by_displacement else
              "validation error (mean relative L2)" if not any("rollout" in r for r in rows) else "validation error")
    for key, xlabel, name in (("wall_seconds", "wall-clock of training (s)", "error_vs_time.png"),
                              ("step", "training steps", "error_vs_steps.png")):
        fig, ax = plt.subplots(figsize=(6, 4))
        for i, r in enumerate(trained):
            for k, curve in enumerate(r.get("curves") or [r["curve"]]):
                points = [(c[key], value(c)) for c in curve if c.get(key) is not None]
                if points:            # each seed its own line, told apart by its line style
                    ax.plot(*zip(*points), marker="o", ms=2, lw=1, color=f"C{i}", alpha=0.8,
                            ls=("-", "--", ":", "-.")[k % 4], label=r["label"] if k == 0 else None)
        trivial = next((r for r in rows if r["model"] == "trivial"), None)
        if trivial is not None and trained:
            level = _displacement_error(trivial["metrics"]) if by_displacement else _mean_error(trivial["metrics"])
            ax.axhline(level, color="grey", ls="--", label="trivial (test)")
        _finish(plt, fig, ax, xlabel, ylabel, os.path.join(out_dir, name))
    _plot_quantities(plt, trained, os.path.join(out_dir, "validation_curves.png"))
    if any("rollout" in r for r in rows):
        fig, ax = plt.subplots(figsize=(6, 4))
        for label, r in _shown(rows):
            if "rollout" in r:
                ax.plot(range(1, len(r["rollout"]["rmse_per_step"]) + 1), r["rollout"]["rmse_per_step"],
                        label=label, ls="--" if r["model"] == "trivial" else "-")
        _finish(plt, fig, ax, "rollout step", "RMSE of positions", os.path.join(out_dir, "rollout_error.png"))
    return report


_PLOTTED = ("displacement", "displacement_max", "geometry")


def _plot_quantities(plt, rows: list[dict], path: str) -> None:
    r"""A row of panels per solid, one per quantity: the validation error along training, so
    that a quantity whose error rises while the mean falls (stress, often) is seen. The
    displacement's own errors and the paper's relative L2 are drawn; the errors at peaks
    are in the tables."""
    keys = []
    for r in rows:
        for c in r["curve"]:
            for solid, metrics in (c.get("metrics") or {}).items():
                keys += [(solid, q) for q in metrics if (solid, q) not in keys
                         and (q in _PLOTTED or is_paper_metric(q))]
    if not keys:
        keys = [("all", "error")]
    solids = list(dict.fromkeys(solid for solid, _ in keys))
    width = max(sum(1 for s, _ in keys if s == solid) for solid in solids)
    units = next((r["units"] for r in rows if r.get("units")), None) or "scene units"
    fig, axes = plt.subplots(len(solids), width, figsize=(3.6 * width, 3.1 * len(solids)), squeeze=False)
    places = []
    for i, solid in enumerate(solids):
        mine = [key for key in keys if key[0] == solid]
        places += [(axes[i][j], key) for j, key in enumerate(mine)]
        for j in range(len(mine), width):
            axes[i][j].axis("off")
    for ax, (solid, q) in places:
        for i, r in enumerate(rows):
            for k, curve in enumerate(r.get("curves") or [r["curve"]]):
                if keys == [("all", "error")]:
                    points = [(c["wall_seconds"], c["error"]) for c in curve]
                else:
                    points = [(c["wall_seconds"], c["metrics"][solid][q]) for c in curve
                              if solid in (c.get("metrics") or {}) and q in c["metrics"][solid]]
                if points:
                    ax.plot(*zip(*points), marker="o", ms=2, lw=1, color=f"C{i}", label=r["label"] if k == 0 else None)
        ax.set_title(f"{solid} {q}" + (f" [{units}]" if q == "displacement_max" else
                                       " (paper)" if q == "geometry" else ""), fontsize=9)
        ax.set_xlabel("wall-clock (s)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    for i in range(len(solids)):
        axes[i][0].set_ylabel("validation error")
    _legend(places[-1][0], fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _finish(plt, fig, ax, xlabel: str, ylabel: str, path: str) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_yscale("log")
    _legend(ax)
    ax.grid(alpha=0.3)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


LEGEND_WIDTH = 48      # characters: a longer label would push the axes off the figure


def _legend(ax, fontsize: Optional[int] = None) -> None:
    r"""The legend inside the axes while its labels are short, else wrapped and below them
    (a label that names the settings in which runs differ can be long)."""
    handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return
    if max(len(label) for label in labels) <= LEGEND_WIDTH:
        ax.legend(fontsize=fontsize)
        return
    wrapped = [textwrap.fill(label, 2 * LEGEND_WIDTH) for label in labels]
    ax.legend(handles, wrapped, fontsize=fontsize or 8, loc="upper center", bbox_to_anchor=(0.5, -0.16))


def _displacement_error(metrics: Optional[dict]) -> Optional[float]:
    r"""The displacement's relative L2, averaged over the solids that have it (``None`` if none has)."""
    values = [m["displacement"] for m in (metrics or {}).values() if "displacement" in m]
    return sum(values) / len(values) if values else None


def _mean_error(metrics: dict) -> float:
    r"""The mean of the paper's metrics, as the evaluation's ``error`` is."""
    values = [v for m in metrics.values() for k, v in m.items() if is_paper_metric(k)]
    return sum(values) / len(values)


def _exaggeration(pos: torch.Tensor, displacements: Sequence[torch.Tensor]) -> float:
    r"""The factor that draws the largest displacement at a tenth of the solid's extent,
    as ParaView's *Warp By Vector* would be set to make a small deformation visible;
    1 where it is visible already (or there is none)."""
    extent = float((pos.amax(0) - pos.amin(0)).norm()) if len(pos) else 0.0
    largest = max((float(u.norm(dim=1).max()) for u in displacements if len(u)), default=0.0)
    if largest <= 0 or extent <= 0 or largest >= 0.1 * extent:
        return 1.0
    factor = 0.1 * extent / largest
    return float(f"{factor:.1g}")               # a round number that reads in a title


def _wireframe(ax, points: torch.Tensor, edges: Optional[torch.Tensor]) -> None:
    if edges is None or edges.numel() == 0:
        return
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    segments = torch.stack([points[edges[0]], points[edges[1]]], dim=1).numpy()
    ax.add_collection3d(Line3DCollection(segments, colors="0.6", linewidths=0.3, alpha=0.5))


def error_map_panels(data, predictions: dict[str, torch.Tensor], columns: Sequence[int] = (0, 1, 2)) -> list[dict]:
    r"""The panels of one scene's row in :func:`plot_error_maps`: the solver's deformed
    solids, then each model's, as ``{"name", "points", "colour", "factor"}``. ``points``
    are the deformed positions (the displacement times ``factor``, the same for every
    panel of the row); ``colour`` is the size of the displacement for the target and of
    the displacement error for a model, in the data's units (the scene's metres over its
    ``length_scale``)."""
    store = data["deformable"]
    cols = list(columns)
    scale = float(getattr(data, "length_scale", None) or 1.0)        # metres per data unit
    pos = store.pos.detach().cpu()
    truth = store.y[:, cols].detach().cpu()
    guesses = {m: p[:, cols].detach().cpu() for m, p in predictions.items()}
    factor = _exaggeration(pos, [truth, *guesses.values()])
    panels = [{"name": "solver (target)", "points": pos + factor * truth, "colour": truth.norm(dim=1) / scale,
               "factor": factor}]
    panels += [{"name": m, "points": pos + factor * u, "colour": (u - truth).norm(dim=1) / scale, "factor": factor}
               for m, u in guesses.items()]
    return panels


def plot_error_maps(scenes: Sequence, predictions: dict[str, Sequence[torch.Tensor]], schema, path: str,
                    columns: Sequence[int] = (0, 1, 2), units: Optional[str] = None) -> str:
    r"""The paper's Figure 5 at a glance, in the data's units. One row per test scene: first
    the solver's deformed solids coloured by the size of their displacement, then each
    model's predicted deformed solids coloured by the size of its displacement error, on
    one colour scale for the models of a row so that they compare
    (:func:`error_map_panels`). The solids are drawn at their deformed positions with
    their mesh edges; where the displacement is too small to see it is exaggerated, by the
    factor in the titles, the same for target and predictions. ``units`` names the data's
    length unit (:attr:`SceneDataset.units`)."""
    plt = _plt()
    models = list(predictions)
    label = units or "scene units"
    fig = plt.figure(figsize=(3.2 * (len(models) + 1), 3.0 * len(scenes)))
    for i, data in enumerate(scenes):
        panels = error_map_panels(data, {m: predictions[m][i] for m in models}, columns)
        edges = data[MESH_EDGE].edge_index.cpu() if MESH_EDGE in data.edge_types else None
        vmax = max((float(p["colour"].max()) for p in panels[1:] if len(p["colour"])), default=0.0) or 1.0
        # one box for the row, at the solids' own proportions, so that the shapes compare
        every = torch.cat([p["points"] for p in panels])
        low, high = every.amin(0), every.amax(0)
        extent = (high - low).clamp(min=1e-3 * float((high - low).max()) or 1.0)
        for j, panel in enumerate(panels):
            ax = fig.add_subplot(len(scenes), len(panels), i * len(panels) + j + 1, projection="3d")
            ax.set_xlim(float(low[0]), float(high[0]))
            ax.set_ylim(float(low[1]), float(high[1]))
            ax.set_zlim(float(low[2]), float(high[2]))
            ax.set_box_aspect(extent.tolist())
            shape, colour = panel["points"], panel["colour"].numpy()
            _wireframe(ax, shape, edges)
            top = vmax if j else (float(colour.max()) if len(colour) else 0.0) or 1.0
            sc = ax.scatter(shape[:, 0], shape[:, 1], shape[:, 2], c=colour, cmap="viridis", vmin=0, vmax=top, s=4)
            exaggerated = f", displacement ×{panel['factor']:g}" if panel["factor"] != 1 else ""
            ax.set_title(f"{panel['name']}, scene {i}{exaggerated}", fontsize=8)
            ax.set_axis_off()
            if j == 0:
                fig.colorbar(sc, ax=ax, shrink=0.6, fraction=0.04, pad=0.02, label=f"|displacement| [{label}]")
            elif j == len(panels) - 1:
                fig.colorbar(sc, ax=ax, shrink=0.6, fraction=0.04, pad=0.02,
                             label=f"|displacement error| [{label}]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
