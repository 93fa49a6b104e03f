"""Textures: a procedural face in the mesh's UV space, photo textures, eyes and mouth interior.

Texture images are (S, S, 3) uint8 BGR. A texture coordinate (u, v) ∈ [0, 1]² lands on texel
column u·S − 0.5 and row v·S − 0.5 (pixel centres at integers, as everywhere in facetrack).

The procedural face is painted in model metres and mapped to texels through the affine map that
takes the mesh's nodes to their UVs (the face mesh's UV is a frontal projection), so every
feature sits where the mesh's geometry puts it: brows on the brow ridge band, lash lines on the
lid margins, lips on both sides of the mouth slit, nostrils under the nose tip. Skin carries
multi-scale noise down to a few texels so that normalized correlation has structure everywhere.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import cv2
import numpy as np

from facetrack_cli.fem.mesh import UV_LANDMARKS

if TYPE_CHECKING:
    from facetrack_cli.fem.mesh import FaceMesh

#: Polar angle (deg) from the front pole of the eyeball at the rim of the eye texture's disc.
EYE_THETA_MAX = 125.0
#: Iris and pupil radii as polar angles from the front pole (deg): asin(5.9/12), asin(1.9/12).
IRIS_DEG = 29.4
PUPIL_DEG = 9.1

BGR = tuple[float, float, float]
SKIN_TONES: tuple[BGR, ...] = ((150, 180, 228), (132, 164, 216), (108, 142, 196), (82, 116, 168),
                               (56, 82, 124))
IRIS_COLOURS: tuple[BGR, ...] = ((30, 48, 80), (40, 62, 100), (52, 88, 110), (130, 100, 70),
                                 (70, 100, 85))
HAIR_COLOURS: tuple[BGR, ...] = ((22, 28, 38), (30, 45, 70), (40, 62, 95), (20, 20, 24))


def fractal_noise(rng: np.random.Generator, shape: tuple[int, int],
                  scales: tuple[float, ...], weights: tuple[float, ...]) -> np.ndarray:
    """Sum of smooth random fields, one per feature scale (texels), weighted; float32 (H, W).

    Each field is white noise on a grid of spacing ``scale`` interpolated bicubically, so its
    structure has that size; fields are normalized to unit standard deviation before weighting.
    """
    H, W = shape
    out = np.zeros(shape, dtype=np.float32)
    for scale, weight in zip(scales, weights, strict=True):
        gh, gw = max(int(math.ceil(H / scale)) + 3, 4), max(int(math.ceil(W / scale)) + 3, 4)
        grid = rng.standard_normal((gh, gw)).astype(np.float32)
        field = cv2.resize(grid, (int(gw * scale), int(gh * scale)), interpolation=cv2.INTER_CUBIC)
        field = field[int(scale):int(scale) + H, int(scale):int(scale) + W]
        out += weight * field / max(float(field.std()), 1e-6)
    return out


def _uv_affine(mesh: FaceMesh) -> np.ndarray:
    """(3, 2) least-squares affine map [x, y, 1] (m) → (u, v) of the mesh's frontal UVs."""
    A = np.column_stack([mesh.nodes[:, :2], np.ones(mesh.n_nodes)])
    return np.linalg.lstsq(A, mesh.uv, rcond=None)[0]


class _Canvas:
    """A float BGR canvas in texel space with painting helpers in model metres."""

    def __init__(self, mesh: FaceMesh, size: int, base: np.ndarray) -> None:
        self.size = size
        self.img = base
        self.map = _uv_affine(mesh)
        self.per_m = float(np.linalg.norm(self.map[0])) * size  # texels per metre
        gy, gx = np.mgrid[0:size, 0:size].astype(np.float32)
        inv = np.linalg.inv(self.map[:2] * size)
        origin = self.map[2] * size - 0.5
        # Model coordinates of every texel centre (for shapes defined as fields).
        t = np.stack([gx - origin[0], gy - origin[1]], axis=-1)
        self.xy = (t @ inv).astype(np.float32)

    def tex(self, xy: np.ndarray) -> np.ndarray:
        """Model points (N, 2) m → texel coordinates (N, 2)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return (np.column_stack([xy, np.ones(len(xy))]) @ self.map) * self.size - 0.5

    def px(self, metres: float) -> float:
        """A length in model metres as texels."""
        return metres * self.per_m

    def blend(self, alpha: np.ndarray, colour: BGR | np.ndarray) -> None:
        """img ← img (1 − α) + colour α, α (S, S) in [0, 1]."""
        a = np.clip(alpha, 0.0, 1.0)[..., None]
        self.img *= 1.0 - a
        self.img += a * np.asarray(colour, dtype=np.float32)

    def shade(self, factor: np.ndarray) -> None:
        """img ← img · factor (S, S)."""
        self.img *= factor[..., None]

    def strokes(self, segments: list[np.ndarray], thickness: int) -> np.ndarray:
        """Anti-aliased polylines (each (k, 2) model metres) drawn into a fresh [0, 1] mask."""
        mask = np.zeros((self.size, self.size), dtype=np.uint8)
        shift = 4
        pts = [np.round(self.tex(s) * (1 << shift)).astype(np.int32) for s in segments]
        cv2.polylines(mask, pts, False, 255, thickness=thickness, lineType=cv2.LINE_AA,
                      shift=shift)
        return mask.astype(np.float32) / 255.0

    def polygon(self, outline: np.ndarray, blur_m: float) -> np.ndarray:
        """A filled polygon (model metres) as a [0, 1] mask softened by a Gaussian of blur_m."""
        mask = np.zeros((self.size, self.size), dtype=np.uint8)
        shift = 4
        pts = np.round(self.tex(outline) * (1 << shift)).astype(np.int32)
        cv2.fillPoly(mask, [pts], 255, lineType=cv2.LINE_AA, shift=shift)
        out = mask.astype(np.float32) / 255.0
        sigma = self.px(blur_m)
        return cv2.GaussianBlur(out, (0, 0), sigma) if sigma > 0.3 else out

    def bump(self, cx: float, cy: float, sx: float, sy: float, angle: float = 0.0) -> np.ndarray:
        """exp(−½(ξ² + η²)) of an (optionally rotated) ellipse in model metres."""
        dx, dy = self.xy[..., 0] - cx, self.xy[..., 1] - cy
        c, s = math.cos(angle), math.sin(angle)
        xi, eta = (c * dx + s * dy) / sx, (-s * dx + c * dy) / sy
        return np.exp(-0.5 * (xi * xi + eta * eta))


def _brow(cv: _Canvas, mesh: FaceMesh, side: str, rng: np.random.Generator,
          colour: BGR) -> None:
    """Eyebrow hairs along an arch over the brow-ridge band ``brow_<side>``."""
    band = mesh.nodes[mesh.regions["brow_" + side], :2]
    out_sign = 1.0 if side == "l" else -1.0
    ax = np.abs(band[:, 0])
    inner, outer = ax.min() + 0.003, ax.max() - 0.003
    yc = float(np.median(band[:, 1]))

    def centre(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = out_sign * (inner + (outer - inner) * t)
        y = yc - 0.0040 + 0.0058 * (1.0 - ((t - 0.6) / 0.6) ** 2)
        return x, y

    def thickness(t: np.ndarray) -> np.ndarray:
        return 0.0072 * (1.0 - t) ** 0.7 + 0.0018

    n = 1200
    t = rng.random(n) ** 1.1
    across = np.clip(rng.normal(0.0, 0.22, n), -0.5, 0.5)
    x0, y0 = centre(t)
    y0 = y0 + across * thickness(t)
    # Hair direction: upward at the head, along the arch (outward) on the body and tail, with
    # the upper and lower rows converging onto the centre line.
    x1, y1 = centre(np.clip(t + 0.01, 0, 1))
    xa, ya = centre(np.clip(t - 0.01, 0, 1))
    along = np.arctan2(y1 - ya, (x1 - xa) * out_sign)
    head = np.clip(1.0 - t / 0.2, 0.0, 1.0)
    angle = (1 - head) * (along - 1.1 * across) + head * (1.3 + 0.25 * rng.standard_normal(n))
    angle += 0.15 * rng.standard_normal(n)
    length = rng.uniform(0.0030, 0.0055, n) * (0.75 + 0.35 * (1 - head))
    dx, dy = np.cos(angle) * length * out_sign, np.sin(angle) * length
    k = np.linspace(0.0, 1.0, 4)[:, None]
    # Hairs accumulate: coverage 1 − exp(−density), drawn in batches so overlaps add up.
    density = np.zeros((cv.size, cv.size), np.float32)
    shade = np.zeros_like(density)
    for batch in np.array_split(np.arange(n), 10):
        segs = [np.stack([x0[i], y0[i]]) + k * np.array([dx[i], dy[i]])
                + k**2 * np.array([0.0, -0.12 * length[i]]) for i in batch]
        mask = cv.strokes(segs, 1)
        density += mask
        shade += mask * float(rng.uniform(0.75, 1.3))
    tone = shade / np.maximum(density, 1e-6)
    tt = np.linspace(0, 1, 60)
    bx, by = centre(tt)
    th = thickness(tt)
    outline = np.concatenate([np.stack([bx, by - 0.4 * th], 1),
                              np.stack([bx, by + 0.4 * th], 1)[::-1]])
    base = cv.polygon(outline, 0.0015) * 0.35
    alpha = 1.0 - (1.0 - base) * np.exp(-1.8 * cv2.GaussianBlur(density, (0, 0), 0.5))
    hair = 0.75 * np.asarray(colour, np.float32)[None, None, :] * np.where(
        density > 0, tone, 1.0)[..., None]
    a = np.clip(0.92 * alpha, 0.0, 1.0)[..., None]
    cv.img = cv.img * (1.0 - a) + hair * a


def _eye_lids(cv: _Canvas, mesh: FaceMesh, eye: str, rng: np.random.Generator,
              lash: BGR) -> None:
    """Lid crease, lash lines and lashes on the margins of one eye opening."""
    upper, lower = mesh.lid_margins[eye]
    U, L = mesh.nodes[upper, :2], mesh.nodes[lower, :2]
    cx = float(mesh.eyes[eye].centre[0])
    half = 0.5 * float(U[:, 0].max() - U[:, 0].min())
    out_sign = 1.0 if cx > 0 else -1.0
    xs = np.linspace(U[0, 0], U[-1, 0], 80)
    yu = np.interp(xs, U[:, 0], U[:, 1])
    yl = np.interp(xs, L[:, 0], L[:, 1])
    xi = (xs - cx) / half
    # Socket shadow and a slightly darker, pinker lid above the opening.
    ey = float(mesh.eyes[eye].centre[1])
    cv.shade(1.0 - 0.10 * cv.bump(cx - 0.1 * out_sign * half, ey + 0.004, 0.016, 0.009))
    cv.blend(0.25 * cv.bump(cx, ey + 0.0045, 0.012, 0.004), (105, 120, 175))
    # Crease: a soft dark arc ~ 5 mm above the margin.
    crease = np.stack([xs, yu + 0.0045 * np.sqrt(np.clip(1 - xi**2, 0, 1)) + 0.0012], 1)
    cv.shade(1.0 - 0.28 * cv2.GaussianBlur(cv.strokes([crease], 3), (0, 0), cv.px(0.0006)))
    # Lash line on the upper margin, thickening toward the outer corner; thin on the lower one.
    outer = (xi * out_sign + 1.0) / 2.0
    line = np.zeros_like(cv.img[..., 0])
    for lo, hi, width in ((0.0, 0.4, 0.0006), (0.35, 0.75, 0.0009), (0.7, 1.0, 0.0012)):
        part = (outer >= lo) & (outer <= hi)
        seg = np.stack([xs[part], yu[part] + 0.0002], 1)
        line = np.maximum(line, cv.strokes([seg], max(1, int(round(cv.px(width))))))
    lower_line = cv.strokes([np.stack([xs, yl - 0.0002], 1)], max(1, int(cv.px(0.0004))))
    cv.blend(0.95 * line + 0.35 * lower_line, lash)
    # Upper lashes: short curved strokes up and outward from the margin, longest mid-lid and
    # toward the outer corner. Kept short: this skin stretches over the eye when the lid closes.
    n = 110
    s = np.sort(rng.uniform(-0.95, 0.95, n))
    x0 = cx + s * half
    y0 = np.interp(x0, U[:, 0], U[:, 1]) + 0.0002
    outer = (s * out_sign + 1) / 2
    tilt = out_sign * (0.25 + 0.7 * outer**1.5)  # fan outward
    length = (0.0012 + 0.0012 * (1 - np.abs(s)) * (0.6 + 0.6 * outer)) * rng.uniform(0.7, 1.2, n)
    k = np.linspace(0, 1, 4)[:, None]
    segs = []
    for i in range(n):
        dirx, diry = math.sin(tilt[i]) * length[i], math.cos(tilt[i]) * length[i]
        curl = np.array([dirx * 0.3, -abs(diry) * 0.2])
        segs.append(np.stack([x0[i], y0[i]]) + k * np.array([dirx, diry]) + k**2 * curl)
    cv.blend(0.85 * cv.strokes(segs, max(1, int(round(cv.px(0.00025))))), lash)
    # Lower lashes: few, short, down and outward.
    n = 30
    s = rng.uniform(-0.8, 0.9, n) * out_sign
    x0 = cx + s * half
    y0 = np.interp(x0, L[:, 0], L[:, 1])
    segs = [np.stack([[x0[i], y0[i]], [x0[i] + out_sign * 0.0004, y0[i] - 0.0013]])
            for i in range(n)]
    cv.blend(0.45 * cv.strokes(segs, 1), lash)


def _nose(cv: _Canvas, mesh: FaceMesh) -> None:
    """Nostrils under the tip, alar creases and a faint ridge highlight."""
    nose = mesh.regions["nose"]
    tip = mesh.nodes[nose[np.argmax(mesh.nodes[nose, 2])], :2]
    tx, ty = float(tip[0]), float(tip[1])
    for s in (-1.0, 1.0):
        hole = cv.bump(tx + s * 0.0058, ty - 0.0068, 0.0026, 0.0012, angle=s * 0.35)
        cv.blend(np.clip(1.7 * hole, 0, 0.93), (24, 28, 42))
        crease = cv.bump(tx + s * 0.0165, ty - 0.0035, 0.0012, 0.0045, angle=-s * 0.5)
        cv.shade(1.0 - 0.22 * crease)
        cv.shade(1.0 - 0.10 * cv.bump(tx + s * 0.012, ty - 0.0085, 0.004, 0.0014))
    cv.blend(0.18 * cv.bump(tx, ty, 0.006, 0.005), (105, 115, 210))  # redder tip
    cv.shade(1.0 + 0.06 * cv.bump(tx, ty + 0.018, 0.0025, 0.012))


def _lips(cv: _Canvas, mesh: FaceMesh, rng: np.random.Generator, tone: BGR) -> None:
    """Upper and lower lips around the mouth slit, the slit shadow and the philtrum."""
    slit = mesh.nodes[mesh.slit[:, 0], :2]
    order = np.argsort(slit[:, 0])
    sx, sy = slit[order, 0], slit[order, 1]
    step = float(np.median(np.diff(sx)))
    corner = float(max(-sx.min(), sx.max())) + step
    xs = np.linspace(-corner, corner, 121)
    ys = np.interp(xs, sx, sy, left=sy[0] - 0.0003, right=sy[-1] - 0.0003)
    t = np.clip(np.abs(xs) / corner, 0.0, 1.0)
    # Upper lip: a cupid's bow (two peaks either side of a notch), thinning to the corners.
    bow = 0.0009 * np.exp(-(((np.abs(xs) - 0.0055) / 0.0028) ** 2)) - 0.0010 * np.exp(
        -((xs / 0.0016) ** 2))
    top = ys + 0.0064 * np.clip(1.0 - t**2.2, 0.0, 1.0) ** 0.8 + bow * (1.0 - t)
    bottom = ys - 0.0094 * np.clip(1.0 - t**2.0, 0.0, 1.0) ** 0.65
    lip_colour = np.array([tone[0] * 0.70, tone[1] * 0.58, min(tone[2] * 0.90 + 14.0, 255.0)])
    upper = cv.polygon(np.concatenate([np.stack([xs, top], 1), np.stack([xs, ys], 1)[::-1]]),
                       0.00025)
    lower = cv.polygon(np.concatenate([np.stack([xs, ys], 1), np.stack([xs, bottom], 1)[::-1]]),
                       0.0004)
    # White roll above the vermilion border.
    cv.shade(1.0 + 0.06 * cv2.GaussianBlur(cv.strokes([np.stack([xs, top + 0.0006], 1)], 2),
                                           (0, 0), 1.0))
    # Fine vertical lip lines.
    lines = fractal_noise(rng, (cv.size, cv.size), (2.5, 5.0), (1.0, 0.5))
    lines = cv2.GaussianBlur(lines, (0, 0), sigmaX=0.5, sigmaY=5.0)
    cv.blend(0.88 * upper, lip_colour * 0.86)
    cv.blend(0.85 * lower, lip_colour)
    cv.shade(1.0 + 0.07 * (upper + lower) * np.tanh(lines))
    # Highlight on the lower lip, shadow under it, the dark line between the lips.
    mid_bottom = float(np.interp(0.0, xs, bottom))
    cv.shade(1.0 + 0.14 * lower * cv.bump(0.0, mid_bottom + 0.0040, 0.008, 0.0016))
    cv.shade(1.0 - 0.14 * cv.bump(0.0, mid_bottom - 0.0022, 0.010, 0.0018))
    slit_line = cv.strokes([np.stack([xs, ys], 1)], max(2, int(round(cv.px(0.0006)))))
    cv.blend(0.8 * cv2.GaussianBlur(slit_line, (0, 0), 0.8), lip_colour * 0.35)
    for sign in (-1.0, 1.0):
        cv.blend(0.45 * cv.bump(sign * corner, float(ys[0]), 0.0014, 0.0010), lip_colour * 0.4)
        # Philtrum ridges above the bow's peaks, the philtrum's groove between them.
        ridge = cv.bump(sign * 0.0050, float(np.interp(0, xs, top)) + 0.007, 0.0011, 0.0055)
        cv.shade(1.0 + 0.05 * ridge)
        # Nasolabial fold: from beside the nose wing down and out past the mouth corner.
        fold = [np.array([[sign * 0.019, float(ys[0]) + 0.026],
                          [sign * (corner + 0.006), float(ys[0]) + 0.006],
                          [sign * (corner + 0.008), float(ys[0]) - 0.008]])]
        cv.shade(1.0 - 0.12 * cv2.GaussianBlur(cv.strokes(fold, 3), (0, 0), cv.px(0.0012)))
    cv.shade(1.0 - 0.05 * cv.bump(0.0, float(np.interp(0, xs, top)) + 0.007, 0.0020, 0.0055))


def _hair(cv: _Canvas, mesh: FaceMesh, rng: np.random.Generator, colour: BGR) -> None:
    """Hair above an irregular hairline at the top of the forehead."""
    top = float(mesh.nodes[:, 1].max())
    x, y = cv.xy[..., 0], cv.xy[..., 1]
    line = top - 0.026 + 0.0 * x + 1.9 * x**2 * (top / 0.095)
    wobble = 0.0015 * fractal_noise(rng, (cv.size, cv.size), (40.0, 12.0), (1.0, 0.5))
    edge = (y - line - wobble) / 0.0016
    alpha = 0.5 * (1.0 + np.tanh(edge))
    streaks = fractal_noise(rng, (cv.size, cv.size), (2.0, 6.0), (1.0, 0.6))
    streaks = cv2.GaussianBlur(streaks, (0, 0), sigmaX=0.8, sigmaY=7.0)
    hair = np.asarray(colour, dtype=np.float32) * (1.0 + 0.35 * np.tanh(streaks))[..., None]
    a = np.clip(alpha, 0, 1)[..., None]
    cv.img = cv.img * (1 - a) + hair * a
    # Fine baby hairs make a soft fringe.
    cv.shade(1.0 - 0.25 * np.exp(-0.5 * ((edge + 1.5) / 1.2) ** 2))


def procedural_texture(mesh: FaceMesh, rng: np.random.Generator, size: int = 1024) -> np.ndarray:
    """Paint a face in the mesh's UV space.

    Parameters
    ----------
    mesh : FaceMesh
        The face mesh (nodes, UVs, regions, eyes, lid margins, mouth slit).
    rng : numpy.random.Generator
        Chooses skin, hair and eye colours and all the noise.
    size : int
        Texture side S in texels.

    Returns
    -------
    (S, S, 3) uint8 BGR
        Skin with multi-scale noise, cheek colour, hair, brows, lid creases, lash lines and
        lashes, nostrils, lips.
    """
    if size < 64:
        raise ValueError(f"size must be >= 64, got {size}")
    tone = np.asarray(SKIN_TONES[int(rng.integers(len(SKIN_TONES)))], dtype=np.float32)
    # Brightness varies more than hue: a common factor, and a little per channel.
    tone *= np.float32(rng.uniform(0.93, 1.07)) * rng.uniform(0.98, 1.02, 3).astype(np.float32)
    hair_colour = HAIR_COLOURS[int(rng.integers(len(HAIR_COLOURS)))]
    S = size
    k = S / 1024.0
    mottle = fractal_noise(rng, (S, S), (256 * k, 96 * k, 40 * k), (0.5, 0.6, 0.5))
    pores = fractal_noise(rng, (S, S), (12 * k, 5 * k, 2.2 * k), (0.7, 0.8, 0.5))
    redness = fractal_noise(rng, (S, S), (64 * k,), (1.0,))
    base = np.empty((S, S, 3), dtype=np.float32)
    lum = 1.0 + 0.035 * mottle + 0.042 * pores
    for c in range(3):
        base[..., c] = tone[c] * lum
    flush = np.log1p(np.exp(1.5 * redness)) / 1.5  # soft-plus: red patches, never green
    base[..., 2] += 5.0 * flush
    base[..., 1] -= 2.0 * flush
    base[..., 0] -= 1.0 * flush
    cv = _Canvas(mesh, S, base)
    # Freckles and small blemishes.
    spots = (fractal_noise(rng, (S, S), (3.0 * k,), (1.0,)) > 3.1).astype(np.float32)
    cv.shade(1.0 - 0.12 * cv2.GaussianBlur(spots, (0, 0), 1.2 * k) * 4.0)
    for side in ("l", "r"):
        cheek = mesh.nodes[mesh.regions["cheek_" + side], :2].mean(axis=0)
        cv.blend(0.20 * cv.bump(float(cheek[0]), float(cheek[1]) + 0.006, 0.014, 0.011),
                 (tone[0] * 0.8, tone[1] * 0.75, tone[2] * 1.0))
    _nose(cv, mesh)
    _lips(cv, mesh, rng, tuple(tone))
    _hair(cv, mesh, rng, hair_colour)
    lash = (hair_colour[0] * 0.6, hair_colour[1] * 0.6, hair_colour[2] * 0.6)
    for side in ("l", "r"):
        _brow(cv, mesh, side, rng, hair_colour)
        _eye_lids(cv, mesh, "eye_" + side, rng, lash)
    # An iris under each eyeball (never seen; it gives the eyeballs their colour, as a photo's
    # eyes do: see `iris_colour`).
    iris = IRIS_COLOURS[int(rng.integers(len(IRIS_COLOURS)))]
    for name in ("eye_l", "eye_r"):
        ex, ey = (float(v) for v in mesh.eyes[name].centre[:2])
        cv.blend((cv.bump(ex, ey, 0.0035, 0.0035) > 0.6).astype(np.float32), iris)
    return np.clip(np.rint(cv.img), 0, 255).astype(np.uint8)


def photo_texture(image: np.ndarray, landmarks: np.ndarray, size: int = 1024) -> np.ndarray:
    """Warp a frontal portrait into the mesh's UV space.

    Parameters
    ----------
    image : (H, W, 3) uint8 BGR
        The portrait.
    landmarks : (3, 2) float
        Pixel centres (x, y) of the eye on the image's left, the eye on the image's right and
        the mouth centre.
    size : int
        Texture side S in texels.

    Returns
    -------
    (S, S, 3) uint8 BGR
        The portrait under the affine map sending the three landmarks onto
        ``UV_LANDMARKS`` ("eye_r", "eye_l", "mouth") × S − 0.5, borders reflected.
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image: expected (H, W, 3) uint8, got {image.shape} {image.dtype}")
    P = np.asarray(landmarks, dtype=np.float64)
    if P.shape != (3, 2):
        raise ValueError(f"landmarks: expected shape (3, 2), got {P.shape}")
    H, W = image.shape[:2]
    outside = (P[:, 0] < -0.5) | (P[:, 0] > W - 0.5) | (P[:, 1] < -0.5) | (P[:, 1] > H - 0.5)
    if outside.any() or not np.isfinite(P).all():
        raise ValueError(f"landmarks: {P[outside].tolist()} outside the {W}x{H} photo")
    if P[0, 0] >= P[1, 0]:
        raise ValueError("landmarks: the first eye must be left of the second in the image")
    target = np.array([UV_LANDMARKS[k] for k in ("eye_r", "eye_l", "mouth")]) * size - 0.5
    A = cv2.getAffineTransform(P.astype(np.float32), target.astype(np.float32))
    # A large photo shrinks onto the texture: halve it first (pyrDown low-passes) until the
    # warp enlarges or shrinks by at most 2, so bilinear sampling does not alias.
    while abs(np.linalg.det(A[:, :2])) < 0.25 and min(image.shape[:2]) > 16:
        image = cv2.pyrDown(image)
        P = (P + 0.5) / 2.0 - 0.5
        A = cv2.getAffineTransform(P.astype(np.float32), target.astype(np.float32))
    return cv2.warpAffine(image, A, (size, size), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REFLECT)


def iris_colour(texture: np.ndarray) -> BGR:
    """The iris colour of a face texture: read around both eye landmarks.

    Within 3.5 mm of each eye centre (the iris of a photo; a painted disc in a procedural
    texture), the median colour of the pixels between the 15th and 60th luminance percentiles,
    which leaves out the pupil, lashes, catch lights and sclera.
    """
    S = texture.shape[0]
    r = int(math.ceil(0.0035 / 0.19 * S))  # the mesh's UV: 0.19 m per unit
    pix = []
    for name in ("eye_l", "eye_r"):
        cu, cv_ = (np.asarray(UV_LANDMARKS[name]) * S - 0.5).round().astype(int)
        patch = texture[max(cv_ - r, 0):cv_ + r + 1, max(cu - r, 0):cu + r + 1].reshape(-1, 3)
        pix.append(patch)
    p = np.vstack(pix).astype(np.float64)
    lum = p @ [0.114, 0.587, 0.299]
    lo, hi = np.percentile(lum, [15, 60])
    c = np.median(p[(lum >= lo) & (lum <= hi)], axis=0)
    return float(c[0]), float(c[1]), float(c[2])


def eye_texture(rng: np.random.Generator, iris: BGR, size: int = 256) -> np.ndarray:
    """Sclera, iris (of colour ``iris``) and pupil in a polar layout; (S, S, 3) uint8 BGR.

    The texel at distance ρ (in UV units) from (0.5, 0.5) shows the eyeball at polar angle
    θ = 2ρ · EYE_THETA_MAX from its front pole; the azimuth is the angle around (0.5, 0.5).
    """
    S = size
    g = (np.mgrid[0:S, 0:S].astype(np.float32) + 0.5) / S - 0.5
    rho = np.hypot(g[0], g[1])
    theta = 2.0 * rho * EYE_THETA_MAX
    iris_colour = np.asarray(iris, np.float32)
    img = np.empty((S, S, 3), dtype=np.float32)
    sclera = np.array([196, 206, 216], np.float32)
    noise = fractal_noise(rng, (S, S), (24.0, 6.0), (0.6, 0.4))
    img[:] = sclera * (1.0 + 0.02 * noise)[..., None]
    # Pinker and darker toward the corners, with faint vessels.
    edge = np.clip((theta - 45.0) / 55.0, 0.0, 1.0)[..., None]
    img = img * (1 - 0.35 * edge) + edge * 0.35 * np.array([120, 135, 200], np.float32)
    vessels = np.zeros((S, S), np.uint8)
    for _ in range(14):
        a = rng.uniform(-math.pi, math.pi)
        pts = [np.array([math.cos(a), math.sin(a)]) * 0.5]
        for _ in range(6):
            a += rng.normal(0, 0.35)
            pts.append(pts[-1] * 0.93 + 0.015 * np.array([math.cos(a), math.sin(a)]))
        line = np.array([(p + 0.5) * S for p in pts], np.int32)
        cv2.polylines(vessels, [line], False, 255, 1, cv2.LINE_AA)
    vmask = cv2.GaussianBlur(vessels.astype(np.float32) / 255.0, (0, 0), 0.7)
    vmask *= np.clip((theta - 40.0) / 40.0, 0.0, 1.0)
    img = img * (1 - 0.35 * vmask[..., None]) + 0.35 * vmask[..., None] * np.array(
        [70, 70, 170], np.float32)
    # The upper lid shades the top of the globe.
    above = np.clip(-g[0] / 0.25, 0.0, 1.0) * np.clip((theta - 10.0) / 20.0, 0.0, 1.0)
    img *= (1.0 - 0.22 * above)[..., None]
    # Iris: radial fibres, a darker limbal ring, a lighter collarette; pupil.
    # Fibres: noise on a (azimuth × radius) grid, streaked along the radius, looked up in polar
    # coordinates (wrapping around in azimuth).
    polar = fractal_noise(rng, (512, 64), (3.0, 8.0), (0.7, 0.5))
    polar = cv2.GaussianBlur(np.pad(polar, ((8, 8), (0, 0)), mode="wrap"), (0, 0), sigmaX=4.0,
                             sigmaY=0.6)[8:-8]
    az = ((np.arctan2(g[0], g[1]) + np.pi) / (2 * np.pi) * 512 - 0.5).astype(np.float32)
    rad = (theta / IRIS_DEG * 63.0).astype(np.float32)
    fib = cv2.remap(polar, np.clip(rad, 0, 63), az, cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_WRAP)
    r = theta / IRIS_DEG
    stroma = iris_colour * (1.0 + 0.28 * np.tanh(fib))[..., None]
    stroma *= (1.0 - 0.45 * np.clip((r - 0.8) / 0.2, 0.0, 1.0) ** 2)[..., None]
    stroma *= (1.0 + 0.25 * np.exp(-(((r - 0.45) / 0.08) ** 2)))[..., None]
    a_iris = np.clip((1.0 - r) * IRIS_DEG / 1.2, 0.0, 1.0)[..., None]
    img = img * (1 - a_iris) + stroma * a_iris
    a_pupil = np.clip((PUPIL_DEG - theta) / 1.0, 0.0, 1.0)[..., None]
    img = img * (1 - a_pupil) + a_pupil * np.array([12, 12, 14], np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def socket_texture(rng: np.random.Generator, size: int = 64) -> np.ndarray:
    """Conjunctiva behind the eye corners: moist dark pink, (S, S, 3) uint8 BGR."""
    n = fractal_noise(rng, (size, size), (8.0, 3.0), (0.6, 0.4))
    img = np.array([95, 100, 170], np.float32) * (1.0 + 0.06 * n)[..., None]
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def cavity_texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Mouth cavity seen through the lips: dark throat, tongue below; (S, S, 3) uint8 BGR.

    UV is a frontal projection of the mouth area: u left→right, v top→bottom, the lip line at
    v = 0.5.
    """
    S = size
    v, u = (np.mgrid[0:S, 0:S].astype(np.float32) + 0.5) / S
    n = fractal_noise(rng, (S, S), (20.0, 6.0), (0.6, 0.4))
    r = np.hypot((u - 0.5) / 0.5, (v - 0.5) / 0.5)
    throat = np.array([18, 18, 40], np.float32)
    wall = np.array([60, 62, 130], np.float32)
    img = throat + (wall - throat) * np.clip(r, 0, 1)[..., None] ** 1.5
    tongue = np.exp(-(((u - 0.5) / 0.32) ** 2) - (((v - 0.82) / 0.22) ** 2))
    img = img * (1 - 0.7 * tongue[..., None]) + 0.7 * tongue[..., None] * np.array(
        [70, 75, 160], np.float32)
    img *= (1.0 + 0.08 * n)[..., None]
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


#: Visible widths (m) of the teeth from the midline outward: incisors, canine, premolars, molar.
TOOTH_WIDTHS = (0.0085, 0.0068, 0.0070, 0.0065, 0.0062, 0.0090)


def teeth_texture(rng: np.random.Generator, size: int = 512) -> np.ndarray:
    """A row of teeth; (S, S/4, 3) uint8 BGR.

    UV: u ∈ [0, 1] maps linearly to arch length from −TEETH_SPAN/2 to +TEETH_SPAN/2
    (TEETH_SPAN = 2·sum(TOOTH_WIDTHS)), v = 0 at the gum, 1 at the biting edge.
    """
    W, H = size, size // 4
    span = 2.0 * sum(TOOTH_WIDTHS)
    v, u = (np.mgrid[0:H, 0:W].astype(np.float32) + 0.5) / np.array([[[H]], [[W]]], np.float32)
    s = (u - 0.5) * span  # arch length from the midline, m
    bounds = np.concatenate([[0.0], np.cumsum(TOOTH_WIDTHS)])
    a = np.abs(s)
    idx = np.clip(np.searchsorted(bounds, a) - 1, 0, len(TOOTH_WIDTHS) - 1)
    left, width = bounds[idx], np.asarray(TOOTH_WIDTHS)[idx]
    t = (a - left) / width  # 0..1 across each tooth
    gap = np.exp(-((np.minimum(t, 1 - t) / 0.06) ** 2))
    # Each tooth rounded at the gum and at the edge (corners darker).
    crown = np.clip(1.0 - 0.8 * ((2 * t - 1) ** 6), 0.0, 1.0)
    n = fractal_noise(rng, (H, W), (10.0, 3.0), (0.6, 0.4))
    enamel = np.array([188, 210, 225], np.float32) * (1.0 + 0.03 * n)[..., None]
    img = enamel * (0.55 + 0.45 * crown)[..., None]
    img *= (1.0 - 0.75 * gap)[..., None]
    gum_line = 0.22 + 0.05 * np.cos(np.pi * (2 * t - 1)) ** 2
    gum = np.clip((gum_line - v) / 0.03, 0.0, 1.0)[..., None]
    img = img * (1 - gum) + gum * np.array([110, 115, 190], np.float32)
    img *= np.clip(1.0 - 0.55 * (a / (span / 2)) ** 1.5, 0.0, 1.0)[..., None]  # side shadow
    edge = np.clip((v - 0.93) / 0.07, 0.0, 1.0)[..., None]
    img = img * (1 - 0.4 * edge) + 0.4 * edge * np.array([150, 160, 165], np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def texture_colours(texture: np.ndarray) -> tuple[BGR, BGR]:
    """(hair, skin) colours of a face texture: medians of its top band and of both cheeks."""
    S = texture.shape[0]
    top = texture[int(0.01 * S):int(0.06 * S), int(0.35 * S):int(0.65 * S)].reshape(-1, 3)
    cheeks = np.concatenate([texture[int(0.52 * S):int(0.6 * S), int(u * S):int(u * S + 0.06 * S)]
                             .reshape(-1, 3) for u in (0.27, 0.67)])
    hair, skin = np.median(top, axis=0), np.median(cheeks, axis=0)
    return ((float(hair[0]), float(hair[1]), float(hair[2])),
            (float(skin[0]), float(skin[1]), float(skin[2])))


def head_texture(rng: np.random.Generator, hair: BGR, skin: BGR, size: int = 512) -> np.ndarray:
    """Hair and skin of the head around the face; (S/2, S, 3) uint8 BGR.

    UV: u = 0.5 + azimuth / 2π about the vertical axis (0.5 faces the camera), v = polar angle
    from the top of the head / π. Hair above a hairline at the top in front, near ear level on
    the sides and low at the back; skin (temples, jaw) below it, in shadow toward the neck.
    """
    W, H = size, size // 2
    v, u = (np.mgrid[0:H, 0:W].astype(np.float32) + 0.5) / np.array([[[H]], [[W]]], np.float32)
    height = np.cos(np.pi * v)  # +1 at the top, −1 at the bottom
    line = 0.05 + 0.40 * np.cos(2 * np.pi * (u - 0.5))
    line += 0.04 * fractal_noise(rng, (H, W), (24.0, 8.0), (1.0, 0.5))
    alpha = np.clip((height - line) / 0.05, 0.0, 1.0)[..., None]
    strands = fractal_noise(rng, (H, W), (1.5, 4.0, 16.0), (1.0, 0.7, 0.5))
    strands = cv2.GaussianBlur(strands, (0, 0), sigmaX=0.7, sigmaY=5.0)
    hair_img = np.asarray(hair, np.float32) * (1.08 + 0.30 * np.tanh(strands))[..., None]
    pores = fractal_noise(rng, (H, W), (1.5, 4.0, 12.0), (0.7, 0.8, 0.6))
    skin_img = np.asarray(skin, np.float32) * (1.0 + 0.045 * pores)[..., None]
    skin_img *= np.clip(0.75 + 0.25 * (height + 0.8) / 0.8, 0.75, 1.0)[..., None]
    img = skin_img * (1.0 - alpha) + hair_img * alpha
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def neck_texture(rng: np.random.Generator, skin: BGR, size: int = 128) -> np.ndarray:
    """Skin of the neck, darker under the jaw; (S, S, 3) uint8 BGR (u around, v down)."""
    v = (np.arange(size, dtype=np.float32) + 0.5) / size
    n = fractal_noise(rng, (size, size), (3.0, 12.0), (0.6, 0.8))
    shadow = 0.72 + 0.18 * np.clip(v / 0.3, 0.0, 1.0)
    img = np.asarray(skin, np.float32) * (shadow[:, None] * (1.0 + 0.04 * n))[..., None]
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


CLOTH_COLOURS: tuple[BGR, ...] = ((70, 45, 30), (60, 60, 62), (40, 60, 40), (40, 35, 95),
                                  (28, 28, 30), (120, 110, 100))


def torso_texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """A shirt: seeded colour, fine weave, soft folds, a darker collar; (S/2, S, 3) uint8 BGR.

    UV as the torso's: u = 0.5 + azimuth / 2π about the vertical axis, v = polar angle / π.
    """
    W, H = size, size // 2
    colour = np.asarray(CLOTH_COLOURS[int(rng.integers(len(CLOTH_COLOURS)))], np.float32)
    v = (np.arange(H, dtype=np.float32) + 0.5) / H
    weave = fractal_noise(rng, (H, W), (1.2, 3.0), (0.7, 0.5))
    folds = fractal_noise(rng, (H, W), (24.0, 60.0), (0.6, 1.0))
    img = colour * (1.0 + 0.05 * weave + 0.10 * np.tanh(folds))[..., None]
    collar = np.clip((0.12 - v) / 0.03, 0.0, 1.0)[:, None, None]
    img = img * (1.0 - 0.35 * collar)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
