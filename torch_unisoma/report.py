r"""Reports a person can look at: ``report.md``, ``report.json``,
``error_vs_time.png``, ``rollout_error.png`` (rollout runs) and ``error_map.png``.

``report.json`` has the shape ``{"models": [{"model", "params", "train_seconds",
"step_ms", "infer_ms", "metrics": {solid: {quantity: value}}, "curve": [[seconds,
error], ...]}], "dataset", "machine"}``; a row ``"model": "trivial"`` (no motion,
mean stress) shows what doing nothing scores.
"""
from __future__ import annotations

import json
import os
from typing import Sequence

import torch

__all__ = ["write_report", "plot_error_maps"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _rows(results: Sequence[dict]) -> list[dict]:
    rows = []
    for r in results:
        row = {k: r.get(k) for k in ("model", "params", "train_seconds", "step_ms", "infer_ms", "metrics", "curve")}
        if "rollout" in r:
            row["rollout"] = {"rmse_all": r["rollout"]["rmse_all"], "rmse_per_step": r["rollout"]["rmse_per_step"]}
        rows.append(row)
    if results and "trivial" in results[0]:
        trivial = results[0]["trivial"]
        row = {"model": "trivial", "params": 0, "train_seconds": 0.0, "step_ms": None, "infer_ms": None,
               "metrics": trivial["metrics"], "curve": []}
        if "rollout" in trivial:
            row["rollout"] = {"rmse_all": trivial["rollout"]["rmse_all"],
                              "rmse_per_step": trivial["rollout"]["rmse_per_step"]}
        rows.append(row)
    return rows


def _fmt(value, digits: int = 4) -> str:
    if value is None:
        return "–"
    if isinstance(value, int):
        return f"{value:,}"
    return f"{value:.{digits}g}"


def _markdown(rows: list[dict], dataset: str, machine: dict) -> str:
    columns = [(solid, q) for solid, quantities in rows[0]["metrics"].items() for q in quantities]
    head = ["model", "params", "train s", "ms/step", "infer ms/scene"] + [f"{s} {q}" for s, q in columns]
    has_rollout = any("rollout" in r for r in rows)
    if has_rollout:
        head.append("rollout RMSE-all")
    lines = [f"# Report: {dataset}", "",
             f"Machine: {machine.get('platform')}, {machine.get('cpus')} CPUs, torch {machine.get('torch')}, "
             f"device {machine.get('device')}" + (f" ({machine['gpu']})" if machine.get("gpu") else ""), "",
             "Test error: relative L2 per solid and quantity in physical units (geometry on absolute "
             "positions); lower is better. `trivial` predicts no motion and the training mean of every "
             "other quantity.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["model"], _fmt(r["params"]), _fmt(r["train_seconds"], 3), _fmt(r["step_ms"], 3),
                 _fmt(r["infer_ms"], 3)] + [_fmt(r["metrics"].get(s, {}).get(q)) for s, q in columns]
        if has_rollout:
            cells.append(_fmt(r.get("rollout", {}).get("rmse_all")))
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "![test error against training time](error_vs_time.png)", ""]
    if has_rollout:
        lines += ["![rollout error against step](rollout_error.png)", ""]
    lines += ["![error maps](error_map.png)", ""]
    return "\n".join(lines)


def write_report(results: Sequence[dict], out_dir: str, dataset: str, machine: dict) -> dict:
    r"""Writes the report files for ``results`` (one dict per model, as
    :func:`torch_unisoma.experiment.run_training` returns) into ``out_dir``."""
    os.makedirs(out_dir, exist_ok=True)
    rows = _rows(results)
    report = {"models": rows, "dataset": dataset, "machine": machine}
    with open(os.path.join(out_dir, "report.json"), "w") as f:
        json.dump(report, f, indent=2)
    with open(os.path.join(out_dir, "report.md"), "w") as f:
        f.write(_markdown(rows, dataset, machine))
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for r in rows:
        if r["curve"]:
            seconds, error = zip(*r["curve"])
            ax.plot(seconds, error, marker="o", ms=3, label=r["model"])
        elif r["model"] == "trivial" and any(x["curve"] for x in rows):
            ax.axhline(_mean_error(r["metrics"]), color="grey", ls="--", label="trivial (test)")
    ylabel = "validation error (mean relative L2)" if not any("rollout" in r for r in rows) else "validation error"
    _finish(plt, fig, ax, "training time (s)", ylabel, os.path.join(out_dir, "error_vs_time.png"))
    if any("rollout" in r for r in rows):
        fig, ax = plt.subplots(figsize=(6, 4))
        for r in rows:
            if "rollout" in r:
                ax.plot(range(1, len(r["rollout"]["rmse_per_step"]) + 1), r["rollout"]["rmse_per_step"],
                        label=r["model"], ls="--" if r["model"] == "trivial" else "-")
        _finish(plt, fig, ax, "rollout step", "RMSE of positions", os.path.join(out_dir, "rollout_error.png"))
    return report


def _finish(plt, fig, ax, xlabel: str, ylabel: str, path: str) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_yscale("log")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _mean_error(metrics: dict) -> float:
    values = [v for m in metrics.values() for v in m.values()]
    return sum(values) / len(values)


def plot_error_maps(scenes: Sequence, predictions: dict[str, Sequence[torch.Tensor]], schema, path: str,
                    columns: Sequence[int] = (0, 1, 2)) -> str:
    r"""The paper's Figure 5 at a glance: for each test scene (rows) and model
    (columns), the deformable points at their true final positions, coloured by
    the norm of the displacement error (one colour scale per scene)."""
    plt = _plt()
    models = list(predictions)
    fig = plt.figure(figsize=(3.2 * len(models), 3.0 * len(scenes)))
    for i, data in enumerate(scenes):
        store = data["deformable"]
        final = (store.pos + store.y[:, :3]).cpu()
        errors = {m: (predictions[m][i][:, list(columns)].cpu() - store.y[:, list(columns)].cpu()).norm(dim=1)
                  for m in models}
        vmax = max(float(e.max()) for e in errors.values()) or 1.0
        for j, m in enumerate(models):
            ax = fig.add_subplot(len(scenes), len(models), i * len(models) + j + 1, projection="3d")
            sc = ax.scatter(final[:, 0], final[:, 1], final[:, 2], c=errors[m], cmap="viridis", vmin=0,
                            vmax=vmax, s=4)
            ax.set_title(f"{m}, scene {i}", fontsize=9)
            ax.set_axis_off()
            if j == len(models) - 1:
                fig.colorbar(sc, ax=ax, shrink=0.6, label="|displacement error|")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
