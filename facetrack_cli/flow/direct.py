"""Model-based optical flow: a frame's muscle activations measured against the neutral frame.

The analysis of Essa & Pentland (the paper's reference [7], used in its section 3) measures
dense motion and explains it by the face model's muscles. facetrack solves both at once, as a
direct method: the neutral frame's face pixels ``p`` are warped by the model's own motion,

    W(p; θ) = S(p + B(p) a + Y(p) t),

where ``B(p)`` is the pixel motion per unit activation of the mesh point seen at ``p``
(:class:`~facetrack_cli.flow.motion.MeshMotion`, interpolated over its triangle), ``Y(p)`` the
motion per degree of head yaw and pitch ``t``, and ``S`` a similarity of the image
(scale, roll, shift: the head moving in front of the camera). The activations ``a`` are the
ones that make the frame, sampled at ``W(p)``, look like the neutral frame under an affine
change of light: ``I(W(p)) ≈ (1 + c₀) N(p) + c₁ + c₂ u + c₃ v`` (``u, v`` the pixel's place in
the face). Gauss–Newton with a robust (Huber) loss, bounded activations (each Newton step a
box-constrained QP, :func:`~facetrack_cli.flow.bounded.box_qp`), and coarse-to-fine over an
image pyramid so that motion of several pixels converges.

Optical flow first and a least-squares fit after (Essa & Pentland's order) loses most of the
motion on smooth skin, where a flow field has no texture to follow and regularizes toward
zero; the direct fit uses every pixel's brightness constraint under the model's motion and
has no such loss. ``benchmarks/bench_analyze.py`` compares the two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import cKDTree

from facetrack_cli.fem.muscles import GAZE_NAME, activation_bounds
from facetrack_cli.flow.bounded import box_qp
from facetrack_cli.flow.motion import MeshMotion
from facetrack_cli.render.rasterizer import rasterize

#: Huber threshold in robust standard deviations (95 % efficiency under Gaussian noise).
HUBER_K = 1.345
#: Pixels nearer the mouth slit, or a lid margin, than these shares of the eye distance
#: weigh less (smoothly to zero at the margin): the image there shows edges the template
#: warp does not model (the mouth's inside as the lips part; the eyeball behind a lid, whose
#: closure :data:`EYE_GRID` searches instead). Calibrated on still renders of mixtures of
#: actions by ``benchmarks/bench_analyze.py``: wider lid margins lose the gaze, narrower slit
#: margins the upper lip.
SLIT_SHARE = 0.06
LID_SHARE = 0.03
#: Tikhonov weight on the activations, relative to the mean curvature of their block of the
#: normal equations: it picks the smallest activations where muscles pull alike.
RIDGE = 1e-3
#: Smallest eye distance, pixels, of the pyramid's coarsest level.
COARSEST_EYES = 14.0
#: Most template pixels used at the finest level (a regular subsample beyond it).
MAX_PIXELS = 24000
#: Gauss–Newton steps per level, coarsest first at most.
STEPS = 10
#: Pyramid levels (finest first) of a fit that starts from the frame before.
LOCAL_LEVELS = 2
#: Steps of the finest level's last pass, with the searched controls held.
FINAL_STEPS = 3
#: Stop a level when no activation moves by more than this in a step, and the image by less
#: than ``STOP_PIXELS``.
STOP_ACTIVATION = 2e-3
STOP_PIXELS = 0.02
#: Largest head yaw and pitch against the neutral frame, degrees: the turn's motion is
#: linearized (first order in the angle), which beyond it no longer describes the face.
MAX_TURN = 25.0
#: The lids' closure is searched, not descended: a closing lid slides its uniform skin over
#: the eyeball, which the template warp cannot model (the eyeball's pixels do not move, they
#: are covered), so the brightness gradient says little. Each eye's window is rendered from
#: the moved mesh (the lid in front of the eyeball) and compared with the frame by normalized
#: correlation: a coarse grid of EYE_GRID steps (a closing lid's correlation has plateaus a
#: descent from the gradient's estimate stalls on), refined down to steps of EYE_STEP.
EYE_GRID = 4
EYE_STEP = 0.04
#: Closure of both lids (orbicularis oculi activation) from which the irises are taken to be
#: covered: the gaze is not measured there but kept from the fit's start.
GAZE_HIDDEN = 0.8
#: Window around each lid opening, as a share of the eye distance on each side.
EYE_PAD = 0.12
#: Depth added to the eyeball's points so that the skin of a closing lid is drawn over them.
EYEBALL_BEHIND = 0.01


@dataclass
class Params:
    """What a fit estimates for one frame.

    Attributes
    ----------
    a : (k,) array
        Activations, in ``MeshMotion.names`` order.
    turn : (2,) array
        Head yaw and pitch against the neutral frame, degrees.
    similarity : (4,) array
        ``(α, β, τx, τy)``: scale − 1, roll (radians, image y down), shift (pixels), about
        the template's centre.
    light : (4,) array
        ``(c₀, c₁, c₂, c₃)`` of the affine change of light.
    """

    a: np.ndarray
    turn: np.ndarray = field(default_factory=lambda: np.zeros(2))
    similarity: np.ndarray = field(default_factory=lambda: np.zeros(4))
    light: np.ndarray = field(default_factory=lambda: np.zeros(4))

    def vector(self) -> np.ndarray:
        return np.concatenate([self.a, self.turn, self.similarity, self.light])

    @classmethod
    def of_vector(cls, v: np.ndarray, k: int) -> Params:
        v = np.asarray(v, dtype=np.float64)
        return cls(a=v[:k].copy(), turn=v[k:k + 2].copy(), similarity=v[k + 2:k + 6].copy(),
                   light=v[k + 6:k + 10].copy())

    def copy(self) -> Params:
        return Params.of_vector(self.vector(), len(self.a))


@dataclass(frozen=True)
class Fit:
    """One frame's measurement.

    Attributes
    ----------
    params : Params
    residual : float
        Robust RMS of the brightness residual at the finest level, grey levels.
    score : float
        Normalized correlation of the warped frame with the neutral face (weighted), −1…1.
    """

    params: Params
    residual: float
    score: float

    def matrix(self, centre: np.ndarray) -> np.ndarray:
        """(2, 3) similarity from neutral-frame pixels to this frame's pixels."""
        alpha, beta, tx, ty = self.params.similarity
        M = (1.0 + alpha) * _rotation(beta)
        c = np.asarray(centre, dtype=np.float64)
        return np.column_stack([M, c + np.array([tx, ty]) - M @ c])


def _rotation(beta: float) -> np.ndarray:
    c, s = math.cos(beta), math.sin(beta)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class _Level:
    factor: float  # this level's pixels per neutral-frame pixel
    size: tuple[int, int]
    points: np.ndarray  # (K, 2) float64
    values: np.ndarray  # (K,) neutral grey
    mx: np.ndarray  # (K, k + 2) x motion per unit activation, then per degree of yaw, pitch
    my: np.ndarray  # (K, k + 2) y motion
    weight: np.ndarray  # (K,)
    uv: np.ndarray  # (K, 2) place in the face, about −1…1
    centre: np.ndarray  # (2,)
    # The Jacobian's factors parameter-major, float32: each of its rows is then one
    # contiguous product over the pixels.
    mx_rows: np.ndarray = field(init=False)  # (k + 2, K) mx.T
    my_rows: np.ndarray = field(init=False)  # (k + 2, K) my.T
    constant: np.ndarray = field(init=False)  # (4, K) the light's rows: −N, −1, −u, −v

    def __post_init__(self) -> None:
        rows = {"mx_rows": self.mx.T, "my_rows": self.my.T,
                "constant": -np.vstack([self.values, np.ones(len(self.values)), self.uv.T])}
        for name, value in rows.items():
            object.__setattr__(self, name, np.ascontiguousarray(value, dtype=np.float32))


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def pyramid(image: np.ndarray, levels: int) -> list[np.ndarray]:
    """Float32 Gaussian pyramid (``cv2.pyrDown``), finest first; level L pixel x ↔ x·2^−L."""
    out: list[np.ndarray] = [np.asarray(image, dtype=np.float32)]
    for _ in range(levels - 1):
        out.append(np.asarray(cv2.pyrDown(out[-1])))
    return out


def _with_gradients(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32: a pyramid level's grey, then its x and y gradients (Sobel / 8)."""
    gx = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=3, scale=1.0 / 8.0)
    gy = cv2.Sobel(image, cv2.CV_32F, 0, 1, ksize=3, scale=1.0 / 8.0)
    return np.dstack([image, gx, gy])


@dataclass(frozen=True)
class _Eye:
    column: int  # the orbicularis oculi activation that closes this lid
    xy: np.ndarray  # (m, 2) neutral pixels of the window's mesh points
    basis: np.ndarray  # (m, 2, k)
    turn: np.ndarray  # (m, 2, 2)
    depth: np.ndarray  # (m,)
    triangles: np.ndarray  # (t, 3) local indices
    opening: np.ndarray  # (o,) local indices of the margin points
    pad: float
    skin: np.ndarray  # (t,) bool: the triangle is the lid's skin (not the eyeball's)
    hole: np.ndarray  # (h, w) bool: the neutral frame's pixels that show the eyeball
    skin_at: np.ndarray  # (h, w, 2) float32: the nearest pixel outside the hole, each
    hole_origin: np.ndarray  # (2,) int: the neutral frame's pixel at hole[0, 0]

    def lid_texture(self, tex: np.ndarray, skin: np.ndarray) -> np.ndarray:
        """``tex`` (K, 2), the neutral frame's pixels drawn at fragments, with those of lid
        skin (``skin``, (K,) bool) that fall where the neutral frame shows the eyeball
        moved to the nearest pixel of skin: the closing lid is drawn as the skin beside
        the opening, not as the eyeball it covers."""
        ij = np.rint(tex).astype(np.int64) - self.hole_origin
        h, w = self.hole.shape
        inside = skin & (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
        at = np.flatnonzero(inside)
        at = at[self.hole[ij[at, 1], ij[at, 0]]]
        if not at.size:
            return tex
        out = tex.copy()
        out[at] = self.skin_at[ij[at, 1], ij[at, 0]]
        return out


def _median(x: np.ndarray) -> float:
    """``np.median`` of a non-empty 1-D array without NaN, by one partition (the same value:
    the middle one, or the mean of the middle two).

    >>> bool(_median(np.array([3.0, 1.0, 2.0, 10.0])) == np.median([3.0, 1.0, 2.0, 10.0]))
    True
    """
    m = x.size // 2
    if x.size % 2:
        return float(np.partition(x, m)[m])
    part = np.partition(x, [m - 1, m])
    return float((part[m - 1] + part[m]) / 2.0)


def _ncc(x: np.ndarray, y: np.ndarray) -> float:
    x = x - x.mean()
    y = y - y.mean()
    d = float(np.sqrt((x * x).sum() * (y * y).sum()))
    return float((x * y).sum() / d) if d > 0 else -1.0


class DirectFlow:
    """The neutral frame's face, ready to measure other frames against.

    Parameters
    ----------
    motion : MeshMotion
        The registered mesh's motion per control (:func:`~facetrack_cli.flow.motion.mesh_motion`).
    neutral : (H, W) array
        The neutral frame, grey 0–255.
    eye_distance : float
        Pixels between the eye centres in the neutral frame (sets the pyramid's depth and the
        margins' width).
    """

    def __init__(self, motion: MeshMotion, neutral: np.ndarray, eye_distance: float) -> None:
        neutral = np.asarray(neutral, dtype=np.float32)
        if neutral.ndim != 2:
            raise ValueError(f"DirectFlow: expected an (H, W) grey frame, got {neutral.shape}")
        self.names = motion.names
        self.k = len(motion.names)
        self.size = (neutral.shape[1], neutral.shape[0])
        self.n_levels = max(1, 1 + int(math.floor(math.log2(max(eye_distance, 1.0)
                                                            / COARSEST_EYES))))
        self.levels: list[_Level] = []
        images = pyramid(neutral, self.n_levels)
        lids = np.vstack(list(motion.openings.values()))
        near = [(cKDTree(lids), LID_SHARE * eye_distance)]
        if len(motion.margins) > len(lids):
            near.append((cKDTree(motion.margins[len(lids):]), SLIT_SHARE * eye_distance))
        k = self.k
        for L, image in enumerate(images):
            f = 0.5 ** L
            h, w = image.shape
            frags = rasterize(motion.xy * f, motion.depth, motion.triangles, w, h)
            per_vertex = np.concatenate([motion.basis.reshape(len(motion.xy), -1) * f,
                                         motion.turn.reshape(len(motion.xy), -1) * f], axis=1)
            pix = frags.pixel
            fields = frags.interpolate(per_vertex, motion.triangles).astype(np.float64)
            if L == 0 and len(pix) > MAX_PIXELS:
                keep = np.linspace(0, len(pix) - 1, MAX_PIXELS).round().astype(np.int64)
                pix, fields = pix[keep], fields[keep]
            points = np.column_stack([pix % w, pix // w]).astype(np.float64)
            weight = np.ones(len(points))
            for tree, width in near:
                weight *= _smoothstep(tree.query(points / f)[0] / width)
            centre = points.mean(axis=0)
            spread = float(np.sqrt(((points - centre) ** 2).sum(axis=1).mean())) or 1.0
            values = image.ravel()[pix].astype(np.float64)
            uv = (points - centre) / spread
            self.levels.append(_Level(
                factor=f, size=(w, h), points=points, values=values,
                mx=np.hstack([fields[:, :k], fields[:, 2 * k:2 * k + 2]]),
                my=np.hstack([fields[:, k:2 * k], fields[:, 2 * k + 2:]]),
                weight=weight, uv=uv, centre=centre))
        self.centre = self.levels[0].centre / self.levels[0].factor
        self.neutral = neutral
        self.eyes = [self._eye(motion, name, eye_distance) for name in ("eye_l", "eye_r")]
        self.gaze = self.names.index(GAZE_NAME)
        low, high = activation_bounds(list(self.names))
        inf = np.full(8, np.inf)
        self.lo = np.concatenate([low, [-MAX_TURN, -MAX_TURN], -inf])
        self.hi = np.concatenate([high, [MAX_TURN, MAX_TURN], inf])

    def _eye(self, motion: MeshMotion, name: str, eye_distance: float) -> _Eye:
        pad = EYE_PAD * eye_distance
        opening = motion.openings[name]
        lo, hi = opening.min(axis=0) - 2 * pad, opening.max(axis=0) + 2 * pad
        inside = np.all((motion.xy >= lo) & (motion.xy <= hi), axis=1)
        tris = motion.triangles[inside[motion.triangles].any(axis=1)]
        used, local = np.unique(tris, return_inverse=True)
        depth = motion.depth[used] + EYEBALL_BEHIND * (used >= motion.n_skin)
        tree = cKDTree(motion.xy[used])
        _, margin = tree.query(opening)
        triangles = local.reshape(-1, 3)
        skin = np.asarray(~(used >= motion.n_skin)[triangles].all(axis=1))
        # where the neutral frame shows the eyeball: a closing lid's skin drawn from there
        # would show the eyeball's pixels, which the frame's lid covers (not predicted)
        xy = motion.xy[used]
        origin = np.floor(xy.min(axis=0)).astype(np.int64) - 1
        w, h = (np.ceil(xy.max(axis=0)).astype(np.int64) - origin + 2).tolist()
        frags = rasterize(xy - origin, depth, triangles, w, h)
        hole = np.zeros(w * h, np.uint8)
        hole[frags.pixel[~skin[frags.triangle]]] = 1
        hole = cv2.dilate(hole.reshape(h, w), np.ones((5, 5), np.uint8))
        # each pixel's nearest pixel outside the hole (its own, outside it)
        labels = np.asarray(cv2.distanceTransformWithLabels(
            hole, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)[1], np.int64)
        outside = hole == 0
        lut = np.zeros((int(labels.max()) + 1, 2), np.float32)
        rows, cols = np.nonzero(outside)
        lut[labels[rows, cols]] = np.column_stack([cols, rows]) + origin
        return _Eye(column=self.names.index(f"orbicularis_oculi{name[-2:]}"),
                    xy=xy, basis=motion.basis[used], turn=motion.turn[used],
                    depth=depth, triangles=triangles, opening=np.unique(margin),
                    pad=pad, skin=skin, hole=~outside, skin_at=lut[labels],
                    hole_origin=origin)

    def _search(self, frame: np.ndarray, theta: np.ndarray, column: int, eyes: list[_Eye],
                local: bool = False) -> float:
        """The value of control ``column`` whose rendering of the ``eyes``' windows best
        matches the frame (mean normalized correlation), the others held at ``theta``.

        The best of the value in ``theta`` and (unless ``local``) a grid of
        :data:`EYE_GRID` steps per unit over the control's range, refined by steps halved
        down to :data:`EYE_STEP`, then the vertex of the parabola through the best point
        and its two neighbours.
        """
        k = self.k
        low, high = float(self.lo[column]), float(self.hi[column])
        a, t = theta[:k].copy(), theta[k:k + 2]
        a[column] = 0.0
        alpha, beta, tx, ty = theta[k + 2:k + 6]
        M = (1.0 + alpha) * _rotation(beta)
        c = self.centre
        h, w = frame.shape
        windows = []
        for eye in eyes:
            base = (eye.xy + eye.basis @ a + eye.turn @ t - c) @ M.T + c + np.array([tx, ty])
            per_unit = eye.basis[:, :, column] @ M.T
            ends = np.vstack([base[eye.opening] + low * per_unit[eye.opening],
                              base[eye.opening] + high * per_unit[eye.opening]])
            x0, y0 = np.floor(ends.min(axis=0) - eye.pad).astype(int)
            x1, y1 = np.ceil(ends.max(axis=0) + eye.pad).astype(int)
            x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
            if x1 - x0 >= 3 and y1 - y0 >= 3:
                windows.append((eye, base - np.array([x0, y0]), per_unit, x1 - x0, y1 - y0,
                                frame[y0:y1, x0:x1].ravel().astype(np.float64)))
        if not windows:
            return float(theta[column])
        seen: dict[float, float] = {}

        def score(value: float) -> float:
            value = float(np.clip(round(value, 4), low, high))
            if value not in seen:
                total = 0.0
                for eye, base, per_unit, ww, hh, pixels in windows:
                    frags = rasterize(base + value * per_unit, eye.depth, eye.triangles, ww, hh)
                    if len(frags.pixel) < 8:
                        total -= 1.0
                        continue
                    tex = eye.lid_texture(frags.interpolate(eye.xy, eye.triangles),
                                          eye.skin[frags.triangle])
                    predicted = cv2.remap(self.neutral, tex.reshape(-1, 1, 2), None,
                                          cv2.INTER_LINEAR,
                                          borderMode=cv2.BORDER_REPLICATE).ravel()
                    total += _ncc(predicted.astype(np.float64), pixels[frags.pixel])
                seen[value] = total / len(windows)
            return seen[value]

        steps = max(1, int(round(EYE_GRID * (high - low))))
        candidates = [float(np.clip(theta[column], low, high))]
        if not local:
            candidates += list(np.linspace(low, high, steps + 1))
        x = max(candidates, key=score)
        here = score(x)
        step = 0.5 * (high - low) / steps
        while step >= EYE_STEP:  # halve the step about the best point
            for nxt in (x - step, x + step):
                nxt = float(np.clip(nxt, low, high))
                if nxt != x and (s_next := score(nxt)) > here:
                    x, here = nxt, s_next
                    break
            else:
                step /= 2.0
        left, right = max(x - 2 * step, low), min(x + 2 * step, high)
        if left < x < right:  # the parabola's vertex through the best point's neighbours
            s0, s1, s2 = score(left), here, score(right)
            d0, d2 = x - left, right - x
            denominator = d0 * (s1 - s2) + d2 * (s1 - s0)
            if denominator > 0:
                x += 0.5 * (d0 * d0 * (s1 - s2) - d2 * d2 * (s1 - s0)) / denominator
        return float(np.clip(x, left, right))

    def start(self) -> Params:
        """The neutral frame's own parameters (no activation, no motion, no light change)."""
        return Params(a=np.zeros(self.k))

    def fit(self, frame: np.ndarray, start: Params | None = None,
            levels: list[np.ndarray] | None = None, local: bool = False) -> Fit:
        """Measure one frame, starting from ``start`` (the previous frame's fit, say).

        Parameters
        ----------
        frame : (H, W) array
            Grey 0–255, the neutral frame's size.
        start : Params, optional
            Starting point (the neutral's parameters by default).
        levels : list of arrays, optional
            The frame's :func:`pyramid` if already built.
        local : bool
            ``start`` is the fit of a frame just before: the gaze is refined from its
            value, without the coarse grid.
        """
        frame = np.asarray(frame, dtype=np.float32)
        if (frame.shape[1], frame.shape[0]) != self.size:
            raise ValueError(f"DirectFlow.fit: frame {frame.shape[::-1]} is not the neutral "
                             f"frame's {self.size}")
        images = levels if levels is not None else pyramid(frame, self.n_levels)
        theta = (start or self.start()).vector()
        prior = theta.copy()
        last: tuple[float, float] = (float("nan"),) * 2
        # from the frame before, the face has moved little: the coarsest levels, which
        # catch motion of several pixels, are left out
        top = min(LOCAL_LEVELS, self.n_levels) - 1 if local else self.n_levels - 1
        # each level's image and gradients, made once: the finest level is descended twice
        stacks = [_with_gradients(image) for image in images[:top + 1]]
        for L in range(top, -1, -1):
            theta, last = self._level(L, stacks[L], theta, self.lo, self.hi)
        lo, hi = self.lo.copy(), self.hi.copy()
        # the gaze first: a wrong gaze moves the iris where a closing lid would cover it
        gaze = self.gaze
        # the lids' correlation has plateaus a refinement from the last frame stalls on
        # (a blink shuts them in two frames): their grid is always searched
        searched = [(gaze, self.eyes, local)] + [(eye.column, [eye], False) for eye in self.eyes]
        for column, eyes, near in searched:
            if near:
                theta[column] = prior[column]
            theta[column] = lo[column] = hi[column] = self._search(images[0], theta, column,
                                                                   eyes, near)
        if min(theta[eye.column] for eye in self.eyes) >= GAZE_HIDDEN:
            # both lids cover the irises: the frame does not show the gaze, which keeps the
            # start's (the frame before's, along a video)
            theta[gaze] = lo[gaze] = hi[gaze] = prior[gaze]
        theta, last = self._level(0, stacks[0], theta, lo, hi, FINAL_STEPS)
        return Fit(params=Params.of_vector(theta, self.k), residual=last[0], score=last[1])

    def _level(self, L: int, stack: np.ndarray, theta: np.ndarray, lower: np.ndarray,
               upper: np.ndarray, steps: int = 0) -> tuple[np.ndarray, tuple[float, float]]:
        lev = self.levels[L]
        k = self.k
        h, w = stack.shape[:2]
        n = len(theta)
        px, py = lev.points[:, 0], lev.points[:, 1]
        cx, cy = lev.centre
        J = np.empty((n, len(px)), dtype=np.float32)  # float32 products, float64 solve
        J[k + 6:] = lev.constant
        # the steps' temporaries, made once: each is as large as a block of J
        product = np.empty((k + 2, len(px)), dtype=np.float32)
        Jw = np.empty_like(J)
        steps = steps or STEPS
        for step in range(steps + 1):
            at = theta[:k + 2]
            alpha, beta, tx, ty = theta[k + 2:k + 6]
            c0, c1, c2, c3 = theta[k + 6:]
            R = _rotation(beta)
            M = (1.0 + alpha) * R
            dx = px + lev.mx @ at - cx
            dy = py + lev.my @ at - cy
            wx = M[0, 0] * dx + M[0, 1] * dy + (cx + lev.factor * tx)
            wy = M[1, 0] * dx + M[1, 1] * dy + (cy + lev.factor * ty)
            inside = (wx >= 0) & (wx <= w - 1) & (wy >= 0) & (wy <= h - 1)
            sampled = cv2.remap(stack, wx.astype(np.float32).reshape(-1, 1),
                                wy.astype(np.float32).reshape(-1, 1), cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE).reshape(-1, 3)
            value = sampled[:, 0].astype(np.float64)
            r = value - ((1.0 + c0) * lev.values + c1 + c2 * lev.uv[:, 0] + c3 * lev.uv[:, 1])
            base = lev.weight * inside
            trusted = base > 0.5  # the robust scale, from the pixels away from the margins
            sigma = max(1.4826 * _median(np.abs(r[trusted])), 0.5) if trusted.any() else 1.0
            huber = np.minimum(1.0, HUBER_K * sigma / np.maximum(np.abs(r), 1e-12))
            weight = base * huber
            if step == steps:
                break
            # the image gradient, with respect to the point after the similarity (gx, gy)
            # and before it (gmx, gmy)
            gx_, gy_ = sampled[:, 1], sampled[:, 2]
            gmx = gx_ * np.float32(M[0, 0]) + gy_ * np.float32(M[1, 0])
            gmy = gx_ * np.float32(M[0, 1]) + gy_ * np.float32(M[1, 1])
            np.multiply(lev.mx_rows, gmx, out=J[:k + 2])
            np.multiply(lev.my_rows, gmy, out=product)
            J[:k + 2] += product
            dx32, dy32 = dx.astype(np.float32), dy.astype(np.float32)
            # ∂(M d)/∂α = R d and ∂(M d)/∂β = M R(90°) d, seen through the gradient
            J[k + 2] = (gx_ * np.float32(R[0, 0]) + gy_ * np.float32(R[1, 0])) * dx32 \
                + (gx_ * np.float32(R[0, 1]) + gy_ * np.float32(R[1, 1])) * dy32
            J[k + 3] = gmy * dx32 - gmx * dy32
            np.multiply(gx_, np.float32(lev.factor), out=J[k + 4])
            np.multiply(gy_, np.float32(lev.factor), out=J[k + 5])
            # H = Jᵀ W J as (√W J)ᵀ(√W J): one matrix times its own transpose, which BLAS
            # forms as a symmetric rank-k update (half the products of a general one)
            root = np.sqrt(weight).astype(np.float32)
            np.multiply(J, root, out=Jw)
            H = (Jw @ Jw.T).astype(np.float64)
            g = (Jw @ (root * r.astype(np.float32))).astype(np.float64)
            ridge = RIDGE * float(np.mean(np.diag(H)[:k])) + 1e-9
            H[np.arange(k), np.arange(k)] += ridge
            g[:k] += ridge * theta[:k]
            H[np.arange(n), np.arange(n)] += 1e-9 * (1.0 + np.diag(H))
            delta = box_qp(H, g, lower - theta, upper - theta, np.zeros(n))
            theta = theta + delta
            theta[:k] = np.clip(theta[:k], lower[:k], upper[:k])
            if np.abs(delta[:k]).max() < STOP_ACTIVATION and \
                    np.abs(delta[k + 4:k + 6]).max() < STOP_PIXELS:
                break
        total = float(base.sum()) or 1.0
        residual = float(np.sqrt((weight * r * r).sum() / max(float(weight.sum()), 1e-12)))
        x = value - (value * base).sum() / total  # normalized correlation with the neutral
        y = lev.values - (lev.values * base).sum() / total
        score = float((base * x * y).sum() / max(np.sqrt((base * x * x).sum()
                                                          * (base * y * y).sum()), 1e-12))
        return theta, (residual, score)
