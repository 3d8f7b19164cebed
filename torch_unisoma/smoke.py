r"""A short end-to-end run: random two-solid scenes, a small Unisoma, the package's own
:class:`~torch_unisoma.training.Trainer` for a few epochs."""
from __future__ import annotations

from typing import Callable, Optional

import torch

from .data import SceneSchema, random_scene
from .data.quantity import Quantity
from .training.setup import build_predictor
from .training import TrainConfig, Trainer
from .transforms import ObjectKNNGraph

__all__ = ["RandomScenes", "smoke_run", "loss_fell"]

SMOKE_SCHEMA = SceneSchema(deformable=["plate"], rigid=["indenter"], loads=["indenter"],
                           contacts=[("plate", "indenter")])


class RandomScenes(torch.utils.data.Dataset):
    r"""Random plate-and-indenter scenes held in memory, with mesh edges (targets are random
    numbers: for checking that a pipeline runs and learns, never for accuracy)."""

    schema = SMOKE_SCHEMA
    task = "longtime"
    quantities = (Quantity("displacement", (0, 1, 2)),)
    in_channels = {"deformable": 3, "rigid": 3, "load": 6}
    out_channels = 3

    def __init__(self, num_scenes: int = 16, seed: int = 0) -> None:
        g = torch.Generator().manual_seed(seed)
        knn = ObjectKNNGraph(k=3)
        self.scenes = [knn(random_scene(SMOKE_SCHEMA, num_points=int(torch.randint(150, 250, (1,), generator=g)),
                                        num_rigid_points=40, out_channels=3, generator=g))
                       for _ in range(num_scenes)]

    def __len__(self) -> int:
        return len(self.scenes)

    def __getitem__(self, i: int):
        return self.scenes[i]


def loss_fell(losses: list[float]) -> bool:
    """Whether the last epoch's mean loss is below the first's."""
    return losses[-1] < losses[0]


def smoke_run(steps: int = 60, num_scenes: int = 16, batch_size: int = 4, seed: int = 0,
              log: Optional[Callable[[str], None]] = print) -> list[float]:
    """Trains a small Unisoma on :class:`RandomScenes` for about ``steps`` steps (whole
    epochs); returns the mean training loss of every epoch."""
    scenes = RandomScenes(num_scenes, seed)
    predictor = build_predictor("unisoma", scenes, dict(hidden_channels=64, num_slices=16, heads=4, num_layers=2,
                                                        mlp_ratio=2), seed=seed)
    epochs = max(2, -(-steps * batch_size // num_scenes))
    config = TrainConfig(epochs=epochs, batch_size=batch_size, lr=2e-3, weight_decay=1e-5, seed=seed,
                         progress=False)
    if log:
        params = sum(p.numel() for p in predictor.model.parameters())
        log(f"smoke run: {num_scenes} random scenes (plate + indenter), Unisoma with {params:,} parameters, "
            f"{epochs} epochs of {-(-num_scenes // batch_size)} steps")
    losses = Trainer(predictor, scenes, config=config).train().history
    if log:
        for epoch, loss in enumerate(losses, 1):
            log(f"epoch {epoch:3d}  relative L2 loss {loss:.4f}")
        log(f"loss {'fell' if loss_fell(losses) else 'did NOT fall'}: {losses[0]:.4f} -> {losses[-1]:.4f}")
    return losses
