r"""Whether a validation curve is still falling at the end, in words a user acts on.

The slope of :math:`\log(\text{error})` against wall-clock over the last fifth of
the curve (at least its last three evaluations) is set against the curve's noise:
the spread of its evaluation-to-evaluation changes, less their mean (the trend),
over :math:`\sqrt 2`. A slope more than two of its standard errors below zero is
"still improving", more than two above it "rising", anything between "flat".
"""
from __future__ import annotations

import math
from typing import Sequence

__all__ = ["verdict"]

_WORDS = {
    "still improving": "still improving at the end: a larger --budget (train.budget) would lower this",
    "flat": "flat at the end: more of the same training alone is unlikely to lower this much",
    "rising": "rising at the end (best.pt keeps the lowest): more of the same training would not help",
}


def verdict(points: Sequence[tuple[float, float]]) -> dict:
    r"""``{"verdict", "text", "change_per_100s", "t", "evaluations"}`` for a curve of
    ``(seconds, error)`` points; ``"too few evaluations"`` below five points or for
    a curve that is not positive and finite."""
    points = sorted((float(t), float(e)) for t, e in points)
    n = len(points)
    if n < 5 or any(not (e > 0 and math.isfinite(e)) for _, e in points):
        why = f"{n} evaluation(s)" if n < 5 else "errors that are not positive and finite"
        return {"verdict": "too few evaluations", "evaluations": n, "change_per_100s": None, "t": None,
                "text": f"too few evaluations to tell ({why}): evaluate more often (train.eval_every) or longer"}
    logs = [math.log(e) for _, e in points]
    steps = [b - a for a, b in zip(logs, logs[1:])]
    mean_step = sum(steps) / len(steps)
    spread = math.sqrt(sum((s - mean_step) ** 2 for s in steps) / max(len(steps) - 1, 1))
    noise = spread / math.sqrt(2)
    start, end = points[0][0], points[-1][0]
    window = [i for i, (t, _) in enumerate(points) if t >= end - (end - start) / 5]
    if len(window) < 3:
        window = list(range(n - 3, n))
    ts, ys = [points[i][0] for i in window], [logs[i] for i in window]
    t_mean, y_mean = sum(ts) / len(ts), sum(ys) / len(ys)
    sxx = sum((t - t_mean) ** 2 for t in ts)
    if sxx <= 0:
        return {"verdict": "too few evaluations", "evaluations": n, "change_per_100s": None, "t": None,
                "text": "too few evaluations to tell (the last ones share one time)"}
    slope = sum((t - t_mean) * (y - y_mean) for t, y in zip(ts, ys)) / sxx
    standard_error = max(noise, 1e-12) / math.sqrt(sxx)
    t_stat = slope / standard_error
    kind = "still improving" if t_stat < -2 else "rising" if t_stat > 2 else "flat"
    change = math.exp(100 * slope) - 1
    return {"verdict": kind, "evaluations": n, "change_per_100s": change, "t": t_stat,
            "text": f"{_WORDS[kind]} ({change:+.1%} per 100 s over the last fifth, {abs(t_stat):.1f} standard "
                    "errors of the curve's noise)"}
