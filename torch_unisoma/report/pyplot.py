r"""matplotlib, imported on first use and without a screen (an optional dependency of
the report's figures)."""
from __future__ import annotations

__all__ = ["pyplot"]


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
