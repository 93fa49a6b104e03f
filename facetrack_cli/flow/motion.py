"""How the registered face moves in the image, per unit of each control: the linear map from
activations (and head turn) to the 2-D motion of the mesh's points.

A unit activation of muscle i displaces the skin by its column of the static muscle basis
Φ = K⁻¹F (the muscle's own motion at rest, :mod:`facetrack_cli.fem.model`); seen through the
registration's camera, node n moves by ``J_n Φ_n`` pixels (:meth:`Registration.jacobian`).
``gaze_x`` turns the eyeballs about their vertical axes (``GAZE_DEG`` per unit), which moves
the points of the eyeball seen through the lid openings; a small head turn about the head's
pivot moves every point by the rigid rotation's first-order motion. All of it is linear, so
a frame's motion field is ``basis @ a + turn @ (yaw, pitch)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay

from facetrack_cli.fem.model import FaceModel
from facetrack_cli.fem.muscles import GAZE_NAME, LOAD_MUSCLES, MUSCLE_NAMES
from facetrack_cli.flow.registration import Registration
from facetrack_cli.render.camera import HeadGeometry
from facetrack_cli.render.scene import GAZE_DEG

#: Spacing of the points sampled on each eyeball's front, m (the mesh's own around the eyes).
EYEBALL_SPACING = 0.001
#: Share of the eyeball's radius, seen from the front, that the samples cover (its rim turns
#: away from the camera and is hidden by the lids' corners).
EYEBALL_COVER = 0.95


@dataclass(frozen=True)
class MeshMotion:
    """The registered mesh's points and their image motion per unit of each control.

    Attributes
    ----------
    points : (V, 3) array
        Generic model points, m: the face mesh's nodes, then points on the eyeballs' fronts.
    xy : (V, 2) array
        Their pixels in the neutral frame.
    depth : (V,) array
        Their camera-frame Z, m (for the z-buffer that hides the eyeballs behind the lids).
    triangles : (T, 3) int array
        The face mesh's triangles, then the eyeball samples' (Delaunay in x, y).
    basis : (V, 2, k) array
        Pixel motion per unit activation, columns ``names`` (``MUSCLE_NAMES``).
    turn : (V, 2, 2) array
        Pixel motion per degree of head yaw and pitch (signs as ``pose.yaw|pitch``) about the
        head's pivot.
    names : tuple of str
    margins : (M, 2) array
        Pixels of the lid openings' margins and the mouth slit, where the image shows an
        edge the mesh does not model (the eyeball behind a lid, the lips parting).
    n_skin : int
        The first ``n_skin`` points are the face mesh's nodes; the rest lie on the eyeballs.
    openings : dict of str to (P, 2) array
        ``eye_l`` / ``eye_r``: pixels of each lid opening's upper and lower margins.
    """

    points: np.ndarray
    xy: np.ndarray
    depth: np.ndarray
    triangles: np.ndarray
    basis: np.ndarray
    turn: np.ndarray
    names: tuple[str, ...]
    margins: np.ndarray
    n_skin: int
    openings: dict[str, np.ndarray]


def _eyeball_samples(model: FaceModel) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Points on each eyeball's front and their triangles (local indices)."""
    points, triangles = [], []
    for name in ("eye_l", "eye_r"):
        eye = model.mesh.eyes[name]
        c, r = np.asarray(eye.centre, dtype=np.float64), float(eye.radius)
        side = np.arange(-r, r + EYEBALL_SPACING / 2, EYEBALL_SPACING)
        dx, dy = (a.ravel() for a in np.meshgrid(side, side))
        keep = dx * dx + dy * dy <= (EYEBALL_COVER * r) ** 2
        dx, dy = dx[keep], dy[keep]
        dz = np.sqrt(r * r - dx * dx - dy * dy)
        points.append(c + np.column_stack([dx, dy, dz]))
        triangles.append(Delaunay(np.column_stack([dx, dy])).simplices.astype(np.int64))
    return points, triangles


def mesh_motion(model: FaceModel, registration: Registration) -> MeshMotion:
    """The linear map from controls to the 2-D motion of the registered mesh's points.

    Parameters
    ----------
    model : FaceModel
        The face model (its mesh and muscle basis Φ).
    registration : Registration
        The mesh's view on the neutral frame.

    Returns
    -------
    MeshMotion
    """
    mesh = model.mesh
    n = mesh.n_nodes
    U = np.zeros((6 * n, len(LOAD_MUSCLES)))
    U[model.free_dofs] = np.asarray(model.basis)
    skin = U.reshape(n, 6, -1)[:, :3, :]  # (n, 3, 16): node translations per activation
    eye_points, eye_triangles = _eyeball_samples(model)
    points = np.vstack([mesh.nodes, *eye_points])
    offsets = np.cumsum([n] + [len(p) for p in eye_points])
    triangles = np.vstack([mesh.triangles] + [t + o for t, o in zip(eye_triangles, offsets,
                                                                   strict=False)])
    k = len(MUSCLE_NAMES)
    motion = np.zeros((len(points), 3, k))  # model-frame displacement per unit control
    load_columns = [MUSCLE_NAMES.index(m) for m in LOAD_MUSCLES]
    motion[:n, :, load_columns] = skin
    gaze = MUSCLE_NAMES.index(GAZE_NAME)
    per_gaze = math.radians(GAZE_DEG)
    for name, pts in zip(("eye_l", "eye_r"), eye_points, strict=True):
        c = np.asarray(mesh.eyes[name].centre, dtype=np.float64)
        start = n + sum(len(p) for p in eye_points[:("eye_l", "eye_r").index(name)])
        d = pts - c  # d/dθ R_y(θ) d = (d_z, 0, −d_x)
        motion[start:start + len(pts), 0, gaze] = d[:, 2] * per_gaze
        motion[start:start + len(pts), 2, gaze] = -d[:, 0] * per_gaze
    J = registration.jacobian(points)  # (V, 2, 3)
    basis = np.einsum("vij,vjk->vik", J, motion)

    # The head turns about its pivot, as synth's poses do (render.camera): yaw about y,
    # pitch about −x; d/dψ R_y(ψ) d = (d_z, 0, −d_x), d/dφ R_x(−φ) d = (0, d_z, −d_y).
    pivot = np.asarray(HeadGeometry.of_points(registration.shaped(mesh.nodes)).pivot)
    d = registration.shaped(points) - pivot
    per_degree = math.pi / 180.0
    rigid = np.zeros((len(points), 3, 2))
    rigid[:, 0, 0], rigid[:, 2, 0] = d[:, 2] * per_degree, -d[:, 0] * per_degree
    rigid[:, 1, 1], rigid[:, 2, 1] = d[:, 2] * per_degree, -d[:, 1] * per_degree
    # the turn moves the stretched mesh, whose Jacobian would stretch it again
    rigid[:, 1, :] /= registration.stretch
    turn = np.einsum("vij,vjk->vik", J, rigid)

    margin_nodes = np.concatenate([np.concatenate(mesh.lid_margins[e]) for e in ("eye_l", "eye_r")]
                                  + [np.asarray(mesh.slit).ravel()])
    xy = registration.project(points)
    return MeshMotion(points=points, xy=xy, depth=registration.camera_points(points)[:, 2],
                      triangles=triangles, basis=basis, turn=turn, names=MUSCLE_NAMES,
                      margins=xy[margin_nodes], n_skin=n,
                      openings={e: xy[np.concatenate(mesh.lid_margins[e])]
                                for e in ("eye_l", "eye_r")})
