"""Image motion per control: finite differences of the projection and of synth's own camera."""

from __future__ import annotations

import numpy as np
import pytest

from facetrack_cli.fem.model import build_face_model
from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.flow.motion import mesh_motion
from facetrack_cli.flow.registration import landmarks, register
from facetrack_cli.render.camera import Camera, HeadGeometry, Pose


@pytest.fixture(scope="module")
def setting():  # type: ignore[no-untyped-def]
    model = build_face_model()
    camera = Camera(320, 240)
    head = HeadGeometry.of_points(model.mesh.nodes)
    pose = Pose(scale=1.1, tx=0.03)
    right_eye, left_eye, mouth = camera.project(pose.transform(landmarks(model.mesh), camera,
                                                               head))
    view = register(model.mesh, (320, 240), left_eye, right_eye, mouth)
    return model, camera, head, pose, view, mesh_motion(model, view)


def test_muscle_columns_are_the_projected_basis_derivative(setting) -> None:  # type: ignore[no-untyped-def]
    model, _, _, _, view, motion = setting
    n = model.mesh.n_nodes
    U = np.zeros((6 * n, model.basis.shape[1]))
    U[model.free_dofs] = model.basis
    skin = U.reshape(n, 6, -1)[:, :3, :]
    h = 1e-4  # activation units; the projection is smooth at this scale
    for column, name in enumerate(m for m in MUSCLE_NAMES if m != "gaze_x"):
        i = MUSCLE_NAMES.index(name)
        moved = view.project(model.mesh.nodes + h * skin[:, :, column])
        numeric = (moved - view.project(model.mesh.nodes)) / h
        np.testing.assert_allclose(motion.basis[:n, :, i], numeric, atol=2e-3 + 1e-3 *
                                   np.abs(numeric).max(), err_msg=name)


def test_turn_columns_are_synths_head_turn(setting) -> None:  # type: ignore[no-untyped-def]
    """A small yaw and pitch by the renderer's pose moves every skin node as ``turn`` says."""
    model, camera, head, pose, _, motion = setting
    n = model.mesh.n_nodes
    nodes = model.mesh.nodes
    d = 0.01  # degrees
    for axis, field in enumerate(("yaw", "pitch")):
        plus = Pose(**{**pose.__dict__, field: d})
        minus = Pose(**{**pose.__dict__, field: -d})
        numeric = (camera.project(plus.transform(nodes, camera, head))
                   - camera.project(minus.transform(nodes, camera, head))) / (2 * d)
        np.testing.assert_allclose(motion.turn[:n, :, axis], numeric, atol=2e-3, err_msg=field)


def test_gaze_moves_only_the_eyeballs(setting) -> None:  # type: ignore[no-untyped-def]
    model, _, _, _, _, motion = setting
    gaze = MUSCLE_NAMES.index("gaze_x")
    n = model.mesh.n_nodes
    assert np.all(motion.basis[:n, :, gaze] == 0.0)
    # looking toward +x (the subject's left, image right) moves the pupils right in the image
    assert np.median(motion.basis[n:, 0, gaze]) > 0.5
