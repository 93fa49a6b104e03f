"""Verification of the shell element against closed-form answers (REFERENCE §2).

:func:`run_verification` runs patch tests, the rigid-body mode count, square plates under
uniform and centre point load (simply supported and clamped) against Timoshenko's
coefficients, the O(h²) convergence rate, a plate and a cantilever moved rigidly into an
arbitrary 3-D orientation, and the fundamental frequency of a simply supported plate.
``facetrack model verify`` prints the table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial.transform import Rotation

from facetrack_cli.fem.assembly import assemble
from facetrack_cli.fem.shell import local_frames, shell_stiffness

#: Centre deflection coefficients w·D/(q a⁴) of a uniformly loaded square plate (REFERENCE §2).
SS_PLATE_COEF = 0.00406235
CLAMPED_PLATE_COEF = 0.00126532
#: The same under a centre point load P: w·D/(P a²) (REFERENCE §2).
SS_PLATE_POINT_COEF = 0.01160
CLAMPED_PLATE_POINT_COEF = 0.00561
#: Fundamental frequency λ = ω a² √(ρt/D) of a simply supported square plate: 2π².
SS_PLATE_FREQUENCY = 2 * np.pi**2

# Plate test problem: unit square, thin enough (t/a = 0.01) that rotary inertia is negligible.
_E, _NU, _T, _RHO = 1.0, 0.3, 0.01, 1.0
_D = _E * _T**3 / (12 * (1 - _NU**2))
# An arbitrary rigid motion for the "moved into 3-D" cases.
_ROTATION = Rotation.from_rotvec([0.4, -1.1, 0.7]).as_matrix()
_OFFSET = np.array([0.3, -0.2, 1.5])


@dataclass(frozen=True)
class VerificationCase:
    """One check: ``value`` against ``expected``.

    ``error`` is |value − expected| / |expected|, or |value| when ``expected`` is 0 (the value is
    then already a relative residual); ``passed`` is ``error <= tolerance``.
    """

    name: str
    value: float
    expected: float
    error: float
    tolerance: float
    passed: bool


def _case(name: str, value: float, expected: float, tolerance: float) -> VerificationCase:
    error = abs(value - expected) / abs(expected) if expected != 0 else abs(value)
    return VerificationCase(name, float(value), float(expected), float(error), float(tolerance),
                            bool(error <= tolerance))


@dataclass(frozen=True)
class PlateMesh:
    """A rectangular plate of nx × ny squares, each split into 2 triangles along one diagonal.

    ``nodes`` (N, 3) m, ``triangles`` (2·nx·ny, 3); ``plane (x, y)`` (N, 2) are the coordinates
    in the plate's own frame before any rigid motion; ``axes`` (3, 3) has rows e_x, e_y, n of
    the plate in the world (the identity when unmoved).
    """

    nodes: np.ndarray
    triangles: np.ndarray
    plane: np.ndarray
    axes: np.ndarray

    def nodes_where(self, x: float | None = None, y: float | None = None) -> np.ndarray:
        """Indices of the nodes on the line x = const or y = const of the plate's own frame."""
        on = np.zeros(len(self.plane), dtype=bool)
        if x is not None:
            on |= np.isclose(self.plane[:, 0], x)
        if y is not None:
            on |= np.isclose(self.plane[:, 1], y)
        return np.flatnonzero(on)


def plate_mesh(nx: int, ny: int | None = None, lx: float = 1.0, ly: float | None = None,
               rotation: np.ndarray | None = None, offset: np.ndarray | None = None) -> PlateMesh:
    """Plate mesh of nx × ny rectangles (lx × ly m) split into 2·nx·ny triangles.

    Every rectangle (a, b, d, c) — corners counter-clockwise from (x, y) — is split along the
    diagonal a–d into (a, b, d) and (a, d, c), the layout REFERENCE §2's measured numbers use.
    ``rotation`` (3, 3) and ``offset`` (3,) move the plate rigidly: node = rotation @ p + offset.

    >>> mesh = plate_mesh(2)
    >>> mesh.nodes.shape, mesh.triangles.shape, mesh.nodes_where(x=0.0).tolist()
    ((9, 3), (8, 3), [0, 3, 6])
    """
    ny = nx if ny is None else ny
    ly = lx if ly is None else ly
    gx, gy = np.meshgrid(np.linspace(0, lx, nx + 1), np.linspace(0, ly, ny + 1))
    plane = np.column_stack([gx.ravel(), gy.ravel()])
    i, j = np.meshgrid(np.arange(nx), np.arange(ny))
    a = (j * (nx + 1) + i).ravel()
    b, c = a + 1, a + nx + 1
    d = c + 1
    triangles = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    Q = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
    shift = np.zeros(3) if offset is None else np.asarray(offset, dtype=float)
    nodes = np.column_stack([plane, np.zeros(len(plane))]) @ Q.T + shift
    return PlateMesh(nodes, triangles, plane, Q.T)


def normal_pressure_load(mesh: PlateMesh, q: float) -> np.ndarray:
    """Nodal load vector (6N,) of pressure q (Pa) along the plate normal, lumped qA/3 per corner."""
    _, _, area = local_frames(mesh.nodes[mesh.triangles])
    nodal = np.zeros(len(mesh.nodes))
    np.add.at(nodal, mesh.triangles, np.repeat(q * area[:, None] / 3, 3, axis=1))
    F = np.zeros((len(mesh.nodes), 6))
    F[:, :3] = nodal[:, None] * mesh.axes[2]
    return F.ravel()


def solve_static(K: sp.spmatrix, F: np.ndarray, fixed: np.ndarray) -> np.ndarray:
    """Solve K u = F with u = 0 on the ``fixed`` DOFs; returns the full u."""
    free = np.setdiff1d(np.arange(K.shape[0]), fixed)
    u = np.zeros(K.shape[0])
    u[free] = spla.spsolve(sp.csc_matrix(K[free][:, free]), F[free])
    return u


def _dofs(nodes: np.ndarray, slots: list[int]) -> np.ndarray:
    return (6 * nodes[:, None] + np.array(slots)).ravel()


def plate_supports(mesh: PlateMesh, kind: str) -> np.ndarray:
    """Fixed DOFs of a flat (unmoved) square plate of side a: "simply_supported" or "clamped".

    Simply supported (hard): on every edge u = v = w = 0 and the tangential slope ∂w/∂s is 0
    (θx on x = const edges, θy on y = const) — with these supports this mesh reproduces
    REFERENCE §2's measured coefficients to all printed digits. Clamped: all six DOFs of the
    edge nodes.
    """
    a = mesh.plane[:, 0].max()
    edges = mesh.nodes_where(x=0.0, y=0.0)
    edges = np.union1d(edges, mesh.nodes_where(x=a, y=a))
    if kind == "clamped":
        return _dofs(edges, [0, 1, 2, 3, 4, 5])
    x_edges = np.union1d(mesh.nodes_where(x=0.0), mesh.nodes_where(x=a))
    y_edges = np.union1d(mesh.nodes_where(y=0.0), mesh.nodes_where(y=a))
    return np.concatenate([_dofs(edges, [0, 1, 2]), _dofs(x_edges, [3]), _dofs(y_edges, [4])])


def plate_centre_coefficient(n: int, kind: str, load: str = "uniform",
                             moved: bool = False) -> float:
    """Centre deflection coefficient of the n × n unit plate: w·D/(q a⁴) or w·D/(P a²).

    ``load`` is "uniform" (q = 1 Pa, lumped qA/3) or "point" (P = 1 N at the centre node), both
    along the plate normal. ``moved`` places the plate in an arbitrary 3-D orientation (clamped
    only, since its supports need no plate-aligned DOFs) and measures along its normal.
    """
    if moved and kind != "clamped":
        raise ValueError("only the clamped plate can be moved into 3-D")
    if load not in ("uniform", "point"):
        raise ValueError(f"load must be 'uniform' or 'point', got {load!r}")
    mesh = plate_mesh(n, rotation=_ROTATION, offset=_OFFSET) if moved else plate_mesh(n)
    K, _ = assemble(mesh.nodes, mesh.triangles, E=_E, nu=_NU, thickness=_T, density=_RHO)
    centre = int(np.argmin(np.linalg.norm(mesh.plane - 0.5, axis=1)))
    if load == "uniform":
        F = normal_pressure_load(mesh, 1.0)
    else:
        F = np.zeros(K.shape[0])
        F[6 * centre:6 * centre + 3] = mesh.axes[2]
    u = solve_static(K, F, plate_supports(mesh, kind))
    return float(u[6 * centre:6 * centre + 3] @ mesh.axes[2] * _D)


def plate_frequency(n: int) -> float:
    """Fundamental λ = ω a² √(ρt/D) of the simply supported n × n unit plate, lumped mass.

    M carries the rotary inertia ρt³A/36 per node (relative effect ~(t/a)² ≈ 1e-4 here), the
    stand-in for REFERENCE §2's condensed rotations.
    """
    mesh = plate_mesh(n)
    K, M = assemble(mesh.nodes, mesh.triangles, E=_E, nu=_NU, thickness=_T, density=_RHO)
    free = np.setdiff1d(np.arange(K.shape[0]), plate_supports(mesh, "simply_supported"))
    Kf, Mf = sp.csc_matrix(K[free][:, free]), sp.csc_matrix(M[free][:, free])
    omega2 = spla.eigsh(Kf, k=1, M=Mf, sigma=0.0, which="LM", return_eigenvectors=False)[0]
    return float(np.sqrt(omega2) * np.sqrt(_RHO * _T / _D))


def cantilever_ratio(nx: int = 8, moved: bool = False) -> float:
    """Tip deflection of a cantilever strip over the beam answer PL³/(3EI).

    Strip L = 1, b = 0.1, t = 0.01, ν = 0 (REFERENCE §2) of nx × 1 rectangular cells, clamped at
    x = 0 (all DOFs), tip load P = 1 N along the normal, shared by the two tip nodes.
    """
    L, b, t = 1.0, 0.1, 0.01
    Q, shift = (_ROTATION, _OFFSET) if moved else (None, None)
    mesh = plate_mesh(nx, 1, lx=L, ly=b, rotation=Q, offset=shift)
    K, _ = assemble(mesh.nodes, mesh.triangles, E=_E, nu=0.0, thickness=t, density=_RHO)
    tip = mesh.nodes_where(x=L)
    F = np.zeros((len(mesh.nodes), 6))
    F[tip, :3] = mesh.axes[2] / len(tip)
    u = solve_static(K, F.ravel(), _dofs(mesh.nodes_where(x=0.0), [0, 1, 2, 3, 4, 5]))
    w_tip = u.reshape(-1, 6)[tip, :3] @ mesh.axes[2]
    return float(w_tip.mean() / (L**3 / (3 * _E * b * t**3 / 12)))


def _macneal_harder_patch() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The MacNeal–Harder distorted patch (0.24 × 0.12, 4 inner nodes) in 10 triangles.

    Returns nodes (8, 3), triangles (10, 3), and the indices of the 4 inner nodes.
    """
    xy = [[0, 0], [0.24, 0], [0.24, 0.12], [0, 0.12],
          [0.04, 0.02], [0.18, 0.03], [0.16, 0.08], [0.08, 0.08]]
    quads = [(0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7), (4, 5, 6, 7)]
    triangles = np.array([tri for a, b, c, d in quads for tri in ((a, b, c), (a, c, d))])
    nodes = np.column_stack([np.array(xy, dtype=float), np.zeros(8)])
    return nodes, triangles, np.arange(4, 8)


def patch_test_residual(field: str, rotation: np.ndarray | None = None) -> float:
    """Largest relative error of the inner nodes when the patch's edge nodes carry an exact field.

    "membrane": linear u, v (constant strain; θz = its rotation ω); "bending": quadratic w
    (constant curvature; θx = ∂w/∂y, θy = −∂w/∂x). No load; the inner nodes' six DOFs are
    solved for, optionally with the patch rotated into 3-D by ``rotation`` (3, 3). The error is
    taken over the DOFs the field is about — (u, v) or (w, θx, θy), in the patch's own frame —
    relative to their largest exact value. (θz is held only by the soft drilling spring, about
    1e-8 of the membrane stiffness, so its solved value carries that much more round-off.)
    """
    nodes, triangles, inner = _macneal_harder_patch()
    x, y = nodes[:, 0], nodes[:, 1]
    exact = np.zeros((len(nodes), 6))
    if field == "membrane":
        exact[:, 0] = 1e-3 * (1.0 + x + 0.3 * y)
        exact[:, 1] = 1e-3 * (-0.5 - 0.2 * x + 0.8 * y)
        exact[:, 5] = 0.5e-3 * (-0.2 - 0.3)  # θz = ω = ½(∂v/∂x − ∂u/∂y)
        slots = [0, 1]
    elif field == "bending":
        kxx, kyy, kxy = 1e-3, -2e-3, 1.5e-3
        exact[:, 2] = 0.5 * (kxx * x**2 + kyy * y**2) + kxy * x * y
        exact[:, 3] = kyy * y + kxy * x
        exact[:, 4] = -(kxx * x + kxy * y)
        slots = [2, 3, 4]
    else:
        raise ValueError(f"field must be 'membrane' or 'bending', got {field!r}")
    Q = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
    K, _ = assemble(nodes @ Q.T, triangles, E=_E, nu=_NU, thickness=_T, density=_RHO)
    u = (exact.reshape(-1, 2, 3) @ Q.T).ravel()
    free = _dofs(inner, [0, 1, 2, 3, 4, 5])
    fixed = np.setdiff1d(np.arange(len(u)), free)
    u_solved = u.copy()
    u_solved[free] = spla.spsolve(sp.csc_matrix(K[free][:, free]),
                                  -(K[free][:, fixed] @ u[fixed]))
    solved = (u_solved.reshape(-1, 2, 3) @ Q).reshape(-1, 6)
    return float(np.abs(solved[:, slots] - exact[:, slots]).max() / np.abs(exact[:, slots]).max())


def zero_eigenvalue_count(drilling: bool = True) -> int:
    """Number of (numerically) zero eigenvalues of one free, oddly shaped, tilted element."""
    P = np.array([[[0.1, -0.2, 0.3], [1.2, 0.1, -0.4], [0.4, 0.9, 0.5]]])
    ev = np.linalg.eigvalsh(shell_stiffness(P, _E, _NU, np.array([0.05]), drilling)[0])
    return int(np.sum(np.abs(ev) < 1e-10 * ev.max()))


def run_verification(quick: bool = False) -> list[VerificationCase]:
    """Run every verification case; ``quick`` skips the n = 32 plates (slopes from n = 8, 16).

    Returns
    -------
    list of VerificationCase, expected values from closed-form solutions (REFERENCE §2).
    """
    cases = [
        _case("CST patch test (linear in-plane field), max rel. error",
              patch_test_residual("membrane"), 0.0, 1e-12),
        _case("DKT patch test (constant curvature), max rel. error",
              patch_test_residual("bending"), 0.0, 1e-12),
        _case("free element zero eigenvalues (with drilling)", zero_eigenvalue_count(True), 6, 0),
        _case("free element zero eigenvalues (no drilling)", zero_eigenvalue_count(False), 9, 0),
    ]
    sizes = [8, 16] if quick else [8, 16, 32]
    uniform: dict[str, dict[int, float]] = {}
    for kind, exact, tol in [("simply_supported", SS_PLATE_COEF, 0.01),
                             ("clamped", CLAMPED_PLATE_COEF, 0.015)]:
        coefs = uniform[kind] = {n: plate_centre_coefficient(n, kind) for n in sizes}
        label = kind.replace("_", " ")
        cases.append(_case(f"{label} plate, uniform load, n=16: w D/(q a^4)", coefs[16], exact,
                           tol))
        errors = [abs(coefs[n] / exact - 1) for n in sizes]
        slope = np.polyfit(np.log(1.0 / np.array(sizes)), np.log(errors), 1)[0]
        # O(h²) expected; accepted band [1.8, 2.3] written as 2.05 ± 0.25.
        cases.append(_case(f"{label} plate convergence rate (n={sizes})", slope, 2.05, 0.25 / 2.05))
    flat = uniform["clamped"][16]
    moved = plate_centre_coefficient(16, "clamped", moved=True)
    cases += [
        _case("simply supported plate, centre point load, n=16: w D/(P a^2)",
              plate_centre_coefficient(16, "simply_supported", "point"), SS_PLATE_POINT_COEF,
              0.01),
        _case("clamped plate, centre point load, n=16: w D/(P a^2)",
              plate_centre_coefficient(16, "clamped", "point"), CLAMPED_PLATE_POINT_COEF, 0.015),
        _case("clamped plate moved into 3-D, n=16: w D/(q a^4)", moved, CLAMPED_PLATE_COEF, 0.015),
        _case("clamped plate moved into 3-D / flat", moved / flat, 1.0, 1e-9),
        _case("simply supported plate, n=16: lambda = omega a^2 sqrt(rho t/D)",
              plate_frequency(16), SS_PLATE_FREQUENCY, 0.01),
        _case("cantilever strip, 8 cells: tip w / (P L^3/3EI)", cantilever_ratio(8), 1.0, 0.005),
        _case("cantilever strip moved into 3-D: tip w / (P L^3/3EI)",
              cantilever_ratio(8, moved=True), 1.0, 0.005),
    ]
    return cases
