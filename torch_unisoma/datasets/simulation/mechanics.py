r"""Stress and plastic strain from a simulated deformation, with the simulator's
material law (numpy; no simulator needed, so it is tested on its own).

MuJoCo's 3D flex elasticity is a St Venant–Kirchhoff law: its energy is
quadratic in the change of squared edge lengths, and the Green–Lagrange strain
of a linear tetrahedron is linear in those. Per tetrahedron with rest edge
matrix :math:`D_m` and current :math:`D_s` (columns :math:`x_k - x_0`):

.. math::
    F = D_s D_m^{-1},\qquad E = \tfrac12 (F^\top F - I),\qquad
    S = \lambda\,\mathrm{tr}(E_e)\,I + 2\mu E_e,\quad E_e = E - E_p,\qquad
    \sigma = J^{-1} F S F^\top

with :math:`\lambda, \mu` from Young's modulus and Poisson's ratio, and the
von Mises stress :math:`\sqrt{\tfrac32\, s : s}` of the deviatoric Cauchy
stress :math:`s`. With ``yield`` set, MuJoCo stores per element the plastic
change of the six squared edge lengths, :math:`\Delta l_k^2`. Since
:math:`\Delta l_k^2 = 2\, e_k^\top E_p\, e_k` for a rest edge :math:`e_k`, the
six values fix the symmetric plastic Green strain :math:`E_p` (a 6 × 6 solve),
and the equivalent plastic strain is :math:`\sqrt{\tfrac23\, e_p : e_p}` of its
deviator :math:`e_p` (PEEQ-like; exact for a proportional, volume-preserving
plastic flow). Per-point values are the volume-weighted mean over the
tetrahedra around each point.
"""
from __future__ import annotations

import numpy as np

__all__ = ["lame", "deformation_gradient", "svk_cauchy_stress", "von_mises", "plastic_green_strain",
           "equivalent_plastic_strain", "to_points", "TET_EDGES"]

# MuJoCo's edge order within a tetrahedron (the layout of data.plastic)
TET_EDGES = ((0, 1), (1, 2), (2, 0), (2, 3), (0, 3), (1, 3))


def lame(young: float, poisson: float) -> tuple[float, float]:
    lam = young * poisson / ((1 + poisson) * (1 - 2 * poisson))
    mu = young / (2 * (1 + poisson))
    return lam, mu


def _edge_matrix(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    p = points[tets]                                          # [T, 4, 3]
    return (p[:, 1:] - p[:, :1]).transpose(0, 2, 1)           # [T, 3, 3] columns x_k - x_0


def deformation_gradient(rest: np.ndarray, current: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """F per tetrahedron [T, 3, 3]."""
    return _edge_matrix(current, tets) @ np.linalg.inv(_edge_matrix(rest, tets))


def svk_cauchy_stress(F: np.ndarray, young: float, poisson: float, plastic: np.ndarray | None = None) -> np.ndarray:
    """Cauchy stress [T, 3, 3] of the St Venant–Kirchhoff law, less a plastic Green strain [T, 3, 3]."""
    lam, mu = lame(young, poisson)
    eye = np.eye(3)
    E = 0.5 * (F.transpose(0, 2, 1) @ F - eye)
    if plastic is not None:
        E = E - plastic
    S = lam * np.trace(E, axis1=1, axis2=2)[:, None, None] * eye + 2 * mu * E
    J = np.linalg.det(F)
    return F @ S @ F.transpose(0, 2, 1) / J[:, None, None]


def von_mises(stress: np.ndarray) -> np.ndarray:
    s = stress - np.trace(stress, axis1=1, axis2=2)[:, None, None] / 3 * np.eye(3)
    return np.sqrt(1.5 * (s * s).sum(axis=(1, 2)))


def plastic_green_strain(rest: np.ndarray, tets: np.ndarray, edge_change: np.ndarray) -> np.ndarray:
    """The symmetric plastic Green strain [T, 3, 3] whose squared-edge changes are ``edge_change`` [T, 6]."""
    p = rest[tets]
    e = np.stack([p[:, b] - p[:, a] for a, b in TET_EDGES], axis=1)          # [T, 6, 3]
    # 2 eᵀ E e = 2(exx x² + eyy y² + ezz z²) + 4(exy xy + exz xz + eyz yz)
    x, y, z = e[..., 0], e[..., 1], e[..., 2]
    A = np.stack([2 * x * x, 2 * y * y, 2 * z * z, 4 * x * y, 4 * x * z, 4 * y * z], axis=-1)   # [T, 6, 6]
    v = np.linalg.solve(A, edge_change[..., None])[..., 0]                  # [T, 6]
    Ep = np.empty(v.shape[:1] + (3, 3))
    Ep[:, 0, 0], Ep[:, 1, 1], Ep[:, 2, 2] = v[:, 0], v[:, 1], v[:, 2]
    Ep[:, 0, 1] = Ep[:, 1, 0] = v[:, 3]
    Ep[:, 0, 2] = Ep[:, 2, 0] = v[:, 4]
    Ep[:, 1, 2] = Ep[:, 2, 1] = v[:, 5]
    return Ep


def equivalent_plastic_strain(Ep: np.ndarray) -> np.ndarray:
    dev = Ep - np.trace(Ep, axis1=1, axis2=2)[:, None, None] / 3 * np.eye(3)
    return np.sqrt(2.0 / 3.0 * (dev * dev).sum(axis=(1, 2)))


def to_points(values: np.ndarray, rest: np.ndarray, tets: np.ndarray, num_points: int) -> np.ndarray:
    """Volume-weighted mean of per-tetrahedron ``values`` [T] over the tetrahedra at each point [N]."""
    volume = np.abs(np.linalg.det(_edge_matrix(rest, tets))) / 6
    total = np.zeros(num_points)
    weight = np.zeros(num_points)
    for corner in range(4):
        np.add.at(total, tets[:, corner], volume * values)
        np.add.at(weight, tets[:, corner], volume)
    return total / np.maximum(weight, 1e-300)
