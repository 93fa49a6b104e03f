"""The paper's continuous-time filter: Riccati solution, gain, exact frame-rate integration."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.integrate import solve_ivp
from support.models import tissue_arrays

from facetrack_cli.kalman.ctkf import (
    ContinuousKalmanFilter,
    riccati_gain,
    riccati_residual,
    solve_filter_care,
)
from facetrack_cli.kalman.model import ContinuousModel, from_reduced

DT = 1 / 30


def face_like(
    seed: int, k: int = 3, mass: float = 1e-3, rate_tau: float | None = 0.3
) -> ContinuousModel:
    """Random muscle-basis model; ``mass`` 1e-3 gives tissue lag ~30 ms, 1e-8 modes at ~10⁴/s."""
    rng = np.random.default_rng(seed)
    arrays = tissue_arrays(rng, k, mass)
    return from_reduced(arrays, rng.uniform(0.02, 0.1, k), rate_tau=rate_tau)


@pytest.mark.parametrize(
    ("mass", "rate_tau"), [(1e-3, 0.3), (1e-3, None), (1e-8, 0.3), (1e-8, None)]
)
def test_riccati_residual_is_zero_and_filter_stable(mass: float, rate_tau: float | None) -> None:
    model = face_like(0, mass=mass, rate_tau=rate_tau)
    L, A_e = riccati_gain(model, DT)
    A_m = model.R * DT
    assert riccati_residual(model.A, model.C, model.Q, A_m, A_e) < 1e-8
    assert np.max(np.linalg.eigvals(model.A - L @ model.C).real) < 0
    np.testing.assert_allclose(L, A_e @ model.C.T @ np.linalg.inv(A_m), rtol=1e-10)
    np.testing.assert_array_equal(A_e, A_e.T)
    assert np.min(np.linalg.eigvalsh(A_e)) > -1e-12 * np.abs(A_e).max()


def test_riccati_solution_matches_scipy() -> None:
    model = face_like(1)
    A_m = model.R * DT
    P = sla.solve_continuous_are(model.A.T, model.C.T, model.Q, A_m)
    A_e = solve_filter_care(model.A, model.C, model.Q, A_m)
    np.testing.assert_allclose(A_e, P, rtol=1e-7, atol=1e-10 * np.abs(P).max())


def test_scalar_riccati_closed_form() -> None:
    # ẋ = −a x + w, y = x + v: P² / r + 2 a P − q = 0.
    a, q, r = 2.0, 3.0, 0.5
    P = solve_filter_care(np.array([[-a]]), np.eye(1), np.array([[q]]), np.array([[r]]))
    np.testing.assert_allclose(P[0, 0], -a * r + np.sqrt(a**2 * r**2 + q * r), rtol=1e-13)


def integrate(
    f: Callable[[float, np.ndarray], np.ndarray], x0: np.ndarray, jac: np.ndarray
) -> np.ndarray:
    """x(Δt) of ẋ = f(t, x) by an implicit integrator at tight tolerances."""
    sol = solve_ivp(f, (0, DT), x0, method="Radau", jac=jac, rtol=1e-11, atol=1e-13)
    return sol.y[:, -1]


@pytest.mark.parametrize("mass", [1e-3, 1e-8])
def test_frame_step_integrates_the_filter_equation_exactly(mass: float) -> None:
    model = face_like(2, k=2, mass=mass)
    rng = np.random.default_rng(3)
    x0, y = rng.standard_normal(model.n), rng.standard_normal(model.k)
    ctkf = ContinuousKalmanFilter(model, DT)
    ctkf.x = x0.copy()
    L, C, A = ctkf.L, model.C, model.A
    got = ctkf.update(y[None, :], np.array([True]))[0]
    # dX̂/dt = A X̂ + L (Y − C X̂), Y held over the frame (paper eq. 2)
    expected = integrate(lambda _t, x: A @ x + L @ (y - C @ x), x0, A - L @ C)
    np.testing.assert_allclose(got, expected, atol=1e-8 * np.abs(expected).max())
    # A missing frame: the noise-free dynamics alone.
    ctkf.x = x0.copy()
    got = ctkf.update(np.full((1, model.k), np.nan), np.array([False]))[0]
    expected = integrate(lambda _t, x: A @ x, x0, A)
    np.testing.assert_allclose(got, expected, atol=1e-8 * np.abs(expected).max())


def test_constant_measurement_is_reached_at_rest() -> None:
    # The muscle basis has static gain I: held Y = a settles to q̂ = â = a.
    model = face_like(4, rate_tau=None)
    a = np.array([0.2, 0.5, 0.9])
    X = ContinuousKalmanFilter(model, DT).update(np.tile(a, (600, 1)), np.ones(600, bool))
    np.testing.assert_allclose(X[-1, model.part("q")], a, atol=0.05)
    steady = X[-1]
    np.testing.assert_allclose(X[-2], steady, atol=1e-9)


def test_chunked_equals_one_shot() -> None:
    model = face_like(5)
    rng = np.random.default_rng(6)
    Y = rng.standard_normal((90, model.k))
    valid = rng.random(90) > 0.3
    whole = ContinuousKalmanFilter(model, DT).update(Y, valid)
    f = ContinuousKalmanFilter(model, DT)
    parts = [f.update(Y[a:b], valid[a:b]) for a, b in [(0, 10), (10, 11), (11, 90)]]
    np.testing.assert_array_equal(np.concatenate(parts), whole)


def test_bad_interval_is_refused() -> None:
    with pytest.raises(ValueError, match="dt"):
        riccati_gain(face_like(7), 0.0)
