r"""A short end-to-end run: random two-solid scenes, a small Unisoma, a few training steps."""
from __future__ import annotations

import time
from typing import Callable, Optional

import torch
from torch_geometric.loader import DataLoader

from .data import SceneSchema, random_scene, validate_scene
from .models import Unisoma
from .transforms import ObjectKNNGraph

__all__ = ["smoke_run", "loss_fell"]

SMOKE_SCHEMA = SceneSchema(deformable=["plate"], rigid=["indenter"], loads=["indenter"],
                           contacts=[("plate", "indenter")])


def _relative_l2(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return (pred - target).norm() / target.norm().clamp_min(1e-12)


def _window_means(losses: list[float], window: int = 5) -> tuple[float, float]:
    n = min(window, len(losses))
    return sum(losses[:n]) / n, sum(losses[-n:]) / n


def loss_fell(losses: list[float]) -> bool:
    """Whether the mean of the last 5 losses is below the mean of the first 5."""
    first, last = _window_means(losses)
    return last < first


def smoke_run(steps: int = 60, num_scenes: int = 16, batch_size: int = 4, seed: int = 0,
              log: Optional[Callable[[str], None]] = print) -> list[float]:
    """Trains a small Unisoma on random plate-and-indenter scenes; returns the loss per step."""
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed)
    knn = ObjectKNNGraph(k=3)
    scenes = []
    for _ in range(num_scenes):
        n = int(torch.randint(150, 250, (1,), generator=g))
        data = knn(random_scene(SMOKE_SCHEMA, num_points=n, num_rigid_points=40, out_channels=3, generator=g))
        validate_scene(data, SMOKE_SCHEMA, require_edges=True)
        scenes.append(data)
    loader = DataLoader(scenes, batch_size=batch_size, shuffle=True, generator=g)
    model = Unisoma(SMOKE_SCHEMA, {"deformable": 3, "rigid": 3, "load": 6}, out_channels=3,
                    hidden_channels=64, num_slices=16, heads=4, num_layers=2, mlp_ratio=2)
    optimizer = torch.optim.AdamW(model.parameters(), lr=5e-4, weight_decay=1e-5)
    if log:
        params = sum(p.numel() for p in model.parameters())
        log(f"smoke run: {num_scenes} random scenes (plate + indenter), Unisoma with {params:,} parameters")
    losses, step, start = [], 0, time.perf_counter()
    while step < steps:
        for batch in loader:
            loss = _relative_l2(model(batch), batch["deformable"].y)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
            step += 1
            if log and (step % 10 == 0 or step == 1):
                log(f"step {step:4d}  relative L2 loss {losses[-1]:.4f}  ({time.perf_counter() - start:.1f} s)")
            if step >= steps:
                break
    if log:
        first, last = _window_means(losses)
        verdict = "fell" if loss_fell(losses) else "did NOT fall"
        log(f"loss {verdict}: {first:.4f} (first 5 steps) -> {last:.4f} (last 5 steps)")
    return losses
