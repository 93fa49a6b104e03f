"""The generic face mesh placed on a person's neutral frame: a pinhole view of the mesh.

A real face is not the mesh's: its eyes sit closer or farther apart, its mouth lower or higher.
The registration fits, from three landmarks of the neutral frame (both eye centres and the
mouth centre), the camera's view of the mesh and one shape parameter:

- the head's roll and its position (x, y and distance) in front of a pinhole camera whose
  vertical field of view is ``fov_deg`` (``facetrack synth``'s camera; a webcam's or a phone's
  is of the same order, and at a face's distance the perspective it adds is small);
- ``stretch``, the mesh's vertical scale about the eye line, so that the eye-to-mouth
  distance fits the person's against the distance between the eyes (an anisotropic fit: the
  width follows the eyes, the height the mouth).

Five unknowns, six equations (least squares). The neutral face is taken as frontal (no yaw,
no pitch): every later frame's head turn is measured against it.

Conventions are :mod:`facetrack_cli.render.camera`'s: model frame in metres (x to the viewer's
right, y up, z toward the camera); camera frame x right, y down, z forward, ``p_cam = R p + t``
with ``R = FLIP · R_z(roll)``; pixel centres at integers, principal point at the image centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares

from facetrack_cli.fem.mesh import EYE_X, EYE_Y, MOUTH_Y, FaceMesh
from facetrack_cli.render.camera import FLIP

#: Vertical field of view assumed for the camera, degrees (``facetrack synth``'s).
FOV_DEG = 30.0
#: Plausible range of ``stretch``: beyond it the landmarks are not a face's eyes and mouth.
STRETCH_RANGE = (0.6, 1.6)


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def landmarks(mesh: FaceMesh) -> np.ndarray:
    """(3, 3) model points of the image-left eye (the subject's right), the image-right eye and
    the mouth centre: the fronts of the eyeballs (where a pupil is seen) and the lip line's
    midpoint."""
    points = []
    for name, x in (("eye_r", -EYE_X), ("eye_l", EYE_X)):
        eye = mesh.eyes[name]
        points.append([x, EYE_Y, float(eye.centre[2]) + eye.radius])
    points.append([0.0, MOUTH_Y, float(mesh.mouth_centre[2])])
    return np.array(points)


@dataclass(frozen=True)
class Registration:
    """A pinhole view of the vertically stretched mesh.

    Attributes
    ----------
    size : (int, int)
        Frame (width, height), pixels.
    focal : float
        Focal length, pixels.
    roll : float
        Head roll, degrees (counter-clockwise as seen in the image, as ``pose.roll``).
    t : (3,) array
        Camera-frame position of the model origin, m.
    stretch : float
        Vertical scale of the mesh about the eye line y = ``EYE_Y``.
    """

    size: tuple[int, int]
    focal: float
    roll: float
    t: np.ndarray
    stretch: float

    @property
    def principal_point(self) -> tuple[float, float]:
        """((W − 1)/2, (H − 1)/2)."""
        return (self.size[0] - 1) / 2.0, (self.size[1] - 1) / 2.0

    @property
    def rotation(self) -> np.ndarray:
        """R (3, 3) of ``p_cam = R p + t``."""
        return FLIP @ _rot_z(math.radians(self.roll))

    def shaped(self, points: np.ndarray) -> np.ndarray:
        """Model points (N, 3) of the generic mesh → the person's (stretched about the eye line)."""
        P = np.array(points, dtype=np.float64)
        P[:, 1] = EYE_Y + self.stretch * (P[:, 1] - EYE_Y)
        return P

    def camera_points(self, points: np.ndarray) -> np.ndarray:
        """Generic model points (N, 3) → camera-frame points (N, 3), m."""
        return self.shaped(points) @ self.rotation.T + self.t

    def project(self, points: np.ndarray) -> np.ndarray:
        """Generic model points (N, 3) → pixels (N, 2)."""
        P = self.camera_points(points)
        cx, cy = self.principal_point
        return np.column_stack([self.focal * P[:, 0] / P[:, 2] + cx,
                                self.focal * P[:, 1] / P[:, 2] + cy])

    def jacobian(self, points: np.ndarray) -> np.ndarray:
        """(N, 2, 3): pixel motion per metre of displacement of each generic model point.

        d pixel = (f / Z) [[1, 0, −X/Z], [0, 1, −Y/Z]] · R · diag(1, stretch, 1) · d p, the
        first-order motion of :meth:`project`; the displacement is stretched as the mesh is.
        """
        P = self.camera_points(points)
        inv_z = 1.0 / P[:, 2]
        J = np.zeros((len(P), 2, 3))
        J[:, 0, 0] = J[:, 1, 1] = self.focal * inv_z
        J[:, 0, 2] = -self.focal * P[:, 0] * inv_z ** 2
        J[:, 1, 2] = -self.focal * P[:, 1] * inv_z ** 2
        return J @ (self.rotation @ np.diag([1.0, self.stretch, 1.0]))

    def to_dict(self) -> dict[str, object]:
        """The registration as JSON-ready numbers (``meta.json``)."""
        return {"size": list(self.size), "focal": self.focal, "fov_deg": FOV_DEG,
                "roll": self.roll, "t": [float(v) for v in self.t], "stretch": self.stretch}


def register(mesh: FaceMesh, size: tuple[int, int], eye_left: np.ndarray,
             eye_right: np.ndarray, mouth: np.ndarray) -> Registration:
    """Fit the mesh's view to a neutral frame's landmarks (pixels).

    Parameters
    ----------
    mesh : FaceMesh
    size : (int, int)
        Frame (width, height).
    eye_left, eye_right : (2,) arrays
        Centres of the subject's left eye (the image-right one) and right eye, pixels.
    mouth : (2,) array
        Centre of the closed mouth's lip line, pixels.

    Returns
    -------
    Registration

    Raises
    ------
    ValueError
        Landmarks that no view of a face explains: the eyes in the wrong order, or a mouth
        that would need a stretch outside :data:`STRETCH_RANGE`.
    """
    target = np.array([eye_right, eye_left, mouth], dtype=np.float64)
    if target.shape != (3, 2) or not np.isfinite(target).all():
        raise ValueError(f"register: expected three finite (x, y) landmarks, got {target}")
    if target[1, 0] <= target[0, 0]:
        raise ValueError("register: the subject's left eye must lie right of the right eye")
    focal = 0.5 * size[1] / math.tan(math.radians(FOV_DEG) / 2.0)
    model = landmarks(mesh)
    cx, cy = (size[0] - 1) / 2.0, (size[1] - 1) / 2.0
    eyes = target[1] - target[0]
    distance = float(np.hypot(*eyes))
    roll = -math.degrees(math.atan2(eyes[1], eyes[0]))  # image y down: counter-clockwise > 0
    z = focal * 2.0 * EYE_X / distance
    mid = (target[0] + target[1]) / 2.0
    start = np.array([roll, (mid[0] - cx) * z / focal, (mid[1] - cy) * z / focal + EYE_Y, z, 1.0])

    def view(p: np.ndarray) -> Registration:
        return Registration((int(size[0]), int(size[1])), focal, float(p[0]), p[1:4].copy(),
                            float(p[4]))

    def residual(p: np.ndarray) -> np.ndarray:
        return (view(p).project(model) - target).ravel()

    fit = least_squares(residual, start, x_scale=np.array([1.0, 0.01, 0.01, 0.1, 0.1]))
    registration = view(fit.x)
    if not STRETCH_RANGE[0] <= registration.stretch <= STRETCH_RANGE[1]:
        raise ValueError(f"register: the mouth at {mouth.tolist()} is not where a face's "
                         f"would be (stretch {registration.stretch:.2f} outside "
                         f"{STRETCH_RANGE[0]}–{STRETCH_RANGE[1]})")
    return registration


#: How far :func:`refine_eyes` moves each eye, as a share of the eye distance on each axis, and
#: its step in pixels. An eye centre found to a pixel or two (the finder's precision) places
#: the lid margins off the opening's edges by as much, and a lid search then reads a pixel of
#: closing where there is none (``benchmarks/bench_analyze.py``: the lids' gain).
EYE_REACH = 0.06
EYE_REFINE_STEP = 0.25
#: Most rounds of :func:`refine_eyes` (each a registration and a search of both eyes).
REFINE_ROUNDS = 4


def _margin_samples(xy: np.ndarray, spacing: float = 0.5) -> np.ndarray:
    """Points every ``spacing`` pixels along the polyline through ``xy`` (M, 2), taken in order
    of x (a lid margin is a curve over x)."""
    xy = xy[np.argsort(xy[:, 0], kind="stable")]
    out = [xy[:1]]
    for a, b in zip(xy[:-1], xy[1:], strict=True):
        n = max(1, int(math.ceil(float(np.hypot(*(b - a))) / spacing)))
        t = (np.arange(1, n + 1) / n)[:, None]
        out.append(a + t * (b - a))
    return np.concatenate(out)


def refine_eyes(mesh: FaceMesh, grey: np.ndarray, eye_left: np.ndarray, eye_right: np.ndarray,
                mouth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The eye centres moved so that the registered mesh's lid margins lie on the frame's edges.

    Each eye is moved by the shift (steps of :data:`EYE_REFINE_STEP` px) that maximizes the
    mean gradient magnitude of the lightly smoothed frame along both margins of its opening,
    as :func:`register` projects them; the landmarks are registered again and searched again
    (at most :data:`REFINE_ROUNDS` times) until no shift is found. No eye moves farther than
    :data:`EYE_REACH` × the eye distance on either axis from where it was given. What counts
    is where the margins fall, the quantity the lids' measurement needs, not the centre
    itself: a shift along a margin's own direction changes the mean little.

    Parameters
    ----------
    mesh : FaceMesh
    grey : (H, W) array
        The neutral frame, grey 0–255.
    eye_left, eye_right, mouth : (2,) arrays
        Landmarks as :func:`register` takes them, pixels.

    Returns
    -------
    (left, right) : (2,) arrays
        The moved eye centres (pixels).

    Raises
    ------
    ValueError
        As :func:`register`, for landmarks that no view of a face explains.
    """
    h, w = grey.shape
    smooth = cv2.GaussianBlur(np.asarray(grey, np.float32), (0, 0), 1.0)
    gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3, scale=1.0 / 8.0)
    gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3, scale=1.0 / 8.0)
    magnitude = cv2.magnitude(gx, gy)
    eyes = {"eye_l": np.asarray(eye_left, np.float64), "eye_r": np.asarray(eye_right, np.float64)}
    distance = float(np.hypot(*(eyes["eye_l"] - eyes["eye_r"])))
    n = int(math.floor(EYE_REACH * distance / EYE_REFINE_STEP))
    offsets = np.arange(-n, n + 1) * EYE_REFINE_STEP
    dx, dy = (a.ravel() for a in np.meshgrid(offsets, offsets))
    # the nearest shift among ties: a flat image leaves the centre where it was
    order = np.argsort(np.hypot(dx, dy), kind="stable")
    dx, dy = dx[order], dy[order]
    moved = dict(eyes)
    for _ in range(REFINE_ROUNDS):
        # a landmark moved moves the whole view (a least-squares fit of five parameters to
        # six coordinates), and its margins by not quite as much: shifts are found again
        # on the new view until none is left
        registration = register(mesh, (w, h), moved["eye_l"], moved["eye_r"], mouth)
        still = True
        for name in eyes:
            samples = np.concatenate([_margin_samples(registration.project(mesh.nodes[m]))
                                      for m in mesh.lid_margins[name]]).astype(np.float32)
            mx = samples[None, :, 0] + dx[:, None].astype(np.float32)
            my = samples[None, :, 1] + dy[:, None].astype(np.float32)
            score = cv2.remap(magnitude, mx, my, cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_REPLICATE).mean(axis=1)
            best = int(np.argmax(score))
            if best:
                still = False
                moved[name] = np.clip(moved[name] + [dx[best], dy[best]],
                                      eyes[name] - n * EYE_REFINE_STEP,
                                      eyes[name] + n * EYE_REFINE_STEP)
        if still:
            break
    return moved["eye_l"], moved["eye_r"]
