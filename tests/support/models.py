"""Random stand-ins for the reduced face model, for the filter tests."""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from facetrack_cli.kalman.discrete import DiscreteModel


def spd(rng: np.random.Generator, eigenvalues: np.ndarray) -> np.ndarray:
    """A random symmetric matrix with the given eigenvalues."""
    V, _ = np.linalg.qr(rng.standard_normal((len(eigenvalues),) * 2))
    return V @ np.diag(eigenvalues) @ V.T


def tissue_arrays(rng: np.random.Generator, k: int, mass: float) -> dict[str, np.ndarray]:
    """Reduced-model arrays in a muscle basis (K_r = B_r): ``mass`` 1e-3 gives a tissue lag
    of ~30 ms, 1e-8 puts modes at ~10⁴/s (far above the frame rate)."""
    M = spd(rng, mass * rng.uniform(1, 3, k))
    K = spd(rng, rng.uniform(1, 3, k))
    D = 2e-4 * K + 1.0 * M if mass < 1e-5 else 0.03 * K + 2.0 * M
    return {"M_r": M, "D_r": D, "K_r": K, "B_r": K}


def simulate(dm: DiscreteModel, N: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """States and measurements of the discrete model itself, x₀ ~ N(0, stationary)."""
    n, k = dm.A.shape[0], dm.C.shape[0]
    P0 = sla.solve_discrete_lyapunov(dm.A, dm.Q)
    Lq, Lp = (np.linalg.cholesky(M + 1e-15 * np.eye(n)) for M in (dm.Q, P0))
    x = Lp @ rng.standard_normal(n)
    X, Y = np.empty((N, n)), np.empty((N, k))
    for i in range(N):
        X[i] = x
        Y[i] = dm.C @ x + np.sqrt(np.diag(dm.R)) * rng.standard_normal(k)
        x = dm.A @ x + Lq @ rng.standard_normal(n)
    return X, Y
