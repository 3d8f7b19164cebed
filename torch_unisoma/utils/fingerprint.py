r"""A fingerprint of the package's own source, so that a finished run can say which
code trained it and a later demo can tell a run of older code from one it may reuse."""
from __future__ import annotations

import functools
import hashlib
import os

__all__ = ["code_fingerprint"]

_PACKAGE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@functools.lru_cache(maxsize=None)
def code_fingerprint() -> str:
    r"""The first 16 hex digits of a SHA-256 over every ``.py`` file of the installed
    ``torch_unisoma`` (relative path and bytes, in sorted order): any edit of the
    package changes it, and a comment-only edit does too (reusing a run is the cheap
    case to lose, training a stale run's figures into a report the costly one)."""
    digest = hashlib.sha256()
    for root, dirs, files in os.walk(_PACKAGE):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")     # in place: os.walk descends in this order
        for name in sorted(files):
            if name.endswith(".py"):
                path = os.path.join(root, name)
                digest.update(os.path.relpath(path, _PACKAGE).replace(os.sep, "/").encode())
                with open(path, "rb") as f:
                    digest.update(f.read())
    return digest.hexdigest()[:16]
