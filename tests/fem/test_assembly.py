"""Tests of the direct stiffness assembly and Rayleigh damping."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from facetrack_cli.fem import assembly
from facetrack_cli.fem.assembly import assemble, rayleigh
from facetrack_cli.fem.shell import shell_mass, shell_stiffness
from facetrack_cli.fem.verify import plate_mesh, solve_static

HYPOTHESIS = settings(deadline=None, derandomize=True, database=None)


def dome(n: int = 4, rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A curved n × n patch (a spherical cap, 10 cm wide) with jittered nodes, in metres."""
    mesh = plate_mesh(n, lx=0.1)
    xy = mesh.plane.copy()
    if rng is not None:
        inner = (xy > 0) & (xy < 0.1)
        xy += np.where(inner, rng.uniform(-0.004, 0.004, xy.shape), 0.0)
    z = np.sqrt(0.2**2 - ((xy - 0.05) ** 2).sum(axis=1))
    return np.column_stack([xy, z]), mesh.triangles


def rigid_modes(nodes: np.ndarray) -> np.ndarray:
    """(6n, 6) global rigid-body motions: 3 translations, 3 rotations about the centroid."""
    c = nodes.mean(axis=0)
    modes = np.zeros((len(nodes), 6, 6))
    for k in range(3):
        modes[:, k, k] = 1.0
        modes[:, :3, 3 + k] = np.cross(np.eye(3)[k], nodes - c)
        modes[:, 3 + k, 3 + k] = 1.0
    return modes.reshape(-1, 6)


def test_shapes_types_and_symmetry() -> None:
    nodes, triangles = dome(rng=np.random.default_rng(0))
    K, M = assemble(nodes, triangles)
    for A in (K, M):
        assert isinstance(A, sp.csr_matrix)
        assert A.shape == (6 * len(nodes), 6 * len(nodes))
        assert A.dtype == np.float64
        assert abs(A - A.T).max() <= 1e-13 * abs(A).max()


def test_assembly_equals_dense_sum_of_element_matrices() -> None:
    nodes, triangles = dome(3, rng=np.random.default_rng(1))
    t = np.linspace(2e-3, 4e-3, len(triangles))
    K, M = assemble(nodes, triangles, E=1e5, nu=0.4, thickness=t, density=1000.0,
                    mass="consistent")
    P = nodes[triangles]
    Ke = shell_stiffness(P, 1e5, 0.4, t)
    Me = shell_mass(P, t, 1000.0, "consistent")
    K_dense = np.zeros(K.shape)
    M_dense = np.zeros(M.shape)
    for e, tri in enumerate(triangles):
        dofs = (6 * tri[:, None] + np.arange(6)).ravel()
        K_dense[np.ix_(dofs, dofs)] += Ke[e]
        M_dense[np.ix_(dofs, dofs)] += Me[e]
    np.testing.assert_allclose(K.toarray(), K_dense, rtol=0, atol=1e-14 * np.abs(K_dense).max())
    np.testing.assert_allclose(M.toarray(), M_dense, rtol=0, atol=1e-14 * np.abs(M_dense).max())


@pytest.mark.parametrize("mass", ["lumped", "consistent"])
def test_mass_is_positive_definite_and_weighs_the_mesh(mass: str) -> None:
    nodes, triangles = dome(rng=np.random.default_rng(2))
    rho, t = 1100.0, 3e-3
    _, M = assemble(nodes, triangles, thickness=t, density=rho, mass=mass)
    scipy.linalg.cholesky(M.toarray())  # raises unless positive definite on every DOF
    P = nodes[triangles]
    area = 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1).sum()
    for axis in range(3):
        ones = np.zeros((len(nodes), 6))
        ones[:, axis] = 1.0
        assert ones.ravel() @ M @ ones.ravel() == pytest.approx(rho * t * area, rel=1e-12)


@settings(HYPOTHESIS, max_examples=10)
@given(st.integers(0, 2**32 - 1))
def test_rigidly_moved_mesh_keeps_six_rigid_body_modes(seed: int) -> None:
    rng = np.random.default_rng(seed)
    nodes, triangles = dome(3, rng=rng)
    Q = Rotation.random(random_state=rng).as_matrix()
    moved = nodes @ Q.T + rng.normal(size=3)
    K, _ = assemble(moved, triangles)
    modes = rigid_modes(moved)
    assert np.abs(K @ modes).max() < 1e-9 * abs(K).max()
    ev = np.linalg.eigvalsh(K.toarray())
    assert np.sum(np.abs(ev) < 1e-12 * ev.max()) == 6


def test_rigid_motion_of_the_mesh_rotates_K() -> None:
    nodes, triangles = dome(3, rng=np.random.default_rng(3))
    Q = Rotation.from_rotvec([0.5, -0.7, 1.9]).as_matrix()
    K, _ = assemble(nodes, triangles)
    K_moved, _ = assemble(nodes @ Q.T + [1.0, 2.0, -3.0], triangles)
    Lam = sp.kron(sp.eye(2 * len(nodes)), Q)
    diff = K_moved - Lam @ K @ Lam.T
    assert abs(diff).max() < 1e-10 * abs(K).max()


def test_cantilever_tip_rotation_has_the_right_hand_sign() -> None:
    # Beam theory: tip load P along +z on a strip along +x gives w'(L) = PL²/(2EI) > 0, and a
    # right-hand rotation about +y lifts −x, so θy = −w'(L). θz stays 0; θx (a twist) only
    # shows the one-sided diagonals of the mesh, at well under 0.1 % of the slope.
    L, b, t, E = 1.0, 0.1, 0.01, 1.0
    mesh = plate_mesh(16, 1, lx=L, ly=b)
    K, _ = assemble(mesh.nodes, mesh.triangles, E=E, nu=0.0, thickness=t)
    tip = mesh.nodes_where(x=L)
    F = np.zeros((len(mesh.nodes), 6))
    F[tip, 2] = 1.0 / len(tip)
    root = (6 * mesh.nodes_where(x=0.0)[:, None] + np.arange(6)).ravel()
    u = solve_static(K, F.ravel(), root).reshape(-1, 6)
    slope = L**2 / (2 * E * b * t**3 / 12)
    np.testing.assert_allclose(u[tip, 4], -slope, rtol=2e-3)
    assert np.abs(u[tip, 3]).max() < 1e-3 * slope
    assert np.abs(u[tip, 5]).max() < 1e-9 * slope


def test_scalar_and_per_element_thickness_agree() -> None:
    nodes, triangles = dome()
    K1, M1 = assemble(nodes, triangles, thickness=2.5e-3)
    K2, M2 = assemble(nodes, triangles, thickness=np.full(len(triangles), 2.5e-3))
    assert abs(K1 - K2).max() == 0
    assert abs(M1 - M2).max() == 0


def test_thickness_varies_per_element() -> None:
    nodes, triangles = dome()
    t = np.full(len(triangles), 2e-3)
    t[0] = 4e-3
    K_thin, _ = assemble(nodes, triangles, thickness=2e-3)
    K_var, _ = assemble(nodes, triangles, thickness=t)
    changed = np.unique(np.flatnonzero(abs(K_var - K_thin).max(axis=1).toarray()) // 6)
    np.testing.assert_array_equal(changed, np.sort(triangles[0]))


def test_rayleigh_gives_zeta_at_both_frequencies() -> None:
    nodes, triangles = dome(rng=np.random.default_rng(4))
    K, M = assemble(nodes, triangles)
    free = np.arange(6 * 6, K.shape[0])  # clamp nodes 0–5 (the first edge and one more)
    Kf, Mf = K[free][:, free].toarray(), M[free][:, free].toarray()
    omega2, phi = scipy.linalg.eigh(Kf, Mf)
    omega = np.sqrt(omega2)
    zeta, (i, j) = 0.05, (0, 5)
    D, alpha, beta = rayleigh(M, K, zeta, omega[i], omega[j])
    assert alpha == pytest.approx(2 * zeta * omega[i] * omega[j] / (omega[i] + omega[j]))
    assert beta == pytest.approx(2 * zeta / (omega[i] + omega[j]))
    assert abs(D - (alpha * M + beta * K)).max() == 0
    Df = D[free][:, free].toarray()
    # modal damping ratio of mode k: φᵀDφ / (2 ω φᵀMφ)
    ratios = np.einsum("ik,ij,jk->k", phi, Df, phi) / (2 * omega * np.einsum(
        "ik,ij,jk->k", phi, Mf, phi))
    assert ratios[i] == pytest.approx(zeta, rel=1e-8)
    assert ratios[j] == pytest.approx(zeta, rel=1e-8)
    assert np.all(ratios[i + 1:j] < zeta)  # in between it dips below ζ


def test_skin_defaults_are_physical() -> None:
    assert 0.1e6 <= assembly.SKIN_E <= 1e6
    assert 0.45 <= assembly.SKIN_NU < 0.5
    assert 1000 <= assembly.SKIN_DENSITY <= 1200
    assert 2e-3 <= assembly.SKIN_THICKNESS <= 5e-3


@pytest.mark.parametrize(
    ("nodes", "triangles", "match"),
    [
        (np.zeros((3, 2)), np.array([[0, 1, 2]]), "nodes must have shape"),
        (np.eye(3), np.array([0, 1, 2]), "triangles must have shape"),
        (np.eye(3), np.zeros((0, 3), dtype=int), "triangles must have shape"),
        (np.eye(3), np.array([[0.0, 1.0, 2.0]]), "integer"),
        (np.eye(3), np.array([[0, 1, 3]]), r"in \[0, 2\]"),
        (np.eye(3), np.array([[-1, 1, 2]]), r"in \[0, 2\]"),
        (np.eye(3), np.array([[0, 1, 1]]), "degenerate"),
    ],
)
def test_bad_meshes_raise(nodes: np.ndarray, triangles: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        assemble(nodes, triangles)


def test_bad_parameters_raise() -> None:
    nodes, triangles = np.eye(3), np.array([[0, 1, 2]])
    with pytest.raises(ValueError, match="Poisson"):
        assemble(nodes, triangles, nu=0.5)
    with pytest.raises(ValueError, match="Young"):
        assemble(nodes, triangles, E=-1.0)
    with pytest.raises(ValueError, match="thickness"):
        assemble(nodes, triangles, thickness=np.array([1e-3, 1e-3]))
    with pytest.raises(ValueError, match="mass"):
        assemble(nodes, triangles, mass="diagonal")
    with pytest.raises(ValueError, match="zeta"):
        rayleigh(sp.eye(2), sp.eye(2), -0.1, 1.0, 2.0)
    with pytest.raises(ValueError, match="omega"):
        rayleigh(sp.eye(2), sp.eye(2), 0.1, 0.0, 2.0)
