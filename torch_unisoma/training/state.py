r"""What a training run has done so far: its counters, clocks, curve and best, which
``last.pt`` keeps so that a resumed run continues from the very step."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

__all__ = ["TrainState"]


@dataclass
class TrainState:
    r"""The counters, clocks and curve of a training run (kept in ``last.pt``)."""

    epoch: int = 0                 # epochs finished
    step: int = 0
    batch: int = 0                 # batches done of the unfinished epoch (a checkpoint taken within it)
    epoch_losses: list = field(default_factory=list)   # their losses
    seconds: float = 0.0           # compute: time inside training steps
    wall_seconds: float = 0.0      # wall-clock of the training loop (what train.budget counts)
    cpu_seconds: float = 0.0       # this process's CPU time over the loop
    others_seconds: float = 0.0    # CPU time other processes used meanwhile (Linux)
    threads: int = 0
    cpus: int = 0
    load_start: Optional[float] = None
    load_end: Optional[float] = None
    gpu_utilisation: list = field(default_factory=list)   # percent, sampled at epoch ends (CUDA with NVML)
    thread_changes: list = field(default_factory=list)    # train.threads = 'auto': what the governor did
    best: float = math.inf         # the lowest smoothed validation error
    smoothed: Optional[float] = None
    best_epoch: int = 0            # the epoch best.pt was taken in (1-based; within it, with eval_interval)
    best_step: Optional[int] = None    # the step best.pt was taken at (None: checkpoints of before)
    curve: list = field(default_factory=list)       # per evaluation: {step, seconds, wall_seconds, error, metrics}
    history: list = field(default_factory=list)     # per epoch: mean train loss
