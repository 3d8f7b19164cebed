import numpy as np
import pytest

from torch_unisoma.datasets.simulation import mechanics as mech
from torch_unisoma.datasets.simulation.mesh import box_surface_points, tube_mesh

TET = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]) * 0.01
ONE = np.array([[0, 1, 2, 3]])


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


@pytest.mark.parametrize("stretch", [1e-4, 0.05, 0.3])
def test_uniaxial_stretch_of_one_element(stretch):
    young, poisson = 2e6, 0.3
    lam, mu = mech.lame(young, poisson)
    current = TET * np.array([1 + stretch, 1, 1])
    F = mech.deformation_gradient(TET, current, ONE)
    np.testing.assert_allclose(F[0], np.diag([1 + stretch, 1, 1]), atol=1e-12)
    sigma = mech.svk_cauchy_stress(F, young, poisson)[0]
    # by hand: E11 = l(1 + l/2); S = lam E11 I + 2 mu E11 e1e1; sigma = F S F^T / J
    e11 = stretch * (1 + stretch / 2)
    s11, s22 = (lam + 2 * mu) * e11, lam * e11
    expected = np.diag([(1 + stretch) ** 2 * s11, s22, s22]) / (1 + stretch)
    np.testing.assert_allclose(sigma, expected, rtol=1e-10)
    np.testing.assert_allclose(mech.von_mises(sigma[None])[0], abs(expected[0, 0] - expected[1, 1]), rtol=1e-10)
    if stretch < 1e-3:  # small strain: sigma11 ~ (lam + 2 mu) eps (laterally constrained)
        np.testing.assert_allclose(sigma[0, 0], (lam + 2 * mu) * stretch, rtol=1e-3)


@pytest.mark.parametrize("angle", [0.3, 1.2, np.pi])
def test_a_pure_rotation_gives_zero_stress(angle):
    R = rotation([1, 2, 3], angle)
    current = TET @ R.T + np.array([0.1, -0.2, 0.05])
    F = mech.deformation_gradient(TET, current, ONE)
    sigma = mech.svk_cauchy_stress(F, 1e8, 0.3)
    assert np.abs(sigma).max() < 1e-6 * 1e8 * 1e-6
    assert mech.von_mises(sigma)[0] < 1e-3


def test_plastic_strain_is_recovered_from_squared_edge_changes():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 3)) * 1e-3
    Ep = 0.5 * (A + A.T)
    edges = np.array([[TET[b] - TET[a] for a, b in mech.TET_EDGES]])
    change = 2 * np.einsum("tki,ij,tkj->tk", edges, Ep, edges)
    np.testing.assert_allclose(mech.plastic_green_strain(TET, ONE, change)[0], Ep, atol=1e-15)
    # a volume-preserving uniaxial plastic strain eps: PEEQ = eps
    eps = 0.02
    np.testing.assert_allclose(mech.equivalent_plastic_strain(np.diag([eps, -eps / 2, -eps / 2])[None])[0], eps)
    # plastic strain equal to the total strain leaves no stress
    F = np.linalg.cholesky(np.eye(3) + 2 * Ep).T[None]        # F^T F = I + 2 Ep
    assert np.abs(mech.svk_cauchy_stress(F, 1e8, 0.3, Ep[None])).max() < 1e-3


def test_tube_mesh_is_positive_and_hollow():
    points, tets = tube_mesh((0.012, 0.012), 0.008, 0.004, hole=(0.008, 0.008))
    p = points[tets]
    volume = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) / 6
    assert np.all(volume > 0)
    np.testing.assert_allclose(volume.sum(), (0.024 ** 2 - 0.016 ** 2) * 0.008, rtol=1e-9)
    assert not np.any((np.abs(points[:, 0]) < 0.008 - 1e-9) & (np.abs(points[:, 1]) < 0.008 - 1e-9))
    # a per-tet constant averages to the same constant at every point
    np.testing.assert_allclose(mech.to_points(np.full(len(tets), 3.5), points, tets, len(points)), 3.5)


def test_box_surface_points_lie_on_the_surface():
    pts = box_surface_points((0.01, 0.005, 0.002), 0.002)
    half = np.array([0.01, 0.005, 0.002])
    assert np.all(np.abs(pts) <= half + 1e-12)
    assert np.all(np.isclose(np.abs(pts), half).any(axis=1))
