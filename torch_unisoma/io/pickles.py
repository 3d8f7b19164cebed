r"""Scenes written as the paper's published pickles (a ``'frames'`` layout), so that the
authors' own scripts read the same scenes as this package (``benchmarks/parity.py``)."""
from __future__ import annotations

import pickle
from typing import Optional, Sequence

import numpy as np

from ..utils.atomic import atomic_path

__all__ = ["write_frames_pickle"]


def write_frames_pickle(path: str, samples, deformable_keys: Sequence[str], rigid_keys: Sequence[str],
                        static: Sequence[str] = (), stress: Optional[tuple[str, float]] = None) -> str:
    r"""Writes ``samples`` (``{'deformable', 'rigid', 'extra'}`` lists of per-frame arrays
    ``[T, N, 3]``, one per solid) as a pickle of one dict per sample: each deformable's
    positions under its key in ``deformable_keys``, each rigid's under ``rigid_keys`` (the
    keys in ``static`` hold its first frame ``[M, 3]`` only), and with ``stress = (key,
    scale)`` the first extra quantity divided by ``scale`` (so that a reader multiplying
    by it gives the same numbers). Written through a temporary file."""
    raw = []
    for i, sample in enumerate(samples):
        item = {}
        for key, frames in zip(deformable_keys, sample["deformable"]):
            item[key] = np.asarray(frames, dtype=np.float32)
        for key, frames in zip(rigid_keys, sample["rigid"]):
            frames = np.asarray(frames, dtype=np.float32)
            item[key] = frames[:1].reshape(-1, 3) if key in static else frames
        if stress is not None:
            if not sample.get("extra"):
                raise ValueError(f"write_frames_pickle: sample {i} has no extra quantity for {stress[0]!r}")
            key, scale = stress
            item[key] = np.asarray(sample["extra"][0][..., 0], dtype=np.float64) / scale
        raw.append(item)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        pickle.dump(raw, f)
    return path
