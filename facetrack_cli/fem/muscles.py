"""Muscles of the face model as load patterns F_i, so that R = Σ aᵢ Fᵢ (paper §2, eq. 1).

Each muscle is first a *displacement field* at full activation, after Waters (1987):

* **Linear muscles** (frontalis, corrugator, levator labii, zygomatic major, depressor
  anguli): attachment V1 on bone, insertion V2 in the skin, zone angle Ω, fall-off radii
  Rs < Rf (REFERENCE §3). A node p, v = p − V1, D = |v|, μ = ∠(V2 − V1, v), moves toward V1 by
  k·A(μ)·R(D) with the cosine factors of Waters' paper,
  A = cos(μ/Ω · π/2) (μ ≤ Ω) and R = cos((1 − D/Rs) · π/2) (D < Rs),
  cos((D − Rs)/(Rf − Rs) · π/2) (Rs ≤ D ≤ Rf); so k is the peak displacement, reached at
  D = Rs on the muscle's axis.
* **Sphincter** (orbicularis oris): ellipse centre c, semi-axes lx, ly,
  f = 1 − √((Δx/lx)² + (Δy/ly)²) inside, p′ = p + k·f·(c − p).
* **Prescribed motions** of tagged nodes, as Waters' own code drives jaw and lids:
  orbicularis oculi closes the upper lid along the straight chord from the upper margin to
  the lower one (:func:`lid_closing_field`); jaw_open turns ``mesh.jaw_nodes`` about the jaw
  axis by ``JAW_ANGLE`` (:func:`jaw_opening_field`).

Each field u_i becomes a load by **F_i = K ũ_i**, with ũ_i the field's translations plus the
node rotations that leave no moment (K_rr θ = −K_rt u_i on the free DOFs), so F_i is a set of
nodal forces and a static solve K u = F_i reproduces the field exactly — the muscle basis
Φ = K⁻¹F is the muscles' own motion, and the dynamics (M, D, K) decide how the skin gets
there. ``gaze_x`` is a rigid eyeball rotation, not a load: it has no column.

Amplitudes at full activation (peak node displacement, m), chosen to be clearly visible
at video resolution and in the range of measured facial motion: see :data:`PEAK`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from facetrack_cli.fem import mesh as face
from facetrack_cli.fem.mesh import FaceMesh, surface_z

MUSCLE_NAMES: tuple[str, ...] = (
    "frontalis_inner_l", "frontalis_inner_r", "frontalis_outer_l", "frontalis_outer_r",
    "corrugator_l", "corrugator_r", "orbicularis_oculi_l", "orbicularis_oculi_r",
    "levator_labii_l", "levator_labii_r", "zygomatic_major_l", "zygomatic_major_r",
    "depressor_anguli_l", "depressor_anguli_r", "orbicularis_oris", "jaw_open", "gaze_x",
)  # fmt: skip
"""Control names in the contract's order (activations in [0, 1]; gaze_x in [−1, 1])."""

GAZE_NAME = "gaze_x"
LOAD_MUSCLES: tuple[str, ...] = tuple(n for n in MUSCLE_NAMES if n != GAZE_NAME)
"""The 16 controls that are loads on the skin (F's columns, in this order)."""


def activation_bounds(names: tuple[str, ...] | list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds (k,) of each control: [0, 1], and [−1, 1] for gaze_x.

    >>> low, high = activation_bounds(["jaw_open", "gaze_x"])
    >>> low.tolist(), high.tolist()
    ([0.0, -1.0], [1.0, 1.0])
    """
    low = np.array([-1.0 if n == GAZE_NAME else 0.0 for n in names])
    return low, np.ones(len(names))

JAW_ANGLE = math.radians(15.0)
"""Jaw rotation at full activation of jaw_open (the chin follows 85 %, the lower lip 65 %)."""

PEAK: dict[str, float] = {
    "frontalis_inner": 0.008,  # brow raise (AU1)
    "frontalis_outer": 0.008,  # outer brow raise (AU2)
    "corrugator": 0.005,  # brows down and together (AU4)
    "levator_labii": 0.005,  # upper lip raise (AU10)
    "zygomatic_major": 0.010,  # mouth corner up and out (AU12)
    "depressor_anguli": 0.007,  # mouth corner down (AU15)
    "orbicularis_oris": 0.006,  # lip purse (AU18/22)
}
"""Waters' contraction k of each muscle at full activation, m (= its peak displacement)."""

_BONE_DEPTH = 0.006  # attachments lie this far under the skin, m
_SKIN_DEPTH = 0.001  # insertions lie in the dermis, m


# === Waters' muscle models (REFERENCE §3) ======================================================


def angular_factor(mu: np.ndarray, omega: float) -> np.ndarray:
    """A = cos(μ/Ω · π/2) for μ ≤ Ω, else 0 (Waters 1987).

    >>> angular_factor(np.array([0.0, 0.5, 1.0, 2.0]), 1.0).round(3).tolist()
    [1.0, 0.707, 0.0, 0.0]
    """
    return np.where(mu <= omega, np.cos(np.clip(mu / omega, 0.0, 1.0) * np.pi / 2), 0.0)


def radial_factor(dist: np.ndarray, rs: float, rf: float) -> np.ndarray:
    """R = cos((1 − D/Rs)·π/2) for D < Rs, cos((D − Rs)/(Rf − Rs)·π/2) up to Rf, else 0."""
    rising = np.cos((1.0 - np.clip(dist / rs, 0.0, 1.0)) * np.pi / 2)
    falling = np.cos(np.clip((dist - rs) / (rf - rs), 0.0, 1.0) * np.pi / 2)
    return np.where(dist < rs, rising, np.where(dist <= rf, falling, 0.0))


@dataclass(frozen=True)
class LinearMuscle:
    """A Waters linear muscle (REFERENCE §3).

    Attributes
    ----------
    name : str
    attachment : ndarray, shape (3,)
        V1, on bone, m.
    insertion : ndarray, shape (3,)
        V2, in the skin, m.
    zone_angle : float
        Ω, rad.
    falloff : tuple of float
        (Rs, Rf), m, measured from V1.
    contraction : float
        k, the peak displacement at full activation, m.
    """

    name: str
    attachment: np.ndarray
    insertion: np.ndarray
    zone_angle: float
    falloff: tuple[float, float]
    contraction: float

    def displacement(self, nodes: np.ndarray) -> np.ndarray:
        """Displacement (n, 3) of ``nodes`` (n, 3) at full activation, m: p′ − p = −k·A·R·v/|v|."""
        v = nodes - self.attachment
        D = np.linalg.norm(v, axis=1)
        axis = self.insertion - self.attachment
        cos_mu = (v @ axis) / (np.maximum(D, 1e-12) * np.linalg.norm(axis))
        mu = np.arccos(np.clip(cos_mu, -1.0, 1.0))
        rs, rf = self.falloff
        gain = self.contraction * angular_factor(mu, self.zone_angle) * radial_factor(D, rs, rf)
        return -(gain / np.maximum(D, 1e-12))[:, None] * v


@dataclass(frozen=True)
class Sphincter:
    """A Waters elliptical sphincter: p′ = p + k·f·(c − p), f = 1 − √((Δx/lx)² + (Δy/ly)²)."""

    name: str
    centre: np.ndarray
    semi_axes: tuple[float, float]
    contraction: float

    def displacement(self, nodes: np.ndarray) -> np.ndarray:
        """Displacement (n, 3) of ``nodes`` (n, 3) at full activation, m."""
        lx, ly = self.semi_axes
        d = nodes - self.centre
        f = np.clip(1.0 - np.hypot(d[:, 0] / lx, d[:, 1] / ly), 0.0, None)
        return -self.contraction * f[:, None] * d


def _on_bone(x: float, y: float) -> np.ndarray:
    return np.array([x, y, float(surface_z(x, y)) - _BONE_DEPTH])


def _in_skin(x: float, y: float) -> np.ndarray:
    return np.array([x, y, float(surface_z(x, y)) - _SKIN_DEPTH])


def _linear(name: str, v1: tuple[float, float], v2: tuple[float, float], omega_deg: float,
            beyond: float) -> LinearMuscle:
    """A linear muscle whose radial peak is at the insertion (Rs = |V2 − V1|, Rf = Rs + beyond)."""
    V1, V2 = _on_bone(*v1), _in_skin(*v2)
    rs = float(np.linalg.norm(V2 - V1))
    stem = name.rsplit("_", 1)[0]
    return LinearMuscle(name, V1, V2, math.radians(omega_deg), (rs, rs + beyond), PEAK[stem])


def linear_muscles() -> list[LinearMuscle]:
    """The ten linear muscles, left (x > 0) and right mirrored, placed on the face surface."""
    corner = (face.MOUTH_HALF_WIDTH, face.MOUTH_Y - face.MOUTH_DROOP)
    brow = face.BROW_Y
    left = [
        # (stem, V1 (bone), V2 (skin), Ω in degrees, Rf − Rs)
        ("frontalis_inner", (0.016, 0.088), (0.016, brow + 0.002), 18.0, 0.014),
        ("frontalis_outer", (0.040, 0.083), (0.042, brow), 18.0, 0.014),
        ("corrugator", (0.006, 0.036), (0.026, brow + 0.001), 30.0, 0.012),
        ("levator_labii", (0.022, 0.008), (0.013, face.MOUTH_Y + 0.003), 15.0, 0.006),
        ("zygomatic_major", (0.055, 0.004), corner, 22.0, 0.016),
        ("depressor_anguli", (0.034, -0.078), corner, 20.0, 0.012),
    ]
    out = []
    for stem, (x1, y1), (x2, y2), omega, beyond in left:
        out.append(_linear(stem + "_l", (x1, y1), (x2, y2), omega, beyond))
        out.append(_linear(stem + "_r", (-x1, y1), (-x2, y2), omega, beyond))
    return out


def mouth_sphincter(mesh: FaceMesh) -> Sphincter:
    """Orbicularis oris around the mouth centre (lx 40 mm reaches past the corners)."""
    return Sphincter("orbicularis_oris", np.asarray(mesh.mouth_centre), (0.040, 0.022),
                     PEAK["orbicularis_oris"] / (0.5 * 0.5 * 0.040))


# === Prescribed motions (lids and jaw) =========================================================


def lid_closing_field(mesh: FaceMesh, eye: str) -> np.ndarray:
    """Full closure of one upper lid: each lid node moves w·(L(x) − U(x)), m, shape (n, 3).

    U(x), L(x) are the upper and lower margins (piecewise linear between margin nodes) and w
    the node's ``mesh.lid_weight``, 1 on the margin: the margin lands on the lower lid along
    the straight chord, the band above it stretching down behind it.
    """
    upper, lower = mesh.lid_margins[eye]
    U, L = mesh.nodes[upper], mesh.nodes[lower]
    x = mesh.nodes[:, 0]
    chord = np.column_stack([np.interp(x, U[:, 0], L[:, k] - U[:, k]) for k in range(3)])
    return mesh.lid_weight[eye][:, None] * chord


def jaw_opening_field(mesh: FaceMesh, angle: float = JAW_ANGLE) -> np.ndarray:
    """Jaw rotation by ``angle`` (rad) about the x-parallel axis through ``mesh.jaw_pivot``.

    Each node follows the share ``mesh.jaw_weight`` of the rigid rotation's displacement
    (R(θ) − I)(p − pivot), m, shape (n, 3): chin down and back, lower lip down.
    """
    c, s = math.cos(angle), math.sin(angle)
    r = mesh.nodes - mesh.jaw_pivot
    turned = np.column_stack([r[:, 0], c * r[:, 1] - s * r[:, 2], s * r[:, 1] + c * r[:, 2]])
    return mesh.jaw_weight[:, None] * (turned - r)


# === Fields and loads ==========================================================================


def muscle_fields(mesh: FaceMesh) -> dict[str, np.ndarray]:
    """Displacement of every node at full activation of each load muscle, m, each (n, 3).

    Fixed (skull-attached) nodes do not move. Upper-face muscles of the mouth (levator labii)
    act on tissue above the lip line only, so raising the upper lip parts the lips.
    """
    nodes = np.asarray(mesh.nodes)
    fields: dict[str, np.ndarray] = {}
    for muscle in linear_muscles():
        u = muscle.displacement(nodes)
        if muscle.name.startswith("levator_labii"):
            u[mesh.jaw_weight > 0] = 0.0
        fields[muscle.name] = u
    fields["orbicularis_oculi_l"] = lid_closing_field(mesh, "eye_l")
    fields["orbicularis_oculi_r"] = lid_closing_field(mesh, "eye_r")
    fields["orbicularis_oris"] = mouth_sphincter(mesh).displacement(nodes)
    fields["jaw_open"] = jaw_opening_field(mesh)
    for u in fields.values():
        u[mesh.fixed] = 0.0
    return {name: fields[name] for name in LOAD_MUSCLES}


def free_dofs(mesh: FaceMesh) -> np.ndarray:
    """DOF indices (6 per node, node-major) of the nodes not attached to the skull, sorted."""
    fixed = np.zeros(mesh.n_nodes, dtype=bool)
    fixed[mesh.fixed] = True
    return (6 * np.flatnonzero(~fixed)[:, None] + np.arange(6)).ravel()


def muscle_loads(mesh: FaceMesh, K: sp.spmatrix) -> tuple[np.ndarray, list[str]]:
    """Load patterns F (6n × 16) of the load muscles: F_i = K ũ_i (see the module notes).

    Parameters
    ----------
    mesh : FaceMesh
    K : (6n, 6n) sparse matrix
        The stiffness the model solves with (shell plus foundation, no boundary conditions),
        N/m and N·m/rad, DOFs [ux, uy, uz, θx, θy, θz] per node.

    Returns
    -------
    F : ndarray, shape (6n, 16)
        Loads per unit activation, N on translations (zero moment on every free rotation;
        rows of fixed DOFs hold the support reactions and are dropped by the model).
    names : list of str
        :data:`LOAD_MUSCLES` (every MUSCLE_NAMES entry but gaze_x), F's column order.
    """
    n = mesh.n_nodes
    if K.shape != (6 * n, 6 * n):
        raise ValueError(f"K has shape {K.shape}, expected ({6 * n}, {6 * n}) for this mesh")
    fields = muscle_fields(mesh)
    u = np.zeros((6 * n, len(LOAD_MUSCLES)))
    for j, name in enumerate(LOAD_MUSCLES):
        for axis in range(3):
            u[axis::6, j] = fields[name][:, axis]
    free = free_dofs(mesh)
    rot, trans = free[free % 6 >= 3], free[free % 6 < 3]
    K = sp.csr_matrix(K)
    K_rr = K[rot][:, rot].tocsc()
    K_rt = K[rot][:, trans]
    # Rotations that balance the prescribed translations: no moment on any free node.
    u[rot] = splu(K_rr).solve(-np.asarray(K_rt @ u[trans]))
    F = np.asarray(K @ u)
    return F, list(LOAD_MUSCLES)
