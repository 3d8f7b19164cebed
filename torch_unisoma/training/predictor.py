r"""A model together with its normaliser: what is trained, saved and evaluated."""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData

from .losses import spread_from_raw
from .normalize import SceneNormalizer

__all__ = ["Predictor", "TrivialPredictor"]


class Predictor(nn.Module):
    r"""Wraps ``model`` (any of :mod:`torch_unisoma.models`) with a fitted
    :class:`SceneNormalizer`: ``forward`` maps a physical scene to normalised
    outputs (what the losses compare), :meth:`predict` to physical targets.

    With ``spread_head``, the model is built twice as wide as the targets: its first
    :math:`C` output columns are the prediction, the next :math:`C` a standard deviation
    :math:`\sigma` per node and column that the trainer fits to the prediction's own
    error by a Gaussian likelihood (:func:`~torch_unisoma.training.spread_loss`;
    Lakshminarayanan et al., 2017, https://arxiv.org/abs/1612.01474). One checkpoint then
    says how sure it is (:meth:`predict_gaussian`).

    Args:
        model (torch.nn.Module): outputs ``[N_d, C]`` (``[N_d, 2C]`` with ``spread_head``).
        normalizer (SceneNormalizer): fitted, of ``C`` target columns.
        spread_head (bool): the model's second half of columns is the spread.
            (default: ``False``)
    """

    def __init__(self, model: nn.Module, normalizer: SceneNormalizer, spread_head: bool = False) -> None:
        super().__init__()
        width = getattr(model, "out_channels", None)
        want = normalizer.out_channels * (2 if spread_head else 1)
        if width is not None and width != want:
            raise ValueError(f"Predictor: the model gives {width} output columns, but {normalizer.out_channels} "
                             f"target columns{' with a spread head' if spread_head else ''} need {want}")
        self.model = model
        self.normalizer = normalizer
        self.spread_head = spread_head

    def sync_scales(self) -> None:
        """Baselines that build edge features from positions take the split's mean edge length."""
        if hasattr(self.model, "length_scale") and bool(self.normalizer.fitted):
            self.model.length_scale.copy_(self.normalizer.mean_edge_length.clamp(min=1e-30))

    def forward(self, data: HeteroData) -> Tensor:
        r"""Normalised outputs ``[N_d, C]``; with a spread head ``[N_d, 2C]``, the prediction
        then the spread's raw columns (:func:`~torch_unisoma.training.spread_from_raw`)."""
        return self.model(self.normalizer.inputs(data))

    def split(self, out: Tensor) -> tuple[Tensor, Optional[Tensor]]:
        r"""``forward``'s outputs as (the prediction ``[N_d, C]``, the spread's raw columns
        ``[N_d, C]`` or ``None`` without a head): the one place that knows their layout."""
        if not self.spread_head:
            return out, None
        prediction, raw = out.split(self.normalizer.out_channels, dim=1)      # [N_d, C] each
        return prediction, raw

    @torch.no_grad()
    def predict(self, data: HeteroData) -> Tensor:
        out, _ = self.split(self.forward(data).float())
        return self.normalizer.outputs(out, data["deformable"].object_id)

    @torch.no_grad()
    def predict_gaussian(self, data: HeteroData) -> tuple[Tensor, Tensor]:
        r"""``(prediction [N_d, C], standard deviation [N_d, C])`` in physical units, from
        the spread head; a ``ValueError`` for a predictor without one."""
        if not self.spread_head:
            raise ValueError("Predictor.predict_gaussian: this predictor has no spread head "
                             "(train it with train.spread_head = true)")
        mean, raw = self.split(self.forward(data).float())
        object_id = data["deformable"].object_id
        return self.normalizer.outputs(mean, object_id), self.normalizer.output_spread(spread_from_raw(raw), object_id)


class TrivialPredictor(nn.Module):
    r""""Doing nothing": no motion (zero displacement) and the training mean of
    every other quantity (stress, PEEQ) per solid — the row a model must beat."""

    def __init__(self, normalizer: SceneNormalizer) -> None:
        super().__init__()
        self.normalizer = normalizer

    @torch.no_grad()
    def predict(self, data: HeteroData) -> Tensor:
        object_id = data["deformable"].object_id
        out = self.normalizer.target_mean[object_id].clone()
        out[:, :3] = 0
        return out
