"""Exact discretization at the frame interval and the steady discrete Kalman filter.

REFERENCE §4: ``A_d = e^{AΔt}`` and, after Van Loan, ``G = expm([[−A, Q], [0, Aᵀ]]Δt)``,
``A_d = G₂₂ᵀ``, ``Q_d = A_d G₁₂`` — the covariance ``∫₀^Δt e^{As} Q e^{Aᵀs} ds`` of the noise
one frame interval accumulates. The FEM's fast modes make ``AΔt`` large (the face model's
fastest has ``|λ|Δt ≈ 5·10³`` at 30 frames/s), and ``G`` holds ``e^{−AΔt}``, which
overflows. So the system is first balanced (a diagonal similarity,
:func:`scipy.linalg.matrix_balance`), Van Loan is applied over a sub-interval ``h = Δt/2^m``
with ``‖A‖h ≤ ½``, and the interval is doubled back up m times with ``A_d(2h) = A_d(h)²``,
``Q_d(2h) = A_d(h) Q_d(h) A_d(h)ᵀ + Q_d(h)`` (a sum of PSD terms, so stable).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from facetrack_cli.kalman.model import ContinuousModel

_VAN_LOAN_NORM = 0.5
"""Largest ‖A h‖₁ at which Van Loan's exponent (holding e^{−Ah}) is evaluated directly."""

_DOUBLING_RTOL = 1e-14
_DOUBLING_MAX_STEPS = 100


@dataclass(frozen=True)
class DiscreteModel:
    """``x_{k+1} = A x_k + w_k``, ``y_k = C x_k + v_k``, ``w ~ N(0, Q)``, ``v ~ N(0, R)``.

    Parameters
    ----------
    A, Q : ndarray, shape (n, n)
        Transition matrix ``A_d`` and process-noise covariance ``Q_d`` over one frame.
    C : ndarray, shape (k, n)
        Measurement matrix.
    R : ndarray, shape (k, k)
        Measurement-noise covariance of one frame.
    dt : float
        Frame interval Δt (s).
    """

    A: np.ndarray
    Q: np.ndarray
    C: np.ndarray
    R: np.ndarray
    dt: float


def balancing_scale(A: np.ndarray) -> np.ndarray:
    """Diagonal scaling s (powers of two) such that ``diag(s)⁻¹ A diag(s)`` is balanced.

    Parameters
    ----------
    A : ndarray, shape (n, n)

    Returns
    -------
    ndarray, shape (n,)
    """
    _, (scale, _) = sla.matrix_balance(A, permute=False, separate=True)
    return np.asarray(scale, dtype=float)


def van_loan(A: np.ndarray, Q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretization of ``ẋ = A x + w`` (w white, intensity Q) over Δt.

    Parameters
    ----------
    A : ndarray, shape (n, n)
        Continuous state matrix (1/s).
    Q : ndarray, shape (n, n)
        Process-noise intensity, symmetric PSD.
    dt : float
        Interval (s), > 0.

    Returns
    -------
    A_d : ndarray, shape (n, n)
        ``e^{AΔt}``.
    Q_d : ndarray, shape (n, n)
        ``∫₀^Δt e^{As} Q e^{Aᵀs} ds`` (symmetric PSD).

    Examples
    --------
    A scalar Ornstein–Uhlenbeck process, ``Q_d = q(1 − e^{−2Δt/τ})τ/2``:

    >>> A_d, Q_d = van_loan(np.array([[-2.0]]), np.array([[3.0]]), 0.1)
    >>> np.allclose([A_d[0, 0], Q_d[0, 0]], [np.exp(-0.2), 0.75 * (1 - np.exp(-0.4))])
    True
    """
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    n = A.shape[0]
    s = balancing_scale(A)
    Az = A / s[:, None] * s[None, :]  # diag(s)⁻¹ A diag(s)
    Qz = Q / s[:, None] / s[None, :]  # diag(s)⁻¹ Q diag(s)⁻¹
    norm = np.linalg.norm(Az, 1) * dt
    m = int(np.ceil(np.log2(norm / _VAN_LOAN_NORM))) if norm > _VAN_LOAN_NORM else 0
    h = dt / 2**m
    # G = expm([[−A, Q], [0, Aᵀ]] h),  A_d = G₂₂ᵀ,  Q_d = A_d G₁₂   (REFERENCE §4)
    G = sla.expm(np.block([[-Az, Qz], [np.zeros((n, n)), Az.T]]) * h)
    Ad = G[n:, n:].T
    Qd = Ad @ G[:n, n:]
    for _ in range(m):
        Qd = Ad @ Qd @ Ad.T + Qd  # Q_d(2h) = A_d(h) Q_d(h) A_d(h)ᵀ + Q_d(h)
        Ad = Ad @ Ad
    Qd = (Qd + Qd.T) / 2
    return s[:, None] * Ad / s[None, :], s[:, None] * Qd * s[None, :]


def zero_order_hold(F: np.ndarray, G: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretization of ``ẋ = F x + G u`` with u held constant over Δt.

    ``expm([[F, G], [0, 0]]Δt) = [[Φ, Γ], [0, I]]`` with ``Φ = e^{FΔt}``,
    ``Γ = ∫₀^Δt e^{Fs} ds G``.

    Parameters
    ----------
    F : ndarray, shape (n, n)
    G : ndarray, shape (n, m)
    dt : float
        Interval (s), > 0.

    Returns
    -------
    Phi : ndarray, shape (n, n)
    Gamma : ndarray, shape (n, m)

    Examples
    --------
    >>> Phi, Gamma = zero_order_hold(np.array([[-1.0]]), np.array([[1.0]]), 1.0)
    >>> bool(np.isclose(Phi[0, 0], np.exp(-1))), bool(np.isclose(Gamma[0, 0], 1 - np.exp(-1)))
    (True, True)
    """
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    n, m = G.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = F, G
    E = transition(aug, dt)
    return E[:n, :n], E[:n, n:]


def transition(A: np.ndarray, t: float) -> np.ndarray:
    """``e^{A t}`` evaluated on the balanced matrix.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    t : float
        Time (s), >= 0.

    Returns
    -------
    ndarray, shape (n, n)
    """
    if not t >= 0:
        raise ValueError(f"t must be non-negative, got {t}")
    s = balancing_scale(A)
    return s[:, None] * sla.expm(A / s[:, None] * s[None, :] * t) / s[None, :]


def discretize(model: ContinuousModel, dt: float) -> DiscreteModel:
    """The model sampled at the frame interval (Van Loan), measurement unchanged.

    Parameters
    ----------
    model : ContinuousModel
    dt : float
        Frame interval (s).

    Returns
    -------
    DiscreteModel
    """
    A_d, Q_d = van_loan(model.A, model.Q, dt)
    return DiscreteModel(A_d, Q_d, model.C, model.R, float(dt))


@dataclass(frozen=True)
class SteadyGain:
    """Steady-state discrete Kalman quantities.

    Parameters
    ----------
    K : ndarray, shape (n, k)
        Gain ``K = P⁻Cᵀ(C P⁻ Cᵀ + R)⁻¹``.
    P_pred : ndarray, shape (n, n)
        Prior (one-step predicted) covariance P⁻, the DARE solution.
    P_filt : ndarray, shape (n, n)
        Posterior covariance ``(I − KC) P⁻ (I − KC)ᵀ + K R Kᵀ``.
    """

    K: np.ndarray
    P_pred: np.ndarray
    P_filt: np.ndarray


def doubling(A: np.ndarray, G: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Stabilizing solution X of ``X = Aᵀ X (I + G X)⁻¹ A + H`` by structure-preserving doubling.

    X is the limit of H_j in ``A_{j+1} = A_j (I + G_j H_j)⁻¹ A_j``,
    ``G_{j+1} = G_j + A_j (I + G_j H_j)⁻¹ G_j A_jᵀ``,
    ``H_{j+1} = H_j + A_jᵀ H_j (I + G_j H_j)⁻¹ A_j`` (Chu, Fan, Lin & Wang 2004), which
    converges quadratically and, unlike a QZ-based solver, needs no inverse of A — the
    discretized FEM's fast modes make A_d numerically singular.

    Parameters
    ----------
    A, G, H : ndarray, shape (n, n)
        G and H symmetric PSD.

    Returns
    -------
    ndarray, shape (n, n)
    """
    eye = np.eye(A.shape[0])
    for _ in range(_DOUBLING_MAX_STEPS):
        W = eye + G @ H
        WA, WG = np.linalg.solve(W, A), np.linalg.solve(W, G)
        H_next = H + A.T @ H @ WA
        G = G + A @ WG @ A.T
        A = A @ WA
        H_next, G = (H_next + H_next.T) / 2, (G + G.T) / 2
        if not np.all(np.isfinite(H_next)):
            break
        if np.linalg.norm(H_next - H) <= _DOUBLING_RTOL * np.linalg.norm(H_next):
            return H_next
        H = H_next
    raise ValueError("Riccati equation: doubling did not converge (model not detectable?)")


def steady_gain(dm: DiscreteModel) -> SteadyGain:
    """Steady discrete gain from the discrete algebraic Riccati equation (REFERENCE §4).

    ``P⁻ = A_d P⁻ A_dᵀ − A_d P⁻ Cᵀ (C P⁻ Cᵀ + R)⁻¹ C P⁻ A_dᵀ + Q_d`` — what
    ``solve_discrete_are(A_dᵀ, Cᵀ, Q_d, R)`` solves, here by :func:`doubling`: on the face
    model scipy's QZ-based solver leaves a relative residual of ~10⁻⁹ (doubling ~10⁻¹⁶), and on
    stiffer models its balancing overflows or the reordering fails.

    Parameters
    ----------
    dm : DiscreteModel

    Returns
    -------
    SteadyGain
    """
    # P⁻ = A_d P⁻ (I + CᵀR⁻¹C P⁻)⁻¹ A_dᵀ + Q_d: doubling with A = A_dᵀ, G = CᵀR⁻¹C, H = Q_d
    P = doubling(dm.A.T, dm.C.T @ np.linalg.solve(dm.R, dm.C), dm.Q)
    S = dm.C @ P @ dm.C.T + dm.R
    K = np.linalg.solve(S, dm.C @ P).T  # K = P⁻Cᵀ S⁻¹ (S, P symmetric)
    IKC = np.eye(P.shape[0]) - K @ dm.C
    P_filt = IKC @ P @ IKC.T + K @ dm.R @ K.T  # Joseph form
    return SteadyGain(K, P, (P_filt + P_filt.T) / 2)


class SteadyKalmanFilter:
    """Streaming steady-state discrete Kalman filter; missing frames are predicted only.

    ``x̂_k|k = x̂_k|k−1 + K (y_k − C x̂_k|k−1)`` for a valid frame, ``x̂_k|k = x̂_k|k−1``
    otherwise, then ``x̂_k+1|k = A_d x̂_k|k``.

    The first frame's prior mean is 0, the neutral face at rest.

    Parameters
    ----------
    dm : DiscreteModel
    """

    def __init__(self, dm: DiscreteModel) -> None:
        self.dm = dm
        self.gain = steady_gain(dm)
        self.x_pred = np.zeros(dm.A.shape[0])

    def update(self, Y: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Filter a chunk of frames.

        Parameters
        ----------
        Y : ndarray, shape (N, k)
            Measurements; rows with ``valid`` False are ignored (may be NaN).
        valid : ndarray of bool, shape (N,)

        Returns
        -------
        ndarray, shape (N, n)
            Filtered states ``x̂_k|k``.
        """
        Y, valid = check_measurements(Y, valid, self.dm.C.shape[0])
        A, C, K = self.dm.A, self.dm.C, self.gain.K
        out = np.empty((len(Y), A.shape[0]))
        x = self.x_pred
        for i in range(len(Y)):
            if valid[i]:
                x = x + K @ (Y[i] - C @ x)  # x̂ = x̂⁻ + K (y − C x̂⁻)
            out[i] = x
            x = A @ x  # x̂⁻ = A_d x̂
        self.x_pred = x
        return out


def check_measurements(Y: np.ndarray, valid: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Validate a chunk of measurements: Y (N, k) float, valid (N,) bool, valid rows finite.

    Parameters
    ----------
    Y : array_like, shape (N, k)
    valid : array_like of bool, shape (N,)
    k : int
        Expected number of channels.

    Returns
    -------
    Y : ndarray of float64, shape (N, k)
    valid : ndarray of bool, shape (N,)
    """
    Y = np.asarray(Y, dtype=float)
    valid = np.asarray(valid)
    if Y.ndim != 2 or Y.shape[1] != k:
        raise ValueError(f"Y: expected shape (N, {k}), got {Y.shape}")
    if valid.shape != (Y.shape[0],) or valid.dtype != bool:
        raise ValueError(f"valid: expected a bool array of shape ({Y.shape[0]},)")
    if not np.all(np.isfinite(Y[valid])):
        raise ValueError("Y: non-finite values in rows marked valid")
    return Y, valid
