"""A procedural face mesh: a frontal face surface z = f(x, y) of triangular shell elements.

The paper (§2) places a finite-element mesh "elaborated from Platt and Badler" over the face
and treats every triangle as a shell element of its own thickness. facetrack builds its own:

* **Surface** — a height field over the frontal plane (metres; x = the subject's left = the
  image right, y up, z toward the camera): a head-shaped base with brow ridge, eye sockets,
  a nose about 2 cm high, cheekbones, lips and chin, each a smooth bump.
* **Openings** — an almond hole per eye, behind which an :class:`Eyeball` sits, with the
  upper lid as a band of nodes above it; and a mouth slit along the lip line: the lips touch
  at rest but share no edge, the slit nodes being duplicated between upper and lower lip.
* **Triangulation** — points spaced by a size function (≈2 mm around eyes and mouth, ≈4.2 mm
  elsewhere), relaxed as a truss of springs whose lengths are measured on the 3-D surface
  (Persson & Strang's *distmesh*), triangulated by Delaunay in 2-D and lifted to 3-D. The
  outline, the eye holes and the slit are sampled by fixed points. The half face x ≥ 0 is
  triangulated and mirrored, so the mesh is exactly left/right symmetric (``mirror``).
* **Attributes** — regions, UVs (frontal projection), thickness per triangle, the skull
  attachment (fixed rim nodes and an elastic foundation), lid and jaw tags used by
  :mod:`facetrack_cli.fem.muscles`.

>>> mesh = build_face_mesh(0.5)
>>> mesh.nodes.shape[1], mesh.triangles.shape[1]
(3, 3)
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy.spatial import Delaunay

# --- Face proportions (metres). --------------------------------------------------------------
HALF_WIDTH = 0.070  # face outline half width at y = 0
HALF_HEIGHT = 0.095  # forehead top and chin bottom at y = ±HALF_HEIGHT
EYE_X, EYE_Y = 0.032, 0.025  # eye centres (±EYE_X, EYE_Y)
EYE_HALF_WIDTH = 0.014  # half width of the almond opening
EYE_UPPER, EYE_LOWER = 0.0055, 0.0040  # opening above / below the eye centre line
LID_BAND = 0.0060  # height of the upper-lid band above the margin (the lid crease)
EYEBALL_RADIUS = 0.012
EYE_CLEARANCE = 0.002  # lid surface in front of the globe over the opening
BROW_Y = 0.046
NOSE_TIP_Y = -0.010
MOUTH_Y = -0.048  # lip line at the midline
MOUTH_HALF_WIDTH = 0.025  # mouth corners at (±MOUTH_HALF_WIDTH, MOUTH_Y - MOUTH_DROOP)
MOUTH_DROOP = 0.0015
CHIN_Y = -0.078
# The jaw turns about an axis parallel to x, behind and below the ear line (temporomandibular
# joints), carrying the chin fully and the lower lip partly (see ``jaw_weight``).
JAW_PIVOT = np.array([0.0, -0.015, -0.085])

# --- Mesh sizes (metres, at resolution 1). ---------------------------------------------------
H_FINE = 0.0020  # target edge length around eyes and mouth
H_COARSE = 0.0042  # elsewhere
_SEED = 20240601  # the point cloud's initial jitter: fixed so the mesh is deterministic
_RELAX_STEPS = 80

# --- Material maps. --------------------------------------------------------------------------
THICKNESS_RANGE = (0.001, 0.006)  # m, lids thinnest, cheeks and chin thickest
FOUNDATION_STIFFNESS = 6.0e4  # N/m per m² of skin over bone on forehead and nose (scaled below)

REGION_NAMES = (
    "forehead", "brow_l", "brow_r", "eye_l", "eye_r", "nose", "cheek_l", "cheek_r", "mouth",
    "chin",
)


@dataclass(frozen=True, eq=False)
class Eyeball:
    """A rigid eyeball behind an eye opening.

    Attributes
    ----------
    centre : ndarray, shape (3,)
        Centre of the globe, m (model frame).
    radius : float
        Radius of the globe, m.
    """

    centre: np.ndarray
    radius: float


@dataclass(frozen=True, eq=False)
class FaceMesh:
    """The face mesh and everything the model, the muscles and the renderer need of it.

    Attributes
    ----------
    nodes : ndarray, shape (n, 3)
        Node positions, m.
    triangles : ndarray, shape (m, 3)
        Node indices, counter-clockwise seen from +z (the camera side).
    uv : ndarray, shape (n, 2)
        Frontal-projection texture coordinates in [0, 1] (u left→right, v top→bottom).
    thickness : ndarray, shape (m,)
        Shell thickness per triangle, m.
    regions : dict of str to ndarray
        Node indices of each of :data:`REGION_NAMES`.
    fixed : ndarray
        Indices of rim nodes attached to the skull (all six DOF fixed).
    foundation : ndarray, shape (n,)
        Elastic foundation (soft tissue over bone) per node, N/m on each translation.
    eyes : dict of str to Eyeball
        ``"eye_l"`` (x > 0) and ``"eye_r"``.
    lid_nodes : dict of str to ndarray
        Upper-lid nodes of each eye that move to close it (margin included).
    lid_weight : dict of str to ndarray, shape (n,)
        Share of the full closing displacement each node takes (1 on the margin, falling
        linearly to 0 at the lid crease; 0 off the lid).
    lid_margins : dict of str to tuple of ndarray
        ``(upper, lower)`` margin node indices of each opening, sorted by x, pairwise at the
        same x (shared corner nodes first and last).
    jaw_nodes : ndarray
        Lower lip, chin and jaw nodes that turn when the jaw opens.
    jaw_weight : ndarray, shape (n,)
        Share of the jaw rotation each node follows (0 off the jaw).
    jaw_pivot : ndarray, shape (3,)
        A point on the jaw axis (the axis is parallel to x), m.
    mouth_centre : ndarray, shape (3,)
        Midpoint of the lip line, m.
    slit : ndarray, shape (k, 2)
        ``(upper, lower)`` node pairs along the mouth slit: coincident at rest, never joined
        by an edge. Mouth corners are not in the list (they are shared).
    mirror : ndarray, shape (n,)
        Index of each node's mirror image in the plane x = 0 (the mesh is exactly left/right
        symmetric; midline nodes are their own image).
    region_of_node : ndarray, shape (n,)
        Index into :data:`REGION_NAMES` of each node's region, −1 for none.
    """

    nodes: np.ndarray
    triangles: np.ndarray
    uv: np.ndarray
    thickness: np.ndarray
    regions: dict[str, np.ndarray]
    fixed: np.ndarray
    foundation: np.ndarray
    eyes: dict[str, Eyeball]
    lid_nodes: dict[str, np.ndarray]
    lid_weight: dict[str, np.ndarray]
    lid_margins: dict[str, tuple[np.ndarray, np.ndarray]]
    jaw_nodes: np.ndarray
    jaw_weight: np.ndarray
    jaw_pivot: np.ndarray
    mouth_centre: np.ndarray
    slit: np.ndarray
    mirror: np.ndarray
    region_of_node: np.ndarray = field(repr=False)

    @property
    def n_nodes(self) -> int:
        """Number of nodes n."""
        return int(self.nodes.shape[0])

    @property
    def n_triangles(self) -> int:
        """Number of triangles m."""
        return int(self.triangles.shape[0])

    def region_triangles(self, name: str) -> np.ndarray:
        """Indices of the triangles with at least two nodes in region ``name``."""
        inside = np.zeros(self.n_nodes, dtype=bool)
        inside[self.regions[name]] = True
        return np.flatnonzero(inside[self.triangles].sum(axis=1) >= 2)


# === Geometry of the surface =================================================================


def _bump(x: np.ndarray, y: np.ndarray, cx: float, cy: float, sx: float, sy: float) -> np.ndarray:
    """exp(−((x−cx)/sx)² − ((y−cy)/sy)²)."""
    return np.exp(-(((x - cx) / sx) ** 2) - ((y - cy) / sy) ** 2)


def _logistic(s: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * s))


def _eye_window(x: np.ndarray, y: np.ndarray, ex: float) -> np.ndarray:
    """1 over the eye opening and lids, falling smoothly to 0 across the socket rim."""
    r2 = ((x - ex) / 0.019) ** 2 + ((y - EYE_Y) / 0.0135) ** 2
    return np.exp(-(r2**2))


# The lids follow an ellipsoidal cap around the globe: semi-axes (x, y, z) in metres. Its
# smallest semi-axis is the globe radius plus the clearance, so the cap and every chord
# across the opening stay in front of the globe.
_CAP_AXES = (0.024, 0.018, EYEBALL_RADIUS + EYE_CLEARANCE)


def _face_z(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Height of the face without the lid caps, m."""
    ax = np.abs(x)
    z = -6.5 * x**2 - 1.7 * y**2
    z += 0.005 * np.exp(-(((y - BROW_Y) / 0.009) ** 2)) * np.exp(-((x / 0.052) ** 4))
    z -= 0.007 * _bump(ax, y, EYE_X, EYE_Y - 0.001, 0.017, 0.012)
    z += 0.006 * _bump(ax, y, 0.046, 0.000, 0.014, 0.014)  # cheekbones
    z += 0.003 * _bump(ax, y, 0.034, -0.030, 0.016, 0.016)  # cheeks
    # Nose: a ridge from the root to the tip, a tip bulb and the alae.
    t = np.clip((0.032 - y) / 0.042, 0.0, 1.0)
    sigma = 0.0055 + 0.0040 * t
    ridge = (0.004 + 0.010 * t) * np.exp(-0.5 * (x / sigma) ** 2)
    ridge *= _logistic((0.036 - y) / 0.005) * _logistic((y - NOSE_TIP_Y + 0.002) / 0.003)
    z += ridge
    z += 0.011 * _bump(x, y, 0.0, NOSE_TIP_Y, 0.0085, 0.0085)
    z += 0.005 * _bump(ax, y, 0.0125, NOSE_TIP_Y - 0.004, 0.0055, 0.0055)
    # Mouth: the muzzle (dental arch), upper and lower lip, the sulcus below, the chin.
    z += 0.009 * _bump(x, y, 0.0, MOUTH_Y, 0.030, 0.020)
    z += 0.0025 * _bump(x, y, 0.0, MOUTH_Y + 0.0045, 0.021, 0.0035)
    z += 0.0030 * _bump(x, y, 0.0, MOUTH_Y - 0.0055, 0.019, 0.0040)
    z -= 0.0020 * _bump(x, y, 0.0, MOUTH_Y - 0.0150, 0.020, 0.0040)
    z += 0.0060 * _bump(x, y, 0.0, CHIN_Y, 0.019, 0.012)
    return z


def _eyeball_centre_z(ex: float) -> float:
    """z of the globe centre: the lid cap's apex sits on the socket surface."""
    return float(_face_z(np.array(ex), np.array(EYE_Y))) - _CAP_AXES[2]


def surface_z(x: npt.ArrayLike, y: npt.ArrayLike) -> np.ndarray:
    """Height z = f(x, y) of the face surface at frontal-plane points, m.

    Parameters
    ----------
    x, y : array_like
        Frontal coordinates, m (broadcastable).

    Returns
    -------
    ndarray
        z, m.
    """
    xa = np.asarray(x, dtype=float)
    ya = np.asarray(y, dtype=float)
    z = _face_z(xa, ya)
    for ex in (EYE_X, -EYE_X):
        a, b, c = _CAP_AXES
        q = np.clip(1.0 - ((xa - ex) / a) ** 2 - ((ya - EYE_Y) / b) ** 2, 0.0, None)
        cap = _eyeball_centre_z(ex) + c * np.sqrt(q)
        w = _eye_window(xa, ya, ex)
        z = (1.0 - w) * z + w * np.maximum(cap, z)
    return z


def _lift(p: np.ndarray) -> np.ndarray:
    return np.column_stack([p, surface_z(p[:, 0], p[:, 1])])


# --- Outline, eye openings, mouth slit (2-D). --------------------------------------------------


def _outline_radius(theta: np.ndarray) -> np.ndarray:
    """Face outline in polar form: a superellipse, fuller above, tapering to the chin."""
    p = np.where(np.sin(theta) >= 0.0, 2.6, 2.15)
    return (np.abs(np.cos(theta) / HALF_WIDTH) ** p + np.abs(np.sin(theta) / HALF_HEIGHT) ** p) ** (
        -1.0 / p
    )


def _almond(xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Upper and lower margin heights above the eye centre line at ξ = (x − ex)/half width."""
    s = np.clip(1.0 - xi**2, 0.0, None)
    return EYE_UPPER * s, -EYE_LOWER * s


def _slit_y(x: np.ndarray) -> np.ndarray:
    """The lip line y(x), |x| ≤ MOUTH_HALF_WIDTH: corners a little below the midline."""
    return MOUTH_Y - MOUTH_DROOP * (x / MOUTH_HALF_WIDTH) ** 2


def _size(p: np.ndarray, resolution: float) -> np.ndarray:
    """Target 3-D edge length at frontal points p (m, shape (N,))."""
    x, y = p[:, 0], p[:, 1]
    g = np.zeros(len(p))
    for ex in (EYE_X, -EYE_X):
        g = np.maximum(g, np.exp(-((((x - ex) / 0.024) ** 2 + ((y - EYE_Y) / 0.017) ** 2) ** 2)))
    g = np.maximum(g, np.exp(-(((x / 0.036) ** 2 + ((y - MOUTH_Y) / 0.020) ** 2) ** 2)))
    g = np.maximum(g, 0.45 * _bump(x, y, 0.0, NOSE_TIP_Y, 0.015, 0.020))
    return (H_COARSE - (H_COARSE - H_FINE) * g) / resolution


def _sample_curve(points: np.ndarray, spacing: float) -> np.ndarray:
    """Resample a dense open 2-D polyline (ends kept) at equal 3-D arc length ≈ ``spacing``."""
    seg = np.linalg.norm(np.diff(_lift(points), axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    count = max(int(round(s[-1] / spacing)), 3)
    targets = np.linspace(0.0, s[-1], count + 1)
    return np.column_stack([np.interp(targets, s, points[:, 0]),
                            np.interp(targets, s, points[:, 1])])


def _eye_margin_x(ex: float, spacing: float) -> np.ndarray:
    """x samples shared by both margins of one eye (corners included), ≈ ``spacing`` apart."""
    count = max(int(round(2.0 * EYE_HALF_WIDTH * 1.08 / spacing)), 6)
    return ex + EYE_HALF_WIDTH * np.linspace(-1.0, 1.0, count + 1)


def _fixed_points(resolution: float) -> dict[str, np.ndarray]:
    """Fixed points of the half face x ≥ 0: outline, the left eye's margins, half the slit."""
    theta = np.linspace(-np.pi / 2, np.pi / 2, 1001)
    r = _outline_radius(theta)
    arc = np.column_stack([r * np.cos(theta), r * np.sin(theta)])
    arc[[0, -1], 0] = 0.0
    out = {"rim": _sample_curve(arc, H_COARSE / resolution)}
    xs = _eye_margin_x(EYE_X, H_FINE / resolution)
    up, lo = _almond((xs - EYE_X) / EYE_HALF_WIDTH)
    out["eye_upper"] = np.column_stack([xs, EYE_Y + up])
    out["eye_lower"] = np.column_stack([xs[1:-1], EYE_Y + lo[1:-1]])
    count = max(int(round(MOUTH_HALF_WIDTH / (0.95 * H_FINE / resolution))), 3)
    xs = np.linspace(0.0, MOUTH_HALF_WIDTH, count + 1)
    out["slit"] = np.column_stack([xs, _slit_y(xs)])
    return out


# --- Point relaxation (distmesh). --------------------------------------------------------------


def _inside_outline(p: np.ndarray, margin: np.ndarray | float = 0.0) -> np.ndarray:
    r = np.hypot(p[:, 0], p[:, 1])
    return r < _outline_radius(np.arctan2(p[:, 1], p[:, 0])) - margin


def _in_eye_hole(p: np.ndarray, margin: np.ndarray | float = 0.0) -> np.ndarray:
    inside = np.zeros(len(p), dtype=bool)
    for ex in (EYE_X, -EYE_X):
        xi = (p[:, 0] - ex) / EYE_HALF_WIDTH
        up, lo = _almond(xi)
        dy = p[:, 1] - EYE_Y
        inside |= (np.abs(xi) < 1.0) & (dy < up + margin) & (dy > lo - margin)
    return inside


def _keep_clear(p: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Push free points out of the eye holes and the slit band, back inside the outline."""
    p = p.copy()
    band = 0.4 * h
    for ex in (EYE_X, -EYE_X):
        xi = (p[:, 0] - ex) / EYE_HALF_WIDTH
        up, lo = _almond(xi)
        dy = p[:, 1] - EYE_Y
        hit = (np.abs(xi) < 1.0) & (dy < up + band) & (dy > lo - band)
        to_upper = hit & (dy >= 0.5 * (up + lo))
        to_lower = hit & ~to_upper
        p[to_upper, 1] = EYE_Y + up[to_upper] + band[to_upper]
        p[to_lower, 1] = EYE_Y + lo[to_lower] - band[to_lower]
    in_span = np.abs(p[:, 0]) < MOUTH_HALF_WIDTH
    ys = _slit_y(np.clip(p[:, 0], -MOUTH_HALF_WIDTH, MOUTH_HALF_WIDTH))
    hit = in_span & (np.abs(p[:, 1] - ys) < band)
    above = p[:, 1] >= ys
    p[hit & above, 1] = ys[hit & above] + band[hit & above]
    p[hit & ~above, 1] = ys[hit & ~above] - band[hit & ~above]
    theta = np.arctan2(p[:, 1], p[:, 0])
    r = np.hypot(p[:, 0], p[:, 1])
    r_max = _outline_radius(theta) - 0.35 * h
    out = r > r_max
    p[out] *= (r_max[out] / r[out])[:, None]
    return p


def _valid_triangles(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Delaunay triangles inside the face, outside the eye holes and not across the slit."""
    centroid = p[tri].mean(axis=1)
    keep = _inside_outline(centroid) & ~_in_eye_hole(centroid)
    # A triangle straddling the lip line inside the slit span joins the lips: drop it.
    px, py = p[tri, 0], p[tri, 1]
    ys = _slit_y(np.clip(px, -MOUTH_HALF_WIDTH, MOUTH_HALF_WIDTH))
    side = np.sign(np.round((py - ys) / 1e-9))
    in_span = np.abs(centroid[:, 0]) < MOUTH_HALF_WIDTH
    across = (side.max(axis=1) > 0) & (side.min(axis=1) < 0) & in_span
    a = p[tri]
    area = (a[:, 1, 0] - a[:, 0, 0]) * (a[:, 2, 1] - a[:, 0, 1]) - (a[:, 1, 1] - a[:, 0, 1]) * (
        a[:, 2, 0] - a[:, 0, 0])
    return tri[keep & ~across & (np.abs(area) > 1e-14)]


def _edges(tri: np.ndarray) -> np.ndarray:
    """The distinct edges (i, j), i < j, of triangles ``tri``, in lexicographic order."""
    e = np.sort(np.vstack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    n = np.int64(e.max()) + 1 if e.size else np.int64(1)
    key = np.unique(e[:, 0].astype(np.int64) * n + e[:, 1])  # 1-D: several times faster
    return np.column_stack([key // n, key % n]).astype(e.dtype)


def _mirror(p: np.ndarray) -> np.ndarray:
    return p * np.array([-1.0, 1.0])


def _initial_points(pfix: np.ndarray, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """Free points of the half face x > 0 and free heights y of midline points (x = 0)."""
    rng = np.random.default_rng(_SEED)
    h0 = H_FINE / resolution
    # A hexagonal lattice at the finest spacing, thinned to the size function.
    ys = np.arange(-HALF_HEIGHT, HALF_HEIGHT, h0 * math.sqrt(3.0) / 2.0)
    xs = np.arange(0.0, HALF_WIDTH, h0)
    gx, gy = np.meshgrid(xs, ys)
    gx = gx + (np.arange(len(ys))[:, None] % 2) * h0 / 2.0
    p = np.column_stack([gx.ravel(), gy.ravel()])
    h = _size(p, resolution)
    p = p[_inside_outline(p, 0.6 * h) & ~_in_eye_hole(p, 0.6 * h) & (p[:, 0] > 0.4 * h)]
    p = p[rng.random(len(p)) < (h0 / _size(p, resolution)) ** 2]
    # The midline x = 0, spaced by the size function along the profile.
    y = np.linspace(-HALF_HEIGHT, HALF_HEIGHT, 4001)
    line = np.column_stack([np.zeros_like(y), y])
    steps = np.linalg.norm(np.diff(_lift(line), axis=0), axis=1) / _size(line[1:], resolution)
    count = np.concatenate([[0.0], np.cumsum(steps)])
    ym = np.interp(np.arange(1.0, np.floor(count[-1])), count, y)
    mid = np.column_stack([np.zeros_like(ym), ym])
    near = np.vstack([pfix, _mirror(pfix)])
    keep_p = np.min(np.linalg.norm(p[:, None] - near[None], axis=2), axis=1) > 0.6 * _size(
        p, resolution)
    keep_m = np.min(np.linalg.norm(mid[:, None] - near[None], axis=2), axis=1) > 0.6 * _size(
        mid, resolution)
    return p[keep_p], mid[keep_m, 1]


def _relax(pfix: np.ndarray, resolution: float) -> np.ndarray:
    """Distmesh relaxation of the half face, forces from the mirror-symmetric whole.

    Returns the free points of the half face x ≥ 0 (midline points with x = 0 exactly).
    """
    p, ym = _initial_points(pfix, resolution)
    on_axis = pfix[:, 0] == 0.0
    fixed_all = np.vstack([pfix, _mirror(pfix[~on_axis])])
    nf = len(fixed_all)
    for _ in range(_RELAX_STEPS):
        mid = np.column_stack([np.zeros_like(ym), ym])
        allp = np.vstack([fixed_all, p, mid, _mirror(p)])
        tri = _valid_triangles(allp, Delaunay(allp).simplices)
        bars = _edges(tri)
        P = _lift(allp)
        vec3 = P[bars[:, 1]] - P[bars[:, 0]]
        L = np.linalg.norm(vec3, axis=1)
        hb = _size(0.5 * (allp[bars[:, 0]] + allp[bars[:, 1]]), resolution)
        L0 = 1.2 * hb * math.sqrt(np.sum(L**2) / np.sum(hb**2))
        push = np.maximum(L0 - L, 0.0) / L
        fvec = push[:, None] * vec3[:, :2]
        # np.add.at's sums in the same order (each bin adds its terms as they come), faster
        index = np.concatenate([bars[:, 1], bars[:, 0]])
        signed = np.concatenate([fvec, -fvec])
        force = np.column_stack([np.bincount(index, signed[:, k], len(allp)) for k in (0, 1)])
        fp = force[nf:nf + len(p)]
        fm = force[nf + len(p):nf + len(p) + len(ym), 1]
        p = _keep_clear(p + 0.2 * fp, _size(p, resolution))
        mid = _keep_clear(np.column_stack([np.zeros_like(ym), ym + 0.2 * fm]),
                          _size(mid, resolution))
        # A point reaching the midline joins it (it would crowd its own mirror image).
        onto = p[:, 0] < 0.3 * _size(p, resolution)
        ym = np.sort(np.concatenate([mid[:, 1], p[onto, 1]]))
        p = p[~onto]
    return np.vstack([p, np.column_stack([np.zeros_like(ym), ym])])


# === Tags and material maps ===================================================================


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _lid_weight(xy: np.ndarray, ex: float) -> np.ndarray:
    """Closing share of each node: 1 on the upper margin, linearly 0 at the crease above."""
    xi = (xy[:, 0] - ex) / EYE_HALF_WIDTH
    up, _ = _almond(xi)
    height = xy[:, 1] - EYE_Y - up
    band = LID_BAND * (0.5 + 0.5 * np.clip(1.0 - xi**2, 0.0, None))
    on_lid = (np.abs(xi) < 1.0) & (height > -1e-9)
    return np.where(on_lid, np.clip(1.0 - height / band, 0.0, 1.0), 0.0)


# The jaw boundary: the lip line across the mouth, continued down and out beyond the corners
# (the marionette line), so the jaw's region ends where the cheek begins.
_JAW_ANGLE_SLOPE = 0.3
_JAW_LIP_SHARE = 0.65  # share of the jaw rotation taken by the lower lip at the midline
_JAW_CHIN_SHARE = 0.85  # share taken by chin and jaw skin


def _jaw_line(x: np.ndarray) -> np.ndarray:
    ax = np.abs(x)
    inside = _slit_y(np.clip(x, -MOUTH_HALF_WIDTH, MOUTH_HALF_WIDTH))
    return inside - _JAW_ANGLE_SLOPE * np.clip(ax - MOUTH_HALF_WIDTH, 0.0, None)


def _jaw_weight(xy: np.ndarray, lower_lip: np.ndarray) -> np.ndarray:
    """Share of the jaw rotation: w0 on the lower lip edge rising to the chin share below.

    ``lower_lip`` flags the lower copies of the slit nodes (on the lip line itself).
    """
    x, y = xy[:, 0], xy[:, 1]
    depth = _jaw_line(x) - y
    xi = np.abs(x) / MOUTH_HALF_WIDTH
    w0 = _JAW_LIP_SHARE * np.clip(1.0 - xi**2, 0.0, None) ** 2
    ramp = 0.012 + 0.022 * np.clip(xi / 1.6, 0.0, 1.0)
    w = w0 + (_JAW_CHIN_SHARE - w0) * _smoothstep(depth / ramp)
    below = (depth > 1e-9) | lower_lip
    return np.where(below, w, 0.0)


def _ellipse_r(xy: np.ndarray, cx: float, cy: float, ax: float, ay: float) -> np.ndarray:
    return np.sqrt(((xy[:, 0] - cx) / ax) ** 2 + ((xy[:, 1] - cy) / ay) ** 2)


def _classify(xy: np.ndarray) -> np.ndarray:
    """Region index (into REGION_NAMES) of each frontal point, −1 for none."""
    x, y = xy[:, 0], xy[:, 1]
    label = np.full(len(xy), -1)

    def assign(name: str, mask: np.ndarray) -> None:
        label[mask & (label < 0)] = REGION_NAMES.index(name)

    t = np.clip((0.030 - y) / 0.040, 0.0, 1.0)
    assign("eye_l", _ellipse_r(xy, EYE_X, EYE_Y, 0.019, 0.0125) <= 1.0)
    assign("eye_r", _ellipse_r(xy, -EYE_X, EYE_Y, 0.019, 0.0125) <= 1.0)
    brow_band = (np.abs(y - BROW_Y) < 0.009) & (np.abs(x) > 0.010) & (np.abs(x) < 0.056)
    assign("brow_l", brow_band & (x > 0))
    assign("brow_r", brow_band & (x < 0))
    assign("forehead", y > BROW_Y - 0.009)
    assign("nose", (np.abs(x) < 0.009 + 0.011 * t) & (y > NOSE_TIP_Y - 0.011) & (y < 0.034))
    assign("mouth", _ellipse_r(xy, 0.0, MOUTH_Y, 0.032, 0.014) <= 1.0)
    assign("chin", (y < MOUTH_Y - 0.010) & (np.abs(x) < 0.040))
    cheek = (np.abs(x) > 0.018) & (y < EYE_Y - 0.010) & (y > MOUTH_Y - 0.012)
    assign("cheek_l", cheek & (x > 0))
    assign("cheek_r", cheek & (x < 0))
    return label


def _thickness(centroids: np.ndarray) -> np.ndarray:
    """Shell thickness at triangle centroids, m: thin lids, thick cheeks, lips and chin."""
    x, y = centroids[:, 0], centroids[:, 1]
    ax = np.abs(x)
    t = 0.0025 + 0.0030 * _bump(ax, y, 0.036, -0.022, 0.018, 0.020)
    t += 0.0030 * _bump(x, y, 0.0, CHIN_Y, 0.022, 0.014)
    t += 0.0020 * _bump(x, y, 0.0, MOUTH_Y, 0.026, 0.010)
    for ex in (EYE_X, -EYE_X):
        w = _eye_window(x, y, ex)
        t = (1.0 - w) * t + w * THICKNESS_RANGE[0]
    return np.clip(t, *THICKNESS_RANGE)


def _free_tissue_factor(xy: np.ndarray) -> np.ndarray:
    """0 on lids and lips (no foundation: they move freely), rising smoothly to 1 outside."""
    r = _ellipse_r(xy, 0.0, MOUTH_Y, MOUTH_HALF_WIDTH + 0.004, 0.011)
    for ex in (EYE_X, -EYE_X):
        r = np.minimum(r, _ellipse_r(xy, ex, EYE_Y + 0.0015, 0.017, 0.0125))
    return _smoothstep((r - 1.0) / 0.5)


def _foundation_per_area(xy: np.ndarray) -> np.ndarray:
    """Elastic foundation over bone, N/m³: stiff on forehead and nose, soft on the cheeks."""
    x, y = xy[:, 0], xy[:, 1]
    over_bone = np.maximum(_logistic((y - BROW_Y) / 0.006), _bump(x, y, 0.0, 0.005, 0.010, 0.025))
    chin = _bump(x, y, 0.0, CHIN_Y, 0.025, 0.015)
    rel = 0.35 + 0.65 * over_bone + 0.25 * chin
    return FOUNDATION_STIFFNESS * rel * _free_tissue_factor(xy)


def _node_areas(nodes: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """A third of the area of every triangle at each of its nodes, m²."""
    a = nodes[triangles]
    area = 0.5 * np.linalg.norm(np.cross(a[:, 1] - a[:, 0], a[:, 2] - a[:, 0]), axis=1)
    out = np.zeros(len(nodes))
    np.add.at(out, triangles.ravel(), np.repeat(area / 3.0, 3))
    return out


_UV_SCALE = 1.0 / (2.0 * HALF_HEIGHT)


def frontal_uv(xy: np.ndarray) -> np.ndarray:
    """Frontal-projection texture coordinates of frontal points (isotropic, no stretching).

    Parameters
    ----------
    xy : ndarray, shape (N, 2) or (N, 3)
        Points in the model frame, m (z ignored).

    Returns
    -------
    ndarray, shape (N, 2)
        (u, v): u = 0.5 + x / H, v = 0.5 − y / H with H = 0.19 m the face height, so the
        face spans v ∈ [0, 1] and u ∈ [0.13, 0.87].
    """
    xy = np.asarray(xy, dtype=float)
    u = 0.5 + xy[:, 0] * _UV_SCALE
    v = 0.5 - xy[:, 1] * _UV_SCALE
    return np.clip(np.column_stack([u, v]), 0.0, 1.0)


UV_LANDMARKS: dict[str, tuple[float, float]] = {
    name: (float(uv[0]), float(uv[1]))
    for name, uv in zip(
        ("eye_r", "eye_l", "mouth"),
        frontal_uv(np.array([[-EYE_X, EYE_Y], [EYE_X, EYE_Y], [0.0, MOUTH_Y]])),
        strict=True,
    )
}


# === Assembly of the mesh =====================================================================


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


def _symmetric_triangulation(
    resolution: float,
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """Triangulate the half face x ≥ 0 and mirror it: an exactly left/right symmetric mesh.

    Returns frontal points (N, 2), counter-clockwise triangles (M, 3), the node indices of
    the fixed groups (``rim``, ``eye_l_upper`` … ``eye_r_lower``, ``slit``; margins and slit
    sorted by x) and ``mirror`` (N,), the index of each node's mirror image.
    """
    fixed = _fixed_points(resolution)
    pfix = np.vstack(list(fixed.values()))
    half = np.vstack([pfix, _relax(pfix, resolution)])
    tri = _valid_triangles(half, Delaunay(half).simplices)
    tri = tri[half[tri].mean(axis=1)[:, 0] > 0.0]
    used = np.unique(tri)
    remap = np.full(len(half), -1)
    remap[used] = np.arange(len(used))
    half, tri = half[used], remap[tri]
    starts = np.cumsum([0] + [len(v) for v in fixed.values()])
    half_groups = {k: remap[np.arange(a, b)] for k, a, b in zip(fixed, starts, starts[1:],
                                                                strict=False)}
    # Mirror: nodes off the midline get a copy at −x; the copies' triangles turn the other way.
    off_axis = np.flatnonzero(half[:, 0] > 0.0)
    mirror = np.arange(len(half) + len(off_axis))
    mirror[off_axis] = np.arange(len(half), len(mirror))
    mirror[len(half):] = off_axis
    xy = np.vstack([half, _mirror(half[off_axis])])
    triangles = np.vstack([tri, mirror[tri][:, [0, 2, 1]]])
    a = xy[triangles]
    cross = (a[:, 1, 0] - a[:, 0, 0]) * (a[:, 2, 1] - a[:, 0, 1]) - (
        a[:, 1, 1] - a[:, 0, 1]) * (a[:, 2, 0] - a[:, 0, 0])
    triangles = np.where((cross < 0)[:, None], triangles[:, [0, 2, 1]], triangles)

    def by_x(idx: np.ndarray) -> np.ndarray:
        idx = np.unique(idx)
        return idx[np.argsort(xy[idx, 0], kind="stable")]

    groups = {
        "rim": np.unique(np.concatenate([half_groups["rim"], mirror[half_groups["rim"]]])),
        "slit": by_x(np.concatenate([half_groups["slit"], mirror[half_groups["slit"]]])),
    }
    for part in ("upper", "lower"):
        groups["eye_l_" + part] = half_groups["eye_" + part]
        groups["eye_r_" + part] = by_x(mirror[half_groups["eye_" + part]])
    return xy, triangles.astype(np.int64), groups, mirror


@functools.lru_cache(maxsize=4)
def build_face_mesh(resolution: float = 1.0) -> FaceMesh:
    """Build the procedural face mesh (deterministic; cached, arrays read-only).

    Parameters
    ----------
    resolution : float
        Scales the element size by 1/resolution: 1.0 gives about 2,100 nodes, 0.5 about
        570 (for fast tests). Must lie in [0.25, 3].

    Returns
    -------
    FaceMesh
    """
    if not (math.isfinite(resolution) and 0.25 <= resolution <= 3.0):
        raise ValueError(f"resolution must lie in [0.25, 3], got {resolution!r}")
    xy, triangles, groups, mirror = _symmetric_triangulation(resolution)

    # Open the mouth slit: lower-lip triangles get their own copies of the slit nodes.
    slit_upper = groups["slit"][1:-1]
    slit_lower = np.arange(len(xy), len(xy) + len(slit_upper))
    centroid = xy[triangles].mean(axis=1)
    below = centroid[:, 1] < _slit_y(np.clip(centroid[:, 0], -MOUTH_HALF_WIDTH, MOUTH_HALF_WIDTH))
    copy_of = np.arange(len(xy) + len(slit_upper))
    copy_of[slit_upper] = slit_lower
    triangles = np.where(below[:, None], copy_of[triangles], triangles)
    xy = np.vstack([xy, xy[slit_upper]])
    mirror = np.concatenate([mirror, copy_of[mirror[slit_upper]]])
    lower_lip = np.zeros(len(xy), dtype=bool)
    lower_lip[slit_lower] = True

    # The surface is symmetric; evaluating it at |x| makes the node heights exactly so.
    nodes = np.column_stack([xy, surface_z(np.abs(xy[:, 0]), xy[:, 1])])

    eyes = {
        name: Eyeball(_readonly(np.array([ex, EYE_Y, _eyeball_centre_z(ex)])), EYEBALL_RADIUS)
        for name, ex in (("eye_l", EYE_X), ("eye_r", -EYE_X))
    }
    lid_weight: dict[str, np.ndarray] = {}
    lid_nodes: dict[str, np.ndarray] = {}
    lid_margins: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for name, eye in eyes.items():
        upper = groups[name + "_upper"]
        lower = np.concatenate([upper[:1], groups[name + "_lower"], upper[-1:]])
        lid_margins[name] = (_readonly(upper), _readonly(lower))
        w = _lid_weight(xy, float(eye.centre[0]))
        w[upper[[0, -1]]] = 0.0  # the corners stay where they are
        lid_weight[name] = _readonly(w)
        lid_nodes[name] = _readonly(np.flatnonzero(w > 0.0))

    jaw_weight = _jaw_weight(xy, lower_lip)
    label = _classify(xy)
    regions = {name: _readonly(np.flatnonzero(label == k)) for k, name in enumerate(REGION_NAMES)}
    thickness = _thickness(xy[triangles].mean(axis=1))
    foundation = _foundation_per_area(xy) * _node_areas(nodes, triangles)
    rim = groups["rim"]
    fixed = np.sort(rim[jaw_weight[rim] == 0.0])

    return FaceMesh(
        nodes=_readonly(nodes),
        triangles=_readonly(triangles.astype(np.int64)),
        uv=_readonly(frontal_uv(xy)),
        thickness=_readonly(thickness),
        regions=regions,
        fixed=_readonly(fixed),
        foundation=_readonly(foundation),
        eyes=eyes,
        lid_nodes=lid_nodes,
        lid_weight=lid_weight,
        lid_margins=lid_margins,
        jaw_nodes=_readonly(np.flatnonzero(jaw_weight > 0.0)),
        jaw_weight=_readonly(jaw_weight),
        jaw_pivot=_readonly(JAW_PIVOT.copy()),
        mouth_centre=_readonly(np.array([0.0, MOUTH_Y, float(surface_z(0.0, MOUTH_Y))])),
        slit=_readonly(np.column_stack([slit_upper, slit_lower])),
        mirror=_readonly(mirror),
        region_of_node=_readonly(label),
    )
