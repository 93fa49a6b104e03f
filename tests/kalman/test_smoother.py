"""RTS smoothing: against a textbook implementation, error below the filter's, gaps, chunks."""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from support.models import simulate, tissue_arrays

from facetrack_cli.kalman.discrete import DiscreteModel, discretize
from facetrack_cli.kalman.model import from_reduced
from facetrack_cli.kalman.smoother import RTSSmoother

DT = 1 / 30


def face_like(seed: int, k: int = 2, mass: float = 1e-3) -> DiscreteModel:
    """Random muscle-basis model at 30 frames/s; ``mass`` 1e-8 puts modes at ~10⁴/s."""
    rng = np.random.default_rng(seed)
    arrays = tissue_arrays(rng, k, mass)
    return discretize(from_reduced(arrays, np.full(k, 0.05)), DT)


def textbook_rts(dm: DiscreteModel, Y: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, ...]:
    """Time-varying Kalman filter from the stationary prior, then the RTS backward pass."""
    A, C, Q, R = dm.A, dm.C, dm.Q, dm.R
    n = A.shape[0]
    x, P = np.zeros(n), sla.solve_discrete_lyapunov(A, Q)
    xf, Pf, xp, Pp = [], [], [], []
    for y, ok in zip(Y, valid, strict=True):
        xp.append(x)
        Pp.append(P)
        if ok:
            K = P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
            x = x + K @ (y - C @ x)
            P = (np.eye(n) - K @ C) @ P
        xf.append(x)
        Pf.append(P)
        x, P = A @ x, A @ P @ A.T + Q
    xs = list(xf)
    for i in range(len(Y) - 2, -1, -1):
        G = Pf[i] @ A.T @ np.linalg.inv(Pp[i + 1])
        xs[i] = xf[i] + G @ (xs[i + 1] - xp[i + 1])
    return np.array(xf), np.array(xs)


def gappy(N: int, rng: np.random.Generator) -> np.ndarray:
    valid = rng.random(N) > 0.1
    valid[N // 2 : N // 2 + 15] = False
    return valid


def test_smoother_agrees_with_textbook_rts() -> None:
    dm = face_like(0)
    rng = np.random.default_rng(1)
    _, Y = simulate(dm, 300, rng)
    valid = gappy(300, rng)
    Y[~valid] = np.nan
    smoother = RTSSmoother(dm)
    filtered = smoother.update(Y, valid)
    smoothed = smoother.finish()
    ref_filtered, ref_smoothed = textbook_rts(dm, np.where(valid[:, None], Y, 0.0), valid)
    scale = np.abs(ref_smoothed).max()
    np.testing.assert_allclose(filtered, ref_filtered, atol=1e-7 * scale)
    np.testing.assert_allclose(smoothed, ref_smoothed, atol=1e-7 * scale)


def test_smoother_error_is_below_filter_error() -> None:
    dm = face_like(2)
    rng = np.random.default_rng(3)
    X, Y = simulate(dm, 2000, rng)
    valid = np.ones(len(Y), bool)
    smoother = RTSSmoother(dm)
    filtered = smoother.update(Y, valid)
    smoothed = smoother.finish()
    for block in (slice(0, 2), slice(4, 6)):  # q and a
        rmse_f = np.sqrt(np.mean((filtered[:, block] - X[:, block]) ** 2))
        rmse_s = np.sqrt(np.mean((smoothed[:, block] - X[:, block]) ** 2))
        assert rmse_s < 0.8 * rmse_f


def test_gap_is_bridged_from_both_sides() -> None:
    # Monte Carlo over takes with a 20-frame gap: inside it the filter only predicts, the
    # smoother also hears the frames after it.
    dm = face_like(4)
    rng = np.random.default_rng(5)
    gap = slice(100, 120)
    qa = np.r_[0:2, 4:6]  # the q and a blocks
    sq_f = sq_s = 0.0
    for _ in range(40):
        X, Y = simulate(dm, 160, rng)
        valid = np.ones(160, bool)
        valid[gap] = False
        Y[gap] = np.nan
        smoother = RTSSmoother(dm)
        filtered = smoother.update(Y, valid)
        smoothed = smoother.finish()
        assert np.all(np.isfinite(smoothed))
        sq_f += np.mean((filtered[gap][:, qa] - X[gap][:, qa]) ** 2)
        sq_s += np.mean((smoothed[gap][:, qa] - X[gap][:, qa]) ** 2)
    assert sq_s < 0.5 * sq_f


def test_only_transients_keep_their_own_gains() -> None:
    dm = face_like(5)
    _, Y = simulate(dm, 3000, np.random.default_rng(6))
    valid = np.ones(3000, bool)
    valid[1500:1530] = False
    smoother = RTSSmoother(dm)
    smoother.update(Y, valid)
    # The start (~70 frames) and the gap with the frames after it, not the whole take.
    assert smoother.transient_frames < 150


def test_chunked_equals_one_shot() -> None:
    dm = face_like(6)
    rng = np.random.default_rng(7)
    _, Y = simulate(dm, 200, rng)
    valid = gappy(200, rng)
    whole = RTSSmoother(dm)
    whole.update(Y, valid)
    chunked = RTSSmoother(dm)
    for a, b in [(0, 7), (7, 8), (8, 150), (150, 200)]:
        chunked.update(Y[a:b], valid[a:b])
    np.testing.assert_array_equal(chunked.finish(), whole.finish())


def test_fast_modes_reach_the_steady_state() -> None:
    dm = face_like(8, mass=1e-8)
    _, Y = simulate(dm, 1000, np.random.default_rng(9))
    smoother = RTSSmoother(dm)
    smoother.update(Y, np.ones(1000, bool))
    assert np.all(np.isfinite(smoother.finish()))
    assert smoother.transient_frames < 150


def test_empty_take() -> None:
    assert RTSSmoother(face_like(10)).finish().shape == (0, 8)
