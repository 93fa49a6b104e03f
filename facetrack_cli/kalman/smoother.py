"""Rauch–Tung–Striebel smoothing over a whole take (REFERENCE §4): zero lag, offline.

The forward pass is a discrete Kalman filter with a time-varying covariance started from the
model's stationary covariance, so the start of the take and the frames after a gap are
weighted correctly. The backward pass is
``x̂_k|N = x̂_k|k + G_k (x̂_k+1|N − x̂_k+1|k)``, ``G_k = P_k|k A_dᵀ P_k+1|k⁻¹``.

The covariance recursion depends only on which frames are valid and settles to the steady
state (:func:`facetrack_cli.kalman.discrete.steady_gain`) after a few dozen valid frames.
Once it has, valid frames use the steady gain K and smoother gain G without any matrix
algebra, and only the frames before that (the start, and after each gap) keep a gain G_k of
their own — so memory is ``O(N n)`` for the states, not ``O(N n²)``.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from facetrack_cli.kalman.discrete import DiscreteModel, check_measurements, steady_gain

_STEADY_RTOL = 1e-9
"""Relative distance to the steady posterior covariance at which the recursion is steady
(well above the DARE solution's own error, well below anything visible in the estimates)."""


class RTSSmoother:
    """Streaming forward pass, backward pass at :meth:`finish`.

    The first frame's prior is the neutral face at rest (mean 0) with the model's stationary
    covariance ``P = A_d P A_dᵀ + Q_d``.

    Parameters
    ----------
    dm : DiscreteModel
    """

    def __init__(self, dm: DiscreteModel) -> None:
        self.dm = dm
        n = dm.A.shape[0]
        self.steady = steady_gain(dm)
        # G = P Aᵀ (P⁻)⁻¹ at the steady state
        self.G_steady = np.linalg.solve(self.steady.P_pred, dm.A @ self.steady.P_filt).T
        self.x_pred = np.zeros(n)
        self.P_pred: np.ndarray | None = sla.solve_discrete_lyapunov(dm.A, dm.Q)
        self._x_filt: list[np.ndarray] = []
        self._gains: dict[int, np.ndarray] = {}
        self._count = 0

    def update(self, Y: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Run the forward (filtering) pass over a chunk of frames.

        Parameters
        ----------
        Y : ndarray, shape (N, k)
            Measurements; rows with ``valid`` False are ignored (may be NaN).
        valid : ndarray of bool, shape (N,)

        Returns
        -------
        ndarray, shape (N, n)
            Filtered states ``x̂_k|k`` (causal; the smoothed ones come from :meth:`finish`).
        """
        Y, valid = check_measurements(Y, valid, self.dm.C.shape[0])
        A, C, Q, R = self.dm.A, self.dm.C, self.dm.Q, self.dm.R
        out = np.empty((len(Y), A.shape[0]))
        x, P = self.x_pred, self.P_pred  # P None: at the steady state
        for i in range(len(Y)):
            if P is None and valid[i]:
                x = x + self.steady.K @ (Y[i] - C @ x)
            else:
                P = self.steady.P_pred if P is None else P
                if valid[i]:
                    S = C @ P @ C.T + R
                    K = np.linalg.solve(S, C @ P).T  # K = P⁻Cᵀ S⁻¹
                    x = x + K @ (Y[i] - C @ x)
                    IKC = np.eye(len(x)) - K @ C
                    P = IKC @ P @ IKC.T + K @ R @ K.T  # Joseph form
                P_filt = (P + P.T) / 2
                P = A @ P_filt @ A.T + Q  # P⁻_k+1 = A_d P_k A_dᵀ + Q_d
                # G_k = P_k|k A_dᵀ (P⁻_k+1)⁻¹
                self._gains[self._count + i] = np.linalg.solve(P, A @ P_filt).T
                delta = np.linalg.norm(P_filt - self.steady.P_filt)
                if valid[i] and delta <= _STEADY_RTOL * np.linalg.norm(self.steady.P_filt):
                    P = None
            out[i] = x
            x = A @ x  # x̂⁻_k+1 = A_d x̂_k
        self.x_pred, self.P_pred = x, P
        self._x_filt.append(out)
        self._count += len(Y)
        return out

    @property
    def transient_frames(self) -> int:
        """How many frames so far kept a smoother gain of their own (not yet steady)."""
        return len(self._gains)

    def finish(self) -> np.ndarray:
        """Backward pass over every frame seen so far.

        Returns
        -------
        ndarray, shape (N_total, n)
            Smoothed states ``x̂_k|N``.
        """
        n = self.dm.A.shape[0]
        X = np.concatenate(self._x_filt) if self._x_filt else np.empty((0, n))
        X_s = X.copy()
        A = self.dm.A
        for i in range(len(X) - 2, -1, -1):
            G = self._gains.get(i, self.G_steady)
            # x̂_k|N = x̂_k|k + G_k (x̂_k+1|N − A_d x̂_k|k)
            X_s[i] = X[i] + G @ (X_s[i + 1] - A @ X[i])
        return X_s
