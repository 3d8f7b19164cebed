r"""Autoregressive rollout: start from frame 0, feed back the model's own
predictions, rebuild the mesh edges from them at every step."""
from __future__ import annotations

import copy
from typing import Iterator, Optional, Sequence

import torch
from torch import Tensor
from torch_geometric.data import HeteroData

from ..transforms.knn import ObjectKNNGraph

__all__ = ["rollout", "rollout_steps", "rollout_positions", "rollout_rmse"]


@torch.no_grad()
def rollout_steps(predictor, trajectory: Sequence[HeteroData], knn: Optional[ObjectKNNGraph] = ObjectKNNGraph(3),
                  device: str = "cpu") -> Iterator[tuple[Tensor, Tensor, Optional[Tensor]]]:
    r"""The rollout one step at a time: for each transition t → t + 1 of a trajectory
    (as :meth:`SceneDataset.trajectory` gives them), the predicted positions of frame
    t + 1 ``[N, 3]``, the model's whole output for it ``[N, C]`` (its displacement and
    the other quantities at t + 1, in physical units) and the true positions (``None``
    for a transition without targets, a new design). Each step starts from the
    previous step's prediction, with its mesh edges rebuilt. The deformable input
    ``x`` holds the positions in its first three columns (the scene contract's default)."""
    current = trajectory[0]["deformable"].pos.to(device)
    for step in trajectory:
        data = copy.copy(step).to(device)
        store = data["deformable"]
        true_next = store.pos + store.y[:, :3] if "y" in store else None
        store.x = torch.cat([current, store.x[:, 3:]], dim=1)
        store.pos = current
        if knn is not None:
            data = knn(data)
        output = predictor.predict(data)
        current = current + output[:, :3]
        yield current, output, true_next


def rollout(predictor, trajectory: Sequence[HeteroData], knn: Optional[ObjectKNNGraph] = ObjectKNNGraph(3),
            device: str = "cpu") -> tuple[Tensor, Optional[Tensor]]:
    r"""Predicted and true deformable positions ``[T, N, 3]`` for frames 1..T of a
    trajectory given as its transitions (see :func:`rollout_steps`); the truth is
    ``None`` for transitions without targets (a new design)."""
    return rollout_positions(list(rollout_steps(predictor, trajectory, knn, device)))


def rollout_positions(steps: Sequence[tuple[Tensor, Tensor, Optional[Tensor]]]) -> tuple[Tensor, Optional[Tensor]]:
    r"""The predicted and true positions ``[T, N, 3]`` of the steps :func:`rollout_steps` gave."""
    truth = [true_next for _, _, true_next in steps if true_next is not None]
    return torch.stack([current for current, _, _ in steps]), torch.stack(truth) if truth else None


def rollout_rmse(predicted: Tensor, truth: Tensor) -> Tensor:
    """RMSE per frame [T] over points and coordinates."""
    return (predicted - truth).square().mean(dim=(1, 2)).sqrt()
