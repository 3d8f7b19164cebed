r"""Fewer threads when other work takes the cores, so that training loses only its share.

PyTorch's CPU kernels split their work over ``torch.get_num_threads()`` OpenMP threads
and wait for the slowest at every kernel's end. When another process holds a core,
one thread of ours waits for it at every kernel, and the whole step slows to that
thread's pace: on the project's 2-core box a run beside two busy processes took 20×
fewer steps rather than the 3× its CPU share would allow (``benchmarks/RESULTS.md``).
:class:`ThreadGovernor` measures, every ``interval`` seconds of wall-clock, how many
cores the other processes used (from ``/proc/stat``, less this process's own CPU
time) and sets the thread count to the cores they leave, between 1 and the count the
run started with; it says what it did in :attr:`changes`.
"""
from __future__ import annotations

import math
import os
import time
from typing import Callable, Optional

import torch

from .clock import machine_busy_seconds

__all__ = ["ThreadGovernor", "threads_for", "describe_change", "mean_threads"]


def threads_for(cpus: int, others_cores: float, most: int) -> int:
    r"""The threads that fit beside other work using ``others_cores`` of ``cpus``
    cores: the cores it leaves, rounded to the nearer count, between 1 and ``most``."""
    free = cpus - max(others_cores, 0.0)
    return int(min(max(math.floor(free + 0.5), 1), most))


def _own_seconds() -> float:
    times = os.times()
    return times.user + times.system


class ThreadGovernor:
    r"""Adapts ``torch.set_num_threads`` to the cores other processes leave free.

    Args:
        most (int, optional): the most threads to use. (default: the current
            ``torch.get_num_threads()``)
        cpus (int, optional): the machine's cores. (default: ``os.cpu_count()``)
        interval (float): seconds of wall-clock between two looks. (default: ``5``)
        log (callable, optional): told each change in words. (default: ``None``)

    Call :meth:`step` after every training step; it reads the clock and, once an
    interval has passed, ``/proc/stat``. Where ``/proc/stat`` cannot be read (not
    Linux), it never changes anything.
    """

    def __init__(self, most: Optional[int] = None, cpus: Optional[int] = None, interval: float = 5.0,
                 log: Optional[Callable[[str], None]] = None) -> None:
        self.most = int(most or torch.get_num_threads())
        self.cpus = int(cpus or os.cpu_count() or 1)
        self.interval = float(interval)
        self.log = log
        self.threads = torch.get_num_threads()
        self.changes: list[dict] = []
        # the three clocks it reads: wall-clock, this process's CPU seconds, the machine's busy seconds
        self._now, self._own, self._busy = time.perf_counter, _own_seconds, machine_busy_seconds
        self._mark()

    def _mark(self) -> None:
        self._wall0, self._own0, self._busy0 = self._now(), self._own(), self._busy()

    def others_cores(self) -> Optional[float]:
        r"""The cores other processes used on average since the last look, or ``None``
        where the machine's busy time cannot be read."""
        busy = self._busy()
        if busy is None or self._busy0 is None:
            return None
        wall = max(self._now() - self._wall0, 1e-9)
        return max(0.0, (busy - self._busy0) - (self._own() - self._own0)) / wall

    def step(self, wall_seconds: float, step: int) -> Optional[dict]:
        r"""Looks again once ``interval`` seconds have passed; returns the change made, if any."""
        if self._now() - self._wall0 < self.interval:
            return None
        others = self.others_cores()
        self._mark()
        if others is None:
            return None
        wanted = threads_for(self.cpus, others, self.most)
        if wanted == self.threads:
            return None
        change = {"wall_seconds": round(wall_seconds, 1), "step": step, "threads": wanted,
                  "before": self.threads, "others_cores": round(others, 2)}
        torch.set_num_threads(wanted)
        self.threads = wanted
        self.changes.append(change)
        if self.log is not None:
            self.log(describe_change(change, self.cpus))
        return change


def describe_change(change: dict, cpus: int) -> str:
    r"""A change in words, as the log and the report give it."""
    return (f"threads {change['before']} → {change['threads']} at {change['wall_seconds']:.0f} s "
            f"(step {change['step']}): other processes used {change['others_cores']:.1f} of {cpus} cores")


def mean_threads(first: int, changes: list[dict], wall_seconds: float) -> float:
    r"""The run's thread count averaged over its wall-clock: ``first`` until the first
    change, then each change's count until the next (the CPU time the run asked for)."""
    if not changes or wall_seconds <= 0:
        return float(first)
    total, count, since = 0.0, first, 0.0
    for change in changes:
        at = min(max(float(change["wall_seconds"]), since), wall_seconds)
        total += count * (at - since)
        count, since = change["threads"], at
    return (total + count * (wall_seconds - since)) / wall_seconds
