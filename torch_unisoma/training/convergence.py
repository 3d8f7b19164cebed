r"""Whether a validation curve is still falling at the end, in words a user acts on.

The slope of :math:`\log(\text{error})` against wall-clock over the last fifth of
the curve (at least its last three evaluations) is set against the curve's noise.
The noise is what a smooth trend leaves: the residuals of :math:`\log(\text{error})`
about a quadratic in :math:`\log(t)` fitted to the whole curve. (The spread of the
evaluation-to-evaluation changes would count a curve's bend as noise: a short curve
that falls fast and then less fast read as "flat" while it still fell 40 % per 100 s.)
A slope further below zero than Student's two-sided 95 % point for those residuals'
degrees of freedom (4.3 standard errors for five evaluations, 2.0 for thirty or more)
is "still improving", as far above it "rising", anything between "flat".
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

__all__ = ["verdict"]

_WORDS = {
    "still improving": "still improving at the end: a larger --budget (train.budget) would lower this",
    "flat": "flat at the end: more of the same training alone is unlikely to lower this much",
    "rising": "rising at the end (best.pt keeps the lowest): more of the same training would not help",
}
# a floor on the noise, relative: evaluations agree to a tenth of a percent at best
# (the validation set, float rounding), so a curve smoother than that is not told apart
_NOISE_FLOOR = 1e-3
# Student's t, two-sided 95 %, by degrees of freedom (n - 3): with five evaluations the noise
# rests on two residuals, and a threshold of 2 would call one flat curve in seven falling
_T95 = {1: 12.71, 2: 4.30, 3: 3.18, 4: 2.78, 5: 2.57, 6: 2.45, 7: 2.36, 8: 2.31, 9: 2.26, 10: 2.23,
        12: 2.18, 15: 2.13, 20: 2.09, 30: 2.04}


def critical_t(dof: int) -> float:
    """Student's two-sided 95 % point for ``dof`` degrees of freedom (the table's entry at or
    below ``dof``: a little conservative between its rows), 2 beyond thirty."""
    if dof > 30:
        return 2.0
    return _T95[max(k for k in _T95 if k <= max(dof, 1))]


def _few(n: int, why: str) -> dict:
    return {"verdict": "too few evaluations", "evaluations": n, "change_per_100s": None, "t": None,
            "change_last_fifth": None,
            "text": f"too few evaluations to tell ({why}): evaluate more often (train.eval_every) or longer"}


def trend_noise(seconds: np.ndarray, logs: np.ndarray) -> float:
    r"""The standard deviation of ``logs`` about a quadratic in :math:`\log(t)` (least
    squares, ``n - 3`` degrees of freedom): the curve's noise without its trend."""
    u = np.log(np.maximum(seconds, 1e-9))
    u = (u - u.mean()) / max(u.std(), 1e-12)                   # a well-conditioned basis
    design = np.stack([np.ones_like(u), u, u * u], axis=1)      # [n, 3]
    coef, *_ = np.linalg.lstsq(design, logs, rcond=None)
    residual = logs - design @ coef
    return max(math.sqrt(float(residual @ residual) / (len(logs) - 3)), _NOISE_FLOOR)


def verdict(points: Sequence[tuple[float, float]]) -> dict:
    r"""``{"verdict", "text", "change_per_100s", "change_last_fifth", "t", "evaluations"}``
    for a curve of ``(seconds, error)`` points; ``"too few evaluations"`` below five
    points or for a curve that is not positive and finite."""
    points = sorted((float(t), float(e)) for t, e in points)
    n = len(points)
    if n < 5:
        return _few(n, f"{n} evaluation(s)")
    if any(not (e > 0 and math.isfinite(e)) for _, e in points):
        return _few(n, "errors that are not positive and finite")
    seconds = np.array([t for t, _ in points])
    logs = np.log([e for _, e in points])
    start, end = seconds[0], seconds[-1]
    window = np.flatnonzero(seconds >= end - (end - start) / 5)
    if len(window) < 3:
        window = np.arange(n - 3, n)
    ts, ys = seconds[window], logs[window]
    sxx = float(((ts - ts.mean()) ** 2).sum())
    if sxx <= 0:
        return _few(n, "the last ones share one time")
    slope = float(((ts - ts.mean()) * (ys - ys.mean())).sum()) / sxx
    t_stat = slope / (trend_noise(seconds, logs) / math.sqrt(sxx))
    threshold = critical_t(n - 3)
    kind = "still improving" if t_stat < -threshold else "rising" if t_stat > threshold else "flat"
    change = math.exp(100 * slope) - 1
    span = float(ts[-1] - ts[0])
    over_fifth = math.exp(slope * span) - 1
    return {"verdict": kind, "evaluations": n, "change_per_100s": change, "change_last_fifth": over_fifth,
            "t": t_stat,
            "text": f"{_WORDS[kind]} ({over_fifth:+.1%} over its last {span:.3g} s, {abs(t_stat):.1f} standard "
                    f"errors of the curve's noise, against {threshold:g} for {n} evaluations)"}
