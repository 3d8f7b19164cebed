r"""Constructor arguments checked where they arrive, so that a zero or negative size is
an error naming the module and the argument, not a reshape failure deep in ``forward``."""
from __future__ import annotations

import numbers

__all__ = ["is_positive_int", "check_positive_ints"]


def is_positive_int(value) -> bool:
    """An integer >= 1 (numpy's too; ``True`` is not a count)."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool) and value >= 1


def check_positive_ints(owner: str, **values) -> None:
    """Raises ``ValueError`` naming ``owner`` and the argument unless every value is an int >= 1."""
    for name, value in values.items():
        if not is_positive_int(value):
            raise ValueError(f"{owner}: {name} must be a positive integer, got {value!r}")
