r"""How sure a prediction is: an ensemble of trained predictors (the seeds of one
experiment) predicts with its members' mean, and says how sure it is by their spread.

For members :math:`f_1, \dots, f_K` (the same data, other seeds),

.. math::
    \bar{f}(x) = \frac{1}{K} \sum_k f_k(x), \qquad
    \sigma(x) = \sqrt{\frac{1}{K - 1} \sum_k \big(f_k(x) - \bar{f}(x)\big)^2}

per node and column. Whether the spread can be trusted is measured on the test runs
(:class:`Calibration`): the share of nodal errors within the predicted :math:`2\sigma`
(for a well-calibrated Gaussian error, 0.95), and the rank correlation across runs
between the predicted spread and the actual error (does a larger spread mark a worse
prediction?).
"""
from __future__ import annotations

from typing import Optional, Sequence

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData

from .losses import group_index

__all__ = ["Ensemble", "Calibration", "spearman"]


class Ensemble(nn.Module):
    r"""Predicts with the mean of ``members`` (each a :class:`~torch_unisoma.training.Predictor`
    or anything with ``predict(data)``); :meth:`predict_with_spread` also gives their
    standard deviation."""

    def __init__(self, members: Sequence[nn.Module]) -> None:
        super().__init__()
        if len(members) < 2:
            raise ValueError(f"Ensemble: needs at least 2 members for a spread, got {len(members)}")
        self.members = nn.ModuleList(members)

    @property
    def normalizer(self):
        return self.members[0].normalizer

    @torch.no_grad()
    def predict_with_spread(self, data: HeteroData) -> tuple[Tensor, Tensor]:
        r"""``(mean [N, C], standard deviation [N, C])`` over the members."""
        outputs = torch.stack([m.predict(data).double() for m in self.members])     # [K, N, C]
        return outputs.mean(dim=0).float(), outputs.std(dim=0, correction=1).float()

    @torch.no_grad()
    def predict(self, data: HeteroData) -> Tensor:
        return self.predict_with_spread(data)[0]

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}({len(self.members)} members)"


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
    the norm of the per-component spread), and each scene's pooled relative error and mean
    spread; :meth:`result` gives ``{solid: {quantity: {"within_2sigma", "rank_correlation"}}}``."""

    def __init__(self, solids: Sequence[str], quantities) -> None:
        self.solids, self.quantities = list(solids), list(quantities)
        self.inside = torch.zeros(len(self.solids), len(self.quantities), dtype=torch.float64)
        self.count = torch.zeros_like(self.inside)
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
            sums = lambda v: torch.zeros(groups, dtype=torch.float64, device=v.device).index_add_(0, group, v)  # noqa: E731
            size = sums(torch.ones_like(error))
            error_rows.append((sums(error.square()) / sums(true.square()).clamp(min=1e-300)).sqrt())
            spread_rows.append(sums(sigma) / size.clamp(min=1))
        shape = (groups // num_objects, num_objects, len(self.quantities))
        self.errors.append(torch.stack(error_rows, dim=1).view(shape).cpu())
        self.spreads.append(torch.stack(spread_rows, dim=1).view(shape).cpu())

    def result(self) -> dict:
        errors, spreads = torch.cat(self.errors), torch.cat(self.spreads)
        out = {}
        for o, solid in enumerate(self.solids):
            out[solid] = {q.name: {"within_2sigma": float(self.inside[o, i] / self.count[o, i]),
                                   "rank_correlation": spearman(spreads[:, o, i], errors[:, o, i])}
                          for i, q in enumerate(self.quantities) if self.count[o, i] > 0}
        return out
