r"""Errors an engineer reads, beside the paper's metric.

The paper's ``geometry`` is the relative L2 of absolute positions: the
coordinates dominate it, so a model that gets the displacement 40 % wrong can
still score a third of a percent. These are the errors of the fields themselves,
per solid, over the scenes of a split:

- ``displacement``: relative L2 of the displacement,
  :math:`\sqrt{\sum \|u_p - u_t\|^2 / \sum \|u_t\|^2}` over every node of every scene
  (pooled, so that a scene barely touched cannot dominate; the median entry is the
  typical scene's own ratio);
- ``displacement_max``: the largest nodal displacement error
  :math:`\max \|u_p - u_t\|`, in the data's units (the files' millimetres, where a
  manifest's ``length_scale`` says they are mm);
- ``displacement_peak``: the relative error of each scene's peak displacement,
  :math:`|\max\|u_p\| - \max\|u_t\|| / \max\|u_t\|` (the deepest indentation);
- ``<q>_at_peak`` for every other target (stress, PEEQ): the relative error at the
  node where the target peaks, :math:`\|q_p - q_t\| / \|q_t\|` there.

Means over scenes, except ``displacement`` (pooled) and ``displacement_max`` (the
largest); the median entries are medians over scenes.

Where every scene's peak displacement equals its tool's prescribed motion (within
:data:`SET_BY_MOTION`: a punch bonded to the footprint it pushes down carries the
nodes there with it), the peak is a boundary condition, not a prediction: copying the
tool's motion gives a 0 % peak error with a field error near 1. ``displacement_peak``
is then left out, and :attr:`EngineeringErrors.set_by_motion` names the solid.
"""
from __future__ import annotations

from typing import Optional, Sequence

import torch
from torch import Tensor

from ..ops import scatter_sum
from .losses import group_index

__all__ = ["ENGINEERING", "SET_BY_MOTION", "is_paper_metric", "EngineeringErrors", "prescribed_motion"]

ENGINEERING = ("displacement", "displacement_max", "displacement_peak")
SET_BY_MOTION = 1e-3          # a peak within 0.1 % of the tool's motion in every scene is the boundary condition


def is_paper_metric(name: str) -> bool:
    r"""Whether ``name`` is one of the paper's relative L2 metrics (``geometry``, a target's
    relative L2), which the mean ``error`` and the default choice of ``best.pt`` average."""
    return name not in ENGINEERING and not name.endswith("_at_peak")


def _amax(values: Tensor, group: Tensor, num_groups: int) -> Tensor:
    return torch.full((num_groups,), float("-inf"), dtype=values.dtype, device=values.device).scatter_reduce(
        0, group, values, "amax", include_self=True)


def prescribed_motion(data) -> Optional[Tensor]:
    r"""Each scene's largest tool motion :math:`\max \|m\|` over its load nodes (``load.x``
    columns 3-5), [B]; ``None`` for scenes without loads."""
    if "load" not in data.node_types or data["load"].num_nodes == 0:
        return None
    store = data["load"]
    size = store.x[:, 3:6].double().norm(dim=1)
    batch = getattr(store, "batch", None)
    count = int(data.num_graphs) if hasattr(data, "num_graphs") else 1
    index = batch if batch is not None else torch.zeros(len(size), dtype=torch.long, device=size.device)
    return torch.zeros(count, dtype=torch.float64, device=size.device).scatter_reduce(
        0, index, size, "amax", include_self=True)


class EngineeringErrors:
    r"""Accumulates the errors above over batches of scenes (``update``), then gives them
    per solid (``result``); ``quantities`` are the dataset's (displacement first).
    After ``result``, ``set_by_motion`` lists the solids whose peak displacement is
    their tool's prescribed motion in every scene (their ``displacement_peak`` left out)."""

    def __init__(self, solids: Sequence[str], quantities) -> None:
        self.solids, self.quantities = list(solids), list(quantities)
        self.rows: list[Tensor] = []        # per scene [O, 5 + len(others)]
        self.motions: list[Tensor] = []     # per scene: the largest prescribed motion (nan: none known)
        self.set_by_motion: list[str] = []

    @torch.no_grad()
    def update(self, pred: Tensor, target: Tensor, object_id: Tensor, batch: Optional[Tensor],
               scale: Optional[Tensor] = None, motion: Optional[Tensor] = None) -> None:
        r"""``scale`` [B] (metres per data unit; ``None``: 1) turns lengths into the data's units;
        ``motion`` [B] is each scene's largest prescribed tool motion, in the targets' units
        (:func:`prescribed_motion`)."""
        num_objects = len(self.solids)
        group, groups = group_index(object_id, batch, num_objects)
        num_scenes = groups // num_objects
        pred, target = pred.double(), target.double()
        error = (pred[:, :3] - target[:, :3]).norm(dim=1)
        true, predicted = target[:, :3].norm(dim=1), pred[:, :3].norm(dim=1)
        columns = [scatter_sum(error.square(), group, groups), scatter_sum(true.square(), group, groups),
                   _amax(error, group, groups), _amax(true, group, groups), _amax(predicted, group, groups)]
        if scale is not None:
            per_group = scale.double().to(pred.device).repeat_interleave(num_objects)
            columns[2:] = [c / per_group for c in columns[2:]]
        index = torch.arange(len(target), device=target.device)
        for q in self.quantities[1:]:
            cols = list(q.columns)
            size = target[:, cols].norm(dim=1)
            peak = _amax(size, group, groups)
            at_peak = torch.where(size == peak[group], index, torch.full_like(index, len(target)))
            node = torch.full((groups,), len(target), dtype=index.dtype, device=index.device).scatter_reduce(
                0, group, at_peak, "amin", include_self=True).clamp(max=max(len(target) - 1, 0))
            miss = (pred[node][:, cols] - target[node][:, cols]).norm(dim=1)
            columns.append(torch.where(peak > 0, miss / peak.clamp(min=1e-300), torch.full_like(peak, float("nan"))))
        self.rows.append(torch.stack(columns, dim=1).view(num_scenes, num_objects, -1).cpu())
        if motion is None:
            motion = torch.full((num_scenes,), float("nan"), dtype=torch.float64)
        elif scale is not None:
            motion = motion.double() / scale.double().to(motion.device)       # in the data's units, as the peak
        self.motions.append(motion.double().cpu())

    @staticmethod
    def _peak_is_motion(rows: Tensor, motion: Tensor) -> bool:
        r"""Whether each scene's true peak displacement (``rows[:, 3]``) is its prescribed
        motion, within :data:`SET_BY_MOTION` of it."""
        if not len(motion) or not bool(torch.isfinite(motion).all()) or not bool((motion > 0).all()):
            return False
        return bool(((rows[:, 3] - motion).abs() <= SET_BY_MOTION * motion).all())

    def result(self) -> tuple[dict, dict]:
        r"""``({solid: {name: value}}, {solid: {name: median over scenes}})``; a solid that
        never moves has no displacement errors, a quantity it has none of no error at its peak."""
        rows = torch.cat(self.rows)                                  # [B, O, K]
        motion = torch.cat(self.motions)                             # [B], in the targets' units
        mean, median = {}, {}
        self.set_by_motion = []
        for o, solid in enumerate(self.solids):
            r = rows[:, o]
            moved = r[:, 1] > 0
            mean[solid], median[solid] = {}, {}
            if moved.any():
                ratio = (r[moved, 0] / r[moved, 1]).sqrt()
                peak = (r[moved, 4] - r[moved, 3]).abs() / r[moved, 3]
                mean[solid].update(displacement=float((r[:, 0].sum() / r[:, 1].sum()).sqrt()),
                                   displacement_max=float(r[:, 2].max()))
                median[solid].update(displacement=float(ratio.quantile(0.5)),
                                     displacement_max=float(r[:, 2].quantile(0.5)))
                if self._peak_is_motion(r[moved], motion[moved]):
                    self.set_by_motion.append(solid)
                else:
                    mean[solid]["displacement_peak"] = float(peak.mean())
                    median[solid]["displacement_peak"] = float(peak.quantile(0.5))
            for k, q in enumerate(self.quantities[1:]):
                values = r[:, 5 + k]
                values = values[torch.isfinite(values)]
                if len(values):
                    mean[solid][f"{q.name}_at_peak"] = float(values.mean())
                    median[solid][f"{q.name}_at_peak"] = float(values.quantile(0.5))
        return mean, median
