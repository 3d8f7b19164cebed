r"""Losses and metrics per solid and per quantity, for scenes and batches of scenes."""
from __future__ import annotations

from typing import Optional, Sequence

import torch
from torch import Tensor

from ..ops import scatter_sum

__all__ = ["group_index", "relative_l2_per_group", "relative_l2_loss", "present_quantities", "mse_loss",
           "spread_from_raw", "spread_loss", "scene_metrics", "absolute_targets"]


def group_index(object_id: Tensor, batch: Optional[Tensor], num_objects: int) -> tuple[Tensor, int]:
    """One group per (scene, solid): index [N] and the number of groups."""
    if batch is None:
        return object_id, num_objects
    num_scenes = int(batch.max()) + 1 if batch.numel() else 1
    return batch * num_objects + object_id, num_scenes * num_objects


def relative_l2_per_group(pred: Tensor, target: Tensor, group: Tensor, num_groups: int, quantities,
                          eps: float = 1e-12, floor: float = 0.0) -> Tensor:
    r""":math:`\|p - t\|_2 / \max(\|t\|_2, \text{floor}\sqrt{n})` per group and quantity [G, Q]
    (summed over the quantity's columns and the group's :math:`n` points);
    computed in float32 or wider. ``floor`` keeps a group whose targets are all
    ~0 (a one-point solid after normalisation) from dividing by ~0."""
    # bf16/fp16 outputs (autocast) are compared in float32, never the target cast down to them
    dtype = torch.promote_types(torch.promote_types(pred.dtype, target.dtype), torch.float32)
    pred, target = pred.to(dtype), target.to(dtype)
    columns = []
    for q in quantities:
        cols = list(q.columns)
        diff = (pred[:, cols] - target[:, cols]).square().sum(dim=1)
        norm = target[:, cols].square().sum(dim=1)
        num = scatter_sum(diff, group, num_groups)
        den = scatter_sum(norm, group, num_groups).sqrt()
        if floor > 0:
            count = scatter_sum(torch.ones_like(norm), group, num_groups)
            den = torch.maximum(den, floor * count.sqrt())
        columns.append(num.sqrt() / (den + eps))
    return torch.stack(columns, dim=1)


LOSS_FLOOR = 1e-3


def relative_l2_loss(pred: Tensor, target: Tensor, object_id: Tensor, batch: Optional[Tensor], num_objects: int,
                     quantities, floor: float = LOSS_FLOOR, physical: Optional[Tensor] = None) -> Tensor:
    r"""The paper's long-time loss: relative L2 per quantity per solid, averaged over
    the scenes of the batch and summed over solids and quantities with equal weights.

    On normalised targets (unit variance per channel over the split) the
    denominator is floored at ``floor`` × √points: it changes nothing unless a
    solid's targets all sit at their mean, where the plain ratio would divide by
    ~0 and send gradients to ~1e12 (the stability suite's one-point solid).

    ``physical`` [N, Q_cols], the targets before normalisation, leaves out every
    (scene, solid, quantity) whose targets are all zero there: a quantity the solid
    does not have (the PEEQ of an elastic insert) or has not yet (the PEEQ of an
    increment before yield) has no relative error, and its term would otherwise be the
    model's output over the floor, hundreds of times the others, which a clipped
    gradient then spends itself on. Evaluation leaves the same quantities out."""
    group, num_groups = group_index(object_id, batch, num_objects)
    per_group = relative_l2_per_group(pred, target, group, num_groups, quantities, floor=floor)   # [B * O, Q]
    if physical is not None:
        per_group = per_group * present_quantities(physical, group, num_groups, quantities).to(per_group.dtype)
    num_scenes = num_groups // num_objects
    return per_group.view(num_scenes, num_objects, -1).mean(dim=0).sum()


def present_quantities(values: Tensor, group: Tensor, num_groups: int, quantities) -> Tensor:
    r"""Whether each group has a nonzero target of each quantity: [G, Q] booleans."""
    columns = [scatter_sum(values[:, list(q.columns)].abs().sum(dim=1), group, num_groups) > 0 for q in quantities]
    return torch.stack(columns, dim=1)


def mse_loss(pred: Tensor, target: Tensor) -> Tensor:
    return (pred.float() - target.float()).square().mean()


SPREAD_FLOOR = 1e-4     # the smallest spread a head can say, in the split's standard deviations


def spread_from_raw(raw: Tensor) -> Tensor:
    r"""A spread head's standard deviation :math:`\sigma = \operatorname{softplus}(r) + 10^{-4}`
    from its raw outputs :math:`r` (normalised units): positive, smooth, and floored so that
    its likelihood cannot run to :math:`-\infty` on a node it predicts exactly."""
    return torch.nn.functional.softplus(raw.float()) + SPREAD_FLOOR


def spread_loss(pred: Tensor, raw: Tensor, target: Tensor, object_id: Tensor, batch: Optional[Tensor],
                num_objects: int, quantities, physical: Optional[Tensor] = None) -> Tensor:
    r"""The Gaussian negative log-likelihood of the prediction's own error under the spread head's
    :math:`\sigma` (:func:`spread_from_raw`), per node and column, averaged:

    .. math::
        \mathcal{L}_\sigma = \frac{1}{N C} \sum_{n, c} \Big( \log \sigma_{nc}
        + \frac{(p_{nc} - t_{nc})^2}{2 \sigma_{nc}^2} \Big)

    minimised where :math:`\sigma` is the error's size. The prediction :math:`p` is detached:
    the spread learns how far the prediction is off and never pulls the prediction towards
    a smaller error where it claims a larger spread. ``physical`` leaves out the nodes of a
    (scene, solid, quantity) whose targets are all zero, as :func:`relative_l2_loss` does."""
    sigma = spread_from_raw(raw)
    error = pred.detach().float() - target.float()
    nll = sigma.log() + 0.5 * (error / sigma).square()                               # [N, C]
    if physical is None:
        return nll.mean()
    group, num_groups = group_index(object_id, batch, num_objects)
    present = present_quantities(physical, group, num_groups, quantities)[group]       # [N, Q]
    weight = torch.zeros_like(nll)
    for i, q in enumerate(quantities):
        weight[:, list(q.columns)] = present[:, i:i + 1].to(weight.dtype)
    return (nll * weight).sum() / weight.sum().clamp(min=1)


def absolute_targets(values: Tensor, pos: Tensor) -> Tensor:
    """Displacements (columns 0-2) turned into absolute positions; other columns kept."""
    return torch.cat([values[:, :3] + pos, values[:, 3:]], dim=1)


def scene_metrics(pred: Tensor, target: Tensor, pos: Tensor, object_id: Tensor, batch: Optional[Tensor],
                  solids: Sequence[str], quantities) -> Tensor:
    r"""Relative L2 per scene, solid and quantity [B, O, Q] in physical units, with
    geometry measured on absolute positions (input position + displacement), as
    the paper reports it."""
    group, num_groups = group_index(object_id, batch, len(solids))
    per_group = relative_l2_per_group(absolute_targets(pred, pos), absolute_targets(target, pos), group,
                                      num_groups, quantities)
    return per_group.view(num_groups // len(solids), len(solids), -1)
