r"""``report.md``: the tables of a report's rows, with what a reader needs to read them
(what each column is, how checkpoints were chosen, whether the timings compare)."""
from __future__ import annotations

from typing import Optional, Sequence

from ..training.threads import describe_change
from .aggregate import timings_comparable

__all__ = ["markdown", "shown"]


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


def shown(rows: list[dict]) -> list[tuple[str, dict]]:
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


def _header(solid: str, name: str, units: Optional[str]) -> str:
    if name == "displacement_max":
        return f"{solid} displacement max error [{units or 'scene units'}]"
    if name == "geometry":
        return f"{solid} geometry (paper)"
    return f"{solid} {name.replace('_at_peak', ' at its peak').replace('_peak', ' peak')}"


def _uncertainty_lines(rows: list[dict], units: Optional[str]) -> list[str]:
    r"""How far an ensemble's spread can be trusted: per solid and quantity, the share of
    nodal errors within the predicted 2 sigma and the rank correlation of spread and error
    across the test scenes."""
    sure = [(label, r) for label, r in shown(rows) if r.get("uncertainty")]
    if not sure:
        return []
    columns = [(s, q) for s, quantities in sure[0][1]["uncertainty"].items() for q in quantities]
    lines = ["", "How sure: the predicted spread (the members' disagreement, plus each member's own expected "
             "error where it has a spread head; scaled per solid and quantity on the validation runs, so that 95 % "
             "of their nodal errors lie within 2σ there) against the test errors. *within 2σ* is the share of "
             "nodal errors inside twice the predicted standard deviation (a calibrated Gaussian spread gives "
             "0.95; far below it the spread is overconfident), *rank* the rank correlation, across test "
             "scenes, of the relative error the spread predicts (its norm over the predicted field's) and the "
             "actual relative error (1: the spread orders the scenes by how wrong they are).", "",
             "| " + " | ".join(["model"] + [f"{_header(s, q, units)} within 2σ / rank" for s, q in columns]) + " |",
             "|" + "---|" * (1 + len(columns))]
    for label, r in sure:
        cells = [f"{_fmt(r['uncertainty'][s][q]['within_2sigma'], 2)} / "
                 f"{_fmt(r['uncertainty'][s][q]['rank_correlation'], 2)}" for s, q in columns]
        lines.append("| " + " | ".join([label] + cells) + " |")
    return lines


def markdown(rows: list[dict], dataset: str, machine: dict, selection, error_map: bool,
             rom: Optional[str] = None, set_by_motion: Sequence[str] = ()) -> str:
    columns = [(solid, q) for solid, quantities in rows[0]["metrics"].items() for q in quantities]
    units = next((r["units"] for r in rows if r.get("units")), None)
    head = ["model", "params", "wall s", "s in steps", "ms/step", "CPU share", "infer ms/scene"] + [
        _header(s, q, units) for s, q in columns]
    has_rollout = any("rollout" in r for r in rows)
    if has_rollout:
        head.append("rollout RMSE-all")
    comparable, starved = timings_comparable(rows)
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
             "training mean of every other quantity; `rom (POD + GP)` is the reduced-order model a CAE engineer "
             "builds from the same training runs (its *wall s* is its fit, modes and kernel chosen on the "
             "validation runs). *wall s* is the whole training loop (what `train.budget` "
             "counts), *s in steps* "
             "the compute inside training steps; *CPU share* the CPU time the run got over what its threads "
             "asked for (and, on a GPU with NVML, the GPU's mean utilisation).", ""]
    if rom:
        lines += [f"The engineer's reference: {rom}.", ""]
    if set_by_motion:
        lines += [f"No *displacement peak* for {', '.join(set_by_motion)}: in every test scene its peak displacement "
                  "is its tool's prescribed motion (a boundary condition, within 0.1 %), which a model can copy "
                  "with a field error near 1; read each target's error at its peak instead.", ""]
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
    for label, r in shown(rows):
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
        for label, r in shown(medians):
            cells = [_fmt(r["median_metrics"].get(s, {}).get(q)) for s, q in columns]
            lines.append("| " + " | ".join([label] + cells) + " |")
    lines += _uncertainty_lines(rows, units)
    judged = [(label, r) for label, r in shown(rows) if r.get("convergence")]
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
