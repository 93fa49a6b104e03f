"""One entry point for the estimators ``facetrack track --filter`` offers.

- ``none``: Y(t) itself, for comparison (missing frames NaN).
- ``ctkf``: the paper's continuous-time Kalman filter (§4, eq. 2), held measurements.
- ``predictive``: the lag removal the paper left as future work (§5): the steady discrete
  filter estimates the activations (which lead the deformation the image shows), then the
  model predicts them forward by ``lead`` seconds. The filtered estimate trails the truth by
  the filter's group delay (the price of averaging noisy frames); the default lead is the
  one at which the model's low-frequency group delay from the true activations to the
  output is zero (:func:`zero_lag_lead`).
- ``smooth``: Rauch–Tung–Striebel over the whole take, zero lag, result from ``finish()``.

Every estimator has ``update(Y, valid) -> X̂`` (activation estimates, one row per frame; a
chunked run gives the same rows as one call), ``finish()``, and ``last_q``, the deformation
estimates q̂ of the last call (for Y-vs-X̂ diagnostics: Y observes q, not a).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np
from scipy.optimize import brentq

from facetrack_cli.kalman.ctkf import ContinuousKalmanFilter
from facetrack_cli.kalman.discrete import (
    DiscreteModel,
    SteadyGain,
    SteadyKalmanFilter,
    check_measurements,
    discretize,
    transition,
)
from facetrack_cli.kalman.model import ContinuousModel, from_reduced
from facetrack_cli.kalman.smoother import RTSSmoother

KINDS = ("none", "ctkf", "predictive", "smooth")
_MODEL_OPTIONS = {"tau", "q_intensity", "rate_tau", "names"}
_OPTIONS = _MODEL_OPTIONS | {"lead"}


class StateEstimator(Protocol):
    """What :func:`make_filter` returns."""

    last_q: np.ndarray

    def update(self, Y: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Activation estimates (N, k) for measurements Y (N, k) and flags valid (N,)."""
        ...

    def finish(self) -> np.ndarray | None:
        """The whole take's estimates (N_total, k) where the kind has them, else None."""
        ...


def make_filter(
    kind: str, arrays: Mapping[str, np.ndarray], R_diag: np.ndarray, dt: float, **opts: Any
) -> StateEstimator:
    """Build an estimator of the activations from the reduced model.

    Parameters
    ----------
    kind : {"none", "ctkf", "predictive", "smooth"}
    arrays : mapping
        ``M_r, D_r, K_r, B_r`` (k×k), from ``ReducedModel.to_arrays()``.
    R_diag : ndarray, shape (k,)
        Per-frame measurement-noise standard deviation of each channel.
    dt : float
        Frame interval (s).
    **opts
        ``tau``, ``q_intensity``, ``rate_tau``, ``names``: passed to
        :func:`facetrack_cli.kalman.model.from_reduced`; ``lead`` (s, predictive only):
        how far to predict; default :func:`zero_lag_lead`. Options a kind does not use are
        ignored.

    Returns
    -------
    StateEstimator
    """
    if kind not in KINDS:
        raise ValueError(f"filter kind {kind!r}: expected one of {', '.join(KINDS)}")
    unknown = set(opts) - _OPTIONS
    if unknown:
        raise ValueError(f"make_filter: unknown option(s) {', '.join(sorted(unknown))}")
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    if kind == "none":
        if np.ndim(R_diag) != 1:
            raise ValueError(f"R_diag: expected shape (k,), got {np.shape(R_diag)}")
        return PassThrough(len(R_diag))
    model = from_reduced(arrays, R_diag, **{k: v for k, v in opts.items() if k in _MODEL_OPTIONS})
    if kind == "ctkf":
        return PaperFilter(model, dt)
    if kind == "predictive":
        return PredictiveFilter(model, dt, lead=opts.get("lead"))
    return Smoother(model, dt)


class PassThrough:
    """``none``: Y itself, invalid rows NaN.

    Parameters
    ----------
    k : int
        Number of channels.
    """

    def __init__(self, k: int) -> None:
        self.k = k
        self.last_q = np.empty((0, k))

    def update(self, Y: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Y (N, k) with the rows not ``valid`` (N,) set to NaN."""
        Y, valid = check_measurements(Y, valid, self.k)
        X = Y.copy()
        X[~valid] = np.nan
        self.last_q = X
        return X

    def finish(self) -> None:
        """Nothing is held back."""
        return None


class PaperFilter:
    """``ctkf``: activation rows of the continuous-time filter's state.

    Parameters
    ----------
    model : ContinuousModel
    dt : float
        Frame interval (s).
    """

    def __init__(self, model: ContinuousModel, dt: float) -> None:
        self.model = model
        self.filter = ContinuousKalmanFilter(model, dt)
        self.last_q = np.empty((0, model.k))

    def update(self, Y: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Activation estimates (N, k) for Y (N, k), valid (N,)."""
        X = self.filter.update(Y, valid)
        self.last_q = X[:, self.model.part("q")]
        return X[:, self.model.part("a")]

    def finish(self) -> None:
        """Nothing is held back."""
        return None


class PredictiveFilter:
    """``predictive``: steady discrete filter, activations predicted ``lead`` seconds ahead.

    Parameters
    ----------
    model : ContinuousModel
    dt : float
        Frame interval (s).
    lead : float, optional
        Prediction horizon (s), >= 0; default :func:`zero_lag_lead`.
    """

    def __init__(self, model: ContinuousModel, dt: float, lead: float | None = None) -> None:
        self.model = model
        dm = discretize(model, dt)
        self.filter = SteadyKalmanFilter(dm)
        self.lead = zero_lag_lead(model, dm, self.filter.gain) if lead is None else float(lead)
        if not self.lead >= 0:
            raise ValueError(f"lead must be non-negative (s), got {lead}")
        # â(t + lead) = [e^{A·lead}]_a x̂(t)
        self.E = transition(model.A, self.lead)[model.part("a")]
        self.last_q = np.empty((0, model.k))

    def update(self, Y: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Activation estimates (N, k) for Y (N, k), valid (N,); ``last_q`` is q̂_k|k."""
        X = self.filter.update(Y, valid)
        self.last_q = X[:, self.model.part("q")]
        return X @ self.E.T

    def finish(self) -> None:
        """Nothing is held back."""
        return None


class Smoother:
    """``smooth``: RTS over the take; ``update`` gives the causal forward pass.

    Parameters
    ----------
    model : ContinuousModel
    dt : float
        Frame interval (s).
    """

    def __init__(self, model: ContinuousModel, dt: float) -> None:
        self.model = model
        self.smoother = RTSSmoother(discretize(model, dt))
        self.last_q = np.empty((0, model.k))

    def update(self, Y: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Forward-pass (filtered, lagging) activation estimates (N, k)."""
        X = self.smoother.update(Y, valid)
        self.last_q = X[:, self.model.part("q")]
        return X[:, self.model.part("a")]

    def finish(self) -> np.ndarray:
        """Smoothed activations (N_total, k) of the whole take; ``last_q`` becomes q̂_k|N."""
        X = self.smoother.finish()
        self.last_q = X[:, self.model.part("q")]
        return X[:, self.model.part("a")]


def group_delay(model: ContinuousModel, dm: DiscreteModel, gain: SteadyGain, lead: float) -> float:
    """Low-frequency group delay (s) from the true activations to the predictive output.

    The chain is the model's tissue dynamics ``H_t(s) = C_m (sI − A_m)⁻¹ B_m`` (a → q), the
    steady filter ``H_f(z) = (I − F z⁻¹)⁻¹ K`` with ``F = (I − KC) A_d`` (y → x̂_k|k,
    ``z = e^{sΔt}``) and the prediction ``E = [e^{A·lead}]_a``. With
    ``T(s) = E H_f H_t ≈ T₀ + s T₁`` the delay is ``−tr T₁ / tr T₀``, the first moment of the
    impulse response summed over channels.

    Parameters
    ----------
    model : ContinuousModel
        Must have the tissue blocks q, q̇ followed by a.
    dm : DiscreteModel
        ``model`` discretized.
    gain : SteadyGain
        The steady filter's gain.
    lead : float
        Prediction horizon (s).

    Returns
    -------
    float
    """
    k, n = model.k, model.n
    mech, act = slice(0, 2 * k), model.part("a")
    A_m, B_m = model.A[mech, mech], model.A[mech, act]
    C_m = model.C[:, mech]
    Ainv_B = np.linalg.solve(A_m, B_m)
    Ht0 = -C_m @ Ainv_B  # H_t(0) = −C A⁻¹ B
    Ht1 = -C_m @ np.linalg.solve(A_m, Ainv_B)  # H_t'(0) = −C A⁻² B
    F = (np.eye(n) - gain.K @ dm.C) @ dm.A
    W = np.eye(n) - F
    Hf0 = np.linalg.solve(W, gain.K)  # H_f(1) = (I − F)⁻¹ K
    Hf1 = -dm.dt * np.linalg.solve(W, F @ Hf0)  # d/ds at 0: −Δt (I − F)⁻¹ F (I − F)⁻¹ K
    E = transition(model.A, lead)[act]
    T0 = E @ Hf0 @ Ht0
    T1 = E @ (Hf1 @ Ht0 + Hf0 @ Ht1)
    return float(-np.trace(T1) / np.trace(T0))


def zero_lag_lead(model: ContinuousModel, dm: DiscreteModel, gain: SteadyGain) -> float:
    """Prediction horizon (s) at which :func:`group_delay` is zero.

    Searched in ``[0, τ_r]`` (beyond the rate's correlation time a prediction carries no
    information). Without a rate state, prediction cannot advance a ramp and the lead is 0;
    if the delay is still positive at τ_r, τ_r is returned.

    Parameters
    ----------
    model : ContinuousModel
    dm : DiscreteModel
    gain : SteadyGain

    Returns
    -------
    float
    """
    if "rate" not in model.blocks:
        return 0.0
    rate = model.part("rate")
    cap = float(-1.0 / model.A[rate, rate][0, 0])  # ṙ = −r/τ_r + w

    def delay(lead: float) -> float:
        return group_delay(model, dm, gain, lead)

    if delay(0.0) <= 0:
        return 0.0
    if delay(cap) > 0:
        return cap
    return float(brentq(delay, 0.0, cap, xtol=1e-6))
