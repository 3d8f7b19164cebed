r"""The built-in scene families, each sampled per sample from documented ranges.

Units are SI (m, Pa). Every range is uniform, moduli log-uniform. ``cell`` is
the mesh spacing (4 mm by default, 2 mm in finer meshes). Tools start one
contact skin plus 0.5 mm away and move along ``press`` (in over 70 % of the run,
then hold) or ``press_release`` (in over 40 %, hold 20 %, out over 40 %).

================  =========================================================================
family            geometry, materials, tools
================  =========================================================================
``press``         plate, half sizes 12–20 mm, height 8–12 mm, bottom clamped; E 0.1–1 MPa,
                  ν 0.30–0.45 (St Venant–Kirchhoff). One box indenter (half 3–7 mm) at a
                  random spot, pressed 15–35 % of the height. Targets: displacement, von Mises.
``grasp``         hollow square cavity (half 12–16 mm, one-cell wall, height 8–12 mm), bottom
                  clamped; E 0.1–1 MPa, ν 0.30–0.45. Two jaws at ±x squeezing 2–4 mm each.
``stamp``         elasto-plastic metal tube (half 12–16 mm, height 8–12 mm; E 50–200 MPa,
                  ν 0.3, yield strain 0.2–0.6 %) with a soft insert (E 0.1–1 MPa, ν 0.40–0.45)
                  in its hole, between two dies (top, bottom) closing 10–20 % of the height.
                  Targets: displacement, von Mises stress, equivalent plastic strain.
``layers``        three nested square tubes (inner hole 4–6 mm, one-cell walls, height 8–12 mm),
                  bottoms clamped, E 0.1–1 MPa per layer, ν 0.30–0.45; four grippers at ±x, ±y
                  squeezing the outer layer 2–4 mm, ``press_release`` (rollout).
================  =========================================================================

``ood_fraction`` (used by the OOD split) restricts the first deformable's modulus
(the inner layer's for ``layers``, as in the paper) to the lower part of its log
range for train/eval and the upper part for test.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from ...data.schema import SceneSchema
from .mesh import box_surface_points, tube_mesh
from .mujoco_run import SKIN, SceneSpec, Solid, Tool

__all__ = ["Family", "FAMILIES", "profile"]

GAP = 2 * SKIN + 5e-4          # clearance between bodies at rest


def profile(kind: str, steps: int) -> np.ndarray:
    """Tool travel fraction in [0, 1] per step [steps + 1]."""
    s = np.linspace(0.0, 1.0, steps + 1)
    if kind == "press":
        return np.clip(s / 0.7, 0.0, 1.0)
    if kind == "press_release":
        return np.clip(np.minimum(s / 0.4, (1.0 - s) / 0.4), 0.0, 1.0)
    raise ValueError(f"unknown tool profile {kind!r}; expected 'press' or 'press_release'")


def _log_uniform(rng: np.random.Generator, low: float, high: float, part: Optional[tuple[float, float]] = None) -> float:
    a, b = np.log(low), np.log(high)
    if part is not None:
        a, b = a + part[0] * (b - a), a + part[1] * (b - a)
    return float(np.exp(rng.uniform(a, b)))


def _path(start, direction, travel: float, kind: str, steps: int) -> np.ndarray:
    return np.asarray(start)[None] + np.asarray(direction)[None] * travel * profile(kind, steps)[:, None]


def _bottom(points: np.ndarray) -> np.ndarray:
    return np.nonzero(points[:, 2] <= points[:, 2].min() + 1e-9)[0]


@dataclass(frozen=True)
class Family:
    name: str
    schema: SceneSchema
    extra: tuple[str, ...]          # per-point targets besides displacement
    tasks: tuple[str, ...]
    profile: str
    build: Callable                 # (rng, cell, profile, steps, frames, ood_part) -> (SceneSpec, materials)


def _press(rng, cell, kind, steps, frames, part):
    half = rng.uniform(0.012, 0.020, size=2)
    height = rng.uniform(0.008, 0.012)
    points, tets = tube_mesh(tuple(half), height, cell)
    young = _log_uniform(rng, 1e5, 1e6, part)
    poisson = rng.uniform(0.30, 0.45)
    plate = Solid("plate", points, tets, young, poisson, pinned=_bottom(points))
    tool_half = (rng.uniform(0.003, 0.007), rng.uniform(0.003, 0.007), 0.002)
    centre = [rng.uniform(-0.5, 0.5) * (half[0] - tool_half[0]), rng.uniform(-0.5, 0.5) * (half[1] - tool_half[1]),
              height + tool_half[2] + GAP]
    travel = GAP - SKIN + rng.uniform(0.15, 0.35) * height
    tool = Tool("indenter", tool_half, _path(centre, [0, 0, -1], travel, kind, steps))
    return SceneSpec([plate], [tool], steps, frames), {"plate": {"young": young, "poisson": poisson}}


def _grasp(rng, cell, kind, steps, frames, part):
    outer = rng.uniform(0.012, 0.016)
    height = rng.uniform(0.008, 0.012)
    points, tets = tube_mesh((outer, outer), height, cell, hole=(outer - cell, outer - cell))
    young = _log_uniform(rng, 1e5, 1e6, part)
    poisson = rng.uniform(0.30, 0.45)
    cavity = Solid("cavity", points, tets, young, poisson, pinned=_bottom(points))
    tools = []
    for name, sign in (("jaw1", 1.0), ("jaw2", -1.0)):
        half = (0.002, rng.uniform(0.004, 0.008), rng.uniform(0.003, 0.004))
        start = [sign * (outer + half[0] + GAP), rng.uniform(-0.3, 0.3) * outer, 0.5 * height + 0.002]
        travel = GAP - SKIN + rng.uniform(0.002, 0.004)
        tools.append(Tool(name, half, _path(start, [-sign, 0, 0], travel, kind, steps)))
    return SceneSpec([cavity], tools, steps, frames), {"cavity": {"young": young, "poisson": poisson}}


def _stamp(rng, cell, kind, steps, frames, part):
    outer = rng.uniform(0.012, 0.016)
    height = rng.uniform(0.008, 0.012)
    hole = outer - cell
    tube_points, tube_tets = tube_mesh((outer, outer), height, cell, hole=(hole, hole))
    insert = hole - GAP
    insert_points, insert_tets = tube_mesh((insert, insert), height, cell)
    metal_e, rubber_e = _log_uniform(rng, 5e7, 2e8, part), _log_uniform(rng, 1e5, 1e6)
    yield_strain = rng.uniform(0.002, 0.006)
    rubber_nu = rng.uniform(0.40, 0.45)
    metal = Solid("metal", tube_points, tube_tets, metal_e, 0.3, yield_strain)
    rubber = Solid("rubber", insert_points, insert_tets, rubber_e, rubber_nu)
    die_half = (outer + 0.003, outer + 0.003, 0.002)
    closing = rng.uniform(0.10, 0.20) * height
    travel = GAP - SKIN + 0.5 * closing
    top = Tool("die1", die_half, _path([0, 0, height + die_half[2] + GAP], [0, 0, -1], travel, kind, steps))
    bottom = Tool("die2", die_half, _path([0, 0, -die_half[2] - GAP], [0, 0, 1], travel, kind, steps))
    materials = {"metal": {"young": metal_e, "poisson": 0.3, "yield": yield_strain},
                 "rubber": {"young": rubber_e, "poisson": rubber_nu}}
    return SceneSpec([metal, rubber], [top, bottom], steps, frames), materials


def _layers(rng, cell, kind, steps, frames, part):
    height = rng.uniform(0.008, 0.012)
    hole = rng.uniform(0.004, 0.006)
    solids, materials = [], {}
    for name in ("inner", "middle", "outer"):
        outer = hole + cell
        points, tets = tube_mesh((outer, outer), height, cell, hole=(hole, hole))
        young = _log_uniform(rng, 1e5, 1e6, part if name == "inner" else None)
        poisson = rng.uniform(0.30, 0.45)
        solids.append(Solid(name, points, tets, young, poisson, pinned=_bottom(points)))
        materials[name] = {"young": young, "poisson": poisson}
        hole = outer + GAP
    outer = hole - GAP
    tools = []
    for name, axis, sign in (("gripper1", 0, 1.0), ("gripper2", 0, -1.0), ("gripper3", 1, 1.0), ("gripper4", 1, -1.0)):
        half = [0.0, 0.0, rng.uniform(0.003, 0.004)]
        half[axis], half[1 - axis] = 0.002, rng.uniform(0.004, 0.007)
        start = [0.0, 0.0, 0.5 * height + 0.002]
        start[axis] = sign * (outer + 0.002 + GAP)
        direction = [0.0, 0.0, 0.0]
        direction[axis] = -sign
        travel = GAP - SKIN + rng.uniform(0.002, 0.004)
        tools.append(Tool(name, tuple(half), _path(start, direction, travel, kind, steps)))
    solids = [solids[2], solids[1], solids[0]]       # schema order: outer, middle, inner
    return SceneSpec(solids, tools, steps, frames), materials


def _schema(deformable, rigid, contacts) -> SceneSchema:
    return SceneSchema(deformable=deformable, rigid=rigid, loads=rigid, contacts=contacts)


_GRIPPERS = ["gripper1", "gripper2", "gripper3", "gripper4"]
FAMILIES = {
    "press": Family("press", _schema(["plate"], ["indenter"], [("plate", "indenter")]),
                    ("stress",), ("longtime", "rollout"), "press", _press),
    "grasp": Family("grasp", _schema(["cavity"], ["jaw1", "jaw2"], [("cavity", "jaw1"), ("cavity", "jaw2")]),
                    (), ("longtime", "rollout"), "press", _grasp),
    "stamp": Family("stamp", _schema(["metal", "rubber"], ["die1", "die2"],
                                     [("metal", "rubber"), ("metal", "die1"), ("metal", "die2"),
                                      ("rubber", "die1"), ("rubber", "die2")]),
                    ("stress", "peeq"), ("longtime",), "press", _stamp),
    "layers": Family("layers", _schema(["outer", "middle", "inner"], _GRIPPERS,
                                       [("outer", "middle"), ("middle", "inner")] + [("outer", g) for g in _GRIPPERS]),
                     (), ("rollout", "longtime"), "press_release", _layers),
}


def tool_points(tool: Tool, cell: float) -> np.ndarray:
    return box_surface_points(tool.half, cell)
