r"""One training per run folder: a second ``train`` into a folder that a running one
writes to would interleave their checkpoints and results (and, on a CPU, slow both
down many times over as their threads fight for the cores)."""
from __future__ import annotations

import contextlib
import os
from typing import Iterator

__all__ = ["RunFolderInUse", "run_lock"]

LOCK_NAME = ".train.lock"


class RunFolderInUse(ValueError):
    """Another process holds the run folder."""


@contextlib.contextmanager
def run_lock(folder: str) -> Iterator[None]:
    r"""Holds ``folder`` for this process until the block ends; raises
    :class:`RunFolderInUse` naming the holder if another process has it. The lock
    is the operating system's (``flock``), so a process that dies, however it dies,
    releases it; where ``fcntl`` does not exist (Windows) nothing is locked."""
    try:
        import fcntl
    except ImportError:
        yield
        return
    path = os.path.join(folder, LOCK_NAME)
    with open(path, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            raise RunFolderInUse(f"{folder} is in use: {holder} is training into it; wait for it to "
                                 f"finish, or give this run another out") from None
        f.seek(0)
        f.truncate()
        f.write(f"process {os.getpid()}")
        f.flush()
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
