"""The paper's continuous-time Kalman filter (§4, eq. 2), applied exactly at the frame rate.

``dX̂/dt = A X̂ + L (Y − C X̂)`` with ``L = A_e Cᵀ A_m⁻¹``; A_e solves the continuous
algebraic Riccati equation ``A A_e + A_e Aᵀ − A_e Cᵀ A_m⁻¹ C A_e + Q = 0`` (REFERENCE §4).

Y(t) arrives once per frame and is held over the frame interval (zero-order hold), so the
measurement noise seen by the continuous filter is white noise of covariance R sampled and
held over Δt, whose low-frequency intensity is ``A_m = R Δt``. The filter equation is then
linear with a piecewise-constant input and is integrated exactly:
``X̂(t_k + Δt) = e^{(A−LC)Δt} X̂(t_k) + ∫₀^Δt e^{(A−LC)s} ds L Y_k``. A missing frame is
predicted open loop, ``X̂ ← e^{AΔt} X̂``.
"""

from __future__ import annotations

import numpy as np

from facetrack_cli.kalman.discrete import (
    check_measurements,
    doubling,
    transition,
    zero_order_hold,
)
from facetrack_cli.kalman.model import ContinuousModel


def riccati_gain(model: ContinuousModel, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Steady continuous Kalman gain L and error covariance A_e.

    Parameters
    ----------
    model : ContinuousModel
    dt : float
        Frame interval (s), converting the per-frame R into ``A_m = R Δt``.

    Returns
    -------
    L : ndarray, shape (n, k)
        ``A_e Cᵀ A_m⁻¹``.
    A_e : ndarray, shape (n, n)
        Solution of the filter Riccati equation (symmetric PSD).
    """
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    A_m = model.R * dt
    A_e = solve_filter_care(model.A, model.C, model.Q, A_m)
    L = np.linalg.solve(A_m, model.C @ A_e).T  # L = A_e Cᵀ A_m⁻¹ (A_m, A_e symmetric)
    return L, A_e


def solve_filter_care(A: np.ndarray, C: np.ndarray, Q: np.ndarray, A_m: np.ndarray) -> np.ndarray:
    """Stabilizing solution of ``A P + P Aᵀ − P Cᵀ A_m⁻¹ C P + Q = 0``.

    The equation ``solve_continuous_are(Aᵀ, Cᵀ, Q, A_m)`` solves (the dual form), here by the
    structure-preserving doubling algorithm of Chu, Fan & Lin (2005): a Cayley transform with
    shift γ maps it to a discrete Riccati equation solved by
    :func:`facetrack_cli.kalman.discrete.doubling`. With γ the spectral radius of A the
    transform keeps the FEM's fast modes (|λ|Δt ≫ 1) well separated from the slow ones: on
    the face model the relative residual is ~3·10⁻¹¹, against ~10⁻⁸ with scipy's Schur method.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    C : ndarray, shape (k, n)
    Q : ndarray, shape (n, n)
        Process-noise intensity, symmetric PSD.
    A_m : ndarray, shape (k, k)
        Measurement-noise intensity, SPD.

    Returns
    -------
    ndarray, shape (n, n)
        The error covariance A_e (symmetric PSD).
    """
    # In the control form Fᵀ X + X F − X G X + H = 0 with F = Aᵀ, G = Cᵀ A_m⁻¹ C, H = Q:
    F, G, H = A.T, C.T @ np.linalg.solve(A_m, C), Q
    gamma = max(float(np.max(np.abs(np.linalg.eigvals(A)))), 1.0)
    eye = np.eye(A.shape[0])
    F_g = F - gamma * eye
    W = F_g.T + H @ np.linalg.solve(F_g, G)  # W = F_γᵀ + H F_γ⁻¹ G
    A0 = eye + 2 * gamma * np.linalg.inv(W).T  # I + 2γ (F_γ + G F_γ⁻ᵀ H)⁻¹
    G0 = 2 * gamma * np.linalg.solve(F_g, G) @ np.linalg.inv(W)  # 2γ F_γ⁻¹ G W⁻¹
    H0 = 2 * gamma * np.linalg.solve(W, H) @ np.linalg.inv(F_g)  # 2γ W⁻¹ H F_γ⁻¹
    return doubling(A0, (G0 + G0.T) / 2, (H0 + H0.T) / 2)


def riccati_residual(
    A: np.ndarray, C: np.ndarray, Q: np.ndarray, A_m: np.ndarray, P: np.ndarray
) -> float:
    """Relative residual of the filter Riccati equation.

    ``‖A P + P Aᵀ − P Cᵀ A_m⁻¹ C P + Q‖_F`` divided by the sum of the four terms' norms.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    C : ndarray, shape (k, n)
    Q : ndarray, shape (n, n)
    A_m : ndarray, shape (k, k)
        Measurement-noise intensity.
    P : ndarray, shape (n, n)
        Candidate solution.

    Returns
    -------
    float

    Examples
    --------
    Scalar ``ẋ = −x + w``, ``y = x + v`` with unit intensities: ``P = √2 − 1``.

    >>> one = np.ones((1, 1))
    >>> riccati_residual(-one, one, one, one, (np.sqrt(2) - 1) * one) < 1e-15
    True
    """
    AP = A @ P
    PCRCP = P @ C.T @ np.linalg.solve(A_m, C @ P)
    terms = [AP, AP.T, PCRCP, Q]
    residual = AP + AP.T - PCRCP + Q
    return float(np.linalg.norm(residual) / sum(np.linalg.norm(t) for t in terms))


class ContinuousKalmanFilter:
    """Streaming CTKF: each frame's Y is held over one frame interval.

    The row returned for frame k is ``X̂(t_k + Δt)``, the state after integrating the filter
    over the interval in which ``Y_k`` is held — what is known once frame k is processed.

    The initial estimate is 0, the neutral face at rest.

    Parameters
    ----------
    model : ContinuousModel
    dt : float
        Frame interval (s).
    """

    def __init__(self, model: ContinuousModel, dt: float) -> None:
        self.model = model
        self.L, self.A_e = riccati_gain(model, dt)
        self.Phi, self.Gamma = zero_order_hold(model.A - self.L @ model.C, self.L, dt)
        self.Phi_open = transition(model.A, dt)
        self.x = np.zeros(model.n)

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
            State estimates, one row per frame.
        """
        Y, valid = check_measurements(Y, valid, self.model.k)
        out = np.empty((len(Y), self.model.n))
        x = self.x
        for i in range(len(Y)):
            x = self.Phi @ x + self.Gamma @ Y[i] if valid[i] else self.Phi_open @ x
            out[i] = x
        self.x = x
        return out
