"""Pinhole projection and head pose against OpenCV and closed-form geometry."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from facetrack_cli.render.camera import NOMINAL_FILL, Camera, HeadGeometry, Pose

HEAD = HeadGeometry(pivot=(0.0, 0.0, -0.09), front=0.0, height=0.19)


def test_matrix_and_principal_point() -> None:
    cam = Camera(320, 240, fov_deg=30)
    f = 120.0 / math.tan(math.radians(15.0))
    np.testing.assert_allclose(cam.matrix, [[f, 0, 159.5], [0, f, 119.5], [0, 0, 1]])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_projection_matches_cv2(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cam = Camera(640, 480, fov_deg=float(rng.uniform(20, 50)))
    pose = Pose(scale=float(rng.uniform(0.8, 1.3)), roll=float(rng.uniform(-20, 20)),
                yaw=float(rng.uniform(-30, 30)), pitch=float(rng.uniform(-20, 20)),
                tx=float(rng.uniform(-0.1, 0.1)), ty=float(rng.uniform(-0.1, 0.1)))
    points = rng.uniform(-0.08, 0.08, (50, 3))
    ours = cam.project(pose.transform(points, cam, HEAD))
    R, t = pose.extrinsics(cam, HEAD)
    rvec, _ = cv2.Rodrigues(R)
    theirs, _ = cv2.projectPoints(points, rvec, t, cam.matrix, np.zeros(5))
    np.testing.assert_allclose(ours, theirs[:, 0, :], atol=1e-7)


def test_rotation_is_proper() -> None:
    R = Pose(roll=10, yaw=-25, pitch=14).rotation()
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_frontal_pose_centres_pivot_and_fills_frame() -> None:
    cam = Camera(320, 240)
    pivot = np.array([HEAD.pivot])
    np.testing.assert_allclose(cam.project(Pose().transform(pivot, cam, HEAD)), [[159.5, 119.5]])
    # A vertical segment of the face height in the face plane spans NOMINAL_FILL of the frame.
    seg = np.array([[0.0, -HEAD.height / 2, HEAD.front], [0.0, HEAD.height / 2, HEAD.front]])
    px = cam.project(Pose().transform(seg, cam, HEAD))
    assert px[0, 1] - px[1, 1] == pytest.approx(NOMINAL_FILL * 240)
    assert px[1, 1] < px[0, 1]  # model y up is image y down


def test_scale_enlarges_face_plane_exactly() -> None:
    cam = Camera(320, 240)
    seg = np.array([[-0.05, 0.0, HEAD.front], [0.05, 0.0, HEAD.front]])
    w1 = np.ptp(cam.project(Pose().transform(seg, cam, HEAD))[:, 0])
    w2 = np.ptp(cam.project(Pose(scale=1.25).transform(seg, cam, HEAD))[:, 0])
    assert w2 / w1 == pytest.approx(1.25)


def test_shift_moves_pivot_by_frame_fraction() -> None:
    cam = Camera(640, 480)
    pivot = np.array([HEAD.pivot])
    px = cam.project(Pose(tx=0.1, ty=-0.05, yaw=20).transform(pivot, cam, HEAD))
    np.testing.assert_allclose(px, [[319.5 + 64.0, 239.5 - 24.0]])


def test_angle_signs() -> None:
    cam = Camera(320, 240)
    nose = np.array([[0.0, 0.0, 0.03]])
    top = np.array([[0.0, 0.08, 0.0]])
    centre = cam.project(Pose().transform(nose, cam, HEAD))[0]
    assert cam.project(Pose(yaw=20).transform(nose, cam, HEAD))[0, 0] > centre[0] + 5
    assert cam.project(Pose(pitch=20).transform(nose, cam, HEAD))[0, 1] < centre[1] - 5
    # Counter-clockwise on screen: the top of the head moves toward the image left.
    top0 = cam.project(Pose().transform(top, cam, HEAD))[0]
    assert cam.project(Pose(roll=20).transform(top, cam, HEAD))[0, 0] < top0[0] - 5


def test_scaled_camera_maps_pixel_centres_to_block_centres() -> None:
    cam = Camera(320, 240)
    points = Pose(yaw=10).transform(np.array([[0.01, 0.02, 0.0], [-0.03, -0.05, 0.01]]), cam, HEAD)
    lo = cam.project(points)
    hi = cam.scaled(3).project(points)
    np.testing.assert_allclose(hi, 3 * lo + 1.0, atol=1e-9)


def test_head_geometry_of_points() -> None:
    nodes = np.array([[-0.07, -0.09, -0.02], [0.07, 0.10, 0.0], [0.0, 0.0, 0.01]])
    head = HeadGeometry.of_points(nodes, pivot_depth=0.1)
    assert head.height == pytest.approx(0.19)
    assert head.front == pytest.approx(0.0)
    np.testing.assert_allclose(head.pivot, (0.0, 0.005, -0.1))


def test_bad_parameters() -> None:
    with pytest.raises(ValueError, match="size"):
        Camera(0, 240)
    with pytest.raises(ValueError, match="fov"):
        Camera(320, 240, fov_deg=180)
    with pytest.raises(ValueError, match="scale"):
        Pose(scale=0)
    with pytest.raises(ValueError, match="points"):
        Pose().transform(np.zeros((4, 2)), Camera(320, 240), HEAD)
