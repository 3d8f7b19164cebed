r"""The report's curves: validation error against wall-clock and steps
(``error_vs_time.png``, ``error_vs_steps.png``), per solid and quantity
(``validation_curves.png``) and, for rollout runs, the error along a rollout
(``rollout_error.png``)."""
from __future__ import annotations

import os
import textwrap
from typing import Optional

from ..training.engineering import is_paper_metric
from .aggregate import curve_measure, displacement_error, mean_error
from .pyplot import pyplot
from .tables import shown

__all__ = ["plot_curves"]


def plot_curves(rows: list[dict], out_dir: str) -> None:
    r"""Writes the curves of a report's rows into ``out_dir``: each seed its own line."""
    plt = pyplot()
    trained = [r for r in rows if r["curve"]]
    value, measure = curve_measure([curve for r in trained for curve in (r.get("curves") or [r["curve"]])])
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
        for reference, style in (("trivial", dict(color="grey", ls="--")), ("rom", dict(color="black", ls="-."))):
            row = next((r for r in rows if r["model"] == reference), None)
            if row is not None and trained:    # the levels a model is read against, on the test runs
                level = displacement_error(row["metrics"]) if by_displacement else mean_error(row["metrics"])
                ax.axhline(level, label=f"{row['label']} (test)", **style)
        _finish(plt, fig, ax, xlabel, ylabel, os.path.join(out_dir, name))
    _plot_quantities(plt, trained, os.path.join(out_dir, "validation_curves.png"),
                     next((r for r in rows if r["model"] == "rom"), None))
    if any("rollout" in r for r in rows):
        fig, ax = plt.subplots(figsize=(6, 4))
        for label, r in shown(rows):
            if "rollout" in r:
                ax.plot(range(1, len(r["rollout"]["rmse_per_step"]) + 1), r["rollout"]["rmse_per_step"],
                        label=label, ls="--" if r["model"] == "trivial" else "-")
        _finish(plt, fig, ax, "rollout step", "RMSE of positions", os.path.join(out_dir, "rollout_error.png"))


_PLOTTED = ("displacement", "displacement_max", "geometry")


def _plot_quantities(plt, rows: list[dict], path: str, rom: Optional[dict] = None) -> None:
    r"""A row of panels per solid, one per quantity: the validation error along training, so
    that a quantity whose error rises while the mean falls (stress, often) is seen. The
    displacement's own errors and the paper's relative L2 are drawn, with the engineer's
    ROM's test error on each where it applies; the errors at peaks are in the tables."""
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
        level = (rom or {}).get("metrics", {}).get(solid, {}).get(q)
        if level is not None:
            ax.axhline(level, color="black", ls="-.", lw=1, label=f"{rom['label']} (test)")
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
