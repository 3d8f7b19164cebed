r"""Test metrics in physical units: relative L2 per solid and quantity (long-time)
and RMSE along rollouts."""
from __future__ import annotations

import time
from typing import Callable, Optional

import torch
from torch_geometric.loader import DataLoader

from .engineering import ENGINEERING, EngineeringErrors, is_paper_metric, prescribed_motion
from .ensemble import Calibration
from .losses import present_quantities, scene_metrics
from ..utils.progress import progress_bar
from .rollout import rollout_positions, rollout_rmse, rollout_steps

__all__ = ["evaluate", "evaluate_rollout", "metric_name"]


def metric_name(quantity: str) -> str:
    """Displacement is reported as geometry: relative L2 of absolute positions."""
    return "geometry" if quantity == "displacement" else quantity


@torch.no_grad()
def evaluate(predictor, dataset, device: str = "cpu", batch_size: int = 8, max_items: Optional[int] = None,
             progress: bool = False) -> dict:
    r"""``{"metrics": {solid: {name: value}}, "error": mean of the paper's metrics over
    solids and quantities, "median_metrics": {solid: {name: median over scenes}},
    "per_scene": [B, O, Q], "units": the data's length unit, "infer_ms": per scene}``.

    Each solid's ``metrics`` hold first the errors an engineer reads
    (:mod:`~torch_unisoma.training.engineering`: the displacement's own relative
    L2, its largest nodal error in ``units``, the peak displacement's error, and
    every other target's error at its peak), then the paper's figures: ``geometry``
    (relative L2 of absolute positions, which the coordinates dominate) and each
    target's relative L2, the mean over scenes of each scene's. A scene with little
    of a quantity (a plate barely touched, so barely stressed) has a small
    denominator and can weigh on that mean far more than the others;
    ``median_metrics`` is the typical scene's error beside it. A quantity whose
    targets are all zero for a solid (the PEEQ of an elastic insert) has no relative
    error and is left out of that solid's metrics. ``error`` and ``per_scene`` are
    the paper's metrics only. ``progress`` shows a bar of scenes (on a terminal).

    ``"peak_set_by_motion"`` lists the solids whose peak displacement is, in every scene,
    their tool's prescribed motion: their ``displacement_peak`` is left out (it would
    say how well a boundary condition is copied).

    An :class:`~torch_unisoma.training.ensemble.Ensemble` is also scored on its spread:
    ``"uncertainty": {solid: {quantity: {"within_2sigma", "rank_correlation"}}}``."""
    if hasattr(predictor, "eval"):
        predictor.eval()
    items = range(len(dataset)) if max_items is None else range(min(max_items, len(dataset)))
    loader = DataLoader(dataset.index_select(list(items)), batch_size=batch_size, shuffle=False)
    rows, seconds, count = [], 0.0, 0
    num_q = len(dataset.quantities)
    present = torch.zeros(dataset.schema.num_deformable, num_q, dtype=torch.bool)
    engineering = EngineeringErrors(dataset.schema.deformable, dataset.quantities)
    # an ensemble says how sure it is: how often its spread covers the error is measured too
    calibration = Calibration(dataset.schema.deformable, dataset.quantities) \
        if hasattr(predictor, "predict_with_spread") else None
    for data in progress_bar(loader, progress, "evaluating", "batch"):
        data = data.to(device)
        start = time.perf_counter()
        if calibration is not None:
            pred, spread = predictor.predict_with_spread(data)
        else:
            pred = predictor.predict(data)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        seconds += time.perf_counter() - start
        store = data["deformable"]
        rows.append(scene_metrics(pred, store.y, store.pos, store.object_id, getattr(store, "batch", None),
                                  dataset.schema.deformable, dataset.quantities).cpu())
        engineering.update(pred, store.y, store.object_id, getattr(store, "batch", None),
                           getattr(data, "length_scale", None), prescribed_motion(data))
        if calibration is not None:
            calibration.update(pred, spread, store.y, store.object_id, getattr(store, "batch", None))
        count += data.num_graphs
        present |= present_quantities(store.y, store.object_id, len(present), dataset.quantities).cpu()
    per_scene = torch.cat(rows).double()                                   # [B, O, Q]

    ours, our_medians = engineering.result()

    def per_quantity(values: torch.Tensor, extra: dict) -> dict:           # [O, Q] -> {solid: {name}}
        out = {}
        for o, solid in enumerate(dataset.schema.deformable):
            mine = extra[solid]
            row = {k: mine[k] for k in ENGINEERING if k in mine}
            for i, q in enumerate(dataset.quantities):
                if present[o, i]:
                    row[metric_name(q.name)] = float(values[o, i])
                    if f"{q.name}_at_peak" in mine:
                        row[f"{q.name}_at_peak"] = mine[f"{q.name}_at_peak"]
            out[solid] = row
        return out

    metrics = per_quantity(per_scene.mean(dim=0), ours)
    values = [v for m in metrics.values() for k, v in m.items() if is_paper_metric(k)]
    out = {"metrics": metrics, "error": sum(values) / len(values),
           "median_metrics": per_quantity(per_scene.quantile(0.5, dim=0), our_medians), "per_scene": per_scene,
           "units": getattr(dataset, "units", "scene units"), "infer_ms": 1e3 * seconds / max(count, 1)}
    if engineering.set_by_motion:               # their peak is a boundary condition: displacement_peak left out
        out["peak_set_by_motion"] = engineering.set_by_motion
    if calibration is not None:
        out["uncertainty"] = calibration.result()
    return out


@torch.no_grad()
def evaluate_rollout(predictor, dataset, device: str = "cpu", max_trajectories: Optional[int] = None,
                     progress: bool = False, each: Optional[Callable[[int, list], None]] = None) -> dict:
    r"""``{"rmse_all": mean over trajectories of the mean per-frame RMSE,
    "rmse_per_step": [T] averaged over trajectories, "finite": bool}``; a
    rollout that explodes is reported (``finite`` false, RMSE inf), not hidden.
    ``progress`` shows a bar of trajectories (on a terminal); ``each(i, steps)`` is
    handed every trajectory's steps (:func:`~torch_unisoma.training.rollout.rollout_steps`),
    to write them out without rolling out again."""
    if hasattr(predictor, "eval"):
        predictor.eval()
    n = dataset.num_trajectories if max_trajectories is None else min(max_trajectories, dataset.num_trajectories)
    curves = []
    for i in progress_bar(range(n), progress, "rolling out", "trajectory"):
        steps = list(rollout_steps(predictor, dataset.trajectory(i), dataset.mesh_edges, device))
        if each is not None:
            each(i, steps)
        predicted, truth = rollout_positions(steps)
        curves.append(rollout_rmse(predicted, truth).cpu().double())
    length = min(len(c) for c in curves)
    stacked = torch.stack([c[:length] for c in curves])
    stacked = torch.where(torch.isfinite(stacked), stacked, torch.full_like(stacked, float("inf")))
    return {"rmse_all": float(stacked.mean(dim=1).mean()), "rmse_per_step": stacked.mean(dim=0).tolist(),
            "finite": bool(torch.isfinite(stacked).all())}
