r"""What every reader says of a file it cannot use: missing, empty, cut short (a
truncated copy, or one still being written), or refused by its reader, always as an
error naming the file, never the end of the process."""
from __future__ import annotations

import os
from typing import Optional

import numpy as np

__all__ = ["check_file", "cut_short", "unreadable"]


def check_file(path: str, what: str) -> None:
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{what}: file {path!r} does not exist")
    if os.path.getsize(path) == 0:
        raise ValueError(f"{what}: file {path!r} is empty")


def cut_short(path: str) -> Optional[str]:
    r"""How ``path`` shows that it ends before its data does, or ``None``: an XML file
    (VTK, XDMF) without its closing tag, a binary STL shorter than its triangle count
    says. A reader's own message for such a file rarely says so."""
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as f:
            head = f.read(84)
            f.seek(max(0, size - 256))
            tail = f.read().rstrip()
    except OSError:
        return None
    text = head.lstrip()
    if text.startswith(b"<"):
        for root in (b"VTKFile", b"Xdmf"):
            if root in head and not tail.endswith(b"</" + root + b">"):
                return f"it ends without the closing </{root.decode()}> tag"
        return None
    if path.lower().endswith(".stl") and not text.lower().startswith(b"solid") and len(head) == 84:
        triangles = int(np.frombuffer(head[80:84], dtype="<u4")[0])
        if size < 84 + 50 * triangles:
            return (f"its header counts {triangles} triangles, {84 + 50 * triangles} bytes, but it has {size}; "
                    "or it is corrupt")
    return None


def unreadable(what: str, path: str, reader: str, detail: str = "") -> ValueError:
    r"""The error for a file that ``reader`` could not read, saying so plainly when the
    file is cut short (a truncated copy, or one still being written)."""
    short = cut_short(path)
    if short:
        return ValueError(f"{what}: {path!r} is cut short ({short}): a truncated copy, or a file still "
                          "being written?")
    ended = any(word in detail.lower() for word in ("eof", "end of file", "unexpected end", "cannot reshape",
                                                     "buffer is smaller", "truncat"))
    return ValueError(f"{what}: {reader} cannot read {path!r}" + (f": {detail}" if detail else "")
                      + (" (the file may be cut short: fewer values than it announces)" if ended else ""))
