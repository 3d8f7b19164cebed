r"""Length units: what a scene's ``length_scale`` (metres per file unit) is called,
so that errors are reported in the files' own unit."""
from __future__ import annotations

__all__ = ["unit_name"]

_UNITS = {1.0: "m", 1e-3: "mm", 1e-2: "cm", 1e-6: "µm", 0.0254: "in", 0.3048: "ft"}


def unit_name(length_scale: float) -> str:
    r"""The name of the file unit that is ``length_scale`` metres (``1e-3`` → ``'mm'``)."""
    for scale, name in _UNITS.items():
        if abs(length_scale - scale) <= 1e-9 * scale:
            return name
    return f"× {length_scale:g} m"
