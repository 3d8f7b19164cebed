r"""One MuJoCo run of a multi-solid scene: FE solids (``flexcomp``), box tools
moved along prescribed paths (mocap bodies), frames recorded with stress and
plastic strain. The settings: the discrete integrator
with Newton, stiff contact (``solref 0.005 1``, ``solimp 0.99 0.999 0.0005``,
``refsafe`` off), a 0.5 mm contact skin, and mass scaled with stiffness so that
the slow tool paths stay quasi-static.
"""
from __future__ import annotations

import contextlib
import re
from collections import Counter
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from . import mechanics

__all__ = ["Solid", "Tool", "SceneSpec", "run_scene", "SKIN"]

SKIN = 5e-4            # flex contact radius (m)
_CONTACT = 'solref="0.005 1" solimp="0.99 0.999 0.0005"'
_DENSITY = 2.5e3       # kg/m^3 at E = 1e5 Pa; scaled by E / 1e5 (quasi-static mass scaling)


@dataclass
class Solid:
    name: str
    points: np.ndarray            # [N, 3] rest positions
    tets: np.ndarray              # [T, 4]
    young: float
    poisson: float
    yield_strain: Optional[float] = None
    pinned: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    forces: Optional[np.ndarray] = None   # [N, 3] nodal forces (N), ramped in over the first half of the run


@dataclass
class Tool:
    name: str
    half: tuple[float, float, float]
    path: np.ndarray              # [steps + 1, 3] centre per step


@dataclass
class SceneSpec:
    solids: list[Solid]
    tools: list[Tool]
    steps: int
    frames: int                   # recorded frames, evenly spaced, the first at rest
    dt: float = 0.01


def _volume(points: np.ndarray, tets: np.ndarray) -> float:
    p = points[tets]
    return float(np.abs(np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]),
                                  p[:, 3] - p[:, 0])).sum() / 6)


def scene_xml(spec: SceneSpec) -> str:
    bodies = []
    for tool in spec.tools:
        x, y, z = tool.path[0]
        hx, hy, hz = tool.half
        bodies.append(f'<body name="{tool.name}" mocap="true" pos="{x} {y} {z}">'
                      f'<geom type="box" size="{hx} {hy} {hz}" {_CONTACT}/></body>')
    for solid in spec.solids:
        mass = _DENSITY * _volume(solid.points, solid.tets) * solid.young / 1e5
        yield_attr = f' yield="{solid.yield_strain}"' if solid.yield_strain else ""
        pin = f'<pin id="{" ".join(map(str, solid.pinned))}"/>' if len(solid.pinned) else ""
        bodies.append(
            f'<flexcomp name="{solid.name}" type="direct" dim="3" radius="{SKIN}" mass="{mass}" '
            f'point="{" ".join(map(repr, solid.points.ravel().tolist()))}" '
            f'element="{" ".join(map(str, solid.tets.ravel().tolist()))}">'
            f'<edge equality="false"/>'
            f'<elasticity young="{solid.young}" poisson="{solid.poisson}" damping="0.02"{yield_attr}/>'
            f'<contact {_CONTACT} selfcollide="none"/>{pin}</flexcomp>'
        )
    return (f'<mujoco><option timestep="{spec.dt}" integrator="discrete" solver="Newton" gravity="0 0 0">'
            f'<flag refsafe="disable"/></option><worldbody>{"".join(bodies)}</worldbody></mujoco>')


def warning_kinds(messages: list[str]) -> dict[str, int]:
    """How often each kind of MuJoCo warning came: the kind is the message's first clause,
    without the step, DOF and residual that make every message different."""
    return dict(Counter(re.split(r"[:,]", message, maxsplit=1)[0].strip() for message in messages))


@contextlib.contextmanager
def _collected_warnings(mujoco):
    """MuJoCo's warnings during one run, into a list instead of MUJOCO_LOG.TXT in the cwd.

    Its "ill-conditioned flex stiffness" and "inertia matrix too close to singular"
    warnings come with stiff solids under the Newton solver, whose preconditioner
    then falls back to a slower path for that step; the positions stay finite and
    smooth, and :func:`~torch_unisoma.datasets.simulated.simulate_sample` refuses
    a sample whose results are not finite, so a warning never leaves a bad sample.
    Dataset generation reports them once per split, with the number of samples.
    """
    messages: list[str] = []
    mujoco.set_mju_user_warning(lambda message: messages.append(message.strip()))
    try:
        yield messages
    finally:
        mujoco.set_mju_user_warning(None)


def run_scene(spec: SceneSpec) -> dict:
    r"""Simulates ``spec``; returns per solid its positions ``[F, N, 3]``, von Mises
    stress and equivalent plastic strain ``[F, N]``, and per tool its centre
    ``[F, 3]``, at ``spec.frames`` evenly spaced steps (frame 0 at rest), and under
    ``"warnings"`` the kinds of MuJoCo warning the run gave, with their counts."""
    try:
        import mujoco
    except ImportError:
        raise ImportError("the built-in scenes need MuJoCo: pip install 'torch_unisoma[sim]' "
                          "(it pins mujoco==4.0.1)") from None

    with _collected_warnings(mujoco) as messages:
        out = _simulate(mujoco, spec)
    out["warnings"] = warning_kinds(messages)
    return out


def _simulate(mujoco, spec: SceneSpec) -> dict:
    model = mujoco.MjModel.from_xml_string(scene_xml(spec))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)      # positions of the rest state for frame 0
    record = set(np.linspace(0, spec.steps, spec.frames).round().astype(int).tolist())
    elements = []
    for f, solid in enumerate(spec.solids):
        first, count = model.flex_elemadr[f], model.flex_elemnum[f]
        elements.append(np.asarray(model.flex_elem[4 * first:4 * (first + count)]).reshape(-1, 4))
    frames = []
    for step in range(spec.steps + 1):
        if step:
            for t, tool in enumerate(spec.tools):
                data.mocap_pos[t] = tool.path[step]
            ramp = min(1.0, 2.0 * step / spec.steps)
            for f, solid in enumerate(spec.solids):
                if solid.forces is not None:
                    first = model.flex_vertadr[f]
                    bodies = model.flex_vertbodyid[first:first + len(solid.points)]
                    data.xfrc_applied[bodies, :3] = ramp * solid.forces
            mujoco.mj_step(model, data)
        if step in record:
            frames.append((np.array(data.flexvert_xpos), np.array(data.plastic)))
    out = {"solids": {}, "tools": {t.name: np.stack([t.path[s] for s in sorted(record)]) for t in spec.tools}}
    for f, solid in enumerate(spec.solids):
        first, count = model.flex_vertadr[f], model.flex_vertnum[f]
        tets = elements[f]
        positions, stress, peeq = [], [], []
        for xpos, plastic in frames:
            x = xpos[first:first + count]
            Ep = None
            if solid.yield_strain:
                start = model.flex_plasticadr[f]
                change = plastic[start:start + 6 * len(tets)].reshape(-1, 6)
                Ep = mechanics.plastic_green_strain(solid.points, tets, change)
            F = mechanics.deformation_gradient(solid.points, x, tets)
            vm = mechanics.von_mises(mechanics.svk_cauchy_stress(F, solid.young, solid.poisson, Ep))
            eq = mechanics.equivalent_plastic_strain(Ep) if Ep is not None else np.zeros(len(tets))
            positions.append(x)
            stress.append(mechanics.to_points(vm, solid.points, tets, count))
            peeq.append(mechanics.to_points(eq, solid.points, tets, count))
        out["solids"][solid.name] = {"pos": np.stack(positions), "stress": np.stack(stress),
                                     "peeq": np.stack(peeq), "tets": tets}
    return out
