r"""How a published pickle of the paper stores its scenes (:class:`Layout`), and one
sample of it read into this package's sample form, every key and shape checked so
that an error names the file, the sample and the key.

:mod:`~torch_unisoma.datasets.paper` names the seven layouts and reads whole files.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch

from ..data.quantity import Quantity
from ..data.schema import SceneSchema
from ..io.pickles import write_frames_pickle

__all__ = ["Layout", "DISPLACEMENT", "read_frames_sample", "read_stamping_sample"]

DISPLACEMENT = Quantity("displacement", (0, 1, 2))


@dataclass(frozen=True)
class Layout:
    r"""How one published pickle stores its scenes.

    ``kind='frames'``: each solid has a key holding its positions per frame;
    loads are ``[p_t, p_target − p_t]`` of the moving solid. ``static`` rigids
    hold one ``(M, 3)`` array and a zero-motion load. ``kind='stamping'``:
    deformables have ``init_{s}_pos``/``final_{s}_pos``/``final_{s}_stress``/
    ``final_{s}_peeq``; a die ``(M, 6)`` is ``[p, c]`` (rigid ``p``, load
    ``[p, p + c]``), a die ``(M, 3)`` is static with no load.
    """

    name: str
    schema: SceneSchema
    keys: dict                        # solid name -> pickle key
    kind: str = "frames"
    tasks: tuple[str, ...] = ("longtime",)
    target: str = "last"              # 'last' | 'max_load' (long-time target frame)
    frames: Optional[int] = None      # frames the paper uses per trajectory
    static: tuple[str, ...] = ()      # rigids stored once, not per frame
    stress: Optional[tuple[str, float]] = None   # (key, scale) of a per-frame stress
    quantities: tuple[Quantity, ...] = (DISPLACEMENT,)

    def write(self, samples, path: str) -> str:
        r"""Writes samples of this package (``{'deformable', 'rigid', 'extra'}`` lists of
        per-frame tensors, as :class:`~torch_unisoma.datasets.SimulatedScenes` holds
        them) as a published pickle of this ``'frames'`` layout, the inverse of
        :func:`read_frames_sample`: see :func:`torch_unisoma.io.write_frames_pickle`."""
        if self.kind != "frames":
            raise ValueError(f"write_frames_pickle: layout {self.name!r} is {self.kind!r}, not 'frames'")
        return write_frames_pickle(path, samples, [self.keys[s] for s in self.schema.deformable],
                                   [self.keys[s] for s in self.schema.rigid],
                                   static=[self.keys[s] for s in self.static], stress=self.stress)


def _where(path: str, i: int, key: str) -> str:
    return f"{path}: sample {i}, key {key!r}"


def _get(sample, path: str, i: int, key: str):
    if not isinstance(sample, dict):
        raise ValueError(f"{path}: sample {i} is a {type(sample).__name__}, expected a dict of arrays")
    if key not in sample:
        raise ValueError(f"{_where(path, i, key)} is missing (the sample has {sorted(sample)})")
    return sample[key]


def _points(value, path: str, i: int, key: str, width: int = 3) -> np.ndarray:
    array = np.asarray(value, dtype=np.float32)
    if array.ndim != 2 or array.shape[1] != width:
        raise ValueError(f"{_where(path, i, key)}: expected shape (N, {width}), got {array.shape}")
    return array


def _frames(value, path: str, i: int, key: str) -> np.ndarray:
    try:
        frames = [_points(frame, path, i, f"{key}[{t}]") for t, frame in enumerate(value)]
    except TypeError as error:
        raise ValueError(f"{_where(path, i, key)}: expected a sequence of (N, 3) frames ({error})") from None
    if not frames:
        raise ValueError(f"{_where(path, i, key)}: has no frames")
    sizes = {f.shape[0] for f in frames}
    if len(sizes) > 1:
        raise ValueError(f"{_where(path, i, key)}: point count changes between frames ({sorted(sizes)})")
    return np.stack(frames)


def _per_point(value, n: int, path: str, i: int, key: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float32)
    if array.ndim == 2 and array.shape[1] == 1:
        array = array[:, 0]
    if array.shape != (n,):
        raise ValueError(f"{_where(path, i, key)}: expected shape ({n},) or ({n}, 1), got {array.shape}")
    return array


def _max_load_frame(rigid: np.ndarray) -> int:
    """The frame where the rigid's points are furthest (mean distance) from frame 0; first on ties."""
    distance = np.sqrt(((rigid - rigid[:1]) ** 2).sum(-1)).mean(-1)
    return int(np.argmax(distance))


def read_frames_sample(layout: Layout, sample, path: str, i: int, task: str, frames: Optional[int]) -> dict:
    schema = layout.schema
    deformable = {s: _frames(_get(sample, path, i, layout.keys[s]), path, i, layout.keys[s])
                  for s in schema.deformable}
    rigid = {}
    for s in schema.rigid:
        key = layout.keys[s]
        if s in layout.static:
            rigid[s] = _points(np.asarray(_get(sample, path, i, key)).reshape(-1, 3), path, i, key)
        else:
            rigid[s] = _frames(_get(sample, path, i, key), path, i, key)
    lengths = {s: f.shape[0] for s, f in deformable.items()}
    lengths.update({s: f.shape[0] for s, f in rigid.items() if s not in layout.static})
    length = min(lengths.values())
    if len(set(lengths.values())) > 1:
        raise ValueError(f"{path}: sample {i}: solids have different frame counts {lengths}")
    stress = None
    if layout.stress is not None:
        key, scale = layout.stress
        values = _get(sample, path, i, key)
        n = deformable[schema.deformable[0]].shape[1]
        stress = np.stack([_per_point(v, n, path, i, f"{key}[{t}]") for t, v in enumerate(values)]) * scale
        if stress.shape[0] != length:
            raise ValueError(f"{_where(path, i, key)}: {stress.shape[0]} frames, positions have {length}")
    if task == "rollout":
        wanted = frames or layout.frames or length
        if length < wanted:
            raise ValueError(f"{path}: sample {i}: trajectory has {length} frames, fewer than the {wanted} asked")
        keep = np.arange(wanted)
    else:
        moving = [s for s in schema.loads if s not in layout.static]
        target = _max_load_frame(rigid[moving[0]]) if layout.target == "max_load" else length - 1
        keep = np.array([0, target])
    tensor = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))  # noqa: E731
    rigid_frames = {s: (np.broadcast_to(r, (len(keep),) + r.shape) if s in layout.static else r[keep])
                    for s, r in rigid.items()}
    out = {
        "deformable": [tensor(deformable[s][keep]) for s in schema.deformable],
        "rigid": [tensor(rigid_frames[s]) for s in schema.rigid],
        "loads": [tensor(rigid_frames[s]) for s in schema.loads],
        "extra": None,
    }
    if stress is not None:
        out["extra"] = [tensor(stress[keep][:, :, None])]
    return out


def read_stamping_sample(layout: Layout, sample, path: str, i: int) -> dict:
    schema = layout.schema
    deformable, extra = [], []
    for s in schema.deformable:
        key = layout.keys[s]
        init = _points(_get(sample, path, i, f"init_{key}_pos"), path, i, f"init_{key}_pos")
        final = _points(_get(sample, path, i, f"final_{key}_pos"), path, i, f"final_{key}_pos")
        if final.shape != init.shape:
            raise ValueError(f"{_where(path, i, f'final_{key}_pos')}: shape {final.shape}, init has {init.shape}")
        n = init.shape[0]
        quantities = [_per_point(_get(sample, path, i, f"final_{key}_{q}"), n, path, i, f"final_{key}_{q}")
                      for q in ("stress", "peeq")]
        deformable.append(np.stack([init, final]))
        final_extra = np.stack(quantities, axis=1)
        extra.append(np.stack([np.zeros_like(final_extra), final_extra]))
    rigid, loads, motion = {}, {}, {}
    for s in schema.rigid:
        key = layout.keys[s]
        die = np.asarray(_get(sample, path, i, key), dtype=np.float32)
        width = 3 if s in layout.static else 6
        die = _points(die, path, i, key, width)
        p = die[:, :3]
        rigid[s] = np.stack([p, p])
        if s in schema.loads:
            loads[s] = np.stack([p, p])
            motion[s] = np.stack([p + die[:, 3:], p + die[:, 3:]])
    tensor = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))  # noqa: E731
    return {
        "deformable": [tensor(d) for d in deformable],
        "rigid": [tensor(rigid[s]) for s in schema.rigid],
        "loads": [tensor(loads[s]) for s in schema.loads],
        "load_motion": [tensor(motion[s]) for s in schema.loads],
        "extra": [tensor(e) for e in extra],
    }
