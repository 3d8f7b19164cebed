r"""A model together with its normaliser: what is trained, saved and evaluated."""
from __future__ import annotations

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData

from .normalize import SceneNormalizer

__all__ = ["Predictor", "TrivialPredictor"]


class Predictor(nn.Module):
    r"""Wraps ``model`` (any of :mod:`torch_unisoma.models`) with a fitted
    :class:`SceneNormalizer`: ``forward`` maps a physical scene to normalised
    outputs (what the losses compare), :meth:`predict` to physical targets."""

    def __init__(self, model: nn.Module, normalizer: SceneNormalizer) -> None:
        super().__init__()
        self.model = model
        self.normalizer = normalizer

    def sync_scales(self) -> None:
        """Baselines that build edge features from positions take the split's mean edge length."""
        if hasattr(self.model, "length_scale") and bool(self.normalizer.fitted):
            self.model.length_scale.copy_(self.normalizer.mean_edge_length.clamp(min=1e-30))

    def forward(self, data: HeteroData) -> Tensor:
        return self.model(self.normalizer.inputs(data))

    @torch.no_grad()
    def predict(self, data: HeteroData) -> Tensor:
        out = self.forward(data).float()
        return self.normalizer.outputs(out, data["deformable"].object_id)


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
