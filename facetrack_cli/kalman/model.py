"""Continuous-time state space of the face: reduced FEM dynamics driven by activations.

The paper's filter (§4, eq. 2) needs a state evolution matrix ``A`` built from the FEM's
M, D, K (eq. 1). In the muscle basis (REFERENCE §4) the reduced dynamics read
``M_r q̈ + D_r q̇ + K_r q = B_r a``; the deformation q is what the image shows, the activation a
is what the face was told to do, and a leads q by the tissue dynamics. To estimate a, it is
made part of the state as a Gauss–Markov process.

Two activation priors are offered:

- first order (the contract's form): ``ȧ = −a/τ + w``, state ``x = [q; q̇; a]``;
- with a rate state (the default): ``ȧ = −a/τ + r``, ``ṙ = −r/τ_r + w``, state
  ``x = [q; q̇; a; r]``. Facial actions are onset–hold–offset ramps (0.2–0.6 s); a rate state
  makes a ramp predictable; on simulated ramps it lowers the error of every filter kind and
  the lag of the causal ones against the first-order prior (tests/kalman/test_filters.py).

The measurement is ``y = C x + v = q + v`` with ``v`` of covariance ``R`` per frame.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

DEFAULT_TAU = 5.0
"""Activation correlation time τ (s). Long against the seconds an expression is held: the
mean reversion only keeps the prior stationary and barely pulls a held activation toward
neutral."""

DEFAULT_RATE_TAU = 0.3
"""Correlation time τ_r of the activation rate (s): the middle of the 0.2–0.6 s ramps."""

#: Floor of the measurement noise standard deviation (activation units).
MIN_NOISE = 0.01
#: RMS rate of change of the activations the filters' prior allows (1/s). Blinks close
#: in about 0.1 s and visemes change in 0.1–0.2 s (rates of 5–10 /s). A slower prior lags:
#: the RBF observations' error is mostly slow bias, which no prior removes, not white noise
#: (``benchmarks/bench_sweep.py`` measures error and lag per filter).
ACTIVATION_RATE = 7.5


def rate_intensity(rate: float = ACTIVATION_RATE, tau: float = DEFAULT_RATE_TAU) -> float:
    """White-noise intensity 2 σ²/τ of an activation rate whose RMS is ``rate`` (1/s) and
    whose correlation time is ``tau`` (s): the ``q_intensity`` of the filters' prior."""
    return 2.0 * rate ** 2 / tau


ACTIVATION_STD = 0.3
"""RMS activation (activations lie in [0, 1], mostly near neutral) for the first-order prior."""

RATE_STD = 0.75
"""RMS activation rate (1/s): ramps of ~0.4 over 0.2–0.6 s, ramping ~40 % of the time."""


@dataclass(frozen=True)
class ContinuousModel:
    """Linear Gauss–Markov model ``ẋ = A x + w``, ``y_k = C x(t_k) + v_k``.

    Parameters
    ----------
    A : ndarray, shape (n, n)
        State evolution matrix (1/s), the paper's A.
    C : ndarray, shape (k, n)
        Measurement matrix; here ``[I 0 …]`` (Y observes the deformation q).
    Q : ndarray, shape (n, n)
        Intensity (power spectral density) of the white process noise w, symmetric PSD.
    R : ndarray, shape (k, k)
        Covariance of one frame's measurement noise v_k (the paper's A_m before the
        continuous-time conversion ``R·Δt`` of :mod:`facetrack_cli.kalman.ctkf`), SPD.
    names : tuple of str, length k
        Names of the measured/estimated channels (muscles).
    blocks : tuple of str
        Names of the k-row state blocks in order: ``("q", "qdot", "a")`` or
        ``("q", "qdot", "a", "rate")``.
    """

    A: np.ndarray
    C: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    names: tuple[str, ...]
    blocks: tuple[str, ...]

    def __post_init__(self) -> None:
        k, n = len(self.names), len(self.blocks) * len(self.names)
        for label, array, shape in (
            ("A", self.A, (n, n)),
            ("C", self.C, (k, n)),
            ("Q", self.Q, (n, n)),
            ("R", self.R, (k, k)),
        ):
            if np.shape(array) != shape:
                raise ValueError(f"{label}: shape {np.shape(array)}, expected {shape}")
            if not np.all(np.isfinite(array)):
                raise ValueError(f"{label}: not finite")
        if not np.allclose(self.Q, self.Q.T) or not np.allclose(self.R, self.R.T):
            raise ValueError("Q and R must be symmetric")
        if np.any(np.linalg.eigvalsh(self.R) <= 0):
            raise ValueError("R must be positive definite")

    @property
    def k(self) -> int:
        """Number of channels (muscles)."""
        return len(self.names)

    @property
    def n(self) -> int:
        """State dimension."""
        return self.A.shape[0]

    def part(self, block: str) -> slice:
        """Rows of the state holding one block ("q", "qdot", "a" or "rate")."""
        i = self.blocks.index(block)
        return slice(i * self.k, (i + 1) * self.k)


def from_reduced(
    arrays: Mapping[str, np.ndarray],
    R_diag: np.ndarray,
    tau: float = DEFAULT_TAU,
    q_intensity: float | np.ndarray | None = None,
    rate_tau: float | None = DEFAULT_RATE_TAU,
    names: Sequence[str] | None = None,
) -> ContinuousModel:
    """Build the filter's continuous model from a reduced FEM model.

    ``q̈ = −M_r⁻¹K_r q − M_r⁻¹D_r q̇ + M_r⁻¹B_r a`` (paper eq. 1 projected on the muscle
    basis, REFERENCE §4), with the activation prior described in the module docstring.

    Parameters
    ----------
    arrays : mapping
        ``M_r, D_r, K_r, B_r`` (k×k float arrays, as ``ReducedModel.to_arrays()`` gives).
    R_diag : ndarray, shape (k,)
        Standard deviation of each channel's measurement noise in one frame (activation
        units, e.g. the RBF leave-one-out errors).
    tau : float
        Activation correlation time τ (s).
    q_intensity : float or ndarray (k,), optional
        Intensity of the white noise w driving the last block (a for the first-order prior,
        in 1/s; the rate for the rate prior, in 1/s³). Default ``2σ²/τ_w`` — the intensity
        that gives the driven OU state its RMS σ with time constant τ_w — with
        σ = :data:`ACTIVATION_STD`, τ_w = τ (first order) or σ = :data:`RATE_STD`,
        τ_w = τ_r (rate prior).
    rate_tau : float or None
        Correlation time τ_r of the activation rate (s); ``None`` selects the first-order
        prior ``ȧ = −a/τ + w``.
    names : sequence of str, optional
        Channel names; default ``arrays["names"]`` if present, else ``m0, m1, …``.

    Returns
    -------
    ContinuousModel

    Examples
    --------
    >>> I = np.eye(2)
    >>> model = from_reduced({"M_r": 1e-3 * I, "D_r": 0.03 * I, "K_r": I, "B_r": I},
    ...                      np.array([0.05, 0.05]))
    >>> model.blocks, model.A.shape
    (('q', 'qdot', 'a', 'rate'), (8, 8))
    """
    M, D, K, B = (_square(arrays, key) for key in ("M_r", "D_r", "K_r", "B_r"))
    k = M.shape[0]
    if not all(x.shape == (k, k) for x in (D, K, B)):
        raise ValueError(f"M_r, D_r, K_r, B_r must all be {k}×{k}")
    R_diag = np.asarray(R_diag, dtype=float)
    if R_diag.shape != (k,) or not np.all(np.isfinite(R_diag)) or np.any(R_diag <= 0):
        raise ValueError(f"R_diag: expected {k} positive finite standard deviations")
    if not tau > 0 or (rate_tau is not None and not rate_tau > 0):
        raise ValueError("tau and rate_tau must be positive (s)")
    if names is None:
        names = (
            [str(s) for s in arrays["names"]] if "names" in arrays else [f"m{i}" for i in range(k)]
        )
    if len(names) != k:
        raise ValueError(f"names: {len(names)} names for {k} channels")

    if q_intensity is None:
        sigma, tau_w = (ACTIVATION_STD, tau) if rate_tau is None else (RATE_STD, rate_tau)
        q_intensity = 2.0 * sigma**2 / tau_w
    q_w = np.broadcast_to(np.asarray(q_intensity, dtype=float), (k,))
    if np.any(q_w < 0) or not np.all(np.isfinite(q_w)):
        raise ValueError("q_intensity must be non-negative and finite")

    # M_r⁻¹ [K_r  D_r  B_r] without forming the inverse.
    MK, MD, MB = np.split(np.linalg.solve(M, np.hstack([K, D, B])), 3, axis=1)
    Z, I = np.zeros((k, k)), np.eye(k)
    rows = [
        [Z, I, Z],  # q̇
        [-MK, -MD, MB],  # q̈ = −M⁻¹K q − M⁻¹D q̇ + M⁻¹B a
        [Z, Z, -I / tau],  # ȧ = −a/τ (+ r or + w)
    ]
    blocks: tuple[str, ...] = ("q", "qdot", "a")
    if rate_tau is not None:
        rows = [row + [Z] for row in rows]
        rows[2][3] = I
        rows.append([Z, Z, Z, -I / rate_tau])  # ṙ = −r/τ_r + w
        blocks += ("rate",)
    A = np.block(rows)
    n = A.shape[0]
    Q = np.zeros((n, n))
    Q[n - k :, n - k :] = np.diag(q_w)
    C = np.hstack([I, np.zeros((k, n - k))])
    return ContinuousModel(A, C, Q, np.diag(R_diag**2), tuple(names), blocks)


def _square(arrays: Mapping[str, np.ndarray], key: str) -> np.ndarray:
    if key not in arrays:
        raise ValueError(f"reduced model arrays: missing {key}")
    x = np.asarray(arrays[key], dtype=float)
    if x.ndim != 2 or x.shape[0] != x.shape[1] or not np.all(np.isfinite(x)):
        raise ValueError(f"{key}: expected a finite square matrix, got shape {x.shape}")
    return x
