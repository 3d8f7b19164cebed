r"""Samples of random numbers in a published pickle's layout: for trying a pipeline, or
timing a loader, without the data (shared by tests and benchmarks)."""
from __future__ import annotations

from typing import Optional

import numpy as np

from torch_unisoma.datasets.paper import Layout


def synthetic_sample(layout: Layout, rng: np.random.Generator, points: Optional[dict] = None,
                     frames: Optional[int] = None) -> dict:
    r"""A sample of random numbers in this layout (``points``: solid name → point
    count, default 12 per deformable and 4 per rigid; ``frames`` per trajectory,
    default the paper's or 6): for trying a pipeline, or timing a loader, without
    the data. Values mean nothing."""
    frames = frames or layout.frames or 6
    sample = {}
    for solid, key in layout.keys.items():
        deformable = solid in layout.schema.deformable
        n = (points or {}).get(solid, 12 if deformable else 4)
        if layout.kind == "stamping":
            if deformable:
                for stage in ("init", "final"):
                    sample[f"{stage}_{key}_pos"] = rng.normal(size=(n, 3))
                for q in ("stress", "peeq"):
                    sample[f"final_{key}_{q}"] = rng.uniform(size=n)
            else:
                sample[key] = rng.normal(size=(n, 3 if solid in layout.static else 6))
        elif solid in layout.static:
            sample[key] = rng.normal(size=(1, 3))
        else:
            sample[key] = rng.normal(size=(frames, n, 3))
    if layout.stress is not None:
        n = (points or {}).get(layout.schema.deformable[0], 12)
        sample[layout.stress[0]] = rng.uniform(0, 1e4, size=(frames, n))
    return sample


