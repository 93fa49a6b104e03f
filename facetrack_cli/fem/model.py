"""The assembled face model: M ü + D u̇ + K u = R on the free DOFs (paper §2, eq. 1).

:func:`build_face_model` puts the pieces together: the procedural mesh
(:mod:`~facetrack_cli.fem.mesh`), its shell stiffness and lumped mass by the direct stiffness
method (:mod:`~facetrack_cli.fem.assembly`) plus the elastic foundation of the soft tissue over
bone on the translational diagonal of K, the skull attachment (fixed rim nodes removed),
Rayleigh damping, the muscle loads (:mod:`~facetrack_cli.fem.muscles`), the muscle basis
Φ = K⁻¹F and its reduced model (:mod:`~facetrack_cli.fem.dynamics`).

Face tissue is heavily damped: D = αM + βK gives ζ = ``DAMPING_RATIO`` at the lowest and at
the tenth natural frequency (less in between, more outside). With the mesh's foundation the
lowest natural frequency is about 15 Hz (documented range :data:`LOWEST_FREQUENCY_RANGE`);
these low modes are out-of-plane motions of the skin on its foundation.

The muscles mostly *slide* the skin in its plane, and the membrane stiffness of skin puts those
patterns at 240–900 Hz (Rayleigh quotients of the basis columns), far above the 10th mode,
where βK overdamps them: they relax like a Kelvin–Voigt solid with time constant ≈ β, so
the deformation follows a step of activation within about a frame of 30 frames/s video.

>>> model = build_face_model(0.5)
>>> bool(8.0 < natural_frequencies(model, k=1)[0] < 20.0)
True
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import LinearOperator, eigsh

from facetrack_cli.fem.assembly import SKIN_DENSITY, SKIN_E, SKIN_NU, assemble, rayleigh
from facetrack_cli.fem.dynamics import ReducedModel, factorize, muscle_basis
from facetrack_cli.fem.mesh import FaceMesh, build_face_mesh
from facetrack_cli.fem.muscles import GAZE_NAME, LOAD_MUSCLES, MUSCLE_NAMES, free_dofs, muscle_loads

DAMPING_RATIO = 0.6
"""ζ of the Rayleigh damping at the first and the ``DAMPING_MODE``-th natural frequency."""
DAMPING_MODE = 10
LOWEST_FREQUENCY_RANGE = (8.0, 20.0)
"""Documented range of the model's lowest natural frequency, Hz (skin and default mesh)."""


@dataclass(frozen=True, eq=False)
class FaceModel:
    """The face model, full and reduced.

    Attributes
    ----------
    mesh : FaceMesh
    K, M : scipy.sparse.csr_matrix, (6n, 6n)
        Stiffness (shell + foundation) and lumped mass of all DOFs, no boundary conditions.
    F : ndarray, (6n, 16)
        Muscle load patterns (N per unit activation), columns ``names``.
    free_dofs : ndarray
        Indices of the DOFs left after fixing the skull-attached nodes (sorted).
    K_ff, M_ff, D_ff : scipy.sparse.csc_matrix
        K, M and the Rayleigh damping on the free DOFs.
    F_f : ndarray, (free DOFs, 16)
        F on the free DOFs: the load R = F_f a.
    basis : ndarray, (free DOFs, 16)
        The muscle basis Φ = K_ff⁻¹F_f, m per unit activation.
    reduced : ReducedModel
        Galerkin projection on Φ with gaze_x appended (``reduced.names == MUSCLE_NAMES``).
    names : list of str
        The 16 load muscles (columns of F).
    rayleigh : tuple of float
        (α 1/s, β s) of D = αM + βK.
    """

    mesh: FaceMesh
    K: sp.csr_matrix
    M: sp.csr_matrix
    F: np.ndarray
    free_dofs: np.ndarray
    K_ff: sp.csc_matrix
    M_ff: sp.csc_matrix
    D_ff: sp.csc_matrix
    F_f: np.ndarray
    basis: np.ndarray
    reduced: ReducedModel
    names: list[str]
    rayleigh: tuple[float, float]

    @property
    def D(self) -> sp.csc_matrix:
        """Rayleigh damping on the free DOFs (alias of ``D_ff``)."""
        return self.D_ff


def _eigenvalues(
    K_ff: sp.spmatrix,
    M_ff: sp.spmatrix,
    k: int,
    solve: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """The k smallest ω² of K φ = ω² M φ by shift-invert Lanczos about 0, (rad/s)², sorted.

    The shift-invert operator K⁻¹ is ``solve`` (:func:`~facetrack_cli.fem.dynamics.factorize`
    of K, made if not given): its symmetric-mode LU solves several times faster than the
    general one ``eigsh`` would make.
    """
    solve = solve or factorize(K_ff, "K")
    inverse = LinearOperator(K_ff.shape, matvec=solve, dtype=np.float64)
    # a fixed start vector: ARPACK's default one is random, and so would be the damping
    v0 = np.ones(K_ff.shape[0])
    w = eigsh(K_ff, k=k, M=M_ff, sigma=0.0, which="LM", v0=v0, OPinv=inverse,
              return_eigenvectors=False)
    return np.sort(np.asarray(w))


def build_face_model(
    resolution: float = 1.0,
    E: float = SKIN_E,
    nu: float = SKIN_NU,
    density: float = SKIN_DENSITY,
    zeta: float = DAMPING_RATIO,
) -> FaceModel:
    """Assemble the face model (deterministic).

    Parameters
    ----------
    resolution : float
        Mesh resolution (:func:`~facetrack_cli.fem.mesh.build_face_mesh`); 1.0 ≈ 2,100 nodes.
    E, nu, density : float
        Skin Young's modulus (Pa), Poisson's ratio, density (kg/m³).
    zeta : float
        Rayleigh damping ratio at the 1st and 10th natural frequencies.

    Returns
    -------
    FaceModel
    """
    mesh = build_face_mesh(resolution)
    K_shell, M = assemble(mesh.nodes, mesh.triangles, E=E, nu=nu, thickness=mesh.thickness,
                          density=density, mass="lumped")
    n = mesh.n_nodes
    foundation = np.zeros(6 * n)
    for axis in range(3):
        foundation[axis::6] = mesh.foundation
    K = sp.csr_matrix(K_shell + sp.diags(foundation))
    F, names = muscle_loads(mesh, K)
    free = free_dofs(mesh)
    K_ff = sp.csc_matrix(K[free][:, free])
    M_ff = sp.csc_matrix(M[free][:, free])
    solve_K = factorize(K_ff, "K")  # one factorization for the damping modes and the basis
    omega = np.sqrt(_eigenvalues(K_ff, M_ff, DAMPING_MODE, solve_K))
    D, alpha, beta = rayleigh(M_ff, K_ff, zeta, float(omega[0]), float(omega[-1]))
    F_f = F[free]
    Phi = muscle_basis(K_ff, F_f, solve_K)
    reduced = ReducedModel.from_full(M_ff, D, K_ff, F_f, Phi, names)
    return FaceModel(mesh=mesh, K=K, M=sp.csr_matrix(M), F=F, free_dofs=free, K_ff=K_ff,
                     M_ff=M_ff, D_ff=sp.csc_matrix(D), F_f=F_f, basis=Phi, reduced=reduced,
                     names=names, rayleigh=(alpha, beta))


def natural_frequencies(model: FaceModel, k: int = 6) -> np.ndarray:
    """The k lowest natural frequencies of the free face, Hz, ascending.

    Solves K_ff φ = ω² M_ff φ by shift-invert Lanczos (``scipy.sparse.linalg.eigsh``,
    σ = 0) and returns f = ω / 2π.
    """
    if not 1 <= k < model.K_ff.shape[0] - 1:
        raise ValueError(f"k must lie in [1, {model.K_ff.shape[0] - 2}], got {k}")
    return np.sqrt(_eigenvalues(model.K_ff, model.M_ff, k)) / (2.0 * np.pi)


def static_response(model: FaceModel, activations: np.ndarray) -> np.ndarray:
    """Rest displacement of every node under constant activations, K_ff u = F_f a.

    Parameters
    ----------
    activations : ndarray, shape (17,) or (16,)
        In ``MUSCLE_NAMES`` order (gaze_x, an eyeball rotation, is ignored) or in the order
        of the 16 load muscles.

    Returns
    -------
    ndarray, shape (n, 3)
        Node translations, m (zero on fixed nodes).
    """
    a = np.asarray(activations, dtype=float)
    if a.shape == (len(MUSCLE_NAMES),):
        a = a[[MUSCLE_NAMES.index(name) for name in LOAD_MUSCLES]]
    elif a.shape != (len(LOAD_MUSCLES),):
        raise ValueError(
            f"activations must have shape ({len(MUSCLE_NAMES)},) (with {GAZE_NAME}) or "
            f"({len(LOAD_MUSCLES)},), got {a.shape}"
        )
    if not np.all(np.isfinite(a)):
        raise ValueError("activations are not finite")
    u = np.zeros(6 * model.mesh.n_nodes)
    u[model.free_dofs] = model.basis @ a
    return u.reshape(-1, 6)[:, :3].copy()
