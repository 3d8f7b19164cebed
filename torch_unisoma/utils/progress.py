r"""Progress bars for long work, shown only on a terminal."""
from __future__ import annotations

from typing import Iterable

__all__ = ["progress_bar"]


def progress_bar(items: Iterable, show: bool, desc: str, unit: str):
    r"""``items`` with a tqdm bar when ``show`` is true and stderr is a terminal
    (``disable=None``), so that logs and captured output stay clean."""
    from tqdm.auto import tqdm

    return tqdm(items, desc=desc, unit=unit, leave=False, disable=None if show else True)
