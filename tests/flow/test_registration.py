"""The generic mesh placed on a frame: against the renderer's own camera, and by derivatives."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from facetrack_cli.fem.mesh import build_face_mesh
from facetrack_cli.flow.registration import Registration, landmarks, refine_eyes, register
from facetrack_cli.render.camera import Camera, HeadGeometry, Pose

NEUTRAL = Path(__file__).resolve().parents[2] / "fixtures" / "clip" / "labels" / "neutral_00.png"


@pytest.fixture(scope="module")
def mesh():  # type: ignore[no-untyped-def]
    return build_face_mesh()


@pytest.mark.parametrize("pose", [Pose(), Pose(scale=1.2, roll=8.0, tx=0.06, ty=-0.04),
                                  Pose(scale=0.8, roll=-12.0, tx=-0.1)])
def test_registration_reproduces_the_renderers_projection(mesh, pose: Pose) -> None:  # type: ignore[no-untyped-def]
    """Landmarks projected by synth's camera give a view whose projection of every node is
    the renderer's (a frontal head: roll and position only)."""
    camera = Camera(320, 240)
    head = HeadGeometry.of_points(mesh.nodes)
    project = lambda P: camera.project(pose.transform(P, camera, head))  # noqa: E731
    right_eye, left_eye, mouth = project(landmarks(mesh))
    view = register(mesh, (320, 240), left_eye, right_eye, mouth)
    assert view.stretch == pytest.approx(1.0, abs=1e-3)
    assert view.roll == pytest.approx(pose.roll, abs=0.05)
    assert np.abs(view.project(mesh.nodes) - project(mesh.nodes)).max() < 0.05


def test_stretch_fits_a_longer_face(mesh) -> None:  # type: ignore[no-untyped-def]
    truth = Registration((640, 480), 895.7, 4.0, np.array([0.01, -0.02, 0.55]), 1.25)
    right_eye, left_eye, mouth = truth.project(landmarks(mesh))
    view = register(mesh, (640, 480), left_eye, right_eye, mouth)
    assert view.stretch == pytest.approx(1.25, abs=1e-4)
    np.testing.assert_allclose(view.project(mesh.nodes), truth.project(mesh.nodes), atol=1e-3)


def test_jacobian_is_the_projections_derivative(mesh) -> None:  # type: ignore[no-untyped-def]
    view = Registration((320, 240), 447.8, -6.0, np.array([0.004, 0.01, 0.6]), 1.1)
    P = mesh.nodes[::37]
    J = view.jacobian(P)
    h = 1e-7
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = h
        numeric = (view.project(P + step) - view.project(P - step)) / (2 * h)
        np.testing.assert_allclose(J[:, :, axis], numeric, rtol=1e-5, atol=1e-4)


def test_landmarks_that_are_no_face_are_refused(mesh) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match="left eye"):
        register(mesh, (320, 240), np.array([100.0, 100.0]), np.array([150.0, 100.0]),
                 np.array([125.0, 150.0]))
    with pytest.raises(ValueError, match="stretch"):
        register(mesh, (320, 240), np.array([150.0, 100.0]), np.array([100.0, 100.0]),
                 np.array([125.0, 104.0]))


@pytest.mark.parametrize("shift", [(0.0, -1.5), (1.0, 1.0), (-1.0, 0.5), (1.5, 1.5)])
def test_refined_eyes_put_the_lid_margins_on_the_renders_edges(mesh, shift) -> None:  # type: ignore[no-untyped-def]
    """synth's neutral render (the fixture clip's, 320x240, frontal), its eyes given off by a
    pixel or two in opposite directions: the refined registration projects the lid margins
    where synth's camera does, within a third of a pixel (the search's step is a quarter)."""
    grey = cv2.imread(str(NEUTRAL), cv2.IMREAD_GRAYSCALE)
    h, w = grey.shape
    camera = Camera(w, h)
    head = HeadGeometry.of_points(mesh.nodes)
    project = lambda P: camera.project(Pose().transform(P, camera, head))  # noqa: E731
    right_eye, left_eye, mouth = project(landmarks(mesh))
    margins = np.concatenate([np.concatenate(mesh.lid_margins[e]) for e in ("eye_l", "eye_r")])
    truth = project(mesh.nodes[margins])
    given_left, given_right = left_eye + shift, right_eye - np.array(shift)[::-1]

    def error(left: np.ndarray, right: np.ndarray) -> float:
        view = register(mesh, (w, h), left, right, mouth)
        return float(np.abs(view.project(mesh.nodes[margins]) - truth).max())

    assert error(given_left, given_right) > 1.0
    assert error(*refine_eyes(mesh, grey, given_left, given_right, mouth)) < 0.35


def test_a_frame_without_edges_leaves_the_eyes_where_they_were(mesh) -> None:  # type: ignore[no-untyped-def]
    left, right = np.array([183.0, 101.0]), np.array([136.0, 101.0])
    mouth = np.array([159.5, 157.0])
    moved = refine_eyes(mesh, np.full((240, 320), 128, np.uint8), left, right, mouth)
    np.testing.assert_array_equal(moved[0], left)
    np.testing.assert_array_equal(moved[1], right)
