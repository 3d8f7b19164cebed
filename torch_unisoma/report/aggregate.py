r"""Runs gathered into the rows of a report: the seeds of one experiment grouped under
one label, their metrics as mean and standard deviation, their clocks merged, each
run's convergence verdict; and the rules that read them (which curve, which error)."""
from __future__ import annotations

import json
from typing import Callable, Optional, Sequence

from ..training.convergence import verdict
from ..training.engineering import is_paper_metric
from ..training.train_config import RECIPES

__all__ = ["rows_of", "check_one_dataset", "selection_of", "timings_comparable", "convergence", "curve_measure",
           "displacement_error", "mean_error"]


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


def check_one_dataset(results: Sequence[dict]) -> None:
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


def rows_of(results: Sequence[dict]) -> list[dict]:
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
        if all("uncertainty" in r for r in runs):       # ensembles: how far their spread holds, over seeds
            row["uncertainty"] = _merge_uncertainty([r["uncertainty"] for r in runs])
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
    rom = results[0].get("rom") if results else None
    if rom and "metrics" in rom:
        rows.append({"model": "rom", "label": "rom (POD + GP)", "checkpoint": None, "seeds": None, "params": None,
                     "wall_seconds": rom["fit_seconds"], "train_seconds": rom["fit_seconds"], "step_ms": None,
                     "infer_ms": None, "clocks": None, "metrics": rom["metrics"], "metrics_std": None,
                     "median_metrics": rom.get("median_metrics"), "curve": [], "curves": [], "note": rom["note"]})
    return rows


def _merge_uncertainty(runs: list[dict]) -> dict:
    r"""``{solid: {quantity: {"within_2sigma", "rank_correlation"}}}`` averaged over seeds."""
    return {solid: {q: {k: _mean_std([r[solid][q][k] for r in runs])[0] for k in scores}
                    for q, scores in quantities.items()} for solid, quantities in runs[0].items()}


def rom_note(results: Sequence[dict]) -> Optional[str]:
    r"""What the engineer's reference (the ``rom`` row) was, or why there is none."""
    rom = results[0].get("rom") if results else None
    return rom["note"] if rom else None


def selection_of(rows: list[dict]):
    r"""How each run chose its ``best.pt``: one rule, or ``{label: rule}`` where runs differ."""
    rules = {r["label"]: r["selection"] for r in rows if r.get("checkpoint") == "best" and r.get("selection")}
    distinct = list(dict.fromkeys(rules.values()))
    return None if not distinct else distinct[0] if len(distinct) == 1 else rules


def timings_comparable(rows: list[dict]) -> tuple[Optional[bool], list[str]]:
    r"""Whether the runs' timings can be compared (``None``: a run did not record its clocks)."""
    trained = [r for r in rows if r.get("checkpoint") == "best"]
    starved = [f"{r['model']}: {r['clocks']['starved_reason']}" for r in trained
               if r.get("clocks") and r["clocks"].get("starved")]
    if starved:
        return False, starved
    return (None if any(not r.get("clocks") for r in trained) else True), []


def convergence(curve: list[dict]) -> dict:
    r"""The verdict of :func:`~torch_unisoma.training.convergence.verdict` on a run's
    validation curve: its displacement error (the mean over solids), where the
    evaluations hold it, else its validation error; ``"of"`` says which."""
    value, name = curve_measure([curve])
    out = verdict([(c["wall_seconds"], value(c)) for c in curve if c.get("wall_seconds") is not None])
    out["of"] = name
    return out


def curve_measure(curves: Sequence[list[dict]]) -> tuple[Callable[[dict], float], str]:
    r"""What validation curves are read by, and its name: the displacement's own error (the
    mean over solids) where every evaluation holds it (long-time runs), else the
    evaluation's error."""
    points = [c for curve in curves for c in curve]
    if points and all(displacement_error(c.get("metrics")) is not None for c in points):
        return (lambda c: displacement_error(c["metrics"])), "validation displacement error"
    return (lambda c: c["error"]), "validation error"


def displacement_error(metrics: Optional[dict]) -> Optional[float]:
    r"""The displacement's relative L2, averaged over the solids that have it (``None`` if none has)."""
    values = [m["displacement"] for m in (metrics or {}).values() if "displacement" in m]
    return sum(values) / len(values) if values else None


def mean_error(metrics: dict) -> float:
    r"""The mean of the paper's metrics, as the evaluation's ``error`` is."""
    values = [v for m in metrics.values() for k, v in m.items() if is_paper_metric(k)]
    return sum(values) / len(values)
