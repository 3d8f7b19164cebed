r"""Files written whole or not at all: a crash or Ctrl-C mid-write never leaves half a
checkpoint, processed sample or VTU behind under the real name."""
from __future__ import annotations

import contextlib
import os
from typing import Iterator

__all__ = ["atomic_path"]


@contextlib.contextmanager
def atomic_path(path: str, suffix: str = "") -> Iterator[str]:
    r"""Yields a temporary path beside ``path`` to write to; renames it onto ``path``
    when the block ends without an error, and removes it otherwise. ``suffix`` keeps
    an extension that a writer reads the format from (``'.vtu'`` for meshio)."""
    tmp = f"{path}.tmp{os.getpid()}{suffix}"
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
