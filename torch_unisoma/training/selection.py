r"""How ``best.pt`` is chosen: the validation error it is chosen on (over the quantities
``train.select_on`` names, or the paper's metrics), smoothed over evaluations, and the
rule in words for the report."""
from __future__ import annotations

from typing import Optional, Sequence

from .engineering import ENGINEERING
from .evaluate import metric_name

__all__ = ["SMOOTHING", "SELECTION_RULE", "selection_rule", "smoothed", "selected_error", "check_select_on",
           "displacement_words"]

# best.pt is chosen on the validation error smoothed by an exponential moving average
# over evaluations, which a few lucky scenes of a small validation split cannot move much.
SMOOTHING = 0.3


def smoothed(previous: Optional[float], error: float) -> float:
    r"""The smoothed validation error after an evaluation that scored ``error``."""
    return error if previous is None else SMOOTHING * error + (1 - SMOOTHING) * previous


def selected_error(result: dict, select_on: Optional[Sequence[str]]) -> float:
    r"""The error ``best.pt`` is chosen on, from an evaluation's ``result``: the mean over
    the solids of the ``select_on`` quantities, or the evaluation's error where none are named."""
    if not select_on:
        return result["error"]
    # a quantity a solid has none of (an elastic part's PEEQ) is absent from its metrics
    chosen = [m[n] for m in result["metrics"].values() for n in select_on if n in m]
    return sum(chosen) / len(chosen) if chosen else result["error"]


def check_select_on(task: str, quantities, names: Sequence[str]) -> None:
    r"""A ``ValueError`` naming the quantities ``names`` may choose from, where one is unknown
    or the run is a rollout (chosen on its RMSE)."""
    if task == "rollout":
        raise ValueError(f"Trainer: select_on = {list(names)} applies to long-time runs; a rollout's "
                         "best.pt is chosen on its RMSE (unset train.select_on)")
    known = list(ENGINEERING) + [n for q in quantities for n in (metric_name(q.name), f"{q.name}_at_peak")
                                 if n != "displacement_at_peak"]
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"Trainer: select_on names {unknown}, but the evaluation's quantities are {known}")


def selection_rule(select_on: Optional[Sequence[str]] = None) -> str:
    r"""How ``best.pt`` is chosen, in words (the report prints it)."""
    error = (f"validation error of {' and '.join(select_on)} (mean over the solids)" if select_on
             else "validation error (the paper's metrics: geometry and each target's relative L2)")
    return (f"best.pt: the lowest {error} smoothed by an exponential moving average over evaluations "
            f"(weight {SMOOTHING} on the newest); last.pt: the final weights")


SELECTION_RULE = selection_rule()


def displacement_words(metrics: dict, dataset) -> str:
    r"""``, displacement 0.1234 (max 0.5678 mm)`` for the epoch log: the displacement's own
    relative L2 and largest nodal error, worst over the solids."""
    rows = [m for m in metrics.values() if "displacement" in m]
    if not rows:
        return ""
    units = getattr(dataset, "units", "scene units")
    return (f", displacement {max(m['displacement'] for m in rows):#.4g} "
            f"(max {max(m['displacement_max'] for m in rows):#.4g} {units})")
