"""Direct stiffness assembly of the shell mesh into sparse K and M, and Rayleigh damping D.

The paper (Essa et al. 1994, eq. 1) writes the face as M ü + D u̇ + K u = R; this module builds
M, K from the triangles (one CST + DKT shell per triangle, :mod:`facetrack_cli.fem.shell`) and
D = αM + βK (REFERENCE §1).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from facetrack_cli.fem.shell import shell_mass, shell_stiffness

#: Young's modulus of facial skin, Pa. In vivo torsion tests give 0.42 MPa (under 30 years) to
#: 0.85 MPa (older) — Agache et al., "Mechanical properties and Young's modulus of human skin
#: in vivo", Arch. Dermatol. Res. 269:221–232 (1980). Indentation studies of the soft-tissue
#: layer report less; 0.5 MPa sits in the commonly used 0.1–1 MPa range.
SKIN_E = 0.5e6
#: Poisson's ratio: soft tissue is nearly incompressible; models use 0.45–0.49.
SKIN_NU = 0.45
#: Density, kg/m³: skin 1.09 g/cm³ (ICRU Report 44, 1989), rounded.
SKIN_DENSITY = 1100.0
#: Thickness of the skin + subcutaneous layer the shell stands for, m (facial skin 1–2.5 mm
#: plus fat; 2–5 mm overall).
SKIN_THICKNESS = 3e-3

DOF_PER_NODE = 6


def element_dofs(triangles: np.ndarray) -> np.ndarray:
    """Global DOF numbers (m, 18) of each triangle's corners, node-major: 6·node + (0..5)."""
    return (DOF_PER_NODE * triangles[:, :, None] + np.arange(DOF_PER_NODE)).reshape(-1, 18)


def scatter(blocks: np.ndarray, dofs: np.ndarray, size: int) -> sp.csr_matrix:
    """Sum element matrices (m, 18, 18) into a (size, size) CSR matrix at DOFs (m, 18) (COO)."""
    rows = np.repeat(dofs, 18, axis=1).ravel()
    cols = np.tile(dofs, (1, 18)).ravel()
    A = sp.coo_matrix((blocks.ravel(), (rows, cols)), shape=(size, size)).tocsr()
    A.eliminate_zeros()
    return A


def _check_mesh(nodes: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    nodes = np.asarray(nodes, dtype=float)
    triangles = np.asarray(triangles)
    if nodes.ndim != 2 or nodes.shape[1] != 3:
        raise ValueError(f"nodes must have shape (n, 3), got {nodes.shape}")
    if triangles.ndim != 2 or triangles.shape[1] != 3 or len(triangles) == 0:
        raise ValueError(f"triangles must have shape (m, 3) with m >= 1, got {triangles.shape}")
    if not np.issubdtype(triangles.dtype, np.integer):
        raise ValueError(f"triangles must be an integer array, got dtype {triangles.dtype}")
    if triangles.min() < 0 or triangles.max() >= len(nodes):
        raise ValueError(
            f"triangle node indices must lie in [0, {len(nodes) - 1}], "
            f"got range [{triangles.min()}, {triangles.max()}]"
        )
    return nodes, triangles.astype(np.int64)


def assemble(
    nodes: np.ndarray,
    triangles: np.ndarray,
    E: float = SKIN_E,
    nu: float = SKIN_NU,
    thickness: float | np.ndarray = SKIN_THICKNESS,
    density: float = SKIN_DENSITY,
    mass: str = "lumped",
) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Stiffness K and mass M of a triangle mesh of flat shells, by the direct stiffness method.

    Parameters
    ----------
    nodes : (n, 3) float
        Node positions, m.
    triangles : (m, 3) int
        Corner node indices of each triangle; the order sets the local normal but not K or M.
    E : float
        Young's modulus, Pa (default :data:`SKIN_E`).
    nu : float
        Poisson's ratio in (−1, 0.5) (default :data:`SKIN_NU`).
    thickness : float or (m,) float
        Shell thickness per element, m (default :data:`SKIN_THICKNESS`).
    density : float
        Mass density, kg/m³ (default :data:`SKIN_DENSITY`).
    mass : {"lumped", "consistent"}
        Translational mass: ρtA/3 per corner, or the consistent membrane mass (REFERENCE §1).
        Rotations carry the lumped rotary inertia ρt³A/36 per corner in both cases.

    Returns
    -------
    K : (6n, 6n) scipy.sparse.csr_matrix
        Stiffness (membrane + bending + drilling), no boundary conditions; DOFs per node
        [ux, uy, uz, θx, θy, θz] about the global axes.
    M : (6n, 6n) scipy.sparse.csr_matrix
        Mass, positive definite on the DOFs of every node used by a triangle.

    Raises
    ------
    ValueError
        On bad shapes, indices out of range, degenerate triangles or invalid material values.

    Notes
    -----
    Nodes that no triangle uses get zero rows in K and M.

    Examples
    --------
    >>> nodes = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    >>> K, M = assemble(nodes, np.array([[0, 1, 2]]), E=1e6, nu=0.3, thickness=0.01)
    >>> K.shape, float(M.diagonal()[0::6].sum())  # ux mass of the 3 corners = ρtA
    ((18, 18), 5.5)
    """
    nodes, triangles = _check_mesh(nodes, triangles)
    P = nodes[triangles]
    dofs = element_dofs(triangles)
    size = DOF_PER_NODE * len(nodes)
    K = scatter(shell_stiffness(P, E, nu, thickness), dofs, size)
    M = scatter(shell_mass(P, thickness, density, mass), dofs, size)
    return K, M


def rayleigh(M: sp.spmatrix, K: sp.spmatrix, zeta: float, omega1: float,
             omega2: float) -> tuple[sp.csr_matrix, float, float]:
    """Rayleigh damping D = αM + βK with damping ratio ζ at both ω1 and ω2 (rad/s).

    Modal damping is ζ(ω) = α/(2ω) + βω/2; equal ζ at ω1 and ω2 gives
    α = 2ζω1ω2/(ω1+ω2), β = 2ζ/(ω1+ω2)   (REFERENCE §1).

    Returns
    -------
    D : scipy.sparse.csr_matrix, same shape as M and K
    alpha : float, 1/s
    beta : float, s

    Examples
    --------
    >>> import scipy.sparse as sp
    >>> _, alpha, beta = rayleigh(sp.eye(2), sp.eye(2), 0.1, 10.0, 40.0)
    >>> round(alpha / (2 * 20) + beta * 20 / 2, 6)  # ζ(20 rad/s) is below 0.1 between ω1 and ω2
    0.08
    """
    if not np.isfinite(zeta) or zeta < 0:
        raise ValueError(f"damping ratio zeta must be >= 0, got {zeta!r}")
    if not (np.isfinite(omega1) and np.isfinite(omega2)) or omega1 <= 0 or omega2 <= 0:
        raise ValueError(f"omega1, omega2 must be positive, got {omega1!r}, {omega2!r}")
    alpha = 2 * zeta * omega1 * omega2 / (omega1 + omega2)
    beta = 2 * zeta / (omega1 + omega2)
    return sp.csr_matrix(alpha * M + beta * K), float(alpha), float(beta)
