r"""Handing freed host memory back to the operating system."""
from __future__ import annotations

import ctypes
import ctypes.util
import functools

__all__ = ["release_freed_memory"]


@functools.lru_cache(maxsize=1)
def _malloc_trim():
    name = ctypes.util.find_library("c")
    try:
        return getattr(ctypes.CDLL(name), "malloc_trim", None) if name else None
    except OSError:
        return None


# below this many rows of work the freed memory is small, and trimming would only make
# the next small call fault its pages in again
LARGE_ROWS = 1 << 20


def release_freed_memory(rows: int) -> None:
    r"""Returns memory that was freed but kept by the C allocator to the system, after
    work on ``rows`` rows (points, edges); nothing below :data:`LARGE_ROWS`.

    glibc's ``malloc`` keeps freed chunks below its (adaptive, up to 32 MB) mmap
    threshold in the process heap for reuse. After a burst of large temporaries, such
    as building the kNN edges of a million-point scene, that can leave a gigabyte
    counted in the process's resident memory that nothing uses; ``malloc_trim(0)``
    hands it back. A no-op where the C library has no ``malloc_trim``.
    """
    trim = _malloc_trim() if rows >= LARGE_ROWS else None
    if trim is not None:
        trim(0)
