r"""Constructor arguments checked where they arrive, so that a zero or negative size is
an error naming the module and the argument, not a reshape failure deep in ``forward``."""
from __future__ import annotations

import numbers

__all__ = ["check_positive_ints"]


def check_positive_ints(owner: str, **values) -> None:
    """Raises ``ValueError`` naming ``owner`` and the argument unless every value is an int >= 1."""
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
            raise ValueError(f"{owner}: {name} must be a positive integer, got {value!r}")
