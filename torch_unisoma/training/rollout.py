r"""Autoregressive rollout: start from frame 0, feed back the model's own
predictions, rebuild the mesh edges from them at every step."""
from __future__ import annotations

import copy
from typing import Optional, Sequence

import torch
from torch import Tensor
from torch_geometric.data import HeteroData

from ..transforms.knn import ObjectKNNGraph

__all__ = ["rollout", "rollout_rmse"]


@torch.no_grad()
def rollout(predictor, trajectory: Sequence[HeteroData], knn: Optional[ObjectKNNGraph] = ObjectKNNGraph(3),
            device: str = "cpu") -> tuple[Tensor, Optional[Tensor]]:
    r"""Predicted and true deformable positions ``[T, N, 3]`` for frames 1..T of a
    trajectory given as its transitions (frame t → t + 1, as
    :meth:`SceneDataset.trajectory` returns them); the truth is ``None`` for
    transitions without targets (a new design). The deformable input ``x``
    holds the positions in its first three columns (the scene contract's default)."""
    current = trajectory[0]["deformable"].pos.to(device)
    predicted, truth = [], []
    for step in trajectory:
        data = copy.copy(step).to(device)
        store = data["deformable"]
        if "y" in store:
            truth.append(store.pos + store.y[:, :3])
        store.x = torch.cat([current, store.x[:, 3:]], dim=1)
        store.pos = current
        if knn is not None:
            data = knn(data)
        current = current + predictor.predict(data)[:, :3]
        predicted.append(current)
    return torch.stack(predicted), torch.stack(truth) if truth else None


def rollout_rmse(predicted: Tensor, truth: Tensor) -> Tensor:
    """RMSE per frame [T] over points and coordinates."""
    return (predicted - truth).square().mean(dim=(1, 2)).sqrt()
