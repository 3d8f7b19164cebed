r"""Ctrl-C and SIGTERM, handled where a cut would lose work: held back for the few lines
that must not be cut (a file written and then recorded as written: a processed run and
the index that lists it), or turned into a request that a loop reads between its steps."""
from __future__ import annotations

import contextlib
import signal
import threading
from typing import Callable, Iterator, Optional

__all__ = ["interrupts_deferred", "StopAfterStep"]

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


class StopAfterStep:
    r"""Within a ``with`` block, Ctrl-C (SIGINT) and SIGTERM ask the loop that reads
    :attr:`requested` between its steps to stop after the one under way; asked twice,
    ``KeyboardInterrupt`` at once. ``announce`` is told the signal's name when the first
    comes. The handlers that were installed are put back when the block ends. Outside the
    main thread, where Python delivers no signal, nothing is installed.

    Attributes:
        name (str or None): the signal that asked (``"SIGINT"``, ``"SIGTERM"``), or ``None``.
        signum (int): its number; ``SIGTERM`` until one came (what a stop asked for by
            another DDP rank reports).
    """

    def __init__(self, announce: Callable[[str], None] = lambda name: None) -> None:
        self.announce = announce
        self.name: Optional[str] = None
        self.signum = int(signal.SIGTERM)
        self._previous: dict = {}

    @property
    def requested(self) -> bool:
        return self.name is not None

    def __enter__(self) -> "StopAfterStep":
        self.name, self.signum = None, int(signal.SIGTERM)
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._ask) for s in _HELD}
        return self

    def __exit__(self, *exc) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous = {}

    def _ask(self, signum, frame) -> None:
        if self.name is not None:                 # asked twice: stop now
            raise KeyboardInterrupt
        self.name, self.signum = signal.Signals(signum).name, int(signum)
        self.announce(self.name)
