"""Exact discretization and the steady discrete filter, against independent oracles."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.integrate import quad_vec, solve_ivp
from support.models import simulate, tissue_arrays

from facetrack_cli.kalman.discrete import (
    DiscreteModel,
    SteadyKalmanFilter,
    discretize,
    steady_gain,
    transition,
    van_loan,
    zero_order_hold,
)
from facetrack_cli.kalman.model import ContinuousModel, from_reduced

DT = 1 / 30


def face_like(seed: int, k: int = 2, mass: float = 1e-3) -> ContinuousModel:
    """Random muscle-basis model; ``mass`` 1e-3 gives tissue lag ~30 ms, 1e-8 modes at ~10⁴/s."""
    rng = np.random.default_rng(seed)
    return from_reduced(tissue_arrays(rng, k, mass), np.full(k, 0.05))


def lyapunov_ode(A: np.ndarray, Q: np.ndarray, dt: float) -> np.ndarray:
    """Integrate Ṗ = A P + P Aᵀ + Q from P(0) = 0 over dt: the noise covariance Q_d."""
    n = A.shape[0]

    def rhs(_t: float, p: np.ndarray) -> np.ndarray:
        P = p.reshape(n, n)
        return (A @ P + P @ A.T + Q).ravel()

    sol = solve_ivp(rhs, (0, dt), np.zeros(n * n), method="DOP853", rtol=1e-11, atol=1e-14)
    return sol.y[:, -1].reshape(n, n)


def noise_quadrature(A: np.ndarray, Q: np.ndarray, dt: float) -> np.ndarray:
    """∫₀^Δt e^{As} Q e^{Aᵀs} ds by adaptive quadrature."""

    def integrand(s: float) -> np.ndarray:
        E = sla.expm(A * s)
        return E @ Q @ E.T

    result, _ = quad_vec(integrand, 0, dt, epsabs=1e-15, epsrel=1e-12)
    return np.asarray(result)


def propagate(A: np.ndarray, x0: np.ndarray, dt: float, method: str) -> np.ndarray:
    stiff = {"jac": A} if method == "Radau" else {}
    sol = solve_ivp(
        lambda _t, x: A @ x, (0, dt), x0, method=method, rtol=1e-12, atol=1e-14, **stiff
    )
    return sol.y[:, -1]


def test_van_loan_matches_integration_and_quadrature() -> None:
    model = face_like(0)
    A_d, Q_d = van_loan(model.A, model.Q, DT)
    x0 = np.random.default_rng(1).standard_normal(model.n)
    np.testing.assert_allclose(A_d @ x0, propagate(model.A, x0, DT, "DOP853"), atol=1e-10)
    scale = np.abs(Q_d).max()
    np.testing.assert_allclose(Q_d, noise_quadrature(model.A, model.Q, DT), atol=1e-9 * scale)
    np.testing.assert_allclose(Q_d, lyapunov_ode(model.A, model.Q, DT), atol=1e-9 * scale)
    np.testing.assert_array_equal(Q_d, Q_d.T)
    assert np.min(np.linalg.eigvalsh(Q_d)) > -1e-12 * scale


def test_van_loan_stays_accurate_with_very_fast_modes() -> None:
    model = face_like(2, mass=1e-8)
    # ‖A‖Δt ~ 10⁶: the direct Van Loan exponent would hold e^{+|λ|Δt}.
    assert np.linalg.norm(model.A, 1) * DT > 1e5
    assert np.max(np.abs(np.linalg.eigvals(model.A))) * DT > 100
    A_d, Q_d = van_loan(model.A, model.Q, DT)
    assert np.all(np.isfinite(A_d)) and np.all(np.isfinite(Q_d))
    x0 = np.random.default_rng(3).standard_normal(model.n)
    expected = propagate(model.A, x0, DT, "Radau")
    np.testing.assert_allclose(A_d @ x0, expected, atol=1e-8 * np.abs(x0).max())
    reference = noise_quadrature(model.A, model.Q, DT)
    np.testing.assert_allclose(Q_d, reference, atol=1e-8 * np.abs(reference).max())


@pytest.mark.parametrize("mass", [1e-3, 1e-8])
def test_zero_order_hold_matches_integration(mass: float) -> None:
    model = face_like(4, mass=mass)
    rng = np.random.default_rng(5)
    G = rng.standard_normal((model.n, 2))
    x0, u = rng.standard_normal(model.n), rng.standard_normal(2)
    Phi, Gamma = zero_order_hold(model.A, G, DT)
    sol = solve_ivp(
        lambda _t, x: model.A @ x + G @ u,
        (0, DT),
        x0,
        method="Radau",
        jac=model.A,
        rtol=1e-12,
        atol=1e-14,
    )
    np.testing.assert_allclose(Phi @ x0 + Gamma @ u, sol.y[:, -1], atol=1e-8)
    np.testing.assert_allclose(transition(model.A, DT), Phi, atol=1e-12)


def test_steady_gain_matches_scipy_dare() -> None:
    dm = discretize(face_like(6), DT)
    gain = steady_gain(dm)
    P = sla.solve_discrete_are(dm.A.T, dm.C.T, dm.Q, dm.R)
    np.testing.assert_allclose(gain.P_pred, P, rtol=1e-8, atol=1e-12 * np.abs(P).max())


def dare_residual(dm: DiscreteModel, P: np.ndarray) -> float:
    """Relative residual of P = A P Aᵀ − A P Cᵀ (C P Cᵀ + R)⁻¹ C P Aᵀ + Q."""
    A, C, Q, R = dm.A, dm.C, dm.Q, dm.R
    APA = A @ P @ A.T
    correction = A @ P @ C.T @ np.linalg.solve(C @ P @ C.T + R, C @ P @ A.T)
    terms = [APA, correction, Q, P]
    return float(np.linalg.norm(APA - correction + Q - P) / sum(map(np.linalg.norm, terms)))


@pytest.mark.parametrize("mass", [1e-3, 1e-8])
def test_dare_residual_is_zero(mass: float) -> None:
    dm = discretize(face_like(7, mass=mass), DT)
    gain = steady_gain(dm)
    assert dare_residual(dm, gain.P_pred) < 1e-12
    closed_loop = (np.eye(dm.A.shape[0]) - gain.K @ dm.C) @ dm.A
    assert np.max(np.abs(np.linalg.eigvals(closed_loop))) < 1


def textbook_kalman(
    dm: DiscreteModel, Y: np.ndarray, P0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Plain time-varying Kalman filter from x̂₀ = 0: filtered states and the last prior P."""
    x, P = np.zeros(dm.A.shape[0]), P0
    out = []
    for y in Y:
        S = dm.C @ P @ dm.C.T + dm.R
        K = P @ dm.C.T @ np.linalg.inv(S)
        x = x + K @ (y - dm.C @ x)
        P = (np.eye(len(x)) - K @ dm.C) @ P
        out.append(x)
        x = dm.A @ x
        P = dm.A @ P @ dm.A.T + dm.Q
    return np.array(out), P


def test_steady_filter_agrees_with_textbook_filter_once_converged() -> None:
    dm = discretize(face_like(8), DT)
    _, Y = simulate(dm, 400, np.random.default_rng(9))
    reference, P_last = textbook_kalman(dm, Y, sla.solve_discrete_lyapunov(dm.A, dm.Q))
    steady = SteadyKalmanFilter(dm)
    X = steady.update(Y, np.ones(len(Y), bool))
    gain = steady_gain(dm)
    np.testing.assert_allclose(P_last, gain.P_pred, rtol=1e-6, atol=1e-10)
    # The start-up transients differ; they die out with the closed-loop poles.
    assert np.abs(X[:5] - reference[:5]).max() > 1e-3
    np.testing.assert_allclose(X[-50:], reference[-50:], atol=1e-8)


def test_missing_frames_are_predicted_only() -> None:
    dm = discretize(face_like(10), DT)
    _, Y = simulate(dm, 60, np.random.default_rng(11))
    valid = np.ones(60, bool)
    valid[20:30] = False
    Y[20:30] = np.nan
    X = SteadyKalmanFilter(dm).update(Y, valid)
    for i in range(20, 30):
        np.testing.assert_allclose(X[i], dm.A @ X[i - 1], atol=1e-14)
    assert np.all(np.isfinite(X))
    # A missing frame is the same as not updating: drop the rows, keep the predictions.
    gain = steady_gain(dm)
    x = X[19]
    for _ in range(11):
        x = dm.A @ x
    expected = x + gain.K @ (Y[30] - dm.C @ x)
    np.testing.assert_allclose(X[30], expected, atol=1e-12)


def test_chunked_equals_one_shot() -> None:
    dm = discretize(face_like(12), DT)
    _, Y = simulate(dm, 100, np.random.default_rng(13))
    valid = np.random.default_rng(14).random(100) > 0.2
    whole = SteadyKalmanFilter(dm).update(Y, valid)
    chunked_filter = SteadyKalmanFilter(dm)
    parts = [chunked_filter.update(Y[a:b], valid[a:b]) for a, b in [(0, 1), (1, 37), (37, 100)]]
    np.testing.assert_array_equal(np.concatenate(parts), whole)


@pytest.mark.parametrize(
    ("Y", "valid", "message"),
    [
        (np.zeros((3, 3)), np.ones(3, bool), "Y: expected shape"),
        (np.zeros((3, 2)), np.ones(3), "valid"),
        (np.zeros((3, 2)), np.ones(2, bool), "valid"),
        (np.full((3, 2), np.nan), np.ones(3, bool), "non-finite"),
    ],
)
def test_bad_measurements_are_refused(Y: np.ndarray, valid: np.ndarray, message: str) -> None:
    f = SteadyKalmanFilter(discretize(face_like(15), DT))
    with pytest.raises(ValueError, match=message):
        f.update(Y, valid)


def test_bad_interval_is_refused() -> None:
    with pytest.raises(ValueError, match="dt"):
        van_loan(-np.eye(2), np.eye(2), 0.0)
