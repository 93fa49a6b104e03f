"""Dynamics of the face model: implicit Newmark on M ü + D u̇ + K u = R, the muscle basis,
the reduced (Galerkin) model the Kalman filter uses, and the ground-truth simulation.

The paper's equation (1), M ü + D u̇ + K u = R, is integrated on the full finite-element
model with Newmark's average-acceleration rule (β = 1/4, γ = 1/2: unconditionally stable,
second order, no numerical damping), the effective matrix factorized once. The muscle basis
Φ = K⁻¹F (REFERENCE §4) turns the muscle load patterns into reduced coordinates q that equal
the activations at rest; projecting M, D, K on Φ gives the small second-order model whose
state-space matrix A the filter of the paper's equation (2) uses.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from facetrack_cli.progress import progress

BETA = 0.25
"""Newmark β of the average-acceleration (trapezoidal) rule."""
GAMMA = 0.5
"""Newmark γ of the average-acceleration rule."""

GAZE_NAME = "gaze_x"
"""The control that is an eyeball rotation with its own plant, not a load on the skin."""
GAZE_OMEGA = 90.0
"""Natural frequency ω_g of the oculomotor plant, rad/s.

With ``GAZE_ZETA`` = 1 (critical damping) a step command is followed as
g(t) = 1 − (1 + ω_g t) e^(−ω_g t): within 2 % of the target after 5.83/ω_g = 65 ms and with
no overshoot, about the duration of a 15–25° saccade (the main sequence).
"""
GAZE_ZETA = 1.0
"""Damping ratio ζ_g of the oculomotor plant (critical: a saccade does not overshoot)."""

Matrix = Any
"""A square matrix: a numpy array or a scipy.sparse matrix/array."""


def _as_operator(A: Matrix, name: str) -> Matrix:
    if sp.issparse(A):
        A = sp.csr_matrix(A, dtype=np.float64)
    else:
        A = np.asarray(A, dtype=np.float64)
        if A.ndim != 2:
            raise ValueError(f"{name} must be a 2-D matrix, got shape {A.shape}")
    if A.shape[0] != A.shape[1]:
        raise ValueError(f"{name} must be square, got shape {A.shape}")
    return A


def _system(M: Matrix, D: Matrix, K: Matrix) -> tuple[Matrix, Matrix, Matrix]:
    """Check (M, D, K) are square and of equal size; all sparse CSR if any is sparse."""
    mats = [_as_operator(A, name) for A, name in ((M, "M"), (D, "D"), (K, "K"))]
    n = mats[0].shape[0]
    for A, name in zip(mats, "MDK", strict=True):
        if A.shape != (n, n):
            raise ValueError(f"{name} has shape {A.shape}, expected ({n}, {n})")
    if any(sp.issparse(A) for A in mats):
        mats = [sp.csr_matrix(A) for A in mats]
    return mats[0], mats[1], mats[2]


def factorize(A: Matrix, name: str) -> Callable[[np.ndarray], np.ndarray]:
    """LU-factorize ``A`` once (``splu`` if sparse) and return its solve function.

    M, D, K and so K̂ are symmetric positive definite once the boundary conditions are applied;
    for a symmetric sparse ``A`` a symmetric ordering without pivoting (SuperLU's symmetric
    mode) has less fill than the default and solves faster on the face model
    (``benchmarks/bench_fem.py`` times the factorization and a step).
    """
    try:
        if sp.issparse(A):
            A = sp.csc_matrix(A)
            asymmetry = abs(A - A.T).max() if A.nnz else 0.0
            if asymmetry <= 1e-12 * abs(A).max():
                lu = splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                          options={"SymmetricMode": True})  # fmt: skip
            else:
                lu = splu(A)
            return lu.solve
        with warnings.catch_warnings():
            warnings.simplefilter("error", scipy.linalg.LinAlgWarning)
            factors = scipy.linalg.lu_factor(A, check_finite=True)
    except (RuntimeError, ValueError, scipy.linalg.LinAlgWarning) as exc:
        raise ValueError(f"{name} cannot be factorized ({exc}); is it singular?") from exc
    return lambda b: scipy.linalg.lu_solve(factors, b)


def _vector(x: np.ndarray | None, n: int, name: str) -> np.ndarray:
    if x is None:
        return np.zeros(n)
    x = np.array(x, dtype=np.float64)
    if x.shape != (n,):
        raise ValueError(f"{name} has shape {x.shape}, expected ({n},)")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} is not finite")
    return x


def initial_acceleration(
    M: Matrix, D: Matrix, K: Matrix, R0: np.ndarray, u0: np.ndarray, v0: np.ndarray
) -> np.ndarray:
    """Acceleration that satisfies equation (1) at t = 0: M ü₀ = R₀ − D u̇₀ − K u₀.

    A lumped shell mass has no rotational inertia, so M is singular; ü₀ is solved on the DOFs
    that carry mass and set to zero on the massless ones (whose equation involves no ü).

    Parameters
    ----------
    M, D, K : (n, n) matrices
        Mass (kg), damping (N·s/m) and stiffness (N/m), dense or sparse.
    R0, u0, v0 : (n,) arrays
        Load (N), displacement (m) and velocity (m/s) at t = 0.

    Returns
    -------
    (n,) array
        ü₀ in m/s².
    """
    M, D, K = _system(M, D, K)
    r = R0 - D @ v0 - K @ u0
    a0 = np.zeros_like(r)
    if not np.any(r):
        return a0
    massive = np.flatnonzero(np.asarray(abs(M).sum(axis=1)).ravel() > 0)
    if massive.size == 0:
        return a0
    M_mm = M[massive][:, massive]
    a0[massive] = factorize(M_mm, "M (massive DOFs)")(r[massive])
    return a0


class NewmarkIntegrator:
    """Streaming average-acceleration Newmark integrator of M ü + D u̇ + K u = R (eq. 1).

    The effective stiffness K̂ = K + (γ/βΔt) D + (1/βΔt²) M is factorized once (``splu`` when
    the matrices are sparse) and reused by every :meth:`step`; only the current state is kept,
    so memory does not grow with the number of steps. Standard form (Bathe, *Finite Element
    Procedures*, §9.2.4) with β = 1/4, γ = 1/2.

    Parameters
    ----------
    M, D, K : (n, n) matrices
        Mass, damping and stiffness, dense or sparse.
    dt : float
        Time step Δt, s.
    u0, v0 : (n,) arrays, optional
        Initial displacement and velocity (default rest).
    R0 : (n,) array, optional
        Load at t = 0, used for the initial acceleration (default zero).

    Attributes
    ----------
    t : float
        Time of the current state, s.
    u, v, a : (n,) arrays
        Current displacement, velocity and acceleration.

    Examples
    --------
    A unit mass on a unit spring, released from u = 1, follows cos t:

    >>> import numpy as np
    >>> one = np.eye(1)
    >>> nm = NewmarkIntegrator(one, 0 * one, one, dt=0.01, u0=np.ones(1))
    >>> for _ in range(100):
    ...     _ = nm.step(np.zeros(1))
    >>> bool(abs(nm.u[0] - np.cos(1.0)) < 1e-4)
    True
    """

    def __init__(
        self,
        M: Matrix,
        D: Matrix,
        K: Matrix,
        dt: float,
        u0: np.ndarray | None = None,
        v0: np.ndarray | None = None,
        R0: np.ndarray | None = None,
    ) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive time step, got {dt}")
        self._M, self._D, self._K = _system(M, D, K)
        n = self._M.shape[0]
        self.dt = float(dt)
        self._c0 = 1.0 / (BETA * dt * dt)
        self._c1 = GAMMA / (BETA * dt)
        self._c2 = 1.0 / (BETA * dt)
        K_eff = self._K + self._c1 * self._D + self._c0 * self._M
        self._solve = factorize(K_eff, "the effective stiffness K + 2D/dt + 4M/dt²")
        self.t = 0.0
        self.u = _vector(u0, n, "u0")
        self.v = _vector(v0, n, "v0")
        R0 = _vector(R0, n, "R0")
        self.a = initial_acceleration(self._M, self._D, self._K, R0, self.u, self.v)

    @property
    def ndof(self) -> int:
        """Number of degrees of freedom n."""
        return int(self._M.shape[0])

    def step(self, R_next: np.ndarray) -> np.ndarray:
        """Advance one step Δt under the load R(t + Δt).

        Parameters
        ----------
        R_next : (n,) array
            Load at the end of the step, N.

        Returns
        -------
        (n,) array
            The new displacement u(t + Δt) (a fresh array; also kept as ``self.u``).
        """
        R_next = np.asarray(R_next, dtype=np.float64)
        if R_next.shape != (self.ndof,):
            raise ValueError(f"R_next has shape {R_next.shape}, expected ({self.ndof},)")
        u, v, a = self.u, self.v, self.a
        # R̂ = R + M(u/βΔt² + u̇/βΔt + (1/2β − 1)ü) + D(γu/βΔt + (γ/β − 1)u̇); the last
        # coefficients are 1 for β = 1/4, γ = 1/2 (and D's ü term vanishes).
        R_hat = R_next + self._M @ (self._c0 * u + self._c2 * v + a) + self._D @ (self._c1 * u + v)
        u_new = np.asarray(self._solve(R_hat)).ravel()
        a_new = self._c0 * (u_new - u) - self._c2 * v - a
        v_new = v + self.dt * ((1.0 - GAMMA) * a + GAMMA * a_new)
        self.u, self.v, self.a = u_new, v_new, a_new
        self.t += self.dt
        return u_new


@dataclass(frozen=True)
class NewmarkHistory:
    """A Newmark solution sampled at t_k = k Δt.

    Attributes
    ----------
    t : (N,) array
        Times, s.
    u, v, a : (N, n) arrays
        Displacement, velocity and acceleration; row 0 is the initial state.
    """

    t: np.ndarray
    u: np.ndarray
    v: np.ndarray
    a: np.ndarray


def newmark(
    M: Matrix,
    D: Matrix,
    K: Matrix,
    loads: Callable[[float], np.ndarray] | np.ndarray,
    dt: float,
    n_steps: int | None = None,
    u0: np.ndarray | None = None,
    v0: np.ndarray | None = None,
) -> NewmarkHistory:
    """Integrate M ü + D u̇ + K u = R(t) (eq. 1) with average-acceleration Newmark.

    Parameters
    ----------
    M, D, K : (n, n) matrices
        Mass, damping and stiffness, dense or sparse (factorized once with ``splu``).
    loads : (N, n) array or callable
        R(t_k) at t_k = k Δt for k = 0 … N−1, or a function t ↦ R(t) of shape (n,).
    dt : float
        Time step Δt, s.
    n_steps : int, optional
        Number of samples N when ``loads`` is a callable (ignored otherwise).
    u0, v0 : (n,) arrays, optional
        Initial displacement and velocity (default rest).

    Returns
    -------
    NewmarkHistory
        States at the N sample times (row 0 = the initial state).

    Examples
    --------
    A step load on a damped oscillator settles at the static deflection R/k:

    >>> import numpy as np
    >>> h = newmark(np.eye(1), 2 * np.eye(1), 4 * np.eye(1), lambda t: np.ones(1), 0.05, 600)
    >>> round(float(h.u[-1, 0]), 6)
    0.25
    """
    if callable(loads):
        if n_steps is None or n_steps < 1:
            raise ValueError("n_steps (>= 1) is required when loads is a function of time")
        N = int(n_steps)

        def load_at(k: int) -> np.ndarray:
            return np.asarray(loads(k * dt), dtype=np.float64)

    else:
        R = np.asarray(loads, dtype=np.float64)
        if R.ndim != 2 or R.shape[0] < 1:
            raise ValueError(f"loads must be an (N, n) array, got shape {R.shape}")
        N = R.shape[0]

        def load_at(k: int) -> np.ndarray:
            return R[k]

    integrator = NewmarkIntegrator(M, D, K, dt, u0=u0, v0=v0, R0=load_at(0))
    n = integrator.ndof
    u, v, a = np.empty((N, n)), np.empty((N, n)), np.empty((N, n))
    u[0], v[0], a[0] = integrator.u, integrator.v, integrator.a
    for k in range(1, N):
        integrator.step(load_at(k))
        u[k], v[k], a[k] = integrator.u, integrator.v, integrator.a
    return NewmarkHistory(t=np.arange(N) * dt, u=u, v=v, a=a)


def muscle_basis(
    K: Matrix, F: Matrix, solve: Callable[[np.ndarray], np.ndarray] | None = None
) -> np.ndarray:
    """The muscle basis Φ = K⁻¹F: static response to each unit activation (REFERENCE §4).

    Parameters
    ----------
    K : (n, n) matrix
        Stiffness with boundary conditions applied (nonsingular), N/m; dense or sparse.
    F : (n, k) array or sparse matrix
        Load patterns F_i (N per unit activation), R = Σ aᵢ Fᵢ.
    solve : callable, optional
        K⁻¹ applied to an array (:func:`factorize` of K), when the caller has it already.

    Returns
    -------
    (n, k) array
        Φ, m per unit activation.
    """
    K = _as_operator(K, "K")
    F = F.toarray() if sp.issparse(F) else np.asarray(F, dtype=np.float64)
    if F.ndim != 2 or F.shape[0] != K.shape[0]:
        raise ValueError(f"F has shape {F.shape}, expected ({K.shape[0]}, k)")
    Phi = np.asarray((solve or factorize(K, "K"))(F), dtype=np.float64).reshape(F.shape)
    if not np.all(np.isfinite(Phi)):
        raise ValueError("K is singular: apply the boundary conditions first")
    return Phi


def _sym(A: np.ndarray) -> np.ndarray:
    return 0.5 * (A + A.T)


@dataclass(frozen=True)
class ReducedModel:
    """The face model reduced on the muscle basis: M_r q̈ + D_r q̇ + K_r q = B_r a.

    Attributes
    ----------
    names : list of str
        Control names, one per reduced coordinate (``MUSCLE_NAMES`` for the face).
    M_r, D_r, K_r, B_r : (k, k) arrays
        Reduced mass, damping, stiffness and input matrices (REFERENCE §4), with the
        static gain K_r⁻¹B_r = I: at rest q equals the activation a.
    """

    names: list[str]
    M_r: np.ndarray
    D_r: np.ndarray
    K_r: np.ndarray
    B_r: np.ndarray

    def __post_init__(self) -> None:
        k = len(self.names)
        if len(set(self.names)) != k:
            raise ValueError(f"names repeat: {self.names}")
        for key in ("M_r", "D_r", "K_r", "B_r"):
            A = getattr(self, key)
            if not isinstance(A, np.ndarray) or A.shape != (k, k):
                shape = getattr(A, "shape", None)
                raise ValueError(f"{key} has shape {shape}, expected ({k}, {k})")
            if not np.all(np.isfinite(A)):
                raise ValueError(f"{key} is not finite")

    @classmethod
    def from_full(
        cls,
        M: Matrix,
        D: Matrix,
        K: Matrix,
        F: Matrix,
        Phi: np.ndarray,
        names: Sequence[str],
        gaze: tuple[float, float] = (GAZE_OMEGA, GAZE_ZETA),
    ) -> ReducedModel:
        """Galerkin projection on Φ plus the gaze plant as its own block.

        M_r = ΦᵀMΦ, D_r = ΦᵀDΦ, K_r = ΦᵀKΦ, B_r = ΦᵀF (= K_r when Φ = K⁻¹F). ``gaze_x`` is a
        rigid eyeball rotation, not a skin load, so it is appended as a decoupled unit-"mass"
        oscillator g̈ + 2ζ_g ω_g ġ + ω_g² g = ω_g² a_g (static gain 1; see ``GAZE_OMEGA``).

        Parameters
        ----------
        M, D, K : (n, n) matrices
            Full (free-DOF) mass, damping and stiffness.
        F : (n, k) array or sparse matrix
            Load patterns of the k load muscles.
        Phi : (n, k) array
            The basis, normally ``muscle_basis(K, F)``.
        names : sequence of k str
            Names of the load muscles (F's columns); ``gaze_x`` is appended.
        gaze : (ω_g, ζ_g)
            Oculomotor natural frequency (rad/s) and damping ratio.

        Returns
        -------
        ReducedModel
            With k + 1 coordinates, ``names = [*names, "gaze_x"]``.
        """
        M, D, K = _system(M, D, K)
        F = F.toarray() if sp.issparse(F) else np.asarray(F, dtype=np.float64)
        Phi = np.asarray(Phi, dtype=np.float64)
        n = M.shape[0]
        k = len(names)
        if Phi.shape != (n, k) or F.shape != (n, k):
            raise ValueError(
                f"Phi {Phi.shape} and F {F.shape} must both be ({n}, {k}) (n DOFs × names)"
            )
        if GAZE_NAME in names:
            raise ValueError(f"{GAZE_NAME} is not a load muscle; it is appended as its own block")
        omega, zeta = gaze
        if not (omega > 0 and zeta > 0):
            raise ValueError(f"gaze plant needs ω_g > 0 and ζ_g > 0, got {gaze}")
        blocks = {
            "M_r": (_sym(Phi.T @ (M @ Phi)), 1.0),
            "D_r": (_sym(Phi.T @ (D @ Phi)), 2.0 * zeta * omega),
            "K_r": (_sym(Phi.T @ (K @ Phi)), omega**2),
            "B_r": (Phi.T @ F, omega**2),
        }
        out = {}
        for key, (A, g) in blocks.items():
            full = np.zeros((k + 1, k + 1))
            full[:k, :k] = A
            full[k, k] = g
            out[key] = full
        return cls(names=[*names, GAZE_NAME], **out)

    @property
    def size(self) -> int:
        """Number of reduced coordinates k."""
        return len(self.names)

    def static_gain(self) -> np.ndarray:
        """K_r⁻¹B_r, (k, k): the rest state per unit activation (I for the muscle basis)."""
        return np.linalg.solve(self.K_r, self.B_r)

    def state_space(self) -> tuple[np.ndarray, np.ndarray]:
        """Continuous state space ẋ = A x + B a with x = [q; q̇] (REFERENCE §4).

        Returns
        -------
        A : (2k, 2k) array
            [[0, I], [−M_r⁻¹K_r, −M_r⁻¹D_r]], 1/s and 1/s².
        B : (2k, k) array
            [[0], [M_r⁻¹B_r]].
        """
        k = self.size
        MinvK, MinvD, MinvB = np.split(
            np.linalg.solve(self.M_r, np.hstack([self.K_r, self.D_r, self.B_r])), 3, axis=1
        )
        A = np.block([[np.zeros((k, k)), np.eye(k)], [-MinvK, -MinvD]])
        B = np.vstack([np.zeros((k, k)), MinvB])
        return A, B

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The four matrices as float64 arrays keyed ``M_r, D_r, K_r, B_r`` (model bundle)."""
        return {key: np.array(getattr(self, key), dtype=np.float64) for key in _KEYS}

    @classmethod
    def from_arrays(cls, names: Sequence[str], arrays: dict[str, np.ndarray]) -> ReducedModel:
        """Rebuild from :meth:`to_arrays` output; ``ValueError`` on a missing or bad array."""
        missing = [key for key in _KEYS if key not in arrays]
        if missing:
            raise ValueError(f"reduced model arrays missing: {', '.join(missing)}")
        return cls(
            names=list(names),
            **{key: np.array(arrays[key], dtype=np.float64) for key in _KEYS},
        )


_KEYS = ("M_r", "D_r", "K_r", "B_r")


def gaze_plant(model: ReducedModel) -> tuple[np.ndarray, np.ndarray]:
    """The gaze block of ``model`` as (A_g (2, 2), B_g (2,)) for x_g = [g; ġ]."""
    g = model.names.index(GAZE_NAME)
    m, d, kk, b = (getattr(model, key)[g, g] for key in _KEYS)
    return np.array([[0.0, 1.0], [-kk / m, -d / m]]), np.array([0.0, b / m])


def discretize_foh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, ...]:
    """Exact discretization of ẋ = A x + B a for a linearly interpolated input.

    With a(t) = a_k + s (a_{k+1} − a_k), s = (t − t_k)/Δt:
    x_{k+1} = Φ x_k + Γ₀ a_k + Γ₁ (a_{k+1} − a_k), from
    expm([[AΔt, BΔt, 0], [0, 0, I], [0, 0, 0]]) = [[Φ, Γ₀, Γ₁], …].

    Parameters
    ----------
    A : (s, s) array
    B : (s,) or (s, m) array
    dt : float
        Interval Δt, s.

    Returns
    -------
    Phi, Gamma0, Gamma1 : arrays (s, s), (s, m), (s, m)
    """
    B2 = B.reshape(A.shape[0], -1)
    s, m = B2.shape
    Z = np.zeros((s + 2 * m, s + 2 * m))
    Z[:s, :s] = A * dt
    Z[:s, s : s + m] = B2 * dt
    Z[s : s + m, s + m :] = np.eye(m)
    E = scipy.linalg.expm(Z)
    return E[:s, :s], E[:s, s : s + m], E[:s, s + m :]


class _Mesh(Protocol):
    @property
    def nodes(self) -> np.ndarray: ...


class FullModel(Protocol):
    """What :func:`simulate` needs of a face model (``facetrack_cli.fem.model.FaceModel``)."""

    @property
    def mesh(self) -> _Mesh: ...
    @property
    def M_ff(self) -> Matrix: ...
    @property
    def D_ff(self) -> Matrix: ...
    @property
    def K_ff(self) -> Matrix: ...
    @property
    def F_f(self) -> Matrix: ...
    @property
    def free_dofs(self) -> np.ndarray: ...
    @property
    def basis(self) -> np.ndarray: ...
    @property
    def reduced(self) -> ReducedModel: ...


@dataclass(frozen=True)
class SimulationFrame:
    """One frame of a simulation.

    Attributes
    ----------
    index : int
        Frame number k (time k Δt).
    q : (k,) array
        Full response projected on the muscle basis, gaze_x = the gaze state.
    displacement : (n_nodes, 3) array
        Node translations, m (fixed nodes zero).
    gaze : float
        Eyeball yaw state, gaze_x units.
    """

    index: int
    q: np.ndarray
    displacement: np.ndarray
    gaze: float


@dataclass(frozen=True)
class Simulation:
    """A ground-truth run of the full model.

    Attributes
    ----------
    q : (N, k) array
        Deformation state in the muscle basis (columns = ``model.reduced.names``).
    displacement : (N, n_nodes, 3) array
        Node translations, m.
    gaze : (N,) array
        Eyeball yaw state, gaze_x units (also the gaze_x column of ``q``).
    """

    q: np.ndarray
    displacement: np.ndarray
    gaze: np.ndarray


def simulate_iter(
    model: FullModel,
    activations: np.ndarray,
    dt: float,
    substeps: int = 4,
    quiet: bool = True,
) -> Iterator[SimulationFrame]:
    """Integrate the full FEM from rest and yield one frame at a time (constant memory).

    The skin follows equation (1) on the free DOFs, M_ff ü + D_ff u̇ + K_ff u = F_f a(t),
    by :class:`NewmarkIntegrator` with ``substeps`` steps per frame; a(t) is linearly
    interpolated between frames (so a(t) is piecewise linear and each frame's state depends
    only on the activations up to it). q is the mass-weighted least-squares fit of u on the
    muscle basis, q = (ΦᵀMΦ)⁻¹ΦᵀM u, equal to a at rest. The gaze follows its plant from
    ``model.reduced``, discretized exactly for the same piecewise-linear input.

    The trapezoidal rule does not damp modes much stiffer than 1/Δt, and a Rayleigh-damped
    shell has many (the β K term makes them overdamped with very fast roots). Smooth timelines
    barely excite them (on the face model at 30 frames/s, 4 substeps keep q within ~2e-3 of a
    64-substep run); an activation that jumps leaves a small slowly decaying residue (≈ 1e-3
    after 0.5 s for a step of a smile), so use more substeps for step inputs.

    Parameters
    ----------
    model : FullModel
        The face model (``build_face_model``).
    activations : (N, k) array
        a(t_k) at t_k = k Δt, columns in ``model.reduced.names`` order.
    dt : float
        Frame interval Δt, s.
    substeps : int
        Newmark steps per frame.
    quiet : bool
        Hide the progress bar.

    Yields
    ------
    SimulationFrame
        Frames 0 … N−1; frame 0 is the rest state.
    """
    names = model.reduced.names
    a = np.asarray(activations, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != len(names) or a.shape[0] < 1:
        raise ValueError(f"activations must be (N, {len(names)}), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("activations are not finite")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive frame interval, got {dt}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps}")
    g = names.index(GAZE_NAME)
    loads = [i for i in range(len(names)) if i != g]
    F = model.F_f.toarray() if sp.issparse(model.F_f) else np.asarray(model.F_f, np.float64)
    Phi = np.asarray(model.basis, dtype=np.float64)
    if F.shape[1] != len(loads) or Phi.shape != F.shape:
        raise ValueError(f"F_f {F.shape} and basis {Phi.shape} need one column per load muscle")

    # q = (ΦᵀMΦ)⁻¹ΦᵀM u, precomputed as a (k−1, n) projector.
    MPhi = np.asarray(model.M_ff @ Phi)
    projector = np.linalg.solve(_sym(Phi.T @ MPhi), MPhi.T)

    n_nodes = model.mesh.nodes.shape[0]
    free = np.asarray(model.free_dofs)
    translation = free % 6 < 3
    node_of, axis_of = free[translation] // 6, free[translation] % 6

    def frame(index: int, u: np.ndarray, x_g: np.ndarray) -> SimulationFrame:
        q = np.empty(len(names))
        q[loads] = projector @ u
        q[g] = x_g[0]
        disp = np.zeros((n_nodes, 3))
        disp[node_of, axis_of] = u[translation]
        return SimulationFrame(index=index, q=q, displacement=disp, gaze=float(x_g[0]))

    N = a.shape[0]
    h = dt / substeps
    a_load = a[:, loads]
    integrator = NewmarkIntegrator(
        model.M_ff, model.D_ff, model.K_ff, h, R0=F @ a_load[0]
    )
    Phi_g, Gamma0, Gamma1 = discretize_foh(*gaze_plant(model.reduced), dt)
    x_g = np.zeros(2)
    yield frame(0, integrator.u, x_g)
    with progress(total=N - 1, desc="simulate", quiet=quiet) as bar:
        for k in range(1, N):
            R_prev, R_next = F @ a_load[k - 1], F @ a_load[k]
            for j in range(1, substeps + 1):
                s = j / substeps
                integrator.step((1.0 - s) * R_prev + s * R_next)
            x_g = Phi_g @ x_g + Gamma0[:, 0] * a[k - 1, g] + Gamma1[:, 0] * (a[k, g] - a[k - 1, g])
            bar.update(1)
            yield frame(k, integrator.u, x_g)


def simulate(
    model: FullModel,
    activations: np.ndarray,
    dt: float,
    substeps: int = 4,
    quiet: bool = True,
) -> Simulation:
    """Collect :func:`simulate_iter` into arrays (see there for the method).

    Returns
    -------
    Simulation
        q (N, k), displacement (N, n_nodes, 3), gaze (N,).
    """
    N = np.shape(activations)[0]
    q = np.empty((N, model.reduced.size))
    displacement = np.empty((N, model.mesh.nodes.shape[0], 3))
    gaze = np.empty(N)
    for f in simulate_iter(model, activations, dt, substeps=substeps, quiet=quiet):
        q[f.index], displacement[f.index], gaze[f.index] = f.q, f.displacement, f.gaze
    return Simulation(q=q, displacement=displacement, gaze=gaze)
