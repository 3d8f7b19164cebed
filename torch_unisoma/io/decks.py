r"""A solver deck's materials: the constants an Abaqus or CalculiX ``.inp`` gives each solid.

A run's material is in its deck (``*MATERIAL``, ``*ELASTIC``, ``*PLASTIC``), and which
elements use it in its sections (``*SOLID SECTION, ELSET=…, MATERIAL=…``). These are the
numbers a stress needs: for the same indentation, the stress scales with the modulus
and is capped by the yield stress. Each material gives:

- ``young`` and ``poisson``: the first data line of ``*ELASTIC`` (isotropic);
- ``yield``: the stress of the first ``*PLASTIC`` row;
- ``hardening``: the slope between its first two rows (0 for perfect plasticity);

a constant the deck does not define (an elastic material's yield) is absent. Files the deck
pulls in with ``*INCLUDE, INPUT=…`` (a material library, the sections) are read in place.
"""
from __future__ import annotations

import os.path as osp
from typing import Optional

from .abaqus import _keyword, _params

__all__ = ["DECK_CONSTANTS", "read_materials", "solid_material"]

DECK_CONSTANTS = ("young", "poisson", "yield", "hardening")
# the keywords of a material's block (others end it)
_OF_A_MATERIAL = {"ELASTIC", "PLASTIC", "DENSITY", "EXPANSION", "CONDUCTIVITY", "SPECIFIC HEAT", "DEPVAR",
                  "USER MATERIAL", "HYPERELASTIC", "DAMPING", "CREEP"}


def _rows(lines: list[str], start: int) -> list[list[float]]:
    r"""The data lines after the keyword at ``start``, as numbers, up to the next keyword."""
    rows = []
    for line in lines[start + 1:]:
        if _keyword(line) or line.strip().startswith("*"):
            if line.strip().startswith("**"):          # a comment
                continue
            break
        if line.strip():
            rows.append([float(v) for v in line.split(",") if v.strip()])
    return rows


def _lines(path: str, within: tuple = ()) -> list[tuple[str, str, int]]:
    r"""``(line, file, number)`` of the deck at ``path`` with each ``*INCLUDE, INPUT=…``
    replaced by the lines of the file it names (relative to the including file)."""
    here = osp.abspath(path)
    if here in within:
        raise ValueError(f"{path!r} includes itself (through {list(within)})")
    with open(path, errors="replace") as f:
        text = f.read().splitlines()
    out = []
    for number, line in enumerate(text, start=1):
        if _keyword(line) != "INCLUDE":
            out.append((line, path, number))
            continue
        name = _params(line).get("INPUT", "").strip().strip("'\"")
        included = osp.join(osp.dirname(path), name)
        if not name or not osp.isfile(included):
            raise FileNotFoundError(f"{path!r}, line {number}: *INCLUDE names {name!r}, which does not exist "
                                    f"beside the deck")
        out.extend(_lines(included, within + (here,)))
    return out


def read_materials(path: str) -> tuple[dict[str, dict[str, float]], dict[str, str]]:
    r"""``({material: {constant: value}}, {element set: material})`` of the deck at
    ``path`` (names upper-cased, as the solvers compare them)."""
    numbered = _lines(path)
    lines = [line for line, _, _ in numbered]
    materials: dict[str, dict[str, float]] = {}
    sections: dict[str, str] = {}
    current: Optional[str] = None
    for i, line in enumerate(lines):
        word = _keyword(line)
        if word is None:
            continue
        params = _params(line)
        try:
            if word == "MATERIAL":
                current = params.get("NAME", "").upper()
                materials[current] = {}
            elif current is not None and word in _OF_A_MATERIAL:
                if word == "ELASTIC" and params.get("TYPE", "ISOTROPIC").upper() == "ISOTROPIC":
                    first = _rows(lines, i)[0]
                    materials[current].update(young=first[0], poisson=first[1])
                elif word == "PLASTIC":
                    rows = _rows(lines, i)
                    materials[current]["yield"] = rows[0][0]
                    rise = len(rows) > 1 and rows[1][1] != rows[0][1]
                    materials[current]["hardening"] = (rows[1][0] - rows[0][0]) / (rows[1][1] - rows[0][1]) if rise \
                        else 0.0
            else:                                    # any other keyword ends the material's block
                current = None
                if word.endswith("SECTION") and "MATERIAL" in params:
                    sections[params.get("ELSET", "").upper()] = params["MATERIAL"].upper()
        except (IndexError, ValueError):
            _, where, number = numbered[i]
            raise ValueError(f"{where!r}, line {number}: *{word} needs numbers on the line after it") from None
    return materials, sections


def solid_material(path: str, solid: str, block=None) -> dict[str, float]:
    r"""The constants of the material that ``solid`` is made of, in the deck at ``path``: the
    deck's only material, or the one whose section names the solid's element set
    (``block``, else the solid's name)."""
    materials, sections = read_materials(path)
    if not materials:
        raise ValueError(f"{path!r}: no *MATERIAL in the deck, so solid {solid!r} has no constants there")
    if len(materials) == 1:
        return next(iter(materials.values()))
    names = [str(b).upper() for b in (block if isinstance(block, list) else [block] if block else [solid])]
    chosen = {sections[n] for n in names if n in sections}
    if len(chosen) != 1:
        raise ValueError(f"{path!r}: the deck has materials {sorted(materials)}, and no one section for element "
                         f"set(s) {names} of solid {solid!r} says which (sections: {sections}); set the solid's "
                         f"block to its element set")
    return materials[chosen.pop()]
