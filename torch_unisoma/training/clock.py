r"""The clocks of a training run, and whether the run got the machine it asked for.

A run's time is told two ways: *wall-clock*, what the user waits (data loading,
kNN building, collation, evaluation and checkpoints included), and *compute*,
the time inside training steps. Beside them the clock keeps the process's CPU
time and, on Linux, the CPU time every other process on the machine used
meanwhile (from ``/proc/stat``), so that a report can say when a run was
starved by other work instead of ranking it on a slowed clock.
"""
from __future__ import annotations

import os
import time
from typing import Optional

import torch

__all__ = ["RunClock", "machine_busy_seconds", "gpu_utilisation", "starvation"]

# A run counts as starved when other processes used this share of the machine's CPU
# time while it ran, or when it got less than this share of the CPU time its threads
# asked for.
OTHERS_SHARE_LIMIT = 0.25
OWN_SHARE_LIMIT = 0.35


def machine_busy_seconds() -> Optional[float]:
    r"""CPU seconds all processes have spent busy since boot (Linux), or ``None``."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()[1:]
    except OSError:
        return None
    user, nice, system, idle, iowait, irq, softirq, steal = (int(v) for v in (fields + ["0"] * 8)[:8])
    return (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK")


def _process_seconds() -> float:
    times = os.times()
    return times.user + times.system


def gpu_utilisation(device: str) -> Optional[float]:
    r"""The GPU's utilisation in percent over the driver's last sample period, where
    the device is a CUDA GPU and NVML answers (``pynvml``); otherwise ``None``."""
    if not device.startswith("cuda") or not torch.cuda.is_available():
        return None
    try:
        return float(torch.cuda.utilization(torch.device(device)))
    except Exception:  # no NVML bindings, or a device NVML does not report
        return None


class RunClock:
    r"""Accumulates wall-clock, process CPU and other processes' CPU seconds from
    the moment it is made, on top of what an earlier part of the run (before a
    resume) recorded in ``state``; on a GPU also samples its utilisation at every
    :meth:`update`."""

    def __init__(self, state, device: str = "cpu") -> None:
        self.state = state
        self.device = device
        self._base = (state.wall_seconds, state.cpu_seconds, state.others_seconds)
        self._wall0 = time.perf_counter()
        self._cpu0 = _process_seconds()
        self._busy0 = machine_busy_seconds()
        if not state.threads:
            state.threads = torch.get_num_threads()
            state.cpus = os.cpu_count() or 1
        if state.load_start is None and hasattr(os, "getloadavg"):
            state.load_start = os.getloadavg()[0]

    def wall(self) -> float:
        return self._base[0] + time.perf_counter() - self._wall0

    def update(self) -> None:
        r"""Writes the clocks into the state (call at epoch ends and when stopping)."""
        s = self.state
        cpu = _process_seconds() - self._cpu0
        s.wall_seconds = self.wall()
        s.cpu_seconds = self._base[1] + cpu
        busy = machine_busy_seconds()
        if busy is not None and self._busy0 is not None:
            s.others_seconds = self._base[2] + max(0.0, busy - self._busy0 - cpu)
        if hasattr(os, "getloadavg"):
            s.load_end = os.getloadavg()[0]
        gpu = gpu_utilisation(self.device)
        if gpu is not None:
            s.gpu_utilisation.append(gpu)


def starvation(wall_seconds: float, cpu_seconds: float, others_seconds: float, threads: int,
               cpus: int, device: str = "cpu") -> dict:
    r"""The run's share of the CPU it asked for, the share other processes took,
    and whether that makes its timings not comparable (``starved``, with the
    reason in words). The run's own share counts only on CPU, where its threads
    do the work; on a GPU its CPU threads mostly wait."""
    wall = max(wall_seconds, 1e-9)
    own = cpu_seconds / (wall * max(min(threads, cpus), 1))
    others = others_seconds / (wall * max(cpus, 1))
    reasons = []
    if others >= OTHERS_SHARE_LIMIT:
        reasons.append(f"other processes used {others:.0%} of the machine's CPU time while it ran")
    if device == "cpu" and own < OWN_SHARE_LIMIT:
        reasons.append(f"it got {own:.0%} of the CPU time its {threads:.3g} threads asked for")
    return {"cpu_share": own, "others_share": others, "starved": bool(reasons), "starved_reason": "; ".join(reasons)}
