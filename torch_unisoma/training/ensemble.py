r"""How sure a prediction is: an ensemble of trained predictors (the seeds of one
experiment) predicts with its members' mean, and says how sure it is by their spread.

For members :math:`f_1, \dots, f_K` (the same data, other seeds),

.. math::
    \bar{f}(x) = \frac{1}{K} \sum_k f_k(x), \qquad
    \sigma(x) = \sqrt{\frac{1}{K - 1} \sum_k \big(f_k(x) - \bar{f}(x)\big)^2}

per node and column. Members with a spread head (``train.spread_head``, each
:math:`f_k` with its own :math:`\sigma_k`: the error it expects of itself) are combined as
one Gaussian mixture, by the law of total variance (Lakshminarayanan et al., 2017):

.. math::
    \sigma^2(x) = \frac{1}{K} \sum_k \sigma_k^2(x) + \frac{1}{K - 1} \sum_k \big(f_k(x) - \bar{f}(x)\big)^2

(the second term left out for :math:`K = 1`): what each member expects to get wrong,
plus how much they disagree. The members' disagreement alone misses the error they share,
a bias from the same few runs; a head learns where its own errors are large (on the
CalculiX family: a narrow, deep punch). Whether the spread can be trusted is measured on the test runs
(:class:`Calibration`): the share of nodal errors within the predicted :math:`2\sigma`
(for a well-calibrated Gaussian error, 0.95), and the rank correlation across runs
between the predicted spread and the actual error (does a larger spread mark a worse
prediction?).

A few members agree more with each other than with the truth, so their raw spread is
overconfident. :meth:`Ensemble.calibrate` scales it per solid and quantity on runs the members did
not train on (the validation runs, never the test runs), by the factor that puts the
share ``coverage`` (0.95) of those nodal errors within :math:`2\sigma`: the
``coverage`` quantile of :math:`\|e\| / 2\sigma` over their nodes. A scale changes how
wide the spread is, not which predictions it marks as the least sure.
"""
from __future__ import annotations

from typing import Optional, Sequence

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData

from torch_geometric.loader import DataLoader

from .losses import group_index

__all__ = ["Ensemble", "Calibration", "spearman"]


class Ensemble(nn.Module):
    r"""Predicts with the mean of ``members`` (each a :class:`~torch_unisoma.training.Predictor`
    or anything with ``predict(data)``); :meth:`predict_with_spread` also gives their
    standard deviation. One member is enough where it has a spread head."""

    def __init__(self, members: Sequence[nn.Module]) -> None:
        super().__init__()
        if len(members) < 2 and not all(getattr(m, "spread_head", False) for m in members):
            raise ValueError(f"Ensemble: needs at least 2 members for a spread, or members with a spread head "
                             f"(train.spread_head), got {len(members)} without")
        self.members = nn.ModuleList(members)
        self.register_buffer("spread_scale", torch.ones(0, 0))    # [solids, output columns]; empty: not calibrated
        self.scales: dict[str, dict[str, float]] = {}               # solid -> quantity -> factor, as calibrate found them

    @property
    def normalizer(self):
        return self.members[0].normalizer

    @property
    def calibrated(self) -> bool:
        return self.spread_scale.numel() > 0

    @torch.no_grad()
    def predict_with_spread(self, data: HeteroData) -> tuple[Tensor, Tensor]:
        r"""``(mean [N, C], standard deviation [N, C])`` over the members (with their own
        spreads, where they have heads), the spread scaled by :meth:`calibrate`'s factors
        (per solid and quantity) where it ran."""
        means, variance = [], 0.0
        for m in self.members:
            if getattr(m, "spread_head", False):
                mean, sigma = m.predict_gaussian(data)
                variance = variance + sigma.double().square() / len(self.members)     # what each expects to miss
            else:
                mean = m.predict(data)
            means.append(mean.double())
        outputs = torch.stack(means)                                                  # [K, N, C]
        if len(self.members) > 1:                                                     # and how much they disagree
            variance = variance + outputs.var(dim=0, correction=1)
        spread = variance.sqrt()
        if self.calibrated:
            spread = spread * self.spread_scale.to(spread)[data["deformable"].object_id]
        return outputs.mean(dim=0).float(), spread.float()

    @torch.no_grad()
    def calibrate(self, dataset, device: str = "cpu", coverage: float = 0.95, batch_size: int = 8) -> dict:
        r"""Scales the spread per solid and quantity so that on ``dataset`` (scenes with
        targets the members did not train on: the validation runs) the share ``coverage``
        of each solid's nodal errors lies within :math:`2\sigma`; returns
        ``{solid: {quantity: scale}}``."""
        if not 0 < coverage < 1:
            raise ValueError(f"Ensemble.calibrate: coverage must be in (0, 1), got {coverage!r}")
        if not len(dataset):
            raise ValueError("Ensemble.calibrate: the dataset to calibrate on holds no scenes")
        quantities = list(dataset.quantities)
        solids = list(dataset.schema.deformable)
        self.spread_scale = torch.ones(0, 0, device=self.spread_scale.device)
        ratios: dict[tuple[int, int], list[Tensor]] = {}
        for data in DataLoader(dataset, batch_size=batch_size, shuffle=False):
            data = data.to(device)
            mean, spread = self.predict_with_spread(data)
            target, object_id = data["deformable"].y, data["deformable"].object_id
            for i, q in enumerate(quantities):
                cols = list(q.columns)
                error = (mean[:, cols].double() - target[:, cols].double()).norm(dim=1)
                sigma = spread[:, cols].double().norm(dim=1)
                ratio = torch.where(sigma > 0, error / (2 * sigma).clamp(min=1e-300),
                                    torch.where(error > 0, torch.inf, 0.0))
                for o in range(len(solids)):
                    ratios.setdefault((o, i), []).append(ratio[object_id == o].cpu())
        scale = torch.ones(len(solids), 1 + max(c for q in quantities for c in q.columns), dtype=torch.float64)
        self.scales = {}
        for (o, i), values in ratios.items():
            values = torch.cat(values)
            finite = values[torch.isfinite(values)]
            factor = float(torch.quantile(finite, coverage)) if len(finite) else 1.0
            factor = factor if factor > 0 else 1.0                  # members that agree on a field it lacks
            scale[o, list(quantities[i].columns)] = factor
            self.scales.setdefault(solids[o], {})[quantities[i].name] = factor
        self.spread_scale = scale.to(self.spread_scale.device)
        return {solid: dict(q) for solid, q in self.scales.items()}

    @torch.no_grad()
    def predict(self, data: HeteroData) -> Tensor:
        return self.predict_with_spread(data)[0]

    def __repr__(self) -> str:
        scales = ", ".join(f"{s} {q} x{v:.3g}" for s, qs in self.scales.items() for q, v in qs.items())
        return f"{self.__class__.__name__}({len(self.members)} members" + (f", spread {scales}" if scales else "") + ")"


def spearman(a: Tensor, b: Tensor) -> float:
    r"""Spearman's rank correlation of two vectors (ties broken by order); NaN for fewer than 3."""
    if len(a) < 3:
        return float("nan")
    ranks = [torch.argsort(torch.argsort(v)).double() for v in (a, b)]
    ra, rb = (r - r.mean() for r in ranks)
    denominator = float(ra.norm() * rb.norm())
    return float((ra * rb).sum()) / denominator if denominator > 0 else float("nan")


class Calibration:
    r"""Accumulates, per solid and quantity, whether each node's error lies within the
    predicted :math:`2\sigma` (for a vector quantity: the norm of the error against twice
    the norm of the per-component spread), and each scene's relative error
    :math:`\|p - t\| / \|t\|` beside the relative error its spread predicts,
    :math:`\|\sigma\| / \|p\|` (over the scene's nodes: what the ensemble can say of a
    design without its result, on the same scale as the error it is ranked against);
    :meth:`result` gives ``{solid: {quantity: {"within_2sigma", "rank_correlation"}}}``, leaving
    out a quantity whose targets were zero on every node of the solid (the PEEQ of an elastic
    insert: no error to judge, as :func:`~torch_unisoma.training.evaluate` leaves it out)."""

    def __init__(self, solids: Sequence[str], quantities) -> None:
        self.solids, self.quantities = list(solids), list(quantities)
        self.inside = torch.zeros(len(self.solids), len(self.quantities), dtype=torch.float64)
        self.count = torch.zeros_like(self.inside)
        self.present = torch.zeros_like(self.inside, dtype=torch.bool)
        self.errors: list[Tensor] = []        # per scene [S, O, Q]
        self.spreads: list[Tensor] = []

    @torch.no_grad()
    def update(self, pred: Tensor, spread: Tensor, target: Tensor, object_id: Tensor,
               batch: Optional[Tensor] = None) -> None:
        num_objects = len(self.solids)
        group, groups = group_index(object_id, batch, num_objects)
        error_rows, spread_rows = [], []
        for i, q in enumerate(self.quantities):
            cols = list(q.columns)
            error = (pred[:, cols].double() - target[:, cols].double()).norm(dim=1)          # [N]
            sigma = spread[:, cols].double().norm(dim=1)                                     # [N]
            true = target[:, cols].double().norm(dim=1)
            for o in range(num_objects):
                mine = object_id == o
                self.inside[o, i] += float((error[mine] <= 2 * sigma[mine]).sum())
                self.count[o, i] += float(mine.sum())
                self.present[o, i] |= bool((true[mine] > 0).any())
            sums = lambda v: torch.zeros(groups, dtype=torch.float64, device=v.device).index_add_(0, group, v)  # noqa: E731
            predicted = pred[:, cols].double().norm(dim=1)
            error_rows.append((sums(error.square()) / sums(true.square()).clamp(min=1e-300)).sqrt())
            spread_rows.append((sums(sigma.square()) / sums(predicted.square()).clamp(min=1e-300)).sqrt())
        shape = (groups // num_objects, num_objects, len(self.quantities))
        self.errors.append(torch.stack(error_rows, dim=1).view(shape).cpu())
        self.spreads.append(torch.stack(spread_rows, dim=1).view(shape).cpu())

    def result(self) -> dict:
        errors, spreads = torch.cat(self.errors), torch.cat(self.spreads)
        out = {}
        for o, solid in enumerate(self.solids):
            out[solid] = {q.name: {"within_2sigma": float(self.inside[o, i] / self.count[o, i]),
                                   "rank_correlation": spearman(spreads[:, o, i], errors[:, o, i])}
                          for i, q in enumerate(self.quantities) if self.present[o, i]}
        return out
