"""Tests of the CST + DKT shell element against exact fields and invariants."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from facetrack_cli.fem import shell
from facetrack_cli.fem.verify import patch_test_residual

E, NU = 2.0e5, 0.3
# Deterministic examples and no example database on disk: same inputs every run.
HYPOTHESIS = settings(deadline=None, derandomize=True, database=None)

coords = arrays(np.float64, (3, 3), elements=st.floats(-1.0, 1.0))


def well_shaped(P: np.ndarray) -> bool:
    """Shell-like triangles: edges well above the 0.05 thickness, area ≥ 5 % of longest edge²."""
    area = 0.5 * np.linalg.norm(np.cross(P[1] - P[0], P[2] - P[0]))
    longest = max(np.linalg.norm(P[i] - P[i - 1]) for i in range(3))
    return bool(longest > 0.3 and area > 0.05 * longest**2)


shapes = coords.filter(well_shaped)


def rigid_modes(P: np.ndarray) -> np.ndarray:
    """The 6 rigid-body motions (18, 6) of a triangle: u = t + ω × (p − c), θ = ω."""
    c = P.mean(axis=0)
    modes = np.zeros((3, 6, 6))
    for k in range(3):
        modes[:, k, k] = 1.0
        omega = np.eye(3)[k]
        modes[:, :3, 3 + k] = np.cross(omega, P - c)
        modes[:, 3 + k, 3 + k] = 1.0
    return modes.reshape(18, 6)


def element_K(P: np.ndarray, t: float = 0.05, drilling: bool = True) -> np.ndarray:
    return shell.shell_stiffness(P[None], E, NU, np.array([t]), drilling)[0]


@settings(HYPOTHESIS, max_examples=40)
@given(shapes)
def test_free_element_has_exactly_the_six_rigid_modes(P: np.ndarray) -> None:
    K = element_K(P)
    ev = np.linalg.eigvalsh(K)
    assert np.sum(np.abs(ev) < 1e-10 * ev.max()) == 6
    assert np.abs(K @ rigid_modes(P)).max() < 1e-12 * np.abs(K).max()
    ev_no_drill = np.linalg.eigvalsh(element_K(P, drilling=False))
    assert np.sum(np.abs(ev_no_drill) < 1e-10 * ev_no_drill.max()) == 9


@settings(HYPOTHESIS, max_examples=40)
@given(shapes, st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_cst_reproduces_constant_strain(P: np.ndarray, ex: float, ey: float, gxy: float) -> None:
    _, xy, _ = shell.local_frames(P[None])
    x, y = xy[0, :, 0], xy[0, :, 1]
    # u = ex·x + ½gxy·y, v = ey·y + ½gxy·x + a rigid part  →  strain (ex, ey, gxy)
    u = ex * x + 0.5 * gxy * y + 0.3 - 0.2 * y
    v = ey * y + 0.5 * gxy * x - 0.1 + 0.2 * x
    B, _ = shell.cst_strain_matrix(xy)
    np.testing.assert_allclose(B[0] @ np.column_stack([u, v]).ravel(), [ex, ey, gxy],
                               atol=1e-12)


@settings(HYPOTHESIS, max_examples=40)
@given(shapes, arrays(np.float64, 3, elements=st.floats(-1.0, 1.0)),
       st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_dkt_reproduces_constant_curvature(P: np.ndarray, k: np.ndarray, s: float,
                                           r: float) -> None:
    kxx, kyy, kxy = k
    _, xy, _ = shell.local_frames(P[None])
    x, y = xy[0, :, 0], xy[0, :, 1]
    w = 0.5 * kxx * x**2 + 0.5 * kyy * y**2 + kxy * x * y + 0.1 * x - 0.2 * y + 0.05
    theta_x = kyy * y + kxy * x - 0.2  # ∂w/∂y
    theta_y = -(kxx * x + kxy * y + 0.1)  # −∂w/∂x
    u = np.column_stack([w, theta_x, theta_y]).ravel()
    xi, eta = s * (1 - r), r * s  # any point of the triangle
    B = shell.dkt_curvature_matrix(xy, xi, eta)[0]
    # κ = (βx,x, βy,y, βx,y + βy,x) with βx = −w,x, βy = −w,y
    np.testing.assert_allclose(B @ u, [-kxx, -kyy, -2 * kxy], atol=1e-11)


@pytest.mark.parametrize("field", ["membrane", "bending"])
@pytest.mark.parametrize("rotvec", [None, [0.9, 0.3, -1.2]])
def test_patch_tests_on_a_distorted_patch(field: str, rotvec: list[float] | None) -> None:
    rotation = None if rotvec is None else Rotation.from_rotvec(rotvec).as_matrix()
    assert patch_test_residual(field, rotation) < 1e-12


@settings(HYPOTHESIS, max_examples=25)
@given(shapes)
def test_stiffness_and_mass_are_symmetric(P: np.ndarray) -> None:
    K = element_K(P)
    np.testing.assert_allclose(K, K.T, rtol=0, atol=1e-13 * np.abs(K).max())
    for kind in ("lumped", "consistent"):
        Me = shell.shell_mass(P[None], np.array([0.05]), 1000.0, kind)[0]
        np.testing.assert_array_equal(Me, Me.T)
        assert np.linalg.eigvalsh(Me).min() > 0


@settings(HYPOTHESIS, max_examples=25)
@given(shapes, arrays(np.float64, 3, elements=st.floats(-3.0, 3.0)),
       arrays(np.float64, 3, elements=st.floats(-2.0, 2.0)))
def test_element_stiffness_rotates_with_the_element(P: np.ndarray, rotvec: np.ndarray,
                                                    shift: np.ndarray) -> None:
    Q = Rotation.from_rotvec(rotvec).as_matrix()
    Lam = np.kron(np.eye(6), Q)  # every translation and rotation triple turns with Q
    K = element_K(P)
    K_moved = element_K(P @ Q.T + shift)
    np.testing.assert_allclose(K_moved, Lam @ K @ Lam.T, rtol=0, atol=1e-10 * np.abs(K).max())


@settings(HYPOTHESIS, max_examples=25)
@given(shapes)
def test_stiffness_does_not_depend_on_corner_order(P: np.ndarray) -> None:
    K = element_K(P)
    for order in ([1, 2, 0], [0, 2, 1]):  # cyclic shift; reversed orientation (flipped normal)
        dofs = (6 * np.array(order)[:, None] + np.arange(6)).ravel()
        np.testing.assert_allclose(element_K(P[order]), K[np.ix_(dofs, dofs)], rtol=0,
                                   atol=1e-10 * np.abs(K).max())


def test_drilling_spring_is_a_thousandth_of_the_bending_rotations() -> None:
    _, xy, _ = shell.local_frames(np.array([[[0.0, 0, 0], [1, 0, 0], [0.2, 0.8, 0]]]))
    t = np.array([0.05])
    K = shell.local_stiffness(xy, t, E, NU)[0]
    K_b = shell.dkt_stiffness(xy, t, shell.plane_stress_matrix(E, NU))[0]
    mean_rotation = np.diagonal(K_b)[[1, 2, 4, 5, 7, 8]].mean()
    # θz enters only through k_d (θz − ω)², so its diagonal is k_d itself.
    np.testing.assert_allclose(np.diagonal(K)[5::6], 1e-3 * mean_rotation, rtol=1e-12)


@pytest.mark.parametrize("kind", ["lumped", "consistent"])
def test_mass_totals(kind: str) -> None:
    P = np.array([[[0.0, 0, 0], [0.3, 0, 0.1], [0.0, 0.2, 0]]])
    area = 0.5 * np.linalg.norm(np.cross(P[0, 1] - P[0, 0], P[0, 2] - P[0, 0]))
    rho, t = 1100.0, 0.004
    Me = shell.shell_mass(P, np.array([t]), rho, kind)[0]
    ones_x = np.tile([1.0, 0, 0, 0, 0, 0], 3)
    assert ones_x @ Me @ ones_x == pytest.approx(rho * t * area, rel=1e-12)
    np.testing.assert_allclose(np.diagonal(Me)[3::6], rho * t**3 * area / 36, rtol=1e-12)


def test_plane_stress_matrix() -> None:
    C = shell.plane_stress_matrix(1.0, 0.25)
    np.testing.assert_allclose(C, np.array([[1, 0.25, 0], [0.25, 1, 0], [0, 0, 0.375]]) / 0.9375)


TRIANGLE = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]])


@pytest.mark.parametrize(
    ("E_", "nu", "match"),
    [(0.0, 0.3, "Young"), (-1.0, 0.3, "Young"), (np.nan, 0.3, "Young"),
     (1.0, 0.5, "Poisson"), (1.0, -1.0, "Poisson"), (1.0, 0.7, "Poisson")],
)
def test_bad_material_raises(E_: float, nu: float, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        shell.shell_stiffness(TRIANGLE, E_, nu, np.array([0.01]))


@pytest.mark.parametrize("t", [0.0, -0.01, [0.01, 0.01], np.nan])
def test_bad_thickness_raises(t: object) -> None:
    with pytest.raises(ValueError, match="thickness"):
        shell.element_thickness(t, 1)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "P",
    [
        [[0.0, 0, 0], [1, 0, 0], [2, 0, 0]],  # collinear
        [[0.0, 0, 0], [1, 1, 1], [1, 1, 1]],  # repeated corner
        [[0.0, 0, 0], [1, 0, 0], [1e-14, 1e-14, 0]],  # needle
    ],
)
def test_degenerate_triangle_raises(P: list[list[float]]) -> None:
    with pytest.raises(ValueError, match="degenerate"):
        shell.shell_stiffness(np.array([P]), 1.0, 0.3, np.array([0.01]))


def test_bad_mass_arguments_raise() -> None:
    with pytest.raises(ValueError, match="density"):
        shell.shell_mass(TRIANGLE, np.array([0.01]), 0.0)
    with pytest.raises(ValueError, match="lumped"):
        shell.shell_mass(TRIANGLE, np.array([0.01]), 1.0, "diagonal")
