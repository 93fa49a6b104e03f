"""Flat 3-node shell element: CST membrane + DKT plate bending + a drilling spring.

Every function works on a stack of ``m`` triangles at once (arrays with a leading axis ``m``);
nothing loops over elements. Formulas follow REFERENCE §1 (Batoz, Bathe & Ho 1980 for DKT).

Degrees of freedom per node, in this order, about the global axes (m and rad)::

    [ux, uy, uz, θx, θy, θz]

so one element has 18 DOFs ordered node 1 (6), node 2 (6), node 3 (6). In the element's local
frame (e1 along p1→p2, n the normal, e2 = n × e1) the membrane uses (ux, uy), the plate uses
(uz, θx, θy) and the drilling spring uses θz. Rotations are right-handed rotation vectors, so a
rotation θx about e1 lifts points at +y: w = θx·y, i.e. θx = ∂w/∂y and θy = −∂w/∂x — exactly
the DKT convention of REFERENCE §1, and no sign change is needed between the two.
"""

from __future__ import annotations

import numpy as np

# Local DOF slots inside the 6 DOFs of one node.
MEMBRANE_SLOTS = (0, 1)  # u, v
BENDING_SLOTS = (2, 3, 4)  # w, θx, θy
DRILLING_SLOT = 5  # θz

#: Drilling spring = DRILLING_FACTOR × mean rotational diagonal of the element's K_b (REFERENCE §1).
DRILLING_FACTOR = 1e-3

#: 3-point Gauss rule on the unit triangle, exact for the quadratic DKT integrand: (ξ, η), weight.
GAUSS_POINTS = np.array([[1 / 6, 1 / 6], [2 / 3, 1 / 6], [1 / 6, 2 / 3]])
GAUSS_WEIGHTS = np.full(3, 1 / 6)

# Area below which (relative to the longest edge squared) a triangle counts as degenerate.
_DEGENERATE = 1e-12


def check_material(E: float, nu: float) -> None:
    """Raise ``ValueError`` unless E > 0 and −1 < ν < 0.5 (isotropic, positive definite)."""
    if not np.isfinite(E) or E <= 0:
        raise ValueError(f"Young's modulus E must be a positive finite number, got {E!r}")
    if not np.isfinite(nu) or not -1.0 < nu < 0.5:
        raise ValueError(f"Poisson's ratio nu must lie in the open interval (-1, 0.5), got {nu!r}")


def element_thickness(thickness: float | np.ndarray, m: int) -> np.ndarray:
    """Per-element thickness (m,) in m from a scalar or an (m,) array; all values must be > 0."""
    t = np.asarray(thickness, dtype=float)
    if t.ndim == 0:
        t = np.full(m, float(t))
    if t.shape != (m,):
        raise ValueError(f"thickness must be a scalar or have shape ({m},), got shape {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(t <= 0):
        raise ValueError("thickness must be positive and finite for every element")
    return t


def plane_stress_matrix(E: float, nu: float) -> np.ndarray:
    """Isotropic plane-stress matrix C (3, 3) in Pa, Voigt order (xx, yy, xy with γ = 2ε).

    C = E/(1−ν²)·[[1, ν, 0], [ν, 1, 0], [0, 0, (1−ν)/2]]   (REFERENCE §1)
    """
    return E / (1 - nu**2) * np.array([[1.0, nu, 0.0], [nu, 1.0, 0.0], [0.0, 0.0, (1 - nu) / 2]])


def local_frames(P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local frame, in-plane coordinates and area of each triangle.

    Parameters
    ----------
    P : (m, 3, 3) float
        Corner coordinates p1, p2, p3 of each triangle (m).

    Returns
    -------
    R : (m, 3, 3)
        Rotation with rows e1 = (p2−p1)/|p2−p1|, e2 = n × e1, n = unit (p2−p1)×(p3−p1);
        local vector = R @ global vector.
    xy : (m, 3, 2)
        Corner coordinates in the local frame, relative to p1 (so x1 = y1 = 0, y2 = 0, y3 > 0).
    area : (m,)
        Triangle area in m².

    Raises
    ------
    ValueError
        If a triangle is degenerate (zero area) or a coordinate is not finite.
    """
    if P.ndim != 3 or P.shape[1:] != (3, 3):
        raise ValueError(f"triangle corners must have shape (m, 3, 3), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError("node coordinates must be finite")
    d12 = P[:, 1] - P[:, 0]
    d13 = P[:, 2] - P[:, 0]
    normal = np.cross(d12, d13)
    twice_area = np.linalg.norm(normal, axis=1)
    longest = np.max(np.linalg.norm(P - np.roll(P, 1, axis=1), axis=2), axis=1)
    bad = twice_area <= _DEGENERATE * longest**2
    if np.any(bad):
        first = np.flatnonzero(bad)[:5].tolist()
        raise ValueError(f"{int(bad.sum())} degenerate (zero-area) triangle(s), e.g. index {first}")
    n = normal / twice_area[:, None]
    e1 = d12 / np.linalg.norm(d12, axis=1)[:, None]
    e2 = np.cross(n, e1)
    R = np.stack([e1, e2, n], axis=1)
    xy = np.einsum("mij,mkj->mki", R[:, :2], P - P[:, :1])
    return R, xy, twice_area / 2


def local_area(xy: np.ndarray) -> np.ndarray:
    """Signed area (m,) in m² of triangles given by local corner coordinates xy (m, 3, 2)."""
    d12 = xy[:, 1] - xy[:, 0]
    d13 = xy[:, 2] - xy[:, 0]
    return 0.5 * (d12[:, 0] * d13[:, 1] - d12[:, 1] * d13[:, 0])


def cst_strain_matrix(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CST strain–displacement matrix B (m, 3, 6) for DOFs (u1, v1, u2, v2, u3, v3), and area (m,).

    B = (1/2A)·[[b_i, 0], [0, c_i], [c_i, b_i]],  b = (y2−y3, y3−y1, y1−y2),
    c = (x3−x2, x1−x3, x2−x1)   (REFERENCE §1)
    """
    x, y = xy[..., 0], xy[..., 1]
    b = np.roll(y, -1, axis=1) - np.roll(y, -2, axis=1)
    c = np.roll(x, -2, axis=1) - np.roll(x, -1, axis=1)
    area = local_area(xy)
    B = np.zeros((len(xy), 3, 6))
    B[:, 0, 0::2] = b
    B[:, 1, 1::2] = c
    B[:, 2, 0::2] = c
    B[:, 2, 1::2] = b
    return B / (2 * area)[:, None, None], area


def cst_stiffness(xy: np.ndarray, t: np.ndarray, C: np.ndarray) -> np.ndarray:
    """CST membrane stiffness K_m = t·A·Bᵀ C B, (m, 6, 6) in N/m; xy (m, 3, 2) m, t (m,) m."""
    B, area = cst_strain_matrix(xy)
    return (t * area)[:, None, None] * (B.transpose(0, 2, 1) @ C @ B)


def _side_coefficients(xy: np.ndarray) -> tuple[np.ndarray, ...]:
    """DKT side coefficients a, b, c, d, e, each (m, 3) for sides k = 4, 5, 6 ↔ ij = 23, 31, 12.

    a_k = −xij/l², b_k = ¾·xij·yij/l², c_k = (¼xij² − ½yij²)/l², d_k = −yij/l²,
    e_k = (¼yij² − ½xij²)/l²   with xij = xi − xj   (REFERENCE §1)
    """
    # Side k = 4, 5, 6 joins corners (i, j) = (2, 3), (3, 1), (1, 2): j follows i cyclically.
    dx = xy[:, [1, 2, 0], 0] - xy[:, [2, 0, 1], 0]
    dy = xy[:, [1, 2, 0], 1] - xy[:, [2, 0, 1], 1]
    l2 = dx**2 + dy**2
    a = -dx / l2
    b = 0.75 * dx * dy / l2
    c = (0.25 * dx**2 - 0.5 * dy**2) / l2
    d = -dy / l2
    e = (0.25 * dy**2 - 0.5 * dx**2) / l2
    return a, b, c, d, e


def _quadratic_shape_derivatives(xi: float, eta: float) -> np.ndarray:
    """∂N/∂ξ and ∂N/∂η of the six quadratic functions N1..N6 at (ξ, η): array (2, 6).

    N1 = L(2L−1), N2 = ξ(2ξ−1), N3 = η(2η−1), N4 = 4ξη, N5 = 4ηL, N6 = 4ξL, L = 1−ξ−η.
    """
    L = 1 - xi - eta
    return np.array(
        [
            [1 - 4 * L, 4 * xi - 1, 0.0, 4 * eta, -4 * eta, 4 * (L - xi)],
            [1 - 4 * L, 0.0, 4 * eta - 1, 4 * xi, 4 * (L - eta), -4 * xi],
        ]
    )


def _dkt_rotation_coefficients(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients Cx, Cy (m, 9, 6) with Hx = Cx·N and Hy = Cy·N, N = (N1, …, N6).

    For corner i with its two sides p (i→next) and q (previous→i) — (6, 5), (4, 6), (5, 4):
    Hx = [1.5(a_p N_p − a_q N_q), b_p N_p + b_q N_q, N_i − c_p N_p − c_q N_q],
    Hy = [1.5(d_p N_p − d_q N_q), −N_i + e_p N_p + e_q N_q, −b_p N_p − b_q N_q],
    the rows for DOFs (w_i, θx_i, θy_i)   (REFERENCE §1, Batoz et al. 1980).
    """
    a, b, c, d, e = _side_coefficients(xy)
    Cx = np.zeros((len(xy), 9, 6))
    Cy = np.zeros((len(xy), 9, 6))
    # Side arrays are indexed 0, 1, 2 for sides 4, 5, 6; their midside functions are N4, N5, N6.
    for i, (p, q) in enumerate([(2, 1), (0, 2), (1, 0)]):
        Np, Nq = 3 + p, 3 + q
        Cx[:, 3 * i, Np], Cx[:, 3 * i, Nq] = 1.5 * a[:, p], -1.5 * a[:, q]
        Cx[:, 3 * i + 1, Np], Cx[:, 3 * i + 1, Nq] = b[:, p], b[:, q]
        Cx[:, 3 * i + 2, i] = 1.0
        Cx[:, 3 * i + 2, Np], Cx[:, 3 * i + 2, Nq] = -c[:, p], -c[:, q]
        Cy[:, 3 * i, Np], Cy[:, 3 * i, Nq] = 1.5 * d[:, p], -1.5 * d[:, q]
        Cy[:, 3 * i + 1, i] = -1.0
        Cy[:, 3 * i + 1, Np], Cy[:, 3 * i + 1, Nq] = e[:, p], e[:, q]
        Cy[:, 3 * i + 2, Np], Cy[:, 3 * i + 2, Nq] = -b[:, p], -b[:, q]
    return Cx, Cy


def dkt_curvature_matrix(xy: np.ndarray, xi: float, eta: float) -> np.ndarray:
    """DKT curvature–displacement matrix B (m, 3, 9) at (ξ, η), DOFs (w, θx, θy) per corner.

    κ = B·u with κ = (βx,x, βy,y, βx,y + βy,x), βx = Hx·u, βy = Hy·u (so κ = −(w,xx, w,yy, 2w,xy)):
    B = (1/2A)·[y31 Hx,ξ + y12 Hx,η ; −x31 Hy,ξ − x12 Hy,η ;
                −x31 Hx,ξ − x12 Hx,η + y31 Hy,ξ + y12 Hy,η]   (REFERENCE §1)
    """
    Cx, Cy = _dkt_rotation_coefficients(xy)
    dN = _quadratic_shape_derivatives(xi, eta)
    Hx_xi, Hx_eta = Cx @ dN[0], Cx @ dN[1]
    Hy_xi, Hy_eta = Cy @ dN[0], Cy @ dN[1]
    x31 = (xy[:, 2, 0] - xy[:, 0, 0])[:, None]
    y31 = (xy[:, 2, 1] - xy[:, 0, 1])[:, None]
    x12 = (xy[:, 0, 0] - xy[:, 1, 0])[:, None]
    y12 = (xy[:, 0, 1] - xy[:, 1, 1])[:, None]
    B = np.stack(
        [
            y31 * Hx_xi + y12 * Hx_eta,
            -x31 * Hy_xi - x12 * Hy_eta,
            -x31 * Hx_xi - x12 * Hx_eta + y31 * Hy_xi + y12 * Hy_eta,
        ],
        axis=1,
    )
    return B / (2 * local_area(xy))[:, None, None]


def dkt_stiffness(xy: np.ndarray, t: np.ndarray, C: np.ndarray) -> np.ndarray:
    """DKT bending stiffness (m, 9, 9), DOFs (w, θx, θy) per corner, units N·m per (m or rad).

    K_b = Σ_gp w·2A·Bᵀ D_b B,  D_b = t³/12·C, 3-point rule (exact)   (REFERENCE §1)
    """
    area = local_area(xy)
    K = np.zeros((len(xy), 9, 9))
    for (xi, eta), w in zip(GAUSS_POINTS, GAUSS_WEIGHTS, strict=True):
        B = dkt_curvature_matrix(xy, xi, eta)
        K += (w * 2 * area * t**3 / 12)[:, None, None] * (B.transpose(0, 2, 1) @ C @ B)
    return K


def drilling_constraint(xy: np.ndarray) -> np.ndarray:
    """G (m, 3, 9) with G·(u1, v1, θz1, …) = θz_i − ω, ω = ½(v,x − u,y) the CST's rotation.

    The drilling spring k_d·|G u|² (Hughes & Brezzi 1989 style penalty) stiffens θz without
    stiffening rigid rotations: θz equal to the membrane's own rotation costs nothing, so a free
    element keeps exactly its 6 rigid-body modes, in any orientation.
    """
    B, _ = cst_strain_matrix(xy)
    # B[:, 0, 0::2] = ∂N_j/∂x and B[:, 1, 1::2] = ∂N_j/∂y.
    omega = np.zeros((len(xy), 9))
    omega[:, 0::3] = -0.5 * B[:, 1, 1::2]  # −½ ∂N_j/∂y  on u_j
    omega[:, 1::3] = 0.5 * B[:, 0, 0::2]  # +½ ∂N_j/∂x  on v_j
    G = -np.repeat(omega[:, None, :], 3, axis=1)
    G[:, [0, 1, 2], [2, 5, 8]] += 1.0
    return G


def local_stiffness(xy: np.ndarray, t: np.ndarray, E: float, nu: float,
                    drilling: bool = True) -> np.ndarray:
    """Element stiffness (m, 18, 18) in the local frame, 6 DOFs per corner (u, v, w, θx, θy, θz).

    K_local = K_m (u, v) ⊕ K_b (w, θx, θy) ⊕ k_d GᵀG (u, v, θz), with
    k_d = 1e-3 × mean of K_b's rotational diagonal, per element (REFERENCE §1).
    """
    C = plane_stress_matrix(E, nu)
    corner = np.arange(3)[:, None] * 6
    mem = (corner + np.array(MEMBRANE_SLOTS)).ravel()
    bend = (corner + np.array(BENDING_SLOTS)).ravel()
    drill = (corner + np.array([*MEMBRANE_SLOTS, DRILLING_SLOT])).ravel()

    K = np.zeros((len(xy), 18, 18))
    K[:, mem[:, None], mem] = cst_stiffness(xy, t, C)
    K_b = dkt_stiffness(xy, t, C)
    K[:, bend[:, None], bend] = K_b
    if drilling:
        rot_diag = np.diagonal(K_b, axis1=1, axis2=2)[:, [1, 2, 4, 5, 7, 8]]
        k_d = DRILLING_FACTOR * rot_diag.mean(axis=1)
        G = drilling_constraint(xy)
        K[:, drill[:, None], drill] += k_d[:, None, None] * (G.transpose(0, 2, 1) @ G)
    return K


def transformation(R: np.ndarray) -> np.ndarray:
    """T = blockdiag(R × 6), (m, 18, 18): local DOFs = T @ global DOFs."""
    return np.einsum("ab,mij->maibj", np.eye(6), R).reshape(len(R), 18, 18)


def shell_stiffness(P: np.ndarray, E: float, nu: float, t: float | np.ndarray,
                    drilling: bool = True) -> np.ndarray:
    """Global-frame element stiffness K_e = Tᵀ K_local T, (m, 18, 18).

    Parameters
    ----------
    P : (m, 3, 3) float
        Corner coordinates in m.
    E, nu : float
        Young's modulus (Pa) and Poisson's ratio.
    t : float or (m,) float
        Element thickness in m.
    drilling : bool
        Add the drilling spring (without it θz has no stiffness: 9 zero modes per element).
    """
    check_material(E, nu)
    t = element_thickness(t, len(P))
    R, xy, _ = local_frames(P)
    T = transformation(R)
    return T.transpose(0, 2, 1) @ local_stiffness(xy, t, E, nu, drilling) @ T


def shell_mass(P: np.ndarray, t: float | np.ndarray, density: float,
               kind: str = "lumped") -> np.ndarray:
    """Element mass (m, 18, 18) in kg (translations) and kg·m² (rotations), global frame.

    Translations: lumped ρtA/3 per corner, or the consistent membrane mass
    ρtA/12·[[2,1,1],[1,2,1],[1,1,2]] ⊗ I3 (REFERENCE §1). Rotations (both kinds): the rotary
    inertia of the plate slice, ρt³/12 per unit area, lumped as ρt³A/36 per corner about each
    axis. It is negligible for thin shells (relative size ~ (t/h)²) but makes M positive definite
    on every DOF. Both blocks are multiples of I3, so they need no transformation.
    """
    if not np.isfinite(density) or density <= 0:
        raise ValueError(f"density must be a positive finite number, got {density!r}")
    if kind not in ("lumped", "consistent"):
        raise ValueError(f"mass must be 'lumped' or 'consistent', got {kind!r}")
    t = element_thickness(t, len(P))
    _, _, area = local_frames(P)
    m_t = density * t * area
    # Corner-to-corner weights of ρtA: lumped I/3, consistent [[2,1,1],[1,2,1],[1,1,2]]/12.
    pattern = np.eye(3) / 3 if kind == "lumped" else (np.ones((3, 3)) + np.eye(3)) / 12
    translation = np.diag([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
    rotation = np.diag([0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
    rotary = m_t * t**2 / 36
    Me = (np.einsum("m,ab,ij->maibj", m_t, pattern, translation)
          + np.einsum("m,ab,ij->maibj", rotary, np.eye(3), rotation))
    return Me.reshape(len(P), 18, 18)
