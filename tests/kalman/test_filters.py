"""make_filter: the four kinds on a simulated face — lag and noise against the true activations."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
from support.models import spd

from facetrack_cli.kalman.ctkf import riccati_gain, riccati_residual
from facetrack_cli.kalman.discrete import SteadyKalmanFilter, discretize
from facetrack_cli.kalman.filters import (
    KINDS,
    PredictiveFilter,
    group_delay,
    make_filter,
    zero_lag_lead,
)
from facetrack_cli.kalman.model import from_reduced

DT = 1 / 30
K_MUSCLES = 3
SIGMA = 0.05


def face_arrays(seed: int, k: int = K_MUSCLES) -> dict[str, np.ndarray]:
    """Muscle-basis reduced model whose deformation trails the activations by ~28 ms."""
    rng = np.random.default_rng(seed)
    M = spd(rng, 1e-3 * rng.uniform(1, 2, k))
    K = spd(rng, rng.uniform(1, 3, k))
    return {"M_r": M, "D_r": 0.03 * K + 2.0 * M, "K_r": K, "B_r": K.copy()}


def ramps(rng: np.random.Generator, N: int, k: int) -> np.ndarray:
    """Onset–hold–offset activations: holds of 0.2–1 s, ramps of 0.2–0.6 s to U(0, 1) levels."""
    t = np.arange(N) * DT
    a = np.empty((N, k))
    for j in range(k):
        knots_t, knots_v = [0.0], [0.0]
        while knots_t[-1] < t[-1]:
            hold, ramp = rng.uniform(0.2, 1.0), rng.uniform(0.2, 0.6)
            knots_t += [knots_t[-1] + hold, knots_t[-1] + hold + ramp]
            knots_v += [knots_v[-1], rng.uniform(0, 1)]
        a[:, j] = np.interp(t, knots_t, knots_v)
    return a


def deformation(arrays: dict[str, np.ndarray], a: np.ndarray) -> np.ndarray:
    """q(t_k) of M q̈ + D q̇ + K q = B a(t), a linear between frames (exact first-order hold)."""
    M, D, K, B = (arrays[key] for key in ("M_r", "D_r", "K_r", "B_r"))
    k = M.shape[0]
    Z, I = np.zeros((k, k)), np.eye(k)
    A = np.block([[Z, I], [-np.linalg.solve(M, K), -np.linalg.solve(M, D)]])
    G = np.vstack([Z, np.linalg.solve(M, B)])
    # x' = A x + G u, u' = slope (constant over the frame): expm of the augmented system.
    aug = np.zeros((4 * k, 4 * k))
    aug[: 2 * k, : 2 * k], aug[: 2 * k, 2 * k : 3 * k], aug[2 * k : 3 * k, 3 * k :] = A, G, I
    E = sla.expm(aug * DT)
    Phi, Gu, Gs = E[: 2 * k, : 2 * k], E[: 2 * k, 2 * k : 3 * k], E[: 2 * k, 3 * k :]
    x = np.zeros(2 * k)
    q = np.empty_like(a)
    for i in range(len(a)):
        q[i] = x[:k]
        if i + 1 < len(a):
            x = Phi @ x + Gu @ a[i] + Gs @ ((a[i + 1] - a[i]) / DT)
    return q


def lag_frames(estimate: np.ndarray, truth: np.ndarray, max_shift: int = 12) -> float:
    """Shift (frames) maximizing the pooled cross-correlation, refined by a parabola.

    Positive: the estimate trails the truth.
    """
    e, tr = estimate - estimate.mean(0), truth - truth.mean(0)
    shifts = np.arange(-max_shift, max_shift + 1)
    corr = np.array(
        [np.sum(e[s:] * tr[: len(tr) - s]) if s >= 0 else np.sum(e[:s] * tr[-s:]) for s in shifts]
    )
    i = int(np.argmax(corr))
    c0, c1, c2 = corr[i - 1], corr[i], corr[i + 1]
    return float(shifts[i] + 0.5 * (c0 - c2) / (c0 - 2 * c1 + c2))


def rmse(estimate: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean((estimate - truth) ** 2)))


def run(kind: str, arrays: dict, Y: np.ndarray, valid: np.ndarray, **opts: float) -> np.ndarray:
    f = make_filter(kind, arrays, np.full(Y.shape[1], SIGMA), DT, **opts)
    X = f.update(Y, valid)
    final = f.finish()
    return X if final is None else final


@pytest.fixture(scope="module")
def take() -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """60 s at 30 frames/s: true activations and Y = q + N(0, 0.05²)."""
    rng = np.random.default_rng(20)
    arrays = face_arrays(21)
    a = ramps(rng, 1800, K_MUSCLES)
    Y = deformation(arrays, a) + SIGMA * rng.standard_normal(a.shape)
    return arrays, a, Y


def test_lag_and_noise_of_each_kind(take: tuple) -> None:
    arrays, a, Y = take
    valid = np.ones(len(Y), bool)
    lag, err = {}, {}
    for kind in KINDS:
        X = run(kind, arrays, Y, valid)
        lag[kind], err[kind] = lag_frames(X, a), rmse(X, a)
    # Y observes q, which trails a by the tissue dynamics.
    assert 0.5 < lag["none"] < 1.2
    assert abs(lag["predictive"]) <= 1.0
    assert abs(lag["smooth"]) <= 0.25
    assert lag["ctkf"] > lag["predictive"] + 0.1
    for kind in ("ctkf", "predictive", "smooth"):
        assert err[kind] < 0.9 * err["none"], kind
    assert err["smooth"] < 0.5 * err["predictive"]


def test_on_the_face_models_reduced_dynamics() -> None:
    # The real reduced model: 17 channels, modes up to |λ|Δt ≈ 4·10³ at 30 frames/s.
    from facetrack_cli.fem.model import build_face_model

    reduced = build_face_model(resolution=0.5).reduced
    arrays = reduced.to_arrays()
    model = from_reduced(arrays, np.full(len(reduced.names), SIGMA), names=reduced.names)
    _, A_e = riccati_gain(model, DT)
    assert riccati_residual(model.A, model.C, model.Q, model.R * DT, A_e) < 1e-8
    rng = np.random.default_rng(22)
    a = ramps(rng, 900, model.k)
    Y = deformation(arrays, a) + SIGMA * rng.standard_normal(a.shape)
    valid = np.ones(len(Y), bool)
    lag = {kind: lag_frames(run(kind, arrays, Y, valid), a) for kind in KINDS}
    assert abs(lag["predictive"]) <= 1.0
    assert abs(lag["smooth"]) <= 0.25
    assert rmse(run("predictive", arrays, Y, valid), a) < 0.9 * rmse(Y, a)


def test_lead_removes_lag(take: tuple) -> None:
    arrays, a, Y = take
    valid = np.ones(len(Y), bool)
    unpredicted = lag_frames(run("predictive", arrays, Y, valid, lead=0.0), a)
    predicted = lag_frames(run("predictive", arrays, Y, valid), a)
    assert predicted < unpredicted - 0.2


@pytest.mark.parametrize("kind", KINDS)
def test_held_expression_is_reached(kind: str) -> None:
    # Static gain I: a constant Y = a settles to â ≈ a (the prior's pull toward 0 < 1 %).
    a = np.array([0.3, 0.9])
    f = make_filter(kind, face_arrays(10, k=2), np.full(2, SIGMA), DT)
    X = f.update(np.tile(a, (300, 1)), np.ones(300, bool))
    final = f.finish()
    X = X if final is None else final
    np.testing.assert_allclose(X[-1], a, rtol=0.01)
    np.testing.assert_allclose(f.last_q[-1], a, rtol=0.01)


def test_none_passes_y_through() -> None:
    Y = np.random.default_rng(0).standard_normal((5, 2))
    valid = np.array([True, False, True, True, False])
    f = make_filter("none", face_arrays(1, k=2), np.full(2, 0.1), DT)
    X = f.update(Y, valid)
    np.testing.assert_array_equal(X[valid], Y[valid])
    assert np.all(np.isnan(X[~valid]))
    np.testing.assert_array_equal(f.last_q, X)
    assert f.finish() is None


@pytest.mark.parametrize("kind", KINDS)
def test_chunked_equals_one_shot(kind: str) -> None:
    arrays = face_arrays(2, k=2)
    rng = np.random.default_rng(3)
    Y = rng.random((120, 2))
    valid = rng.random(120) > 0.2
    Y[~valid] = np.nan
    whole = make_filter(kind, arrays, np.full(2, 0.05), DT)
    rows = whole.update(Y, valid)
    q_rows = whole.last_q
    chunked = make_filter(kind, arrays, np.full(2, 0.05), DT)
    parts, q_parts = [], []
    for a, b in [(0, 1), (1, 50), (50, 51), (51, 120)]:
        parts.append(chunked.update(Y[a:b], valid[a:b]))
        q_parts.append(chunked.last_q)
    np.testing.assert_array_equal(np.concatenate(parts), rows)
    np.testing.assert_array_equal(np.concatenate(q_parts), q_rows)
    assert rows.shape == q_rows.shape == (120, 2)
    final_whole, final_chunked = whole.finish(), chunked.finish()
    if kind == "smooth":
        assert final_whole is not None and final_chunked is not None
        np.testing.assert_array_equal(final_chunked, final_whole)
        assert final_whole.shape == whole.last_q.shape == (120, 2)
    else:
        assert final_whole is None


def test_predictive_without_lead_is_the_discrete_filter() -> None:
    arrays = face_arrays(4, k=2)
    Y = np.random.default_rng(5).random((50, 2))
    valid = np.ones(50, bool)
    model = from_reduced(arrays, np.full(2, 0.05))
    expected = SteadyKalmanFilter(discretize(model, DT)).update(Y, valid)
    f = make_filter("predictive", arrays, np.full(2, 0.05), DT, lead=0.0)
    np.testing.assert_allclose(f.update(Y, valid), expected[:, model.part("a")], atol=1e-12)
    np.testing.assert_allclose(f.last_q, expected[:, model.part("q")], atol=1e-12)


def test_group_delay_matches_the_phase_of_the_frequency_response() -> None:
    model = from_reduced(face_arrays(6), np.full(K_MUSCLES, SIGMA))
    predictive = PredictiveFilter(model, DT, lead=0.02)
    dm, gain = predictive.filter.dm, predictive.filter.gain
    k, n = model.k, model.n
    mech = slice(0, 2 * k)
    w = 1e-3  # rad/s
    H_t = model.C[:, mech] @ np.linalg.solve(
        1j * w * np.eye(2 * k) - model.A[mech, mech], model.A[mech, model.part("a")]
    )
    F = (np.eye(n) - gain.K @ dm.C) @ dm.A
    H_f = np.linalg.solve(np.eye(n) - F * np.exp(-1j * w * DT), gain.K)
    T = predictive.E @ H_f @ H_t
    expected = -np.angle(np.trace(T)) / w
    np.testing.assert_allclose(group_delay(model, dm, gain, 0.02), expected, rtol=1e-4)


def test_default_lead_zeroes_the_group_delay() -> None:
    model = from_reduced(face_arrays(7), np.full(K_MUSCLES, SIGMA))
    f = PredictiveFilter(model, DT)
    dm, gain = f.filter.dm, f.filter.gain
    assert 0 < f.lead < 0.3
    assert group_delay(model, dm, gain, 0.0) > 0.01
    assert abs(group_delay(model, dm, gain, f.lead)) < 1e-5
    # Without a rate state a prediction cannot advance a ramp: no lead.
    first_order = from_reduced(face_arrays(7), np.full(K_MUSCLES, SIGMA), rate_tau=None)
    dm1 = discretize(first_order, DT)
    assert zero_lag_lead(first_order, dm1, SteadyKalmanFilter(dm1).gain) == 0.0


def test_options_reach_the_model() -> None:
    arrays = face_arrays(8, k=2)
    f = make_filter("predictive", arrays, np.full(2, 0.05), DT, rate_tau=None, lead=0.01)
    assert isinstance(f, PredictiveFilter)
    assert f.model.blocks == ("q", "qdot", "a") and f.lead == 0.01


@pytest.mark.parametrize(
    ("kind", "opts", "message"),
    [
        ("kalman", {}, "filter kind"),
        ("ctkf", {"gain": 1.0}, "unknown option"),
        ("predictive", {"lead": -0.1}, "lead"),
    ],
)
def test_bad_requests_are_refused(kind: str, opts: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        make_filter(kind, face_arrays(9, k=2), np.full(2, 0.05), DT, **opts)


@pytest.mark.parametrize("kind", KINDS)
def test_bad_noise_or_interval_is_refused(kind: str) -> None:
    with pytest.raises(ValueError, match="R_diag"):
        make_filter(kind, face_arrays(11, k=2), np.float64(0.05), DT)
    with pytest.raises(ValueError, match="dt"):
        make_filter(kind, face_arrays(11, k=2), np.full(2, 0.05), 0.0)
