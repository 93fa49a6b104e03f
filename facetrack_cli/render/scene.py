"""The face scene: skin, eyes, mouth interior, head and body, lit and rendered.

Surfaces (all rendered by the same rasterizer, one material each):

* **face** — the FEM face mesh, plus a *skirt* of three rings past its outline that rounds the
  edge off toward the head; textured by the mesh's frontal UV (procedural or photo);
* **eyeballs** — sphere caps (sclera, iris, pupil) behind the lid openings, turning with the
  gaze; **sockets** — flat patches behind the openings' corners (conjunctiva);
* **mouth** — a dark cavity bowl behind the lips, and upper and lower rows of teeth on a
  dental arch; visible when the lips part;
* **head** — a superellipsoid (hair, temples, jaw sides) behind the face; **neck** and a shirted
  **torso** below it.

One frame (`render`):

1. Deform: skin nodes + displacement (the skirt follows its rim nodes); eyeballs turned by the
   gaze about the vertical axis through their centres (gaze 1 → 25° toward +x); the mouth
   cavity follows the skin it lies behind (barycentric weights into the rest skin); the lower
   teeth follow the jaw as the rigid motion fitted (Kabsch) to the chin nodes' displacement;
   upper teeth, sockets and head are skull-fixed.
2. Pose: the rigid head pose into the camera frame (`camera.Pose`); the torso takes the body's
   pose (same scale and shift, no rotation), the neck blends from the head's pose at its top to
   the body's at its base. Per-vertex normals are recomputed from the posed surfaces
   (area-weighted).
3. Rasterize all surfaces at ``supersample``× the resolution in one z-buffered pass
   (`rasterizer.rasterize`, back faces culled).
4. Shade: texture (bilinear, from the mip level matching the on-screen texel density) ×
   Lambert I = ambient + (1 − ambient)·max(0, n·l), plus a Blinn–Phong highlight on the eyes
   (the catch light) and a faint sheen on skin and teeth; then gain and bias (grey levels) over
   the whole frame, a static textured background behind, and area-averaged down to the output
   size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import scipy.sparse as sp

from facetrack_cli.fem.mesh import FaceMesh
from facetrack_cli.render import textures
from facetrack_cli.render.camera import Camera, HeadGeometry, Pose
from facetrack_cli.render.rasterizer import rasterize

#: Eyeball yaw at gaze = 1 (degrees toward +x), as `contracts.md` defines gaze_x.
GAZE_DEG = 25.0
#: Polar extent of the eyeball mesh from its front pole (deg): covers the opening at any gaze.
EYEBALL_EXTENT_DEG = 120.0
#: Half height (m) of the band of the eyeball that can show through the opening (which reaches
#: 5.5 mm above and 4 mm below the globe's centre), with room for perspective.
EYEBALL_BAND = 0.0085
#: ROI margin: a fraction of the box's size on every side, plus one pixel.
ROI_MARGIN = 0.08
ROI_NAMES = ("brows", "eye_l", "eye_r", "mouth", "face")


@dataclass(frozen=True)
class Light:
    """Ambient plus one directional light, and a global gain and bias.

    Parameters
    ----------
    gain : float
        Multiplies every grey level.
    bias : float
        Added to every grey level after the gain.
    azimuth_deg, elevation_deg : float
        Direction toward the light: 0, 0 is from the camera; azimuth > 0 from the image right,
        elevation > 0 from above.
    ambient : float
        Share of light reaching every surface regardless of its normal, in [0, 1].
    """

    gain: float = 1.0
    bias: float = 0.0
    azimuth_deg: float = 0.0
    elevation_deg: float = 0.0
    ambient: float = 0.6

    def __post_init__(self) -> None:
        if not 0.0 <= self.ambient <= 1.0:
            raise ValueError(f"Light: ambient must lie in [0, 1], got {self.ambient}")
        if self.gain < 0:
            raise ValueError(f"Light: gain must be >= 0, got {self.gain}")

    def direction(self) -> np.ndarray:
        """Unit vector toward the light in the camera frame (x right, y down, z forward)."""
        az, el = math.radians(self.azimuth_deg), math.radians(self.elevation_deg)
        return np.array([math.sin(az) * math.cos(el), -math.sin(el),
                         -math.cos(az) * math.cos(el)])


@dataclass(frozen=True)
class Material:
    """A texture (as a mip pyramid, level 0 first) and how the surface takes light."""

    name: str
    pyramid: tuple[np.ndarray, ...]
    occlusion: float = 1.0  # share of the light that reaches the surface at all
    specular: float = 0.0  # Blinn–Phong highlight strength (share of full white)
    shininess_log2: int = 0  # Blinn–Phong exponent 2^k (computed by k squarings)

    @classmethod
    def of(cls, name: str, texture: np.ndarray, occlusion: float = 1.0, specular: float = 0.0,
           shininess_log2: int = 0) -> Material:
        """A material whose pyramid is built from ``texture`` by repeated ``cv2.pyrDown``."""
        levels = [np.ascontiguousarray(texture)]
        while min(levels[-1].shape[:2]) > 8:
            levels.append(cv2.pyrDown(levels[-1]))
        return cls(name, tuple(levels), occlusion, specular, shininess_log2)


@dataclass(frozen=True)
class _Surface:
    name: str
    vertices: np.ndarray  # (n, 3) rest positions, model frame
    triangles: np.ndarray  # (m, 3) local indices, CCW seen from outside / the camera
    uv: np.ndarray  # (n, 2)
    material: Material
    body: np.ndarray | None = None  # (n,) share of the body's pose (0: the head's; None: all 0)


@dataclass(frozen=True, eq=False)
class FaceScene:
    """Everything `render` needs that does not change from frame to frame.

    Build it with `FaceScene.from_mesh`. Vertices of all surfaces are stacked, the face mesh's
    nodes first, and triangles are grouped by surface (``surface_start``), one material each.
    """

    mesh: FaceMesh
    head: HeadGeometry
    names: tuple[str, ...]
    vertex_start: np.ndarray  # (n_surfaces + 1,)
    surface_start: np.ndarray  # (n_surfaces + 1,) triangle offsets
    vertices: np.ndarray  # (N, 3)
    triangles: np.ndarray  # (M, 3)
    corners: np.ndarray  # (3, M) the triangles' corners, one contiguous row per corner
    uv: np.ndarray  # (N, 2) float32
    uv_area: np.ndarray  # (n_surfaces,) twice the UV area each surface's triangles cover
    materials: tuple[Material, ...]
    incidence: sp.csr_matrix  # (N, M): vertex normals = incidence @ triangle normals
    cavity_corners: np.ndarray  # (k, 3) face nodes under each cavity vertex
    cavity_weights: np.ndarray  # (k, 3) their barycentric weights
    chin_nodes: np.ndarray  # face nodes whose motion defines the jaw's rigid motion
    skirt_nodes: np.ndarray  # the rim node each skirt vertex (after the face nodes) follows
    body_vertices: np.ndarray  # vertices (neck, torso) that follow the body's pose, partly
    body_weight: np.ndarray  # (k, 1) their share of the body's pose (the rest: the head's)
    seed: int
    _backgrounds: dict[tuple[int, int, int], np.ndarray] = field(default_factory=dict,
                                                                 repr=False)
    _planes: dict[tuple[int, int, int], tuple[np.ndarray, ...]] = field(default_factory=dict,
                                                                        repr=False)

    @classmethod
    def from_mesh(cls, mesh: FaceMesh, texture: np.ndarray, seed: int = 0) -> FaceScene:
        """Build the scene of a face mesh and its skin texture.

        Parameters
        ----------
        mesh : FaceMesh
            The face (nodes, triangles CCW from +z, UVs, regions, eyes, slit, jaw tags).
        texture : (S, S, 3) uint8 BGR
            The skin in the mesh's UV space (`textures.procedural_texture` or
            `textures.photo_texture`).
        seed : int
            Seeds the eyes', mouth's and background's textures.
        """
        texture = np.asarray(texture)
        if texture.ndim != 3 or texture.shape[2] != 3 or texture.dtype != np.uint8:
            raise ValueError(f"texture: expected (S, S, 3) uint8, got {texture.shape} "
                             f"{texture.dtype}")
        rng = np.random.default_rng(seed)
        face, skirt_nodes = _face(mesh, Material.of("skin", texture, specular=0.05,
                                                    shininess_log2=3))
        eye_mat = Material.of("eye", textures.eye_texture(rng, textures.iris_colour(texture)),
                              specular=0.6,
                              shininess_log2=8)
        socket_mat = Material.of("socket", textures.socket_texture(rng), occlusion=0.7)
        surfaces = [face]
        for name in ("eye_l", "eye_r"):
            eye = mesh.eyes[name]
            surfaces.append(_eyeball(name, np.asarray(eye.centre, float), eye.radius, eye_mat))
        surfaces += [_socket(mesh, name, socket_mat) for name in ("eye_l", "eye_r")]
        skin = _SkinSampler(mesh)
        cavity, corners, weights = _cavity(mesh, skin,
                                           Material.of("cavity", textures.cavity_texture(rng),
                                                       occlusion=0.75))
        surfaces.append(cavity)
        teeth = Material.of("teeth", textures.teeth_texture(rng), occlusion=0.8,
                            specular=0.15, shininess_log2=4)
        surfaces += _teeth(mesh, skin, teeth)
        hair, neck = textures.texture_colours(texture)
        surfaces.append(_head(mesh, Material.of("head", textures.head_texture(rng, hair, neck))))
        surfaces.append(_neck(mesh, Material.of("neck", textures.neck_texture(rng, neck))))
        surfaces.append(_torso(mesh, Material.of("torso", textures.torso_texture(rng))))

        vstart = np.cumsum([0] + [len(s.vertices) for s in surfaces])
        tstart = np.cumsum([0] + [len(s.triangles) for s in surfaces])
        tris = np.vstack([s.triangles + v0 for s, v0 in zip(surfaces, vstart, strict=False)])
        n_v, n_t = int(vstart[-1]), len(tris)
        incidence = sp.csr_matrix(
            (np.ones(3 * n_t), (tris.ravel(), np.repeat(np.arange(n_t), 3))), shape=(n_v, n_t))
        body = np.concatenate([np.zeros(len(s.vertices)) if s.body is None else s.body
                               for s in surfaces])
        uv = np.vstack([s.uv for s in surfaces]).astype(np.float32)
        uv_area = _doubled_areas(uv.astype(np.float64), tris.T)
        jw = np.asarray(mesh.jaw_weight)[mesh.jaw_nodes]
        chin = np.asarray(mesh.jaw_nodes)[jw >= 0.75 * jw.max()]
        return cls(
            mesh=mesh, head=HeadGeometry.of_points(mesh.nodes),
            names=tuple(s.name for s in surfaces), vertex_start=vstart, surface_start=tstart,
            vertices=np.vstack([s.vertices for s in surfaces]), triangles=tris.astype(np.int64),
            corners=np.ascontiguousarray(tris.T.astype(np.int64)),
            uv=uv, uv_area=np.array([uv_area[a:b].sum()
                                     for a, b in zip(tstart[:-1], tstart[1:], strict=True)]),
            materials=tuple(s.material for s in surfaces), incidence=incidence,
            cavity_corners=corners, cavity_weights=weights, chin_nodes=chin,
            skirt_nodes=skirt_nodes, body_vertices=np.flatnonzero(body > 0),
            body_weight=body[body > 0][:, None], seed=seed)

    def surface(self, name: str) -> slice:
        """Vertex slice of surface ``name``."""
        k = self.names.index(name)
        return slice(int(self.vertex_start[k]), int(self.vertex_start[k + 1]))

    def background(self, width: int, height: int, supersample: int = 1) -> np.ndarray:
        """Static grey background with soft multi-scale texture, (H·s, W·s, 3) uint8, cached.

        It is made at the output size and repeated ``supersample``× in each direction, so area
        averaging gives back the same background whatever the supersampling.
        """
        key = (width, height, supersample)
        if key not in self._backgrounds:
            if supersample > 1:
                base = self.background(width, height)
                img = np.repeat(np.repeat(base, supersample, axis=0), supersample, axis=1)
            else:
                rng = np.random.default_rng([self.seed, width, height])
                s = height / 240.0
                n = textures.fractal_noise(rng, (height, width), (90 * s, 30 * s, 8 * s, 2.5 * s),
                                           (1.0, 0.6, 0.35, 0.25))
                tint = textures.fractal_noise(rng, (height, width), (120 * s,), (1.0,))
                f = np.empty((height, width, 3), np.float32)
                grey = 120.0 + 7.0 * n
                f[..., 0] = grey + 2.0 * tint - 2.0
                f[..., 1] = grey
                f[..., 2] = grey - 2.0 * tint + 2.0
                img = np.clip(np.rint(f), 0, 255).astype(np.uint8)
            self._backgrounds[key] = img
        return self._backgrounds[key]

    def background_planes(self, width: int, height: int,
                          supersample: int = 1) -> tuple[np.ndarray, ...]:
        """`background` as its B, G and R planes, each contiguous, cached."""
        key = (width, height, supersample)
        if key not in self._planes:
            self._planes[key] = tuple(np.ascontiguousarray(p) for p in cv2.split(
                self.background(width, height, supersample)))
        return self._planes[key]

    def deformed(self, displacement: np.ndarray, gaze: float) -> np.ndarray:
        """Model-frame positions (N, 3) of every vertex for one frame."""
        n = self.mesh.n_nodes
        D = np.asarray(displacement, dtype=np.float64)
        if D.shape != (n, 3):
            raise ValueError(f"displacement: expected shape ({n}, 3), got {D.shape}")
        V = self.vertices.copy()
        V[:n] += D
        V[n:n + len(self.skirt_nodes)] += D[self.skirt_nodes]
        R_gaze = _rot_y(math.radians(GAZE_DEG * float(gaze)))
        for name in ("eye_l", "eye_r"):
            sl = self.surface(name)
            c = np.asarray(self.mesh.eyes[name].centre, float)
            V[sl] = (self.vertices[sl] - c) @ R_gaze.T + c
        cav = self.surface("cavity")
        V[cav] += np.einsum("kj,kjc->kc", self.cavity_weights, D[self.cavity_corners])
        R, t = _kabsch(self.vertices[self.chin_nodes], V[self.chin_nodes])
        low = self.surface("teeth_lower")
        V[low] = self.vertices[low] @ R.T + t
        return V

    def posed(self, V: np.ndarray, pose: Pose, camera: Camera) -> np.ndarray:
        """Camera-frame positions (N, 3) of model-frame vertices V under a head pose.

        Neck and torso take, by their ``body_weight``, the body's pose instead: the same scale
        and shift, no rotation (the head turns on the neck; the shoulders stay).
        """
        R, t = pose.extrinsics(camera, self.head)
        Vc = V @ R.T + t
        body = Pose(scale=pose.scale, tx=pose.tx, ty=pose.ty)
        Rb, tb = body.extrinsics(camera, self.head)
        Vb = V[self.body_vertices]
        Vc[self.body_vertices] += self.body_weight * (Vb @ Rb.T + tb - Vc[self.body_vertices])
        return Vc


class _SkinSampler:
    """Point location in the rest skin's frontal projection: corners, barycentrics, depth."""

    def __init__(self, mesh: FaceMesh) -> None:
        self.nodes = np.asarray(mesh.nodes, float)
        self.tris = np.asarray(mesh.triangles)

    def locate(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Face triangle corners (k, 3) and barycentrics (k, 3) under frontal points (k, 2)."""
        P = self.nodes[self.tris, :2]  # (m, 3, 2)
        e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
        det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        corners = np.zeros((len(xy), 3), dtype=np.int64)
        weights = np.zeros((len(xy), 3))
        best = np.full(len(xy), -np.inf)
        for start in range(0, len(xy), 256):
            q = xy[start:start + 256, None, :] - P[None, :, 0]  # (b, m, 2)
            l1 = (q[..., 0] * e2[:, 1] - q[..., 1] * e2[:, 0]) / det
            l2 = (e1[:, 0] * q[..., 1] - e1[:, 1] * q[..., 0]) / det
            worst = np.minimum(np.minimum(l1, l2), 1.0 - l1 - l2)  # > 0 inside
            k = np.argmax(worst, axis=1)
            rows = np.arange(len(k))
            sl = slice(start, start + len(k))
            best[sl] = worst[rows, k]
            corners[sl] = self.tris[k]
            a, b = l1[rows, k], l2[rows, k]
            weights[sl] = np.clip(np.stack([1.0 - a - b, a, b], axis=1), 0.0, 1.0)
        weights /= weights.sum(axis=1, keepdims=True)
        return corners, weights

    def depth(self, xy: np.ndarray) -> np.ndarray:
        """Rest skin z (m) under frontal points (k, 2)."""
        corners, w = self.locate(xy)
        return np.einsum("kj,kj->k", w, self.nodes[corners, 2])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _kabsch(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid motion (R, t) with Q ≈ P Rᵀ + t (Kabsch)."""
    p, q = P.mean(axis=0), Q.mean(axis=0)
    U, _, Vt = np.linalg.svd((P - p).T @ (Q - q))
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, q - R @ p


def _orient(vertices: np.ndarray, triangles: np.ndarray, outward: np.ndarray) -> np.ndarray:
    """Flip triangles whose winding normal points against ``outward`` (m, 3)."""
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    flip = np.einsum("ij,ij->i", np.cross(b - a, c - a), outward) < 0
    out = triangles.copy()
    out[flip] = out[flip][:, [0, 2, 1]]
    return out


def _grid_triangles(rows: int, cols: int) -> np.ndarray:
    """Triangles of a (rows × cols) vertex grid, row-major."""
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    return np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])


#: The skirt: rings continuing the face past its outline and curling back toward the head,
#: as (outward offset in the frontal plane, depth behind the rim node), m.
SKIRT_RINGS = ((0.0025, 0.005), (0.0048, 0.013), (0.0062, 0.024))


def _outer_loop(triangles: np.ndarray) -> np.ndarray:
    """Node indices of the longest boundary loop of a triangle mesh, in order."""
    e = np.sort(np.vstack([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]),
                axis=1)
    edges, counts = np.unique(e, axis=0, return_counts=True)
    boundary = edges[counts == 1]
    nxt: dict[int, list[int]] = {}
    for a, b in boundary.tolist():
        nxt.setdefault(a, []).append(b)
        nxt.setdefault(b, []).append(a)
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, prev, cur = [start], -1, start
        seen.add(start)
        while True:
            step = [n for n in nxt[cur] if n != prev]
            if not step or step[0] == start:
                break
            prev, cur = cur, step[0]
            if cur in seen:
                break
            loop.append(cur)
            seen.add(cur)
        loops.append(loop)
    return np.array(max(loops, key=len))


def _face(mesh: FaceMesh, material: Material) -> tuple[_Surface, np.ndarray]:
    """The face mesh plus a skirt past its outline, textured by the same frontal projection.

    The skirt rounds the face's edge off toward the head (so a turned head shows no mask edge);
    its rings follow the displacement of the rim node they grow from. Returns the surface and,
    per skirt vertex, that rim node.
    """
    nodes = np.asarray(mesh.nodes, float)
    rim = _outer_loop(np.asarray(mesh.triangles))
    p = nodes[rim]
    tangent = np.roll(p[:, :2], -1, axis=0) - np.roll(p[:, :2], 1, axis=0)
    normal = np.column_stack([tangent[:, 1], -tangent[:, 0]])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    centre = nodes[:, :2].mean(axis=0)
    normal *= np.sign(np.einsum("ij,ij->i", normal, p[:, :2] - centre))[:, None]
    rings = [np.column_stack([p[:, :2] + d * normal, p[:, 2] - depth]) for d, depth in SKIRT_RINGS]
    extra = np.vstack(rings)
    A = np.column_stack([nodes[:, :2], np.ones(len(nodes))])
    to_uv = np.linalg.lstsq(A, np.asarray(mesh.uv, float), rcond=None)[0]
    extra_uv = np.column_stack([extra[:, :2], np.ones(len(extra))]) @ to_uv
    k, n = len(rim), len(nodes)
    index = np.vstack([rim] + [n + j * k + np.arange(k) for j in range(len(SKIRT_RINGS))])
    quads = []
    for j in range(len(SKIRT_RINGS)):
        a, b = index[j], index[j + 1]
        a1, b1 = np.roll(a, -1), np.roll(b, -1)
        quads += [np.stack([a, b, a1], 1), np.stack([a1, b, b1], 1)]
    skirt = np.vstack(quads)
    V = np.vstack([nodes, extra])
    head_centre = np.array([centre[0], centre[1], nodes[:, 2].min() - HEAD_DEPTH])
    skirt = _orient(V, skirt, V[skirt].mean(axis=1) - head_centre)
    tris = np.vstack([np.asarray(mesh.triangles), skirt])
    uv = np.vstack([np.asarray(mesh.uv, float), extra_uv])
    return _Surface("face", V, tris, uv, material), np.tile(rim, len(SKIRT_RINGS))


def _eyeball(name: str, centre: np.ndarray, radius: float, material: Material) -> _Surface:
    """A sphere cap around the +z pole, UV in the eye texture's polar layout."""
    rings, segments = 11, 28
    theta = np.radians(np.linspace(0.0, EYEBALL_EXTENT_DEG, rings + 1)[1:])
    phi = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    T, F = np.meshgrid(theta, phi, indexing="ij")
    dirs = np.stack([np.sin(T) * np.cos(F), np.sin(T) * np.sin(F), np.cos(T)], -1).reshape(-1, 3)
    dirs = np.vstack([[0.0, 0.0, 1.0], dirs])
    rho = np.concatenate([[0.0], (T / np.radians(textures.EYE_THETA_MAX) / 2.0).ravel()])
    ang = np.concatenate([[0.0], F.ravel()])
    uv = np.stack([0.5 + rho * np.cos(ang), 0.5 - rho * np.sin(ang)], 1)
    ring = 1 + np.arange(rings * segments).reshape(rings, segments)
    nxt = np.roll(ring, -1, axis=1)
    fan = np.stack([np.zeros(segments, int), ring[0], nxt[0]], 1)
    a, b, c, d = ring[:-1].ravel(), nxt[:-1].ravel(), ring[1:].ravel(), nxt[1:].ravel()
    tris = np.concatenate([fan, np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    V = centre + radius * dirs
    # Gaze turns the globe about its vertical axis, which keeps every point's height: triangles
    # entirely above or below the opening's band can never show.
    tris = tris[(np.abs(dirs[tris, 1]) < EYEBALL_BAND / radius).any(axis=1)]
    tris = _orient(V, tris, V[tris].mean(axis=1) - centre)
    return _Surface(name, V, tris, uv, material)


def _socket(mesh: FaceMesh, eye: str, material: Material) -> _Surface:
    """A flat patch at the eyeball's equator plane behind the eye opening (seen at its corners,
    where the opening is wider than the globe), 3 mm larger than the opening all round."""
    upper, lower = mesh.lid_margins[eye]
    rim = mesh.nodes[np.concatenate([upper, lower]), :2]
    (x0, y0), (x1, y1) = rim.min(axis=0) - 0.003, rim.max(axis=0) + 0.003
    n = 5
    X, Y = np.meshgrid(np.linspace(x0, x1, 2 * n), np.linspace(y1, y0, n))
    V = np.column_stack([X.ravel(), Y.ravel(),
                         np.full(X.size, float(mesh.eyes[eye].centre[2]))])
    uv = np.column_stack([(X.ravel() - x0) / (x1 - x0), (y1 - Y.ravel()) / (y1 - y0)])
    tris = _grid_triangles(n, 2 * n)
    tris = _orient(V, tris, np.tile([0.0, 0.0, 1.0], (len(tris), 1)))
    return _Surface("socket_" + eye[-1], V, tris, uv, material)


def _slit_line(mesh: FaceMesh) -> tuple[np.ndarray, np.ndarray, float]:
    """The lip line: x (sorted), y of the slit nodes, and the corner half-width (m)."""
    slit = mesh.nodes[mesh.slit[:, 0], :2]
    order = np.argsort(slit[:, 0])
    sx, sy = slit[order, 0], slit[order, 1]
    corner = float(max(-sx.min(), sx.max()) + np.median(np.diff(sx)))
    return sx, sy, corner


def _cavity(mesh: FaceMesh, skin: _SkinSampler,
            material: Material) -> tuple[_Surface, np.ndarray, np.ndarray]:
    """The mouth's inside: a bowl behind the lips, deepest behind the slit.

    Its vertices follow the skin in front of them (barycentric weights into the rest skin), so
    it opens with the lips and stays behind them.
    """
    sx, sy, corner = _slit_line(mesh)
    cy = float(mesh.mouth_centre[1])
    half_w, up, down = corner + 0.005, 0.011, 0.017
    nx, ny = 19, 13
    X, Y = np.meshgrid(np.linspace(-half_w, half_w, nx), np.linspace(cy + up, cy - down, ny))
    xy = np.column_stack([X.ravel(), Y.ravel()])
    corners, weights = skin.locate(xy)
    z_skin = np.einsum("kj,kj->k", weights, mesh.nodes[corners, 2])
    line = np.interp(xy[:, 0], sx, sy)
    r = np.sqrt((xy[:, 0] / half_w) ** 2 + ((xy[:, 1] - line) / np.where(
        xy[:, 1] > line, up, down)) ** 2)
    depth = 0.004 + 0.024 * np.clip(1.0 - r**2, 0.0, 1.0)
    V = np.column_stack([xy, z_skin - depth])
    uv = np.column_stack([(xy[:, 0] + half_w) / (2 * half_w),
                          0.5 - (xy[:, 1] - line) / (2 * np.where(xy[:, 1] > line, up, down))])
    tris = _grid_triangles(ny, nx)
    tris = _orient(V, tris, np.tile([0.0, 0.0, 1.0], (len(tris), 1)))
    return _Surface("cavity", V, tris, uv, material), corners, weights


def _teeth(mesh: FaceMesh, skin: _SkinSampler, material: Material) -> list[_Surface]:
    """Upper and lower rows of teeth on a parabolic dental arch behind the lips."""
    sx, sy, _ = _slit_line(mesh)
    span = 2.0 * sum(textures.TOOTH_WIDTHS)
    front = float(mesh.mouth_centre[2]) - 0.0065
    kappa = 42.0
    xs = np.linspace(0.0, 0.05, 2001)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(xs), np.diff(kappa * xs**2)))])
    s = np.linspace(-span / 2, span / 2, 37)
    x = np.sign(s) * np.interp(np.abs(s), arc, xs)
    z = front - kappa * x**2
    line = np.interp(x, sx, sy)
    out = []
    # (name, rows from gum to edge: offsets from the lip line, m)
    for name, gum, edge in (("teeth_upper", 0.010, -0.0028), ("teeth_lower", -0.011, 0.0004)):
        v = np.linspace(0.0, 1.0, 4)
        Y = line[None, :] + gum + (edge - gum) * v[:, None]
        X = np.broadcast_to(x, Y.shape)
        Z = np.broadcast_to(z, Y.shape)
        xy = np.column_stack([X.ravel(), Y.ravel()])
        Zc = np.minimum(Z.ravel(), skin.depth(xy) - 0.003)
        V = np.column_stack([xy, Zc])
        uv = np.column_stack([np.broadcast_to((s / span) + 0.5, Y.shape).ravel(),
                              np.broadcast_to(v[:, None], Y.shape).ravel()])
        tris = _grid_triangles(len(v), len(s))
        centre = np.array([0.0, float(np.mean(line)), front - 0.03])
        tris = _orient(V, tris, V[tris].mean(axis=1) - centre)
        out.append(_Surface(name, V, tris, uv, material))
    return out


#: Head behind the face: a superellipsoid (|x/A|^e + |(y − y0)/B|^e)^(p/e) + |(z − z0)/C|^p = 1,
#: its semi-axes relative to the face's half width and half height, with its lower half
#: narrowed to follow the face's outline (the jaw). Its front lies just behind the deepest point
#: of the face surface, so it only shows beyond the face's outline.
HEAD_AXES = (1.12, 1.22)
HEAD_DEPTH = 0.07  # C, m
HEAD_EXPONENTS = (2.5, 4.0)  # e, p
NECK_RADIUS = (0.72, 0.05)  # x semi-axis relative to the face half width, z semi-axis (m)


def _head_frame(mesh: FaceMesh) -> tuple[float, float, float, float, float]:
    """(A, B, C, y0, z0) of the head superellipsoid of a face mesh."""
    lo, hi = mesh.nodes.min(axis=0), mesh.nodes.max(axis=0)
    half_w, half_h = 0.5 * float(hi[0] - lo[0]), 0.5 * float(hi[1] - lo[1])
    y0 = 0.5 * float(hi[1] + lo[1]) + 0.08 * half_h
    z0 = float(lo[2]) - 0.003 - HEAD_DEPTH
    return HEAD_AXES[0] * half_w, HEAD_AXES[1] * half_h, HEAD_DEPTH, y0, z0


def _outline_half_width(mesh: FaceMesh, y: np.ndarray) -> np.ndarray:
    """Half width (m) of the face's outline at heights y: max |x| of the nodes near each y."""
    bins = np.linspace(mesh.nodes[:, 1].min(), mesh.nodes[:, 1].max(), 25)
    which = np.clip(np.digitize(mesh.nodes[:, 1], bins) - 1, 0, len(bins) - 2)
    width = np.zeros(len(bins) - 1)
    np.maximum.at(width, which, np.abs(mesh.nodes[:, 0]))
    return np.interp(y, 0.5 * (bins[1:] + bins[:-1]), width)


def _head(mesh: FaceMesh, material: Material) -> _Surface:
    """The rest of the head (hair, temples, jaw sides) around and behind the face.

    UV: u = 0.5 + azimuth about the vertical axis / 2π (0.5 straight ahead), v = polar angle
    from the top / π.
    """
    A, B, C, y0, z0 = _head_frame(mesh)
    e, p = HEAD_EXPONENTS
    polar = np.linspace(0.0, np.pi, 21)[1:-1]
    azimuth = np.linspace(-np.pi, np.pi, 41)
    P, Z = np.meshgrid(polar, azimuth, indexing="ij")
    d = np.stack([np.sin(P) * np.sin(Z), np.cos(P), np.sin(P) * np.cos(Z)], -1).reshape(-1, 3)
    d /= [A, B, C]
    form = (np.abs(d[:, 0]) ** e + np.abs(d[:, 1]) ** e) ** (p / e) + np.abs(d[:, 2]) ** p
    V = d * form[:, None] ** (-1.0 / p) * [A, B, C]
    # Below the middle, pull the sides in toward the face's outline (the jaw line).
    y = V[:, 1] + y0
    jaw = _outline_half_width(mesh, y) + 0.006
    width = A * np.clip(1.0 - np.abs(np.minimum(V[:, 1], 0.0) / B) ** e, 0.0, 1.0) ** (1.0 / e)
    pull = np.where(V[:, 1] < 0.0, np.clip(jaw / np.maximum(width, 1e-6), 0.0, 1.0), 1.0)
    V[:, 0] *= pull
    V += [0.0, y0, z0]
    uv = np.column_stack([0.5 + Z.ravel() / (2 * np.pi), P.ravel() / np.pi])
    tris = _grid_triangles(len(polar), len(azimuth))
    caps = [np.array([0.0, y0 + B, z0]), np.array([0.0, y0 - B, z0])]
    top, bottom = len(V), len(V) + 1
    ring0 = np.arange(len(azimuth))
    ring1 = ring0 + (len(polar) - 1) * len(azimuth)
    fan = [np.stack([np.full(len(azimuth) - 1, top), ring0[:-1], ring0[1:]], 1),
           np.stack([np.full(len(azimuth) - 1, bottom), ring1[:-1], ring1[1:]], 1)]
    V = np.vstack([V, caps])
    uv = np.vstack([uv, [[0.5, 0.0], [0.5, 1.0]]])
    tris = np.vstack([tris, *fan])
    # Drop the front of the head well inside the face's outline: the face always hides it.
    lo, hi = mesh.nodes[:, 1].min() + 0.008, mesh.nodes[:, 1].max() - 0.008
    hidden = ((np.abs(V[:, 0]) < _outline_half_width(mesh, V[:, 1]) - 0.008)
              & (V[:, 1] > lo) & (V[:, 1] < hi) & (V[:, 2] > z0))
    # ... and the back of the head, which only a head turned by more than ~60° would show.
    behind = V[:, 2] < z0 - 0.5 * C
    tris = tris[~(hidden[tris].all(axis=1) | behind[tris].all(axis=1))]
    outward = (V[tris].mean(axis=1) - [0.0, y0, z0]) / [A, B, C]
    return _Surface("head", V, _orient(V, tris, outward), uv, material)


#: Torso under the neck: a superellipsoid |x/A|^e + |(y − y0)/B|^e + |(z − z0)/C|^2 = 1 whose top
#: (the base of the neck) is SHOULDER_DROP below the chin; semi-axes in metres.
TORSO_AXES = (0.21, 0.30, 0.11)
TORSO_EXPONENT = 3.2
SHOULDER_DROP = 0.065


def _neck(mesh: FaceMesh, material: Material) -> _Surface:
    """An elliptic cylinder from behind the chin into the torso.

    Its top follows the head's pose, its bottom the body's (the head turns on the neck).
    UV: u = 0.5 + azimuth / 2π, v = 0 at the top, 1 at the bottom.
    """
    A, B, _, y0, z0 = _head_frame(mesh)
    a, c = NECK_RADIUS[0] * A / HEAD_AXES[0], NECK_RADIUS[1]
    azimuth = np.linspace(-np.pi, np.pi, 33)
    chin = float(mesh.nodes[:, 1].min())
    top, bottom = chin + 0.025, chin - SHOULDER_DROP - 0.05  # 2.5 cm up behind the chin
    heights = np.linspace(top, bottom, 7)
    Hh, Z = np.meshgrid(heights, azimuth, indexing="ij")
    V = np.column_stack([a * np.sin(Z).ravel(), Hh.ravel(), z0 + c * np.cos(Z).ravel()])
    uv = np.column_stack([0.5 + Z.ravel() / (2 * np.pi),
                          ((heights[0] - Hh) / (heights[0] - heights[-1])).ravel()])
    tris = _grid_triangles(len(heights), len(azimuth))
    tris = tris[(V[tris, 2] > z0 - 0.3 * c).any(axis=1)]  # the back never shows
    centre = V[tris].mean(axis=1)
    outward = np.column_stack([centre[:, 0] / a, np.zeros(len(tris)), (centre[:, 2] - z0) / c])
    t = np.clip((chin - V[:, 1]) / (SHOULDER_DROP + 0.01), 0.0, 1.0)
    return _Surface("neck", V, _orient(V, tris, outward), uv, material, t * t * (3 - 2 * t))


def _torso(mesh: FaceMesh, material: Material) -> _Surface:
    """Shoulders and chest in clothes, in the body's pose (they do not turn with the head).

    UV: u = 0.5 + azimuth about the vertical axis / 2π, v = polar angle from the top / π.
    """
    _, _, _, _, z0 = _head_frame(mesh)
    A, B, C = TORSO_AXES
    e = TORSO_EXPONENT
    yc = float(mesh.nodes[:, 1].min()) - SHOULDER_DROP - B
    polar = np.linspace(0.0, np.pi * 0.85, 11)[1:]
    azimuth = np.linspace(-np.pi, np.pi, 33)
    P, Z = np.meshgrid(polar, azimuth, indexing="ij")
    d = np.stack([np.sin(P) * np.sin(Z), np.cos(P), np.sin(P) * np.cos(Z)], -1).reshape(-1, 3)
    d /= [A, B, C]
    form = np.abs(d[:, 0]) ** e + np.abs(d[:, 1]) ** e + np.abs(d[:, 2]) ** 2
    V = d * form[:, None] ** (-1.0 / 2.0) * [A, B, C]
    V /= ((np.abs(V[:, 0] / A) ** e + np.abs(V[:, 1] / B) ** e
           + np.abs(V[:, 2] / C) ** 2) ** (1.0 / e))[:, None]
    V += [0.0, yc, z0]
    uv = np.column_stack([0.5 + Z.ravel() / (2 * np.pi), P.ravel() / np.pi])
    tris = _grid_triangles(len(polar), len(azimuth))
    ring = np.arange(len(azimuth))
    cap = np.stack([np.full(len(azimuth) - 1, len(V)), ring[:-1], ring[1:]], 1)
    V = np.vstack([V, [0.0, yc + B, z0]])
    uv = np.vstack([uv, [0.5, 0.0]])
    tris = np.vstack([tris, cap])
    tris = tris[(V[tris, 2] > z0 - 0.3 * C).any(axis=1)]
    outward = (V[tris].mean(axis=1) - [0.0, yc, z0]) / [A, B, C]
    return _Surface("torso", V, _orient(V, tris, outward), uv, material, np.ones(len(V)))


def _vertex_normals(scene: FaceScene, V: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (N, 3), unit length."""
    T = scene.triangles
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    N = scene.incidence @ np.cross(b - a, c - a)
    return N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-30)


def _doubled_areas(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Twice the unsigned area of every triangle, (M,), of 2-D points (N, 2); corners (3, M)."""
    x, y = points[:, 0][corners], points[:, 1][corners]
    return np.abs((x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0]))


def _mip_level(material: Material, screen_area: float, uv_area: float) -> int:
    """Pyramid level whose texel spacing best matches the screen pixel spacing (≥ 1 texel),
    for a surface of ``screen_area`` pixels² whose texture covers ``uv_area`` of the UV square.
    """
    h, w = material.pyramid[0].shape[:2]
    ratio = math.sqrt(max(uv_area * h * w, 1e-30) / max(screen_area, 1e-30))
    return int(np.clip(math.floor(math.log2(max(ratio, 1.0))), 0, len(material.pyramid) - 1))


def _sample(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, ...]:
    """Bilinear texture lookup at (u, v), each (k,) → B, G, R rows, each (k,) float32."""
    h, w = image.shape[:2]
    k = len(u)
    cols = 1024  # cv2.remap wants maps narrower than 2¹⁵: lay the points out in rows
    rows = -(-k // cols)
    maps = np.zeros((2, rows * cols), np.float32)
    np.multiply(u, w, out=maps[0, :k])
    np.multiply(v, h, out=maps[1, :k])
    maps[:, :k] -= 0.5
    out = cv2.remap(image, maps[0].reshape(rows, cols), maps[1].reshape(rows, cols),
                    cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return tuple(p.reshape(-1)[:k].astype(np.float32) for p in cv2.split(out))


def render(scene: FaceScene, displacement: np.ndarray, gaze: float, pose: Pose, light: Light,
           camera: Camera, supersample: int = 2) -> np.ndarray:
    """Render one frame of the face.

    Parameters
    ----------
    scene : FaceScene
    displacement : (n, 3) float
        Node translations of the face mesh (m, model frame), e.g. one frame of the FEM
        simulation.
    gaze : float
        Eyeball yaw in gaze_x units (1 → 25° toward +x, the image right).
    pose : Pose
        Rigid head pose.
    light : Light
        Lighting, gain and bias.
    camera : Camera
        Output camera (size, field of view).
    supersample : int
        Render at this factor and area-average down (anti-aliasing); 1 disables.

    Returns
    -------
    (H, W, 3) uint8 BGR
    """
    if supersample < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample}")
    cam = camera.scaled(supersample) if supersample > 1 else camera
    V = scene.deformed(displacement, gaze)
    Vc = scene.posed(V, pose, cam)
    Nc = _vertex_normals(scene, Vc).astype(np.float32)
    xy = cam.project(Vc)
    frag = rasterize(xy, Vc[:, 2], scene.triangles, cam.width, cam.height, cull_back=True)

    # Channel-major from here on (one contiguous row per quantity): normals and UVs
    # interpolated at every fragment as Σ_k b_k · value[corner_k].
    b = frag.bary.T
    corners = [np.take(scene.corners[k], frag.triangle) for k in range(3)]
    rows = np.vstack([Nc.T, scene.uv.T])  # nx, ny, nz, u, v per vertex, (5, N)
    nx, ny, nz, u, v = (np.take(r, corners[0]) * b[0] + np.take(r, corners[1]) * b[1]
                        + np.take(r, corners[2]) * b[2] for r in rows)
    inv_len = 1.0 / np.sqrt(np.maximum(nx * nx + ny * ny + nz * nz, 1e-24))
    L = light.direction().astype(np.float32)
    H = L + np.array([0.0, 0.0, -1.0], np.float32)  # half vector; the viewer is along −z
    H /= np.linalg.norm(H)
    n_dot_l = np.maximum((nx * L[0] + ny * L[1] + nz * L[2]) * inv_len, 0.0)
    colour = np.empty((3, frag.pixel.size), np.float32)
    bounds = np.searchsorted(frag.triangle, scene.surface_start)
    screen_area = _doubled_areas(xy, scene.corners)
    for k, mat in enumerate(scene.materials):
        lo, hi = int(bounds[k]), int(bounds[k + 1])
        if lo == hi:
            continue
        tri = slice(int(scene.surface_start[k]), int(scene.surface_start[k + 1]))
        level = _mip_level(mat, float(screen_area[tri].sum()), float(scene.uv_area[k]))
        shade = (mat.occlusion * light.gain) * (
            light.ambient + (1.0 - light.ambient) * n_dot_l[lo:hi])
        offset = np.full(hi - lo, light.bias, np.float32)
        if mat.specular > 0:
            spec = np.maximum((nx[lo:hi] * H[0] + ny[lo:hi] * H[1] + nz[lo:hi] * H[2])
                              * inv_len[lo:hi], 0.0)
            for _ in range(mat.shininess_log2):
                spec *= spec
            offset += (255.0 * mat.specular * mat.occlusion * light.gain) * spec
        for c, texel in enumerate(_sample(mat.pyramid[level], u[lo:hi], v[lo:hi])):
            np.multiply(texel, shade, out=colour[c, lo:hi])
            colour[c, lo:hi] += offset
    np.clip(colour, 0.0, 255.0, out=colour)
    colour += 0.5  # then truncation to uint8: rounding

    planes = scene.background_planes(camera.width, camera.height, supersample)
    out = []
    for c, plane in enumerate(planes):
        if light.gain != 1.0 or light.bias != 0.0:
            plane = cv2.addWeighted(plane, light.gain, plane, 0.0, light.bias)
        else:
            plane = plane.copy()
        plane.reshape(-1)[frag.pixel] = colour[c].astype(np.uint8)
        if supersample > 1:
            plane = cv2.resize(plane, (camera.width, camera.height),
                               interpolation=cv2.INTER_AREA)
        out.append(plane)
    return cv2.merge(out)


def project_rois(scene: FaceScene, displacement: np.ndarray, gaze: float, pose: Pose,
                 camera: Camera) -> dict[str, tuple[float, float, float, float]]:
    """Image boxes (x, y, w, h) of the projected template regions, with a margin.

    brows = nodes of brow_l ∪ brow_r; eye_l / eye_r = the eye region with its lid nodes;
    mouth = the mouth region; face = every node of the face. Each box is the projected nodes'
    bounding box grown by ROI_MARGIN of its size on every side plus one pixel, rounded outward
    to whole pixels and clipped to the frame.
    """
    mesh = scene.mesh
    V = scene.deformed(displacement, gaze)[: mesh.n_nodes]
    xy = camera.project(pose.transform(V, camera, scene.head))
    sets = {
        "brows": np.concatenate([mesh.regions["brow_l"], mesh.regions["brow_r"]]),
        "eye_l": np.union1d(mesh.regions["eye_l"], mesh.lid_nodes["eye_l"]),
        "eye_r": np.union1d(mesh.regions["eye_r"], mesh.lid_nodes["eye_r"]),
        "mouth": np.asarray(mesh.regions["mouth"]),
        "face": np.arange(mesh.n_nodes),
    }
    out = {}
    for name in ROI_NAMES:
        p = xy[sets[name]]
        lo, hi = p.min(axis=0), p.max(axis=0)
        pad = ROI_MARGIN * (hi - lo) + 1.0
        x0, y0 = np.floor(lo - pad)
        x1, y1 = np.ceil(hi + pad)
        x0, y0 = max(x0, 0.0), max(y0, 0.0)
        x1, y1 = min(x1, float(camera.width)), min(y1, float(camera.height))
        out[name] = (float(x0), float(y0), float(max(x1 - x0, 0.0)), float(max(y1 - y0, 0.0)))
    return out
