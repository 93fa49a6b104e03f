"""Pinhole camera and rigid head pose.

Conventions
-----------
* **Model frame** (the face mesh, `contracts.md`): metres, x to the viewer's right, y up,
  z toward the camera.
* **Camera frame** (OpenCV): the camera sits at the origin looking down +z; x right, y down.
  A model point p goes to the camera frame by ``p_cam = R p + t`` with
  ``R = F · R_head`` and ``F = diag(1, -1, -1)`` (y up → y down, z toward the camera →
  z away from it), so an unrotated face looks straight into the lens.
* **Pixels**: x right, y down, pixel centres at integer coordinates, so the principal point of a
  W × H image is ((W − 1)/2, (H − 1)/2). Square pixels; ``fov_deg`` is the *vertical* field of
  view, so the fraction of the frame height a face fills does not depend on the aspect ratio.

Head pose angles are degrees, applied pitch first, then yaw, then roll, about the head's pivot
(`HeadGeometry.pivot`, behind the face, where a skull turns):

* yaw > 0 turns the nose toward +x (the image right, the subject's left),
* pitch > 0 raises the nose (up in the image),
* roll > 0 turns the face counter-clockwise as seen in the image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Fraction of the frame height the face fills at ``Pose.scale == 1``.
NOMINAL_FILL = 0.6

#: Model → camera axis flip (y up → y down, z toward camera → z forward).
FLIP = np.diag([1.0, -1.0, -1.0])


def _check_points(points: np.ndarray, name: str) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (N, 3), got {points.shape}")
    return points


@dataclass(frozen=True)
class Camera:
    """A pinhole camera with square pixels and no distortion.

    Parameters
    ----------
    width, height : int
        Image size in pixels.
    fov_deg : float
        Vertical field of view in degrees.

    Examples
    --------
    >>> cam = Camera(320, 240, fov_deg=30)
    >>> cam.project(np.array([[0.0, 0.0, 1.0]]))
    array([[159.5, 119.5]])
    """

    width: int
    height: int
    fov_deg: float = 30.0

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ValueError(f"Camera: size must be positive, got {self.width}x{self.height}")
        if not 0.0 < self.fov_deg < 180.0:
            raise ValueError(f"Camera: fov_deg must be in (0, 180), got {self.fov_deg}")

    @property
    def focal(self) -> float:
        """Focal length f in pixels: f = (H/2) / tan(fov/2)."""
        return 0.5 * self.height / math.tan(math.radians(self.fov_deg) / 2.0)

    @property
    def principal_point(self) -> tuple[float, float]:
        """(cx, cy) = ((W − 1)/2, (H − 1)/2): the image centre in pixel-centre coordinates."""
        return (self.width - 1) / 2.0, (self.height - 1) / 2.0

    @property
    def matrix(self) -> np.ndarray:
        """The 3×3 intrinsic matrix K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]."""
        cx, cy = self.principal_point
        f = self.focal
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])

    def scaled(self, factor: int) -> Camera:
        """The same view at ``factor``× the resolution (for supersampling).

        Pixel x of this camera lands on ``factor·x + (factor − 1)/2`` of the scaled one, which is
        the centre of the block that ``cv2.resize(..., INTER_AREA)`` averages back into pixel x.
        """
        return Camera(self.width * factor, self.height * factor, self.fov_deg)

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project camera-frame points to pixels: x = f X/Z + cx, y = f Y/Z + cy.

        Parameters
        ----------
        points_cam : (N, 3) array
            Points in the camera frame (m), Z > 0 in front of the camera.

        Returns
        -------
        (N, 2) array
            Pixel coordinates (x right, y down).
        """
        P = _check_points(points_cam, "points_cam")
        cx, cy = self.principal_point
        f = self.focal
        inv_z = 1.0 / P[:, 2]
        return np.stack([f * P[:, 0] * inv_z + cx, f * P[:, 1] * inv_z + cy], axis=1)


@dataclass(frozen=True)
class HeadGeometry:
    """Where a head turns and how big it is, in model coordinates.

    Parameters
    ----------
    pivot : (3,) tuple of float
        Centre of the head rotation (m), behind the face.
    front : float
        z of the face's frontal plane (m); this plane is the one that fills ``NOMINAL_FILL``
        of the frame height at pose scale 1 and grows exactly ``scale``× on screen.
    height : float
        Height of the face (m).
    """

    pivot: tuple[float, float, float]
    front: float
    height: float

    @classmethod
    def of_points(cls, nodes: np.ndarray, pivot_depth: float = 0.09) -> HeadGeometry:
        """Geometry of a face surface: pivot ``pivot_depth`` m behind its frontal plane.

        The frontal plane is the median z of the nodes, the pivot is centred on the x–y bounding
        box, and the height is the y extent.
        """
        P = _check_points(nodes, "nodes")
        lo, hi = P.min(axis=0), P.max(axis=0)
        front = float(np.median(P[:, 2]))
        centre = (lo + hi) / 2.0
        return cls((float(centre[0]), float(centre[1]), front - pivot_depth), front,
                   float(hi[1] - lo[1]))


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Pose:
    """Rigid head pose relative to the nominal frontal view.

    Parameters
    ----------
    scale : float
        Relative size on screen: the head's distance is divided by ``scale`` (1.1 → the face
        plane is 10 % larger in the image).
    roll, yaw, pitch : float
        Degrees (signs in the module docstring).
    tx, ty : float
        Shift of the pivot's image as fractions of the frame width and height (x right, y down).
    """

    scale: float = 1.0
    roll: float = 0.0
    yaw: float = 0.0
    pitch: float = 0.0
    tx: float = 0.0
    ty: float = 0.0

    def __post_init__(self) -> None:
        if not self.scale > 0.0:
            raise ValueError(f"Pose: scale must be positive, got {self.scale}")

    def rotation(self) -> np.ndarray:
        """R_head = R_z(roll) · R_y(yaw) · R_x(−pitch), the head rotation in the model frame."""
        return (_rot_z(math.radians(self.roll)) @ _rot_y(math.radians(self.yaw))
                @ _rot_x(-math.radians(self.pitch)))

    def extrinsics(self, camera: Camera, head: HeadGeometry) -> tuple[np.ndarray, np.ndarray]:
        """Rotation R (3, 3) and translation t (3,) with ``p_cam = R p + t``.

        The face plane sits at Z_face = d₀ / scale with d₀ = height / (NOMINAL_FILL · 2 tan(fov/2)),
        the pivot at Z = Z_face + (front − pivot_z), shifted by (tx W, ty H) pixels:
        X = tx W Z / f, Y = ty H Z / f.
        """
        d0 = head.height / (NOMINAL_FILL * 2.0 * math.tan(math.radians(camera.fov_deg) / 2.0))
        pivot = np.asarray(head.pivot, dtype=np.float64)
        Z = d0 / self.scale + (head.front - pivot[2])
        f = camera.focal
        centre = np.array([self.tx * camera.width * Z / f, self.ty * camera.height * Z / f, Z])
        R = FLIP @ self.rotation()
        return R, centre - R @ pivot

    def transform(self, points: np.ndarray, camera: Camera, head: HeadGeometry) -> np.ndarray:
        """Model-frame points (N, 3) in metres → camera-frame points (N, 3) in metres."""
        P = _check_points(points, "points")
        R, t = self.extrinsics(camera, head)
        return P @ R.T + t
