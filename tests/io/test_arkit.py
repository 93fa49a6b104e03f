"""The muscles → ARKit table: every name real, sides and gaze as the anatomy says, clipping,
unmapped curves 0, and the eyes' turn equal to the face model's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.io.arkit import (
    EYE_YAW_AT_GAZE_1,
    GAZE_OUT_LEFT,
    GAZE_OUT_RIGHT,
    MAPPED_CONTROLS,
    MAPPING,
    angles,
    blendshapes,
)
from facetrack_cli.io.livelink import ARKIT_BLENDSHAPES, HEAD_AND_EYES
from facetrack_cli.render.scene import GAZE_DEG


def curves_of(**controls: float) -> dict[str, float]:
    """The non-zero curves of one frame, by name."""
    row = blendshapes({k: np.array([v]) for k, v in controls.items()}, 1)[0]
    return {ARKIT_BLENDSHAPES[j]: float(row[j]) for j in np.flatnonzero(row)}


def test_the_table_names_real_curves_and_controls() -> None:
    assert set(MAPPING) <= set(ARKIT_BLENDSHAPES)
    sources = {name for terms in MAPPING.values() for name, _ in terms}
    assert sources <= set(MUSCLE_NAMES) | {GAZE_OUT_LEFT, GAZE_OUT_RIGHT}
    assert set(MUSCLE_NAMES) == MAPPED_CONTROLS  # every control facetrack estimates is used


def test_neutral_is_all_zero() -> None:
    assert curves_of(**dict.fromkeys(MUSCLE_NAMES, 0.0)) == {}


@pytest.mark.parametrize(
    ("control", "expected"),
    [
        ("orbicularis_oculi_l", {"eyeBlinkLeft": 0.6}),
        ("orbicularis_oculi_r", {"eyeBlinkRight": 0.6}),
        ("zygomatic_major_l", {"mouthSmileLeft": 0.6}),
        ("depressor_anguli_r", {"mouthFrownRight": 0.6}),
        ("levator_labii_l", {"mouthUpperUpLeft": 0.6}),
        ("corrugator_r", {"browDownRight": 0.6}),
        ("frontalis_outer_l", {"browOuterUpLeft": 0.6}),
        ("frontalis_inner_l", {"browInnerUp": 0.3}),
        ("jaw_open", {"jawOpen": 0.6}),
        ("orbicularis_oris", {"mouthPucker": 0.6, "mouthFunnel": 0.3}),
    ],
)
def test_each_control_drives_its_curves_on_its_own_side(
    control: str, expected: dict[str, float]
) -> None:
    assert curves_of(**{control: 0.6}) == pytest.approx(expected)


def test_looking_to_the_subjects_left_turns_the_left_eye_out_and_the_right_eye_in() -> None:
    assert curves_of(gaze_x=0.8) == pytest.approx({"eyeLookOutLeft": 0.8, "eyeLookInRight": 0.8})
    assert curves_of(gaze_x=-0.3) == pytest.approx({"eyeLookInLeft": 0.3, "eyeLookOutRight": 0.3})


def test_curves_are_clipped_to_zero_one() -> None:
    assert curves_of(jaw_open=1.7, zygomatic_major_l=-0.2) == {"jawOpen": 1.0}


def test_absent_controls_are_zero() -> None:
    c = blendshapes({"jaw_open": np.array([0.2, 0.4])}, 2)
    assert c.shape == (2, 52)
    assert np.count_nonzero(c) == 2


def test_shape_mismatch_is_refused() -> None:
    with pytest.raises(ValueError, match="jaw_open"):
        blendshapes({"jaw_open": np.zeros(3)}, 2)


def test_eye_turn_is_the_face_models() -> None:
    assert EYE_YAW_AT_GAZE_1 == GAZE_DEG


def test_angles_in_radians_with_facetracks_signs() -> None:
    pose = {
        "yaw": np.array([10.0, 0.0]),
        "pitch": np.array([-5.0, 0.0]),
        "roll": np.array([30.0, 0.0]),
    }
    got = angles(pose, np.array([0.5, -1.0]), 2)
    head = dict(zip(HEAD_AND_EYES, got[0], strict=True))
    assert head["HeadYaw"] == pytest.approx(math.radians(10.0))
    assert head["HeadPitch"] == pytest.approx(math.radians(-5.0))
    assert head["HeadRoll"] == pytest.approx(math.radians(30.0))
    assert head["LeftEyeYaw"] == head["RightEyeYaw"] == pytest.approx(math.radians(12.5))
    assert head["LeftEyePitch"] == head["RightEyeRoll"] == 0.0
    assert got[1, HEAD_AND_EYES.index("LeftEyeYaw")] == pytest.approx(math.radians(-25.0))


def test_missing_pose_axes_and_gaze_are_zero() -> None:
    got = angles({"roll": np.array([90.0])}, None, 1)
    assert got[0].tolist() == pytest.approx([0, 0, math.pi / 2, 0, 0, 0, 0, 0, 0])
