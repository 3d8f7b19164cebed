r"""Abaqus input decks with parts, instances and an assembly.

meshio reads a flat deck (``*Node`` and ``*Element`` at the top level) well, but
in a deck exported from Abaqus/CAE the mesh lives in ``*Part`` blocks and is
placed by ``*Instance`` blocks inside ``*Assembly``; meshio then keeps only the
last ``*Node`` block. This module reads every instance of every part, moved by
its translation and rotation, into one mesh. Keywords it cannot honour raise a
``ValueError`` naming the keyword and the line, never a partial solid.

The placement follows the Abaqus keyword reference for ``*INSTANCE``: the first
data line is a translation, the optional second one a rotation by an angle (in
degrees, right-handed) about the axis from point *a* to point *b*; the
translation is applied first.
"""
from __future__ import annotations

import io
import re
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

__all__ = ["has_assembly", "read_assembly", "rotation_about_axis"]

_KEYWORD = re.compile(r"^\s*\*(?!\*)\s*([A-Za-z][A-Za-z ]*)")


def _keyword(line: str) -> Optional[str]:
    match = _KEYWORD.match(line)
    return match.group(1).strip().upper() if match else None


def _params(line: str) -> dict[str, str]:
    out = {}
    for part in line.split(",")[1:]:
        key, _, value = part.partition("=")
        out[key.strip().upper()] = value.strip()
    return out


def has_assembly(text: str) -> bool:
    r"""Whether a deck uses ``*Part``, ``*Instance`` or ``*Assembly``."""
    return any(_keyword(line) in ("PART", "INSTANCE", "ASSEMBLY") for line in text.splitlines())


def rotation_about_axis(a: np.ndarray, b: np.ndarray, degrees: float) -> np.ndarray:
    r"""The 3 x 3 rotation by ``degrees`` about the direction from ``a`` to ``b`` (Rodrigues)."""
    axis = np.asarray(b, dtype=np.float64) - np.asarray(a, dtype=np.float64)
    norm = np.linalg.norm(axis)
    if norm == 0:
        raise ValueError("rotation axis of zero length")
    k = axis / norm
    theta = np.deg2rad(degrees)
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * cross + (1 - np.cos(theta)) * cross @ cross


@dataclass
class _Instance:
    name: str
    part: str
    line: int
    numbers: list[list[float]] = field(default_factory=list)


def _numbers(line: str, path: str, number: int) -> list[float]:
    try:
        return [float(v) for v in line.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{path}: line {number}: expected numbers, got {line.strip()!r}") from None


def read_assembly(text: str, path: str, instance: Optional[str] = None):
    r"""The mesh of a deck with parts and instances, as a ``meshio.Mesh`` in the
    assembly's coordinates. With ``instance``, only that instance (its name, as
    the deck spells it, case-insensitive); otherwise every instance, merged.

    Reference nodes of the assembly (``*Node`` inside ``*Assembly``) belong to
    no element: they are returned as points no cell uses, so that the reader's
    orphan handling drops and reports them.
    """
    import meshio
    from meshio.abaqus._abaqus import read_buffer

    parts: dict[str, list[str]] = {}
    instances: list[_Instance] = []
    reference_nodes: list[list[float]] = []
    where = "top"                       # top, part, assembly, instance
    current_part: Optional[str] = None
    current_instance: Optional[_Instance] = None
    in_assembly_nodes = False
    top_mesh: Optional[tuple[str, int]] = None
    for number, line in enumerate(text.splitlines(), start=1):
        if line.lstrip().startswith("**") or not line.strip():
            continue
        key = _keyword(line)
        if key is None:
            if where == "part":
                parts[current_part].append(line)
            elif where == "instance" and current_instance is not None:
                current_instance.numbers.append(_numbers(line, path, number))
            elif where == "assembly" and in_assembly_nodes:
                values = _numbers(line, path, number)
                reference_nodes.append((values[1:] + [0.0, 0.0, 0.0])[:3])
            continue
        in_assembly_nodes = False
        params = _params(line)
        if key == "PART":
            if where != "top":
                raise ValueError(f"{path}: line {number}: *Part inside *{where.capitalize()}")
            current_part = params.get("NAME", "").upper()
            if not current_part:
                raise ValueError(f"{path}: line {number}: *Part without a name")
            parts[current_part] = []
            where = "part"
        elif key == "END PART":
            where = "top"
        elif key == "ASSEMBLY":
            where = "assembly"
        elif key == "END ASSEMBLY":
            where = "top"
        elif key == "INSTANCE":
            if where != "assembly":
                raise ValueError(f"{path}: line {number}: *Instance outside *Assembly")
            for unsupported in ("INSTANCE", "LIBRARY"):
                if unsupported in params:
                    raise ValueError(f"{path}: line {number}: *Instance with {unsupported.lower()}= "
                                     "(an instance of another model) is not supported")
            current_instance = _Instance(params.get("NAME", ""), params.get("PART", "").upper(), number)
            instances.append(current_instance)
            where = "instance"
        elif key == "END INSTANCE":
            where, current_instance = "assembly", None
        elif where == "part":
            parts[current_part].append(line)
        elif where == "instance" and key in ("NODE", "ELEMENT"):
            raise ValueError(f"{path}: line {number}: *{key.capitalize()} inside *Instance is not supported "
                             "(mesh the part instead, or export a flat deck)")
        elif where == "assembly" and key == "NODE":
            in_assembly_nodes = True
        elif where == "assembly" and key == "ELEMENT":
            raise ValueError(f"{path}: line {number}: *Element inside *Assembly is not supported")
        elif where == "top" and key in ("NODE", "ELEMENT") and top_mesh is None:
            top_mesh = (key, number)
    if top_mesh is not None:
        raise ValueError(f"{path}: line {top_mesh[1]}: *{top_mesh[0].capitalize()} outside *Part in a deck "
                         "with parts: which solid it belongs to is ambiguous")
    if parts and not instances:
        raise ValueError(f"{path}: *Part without any *Instance: the deck places no part in an assembly")
    chosen = instances
    if instance is not None:
        chosen = [i for i in instances if i.name.upper() == instance.upper()]
        if not chosen:
            raise ValueError(f"{path}: no *Instance named {instance!r} (instances: {[i.name for i in instances]})")
    points, cells = [], {}
    offset = 0
    for inst in chosen:
        if inst.part not in parts:
            raise ValueError(f"{path}: line {inst.line}: *Instance {inst.name!r} of unknown part {inst.part!r}")
        try:
            mesh = read_buffer(io.StringIO("\n".join(parts[inst.part]) + "\n"))
        except Exception as error:  # meshio's ReadError and friends
            raise ValueError(f"{path}: part {inst.part!r}: {error}") from None
        xyz = np.asarray(mesh.points, dtype=np.float64)
        xyz = np.concatenate([xyz, np.zeros((len(xyz), 3 - xyz.shape[1]))], axis=1) if xyz.shape[1] < 3 else xyz
        if inst.numbers:
            translation = (inst.numbers[0] + [0.0, 0.0, 0.0])[:3]
            xyz = xyz + np.asarray(translation)
        if len(inst.numbers) > 1:
            r = inst.numbers[1]
            if len(r) != 7:
                raise ValueError(f"{path}: *Instance {inst.name!r}: the rotation line needs 7 numbers "
                                 f"(a, b, angle), got {len(r)}")
            a = np.asarray(r[:3])
            xyz = a + (xyz - a) @ rotation_about_axis(a, np.asarray(r[3:6]), r[6]).T
        for block in mesh.cells:
            cells.setdefault(block.type, []).append(np.asarray(block.data) + offset)
        points.append(xyz)
        offset += len(xyz)
    if instance is None and reference_nodes:
        points.append(np.asarray(reference_nodes, dtype=np.float64))
    if not points:
        raise ValueError(f"{path}: the deck has no instance with nodes")
    return meshio.Mesh(np.concatenate(points), [(t, np.concatenate(b)) for t, b in cells.items()])
