r"""Ctrl-C held back for the few lines that must not be cut: a file written and then
recorded as written (a processed run and the index that lists it)."""
from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator

__all__ = ["interrupts_deferred"]

_HELD = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def interrupts_deferred() -> Iterator[None]:
    r"""Within the block, Ctrl-C (SIGINT) and SIGTERM are held; when it ends, the first one
    that came is handled as it would have been (``KeyboardInterrupt``, or the handler that
    was installed). Outside the main thread, where Python delivers no signal, a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    came: list[int] = []
    previous = {s: signal.signal(s, lambda signum, frame: came.append(signum)) for s in _HELD}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if came:
            handler = previous[came[0]]
            if callable(handler):
                handler(came[0], None)
            elif handler == signal.SIG_DFL:
                signal.raise_signal(came[0])
