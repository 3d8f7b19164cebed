r"""A named group of target columns: part of the scene contract (what a dataset's
targets are, what the writers name their fields)."""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Quantity"]


@dataclass(frozen=True)
class Quantity:
    """A named group of target columns, e.g. ``Quantity('displacement', (0, 1, 2))``."""

    name: str
    columns: tuple[int, ...]
