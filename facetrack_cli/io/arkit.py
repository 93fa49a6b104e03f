"""facetrack's muscle estimates as ARKit blendshapes: the one mapping table.

Each ARKit curve is a weighted sum of facetrack controls, clipped to 0–1; curves facetrack
does not estimate (cheeks, tongue, jaw sideways, ...) are 0. Sides need no swapping: ARKit's
``Left`` is the subject's own left, as facetrack's ``_l`` is.

The pairs follow the Facial Action Coding System units the muscles produce (the comments of
:data:`facetrack_cli.fem.muscles.PEAK`) and ARKit's descriptions of its shapes:

==================  =======================================  ===============================
ARKit curve         facetrack control(s)                     why
==================  =======================================  ===============================
eyeBlinkLeft/Right  orbicularis_oculi_l/r                    the lid closing of a blink
eyeLookOutLeft,     gaze_x, positive part                    +1 looks to the subject's left:
eyeLookInRight                                               the left eye turns out (away
                                                             from the nose), the right in
eyeLookInLeft,      gaze_x, negative part (−gaze_x)          looking to the subject's right
eyeLookOutRight
jawOpen             jaw_open                                 AU26/27 jaw drop
mouthPucker         orbicularis_oris                         AU18 lip pucker
mouthFunnel         ½ orbicularis_oris                       AU22 funneler: the sphincter
                                                             rounds the lips, partly
mouthSmileLeft/Rt   zygomatic_major_l/r                      AU12 lip-corner puller
mouthFrownLeft/Rt   depressor_anguli_l/r                     AU15 lip-corner depressor
mouthUpperUpL/R     levator_labii_l/r                        AU10 upper-lip raiser (facetrack
                                                             has no AU9 nose wrinkler, so
                                                             noseSneer stays 0)
browDownLeft/Right  corrugator_l/r                           AU4 brow lowerer
browInnerUp         ½ frontalis_inner_l + ½ frontalis_inner_r  AU1, one curve for both brows
browOuterUpL/R      frontalis_outer_l/r                      AU2 outer brow raiser
==================  =======================================  ===============================

Angles (:func:`angles`), in radians with facetrack's signs: HeadYaw, HeadPitch, HeadRoll from
``pose.yaw``, ``pose.pitch``, ``pose.roll`` (degrees; yaw > 0 turns the nose toward the
subject's left, pitch > 0 raises it, roll > 0 turns the face counter-clockwise in the image;
a missing column is 0); LeftEyeYaw = RightEyeYaw = gaze_x × 25°, the eyes' turn at
gaze 1 (> 0 toward the subject's left); eye pitch and roll 0. Live Link Face's own sign
conventions are not stated in any source found (importers map the three angles to their own
rig axes), so a rig that turns the wrong way needs that axis flipped in its importer.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from facetrack_cli.io.livelink import ARKIT_BLENDSHAPES, HEAD_AND_EYES

EYE_YAW_AT_GAZE_1 = 25.0
"""The eyes' turn at gaze_x = 1 in degrees: the face model's ``render.scene.GAZE_DEG``
(repeated so that exporting does not load the renderer; a test checks they agree)."""

GAZE_OUT_LEFT = "gaze_x+"
"""The positive part of gaze_x, max(gaze_x, 0): looking to the subject's left."""
GAZE_OUT_RIGHT = "gaze_x-"
"""The negative part, max(−gaze_x, 0): looking to the subject's right."""

MAPPING: dict[str, tuple[tuple[str, float], ...]] = {
    "eyeBlinkLeft": (("orbicularis_oculi_l", 1.0),),
    "eyeBlinkRight": (("orbicularis_oculi_r", 1.0),),
    "eyeLookOutLeft": ((GAZE_OUT_LEFT, 1.0),),
    "eyeLookInRight": ((GAZE_OUT_LEFT, 1.0),),
    "eyeLookInLeft": ((GAZE_OUT_RIGHT, 1.0),),
    "eyeLookOutRight": ((GAZE_OUT_RIGHT, 1.0),),
    "jawOpen": (("jaw_open", 1.0),),
    "mouthPucker": (("orbicularis_oris", 1.0),),
    "mouthFunnel": (("orbicularis_oris", 0.5),),
    "mouthSmileLeft": (("zygomatic_major_l", 1.0),),
    "mouthSmileRight": (("zygomatic_major_r", 1.0),),
    "mouthFrownLeft": (("depressor_anguli_l", 1.0),),
    "mouthFrownRight": (("depressor_anguli_r", 1.0),),
    "mouthUpperUpLeft": (("levator_labii_l", 1.0),),
    "mouthUpperUpRight": (("levator_labii_r", 1.0),),
    "browDownLeft": (("corrugator_l", 1.0),),
    "browDownRight": (("corrugator_r", 1.0),),
    "browInnerUp": (("frontalis_inner_l", 0.5), ("frontalis_inner_r", 0.5)),
    "browOuterUpLeft": (("frontalis_outer_l", 1.0),),
    "browOuterUpRight": (("frontalis_outer_r", 1.0),),
}
"""ARKit curve → ((facetrack control, weight), ...); unlisted curves are 0."""

MAPPED_CONTROLS: frozenset[str] = frozenset(
    {"gaze_x"}
    | ({c for terms in MAPPING.values() for c, _ in terms} - {GAZE_OUT_LEFT, GAZE_OUT_RIGHT})
)
"""The facetrack controls the table reads."""


def _source(controls: Mapping[str, np.ndarray], name: str, n: int) -> np.ndarray:
    if name in (GAZE_OUT_LEFT, GAZE_OUT_RIGHT):
        gaze = controls.get("gaze_x")
        if gaze is None:
            return np.zeros(n)
        return np.maximum(gaze if name == GAZE_OUT_LEFT else -gaze, 0.0)
    value = controls.get(name)
    return np.zeros(n) if value is None else value


def blendshapes(controls: Mapping[str, np.ndarray], n: int) -> np.ndarray:
    """The 52 ARKit curves of ``n`` frames of facetrack controls, by :data:`MAPPING`.

    Parameters
    ----------
    controls : mapping of str to (n,) arrays
        Estimates by control name (``jaw_open``, ``gaze_x``, ...); absent controls are 0.
    n : int
        Number of frames.

    Returns
    -------
    (n, 52) float64 array
        Weights in :data:`~facetrack_cli.io.livelink.ARKIT_BLENDSHAPES` order, clipped to 0–1.

    >>> c = blendshapes({"jaw_open": np.array([0.5]), "gaze_x": np.array([-0.4])}, 1)
    >>> [ARKIT_BLENDSHAPES[j] for j in np.flatnonzero(c[0])], c[0][c[0] > 0].tolist()
    (['eyeLookInLeft', 'eyeLookOutRight', 'jawOpen'], [0.4, 0.4, 0.5])
    """
    arrays = {k: np.asarray(v, dtype=np.float64) for k, v in controls.items()}
    for name, value in arrays.items():
        if value.shape != (n,):
            raise ValueError(f"control {name!r}: expected shape ({n},), got {value.shape}")
    out = np.zeros((n, len(ARKIT_BLENDSHAPES)))
    for curve, terms in MAPPING.items():
        j = ARKIT_BLENDSHAPES.index(curve)
        for name, weight in terms:
            out[:, j] += weight * _source(arrays, name, n)
    return np.clip(out, 0.0, 1.0)


def angles(pose: Mapping[str, np.ndarray], gaze: np.ndarray | None, n: int) -> np.ndarray:
    """Head and eye angles (n, 9) in radians, :data:`HEAD_AND_EYES` order.

    Parameters
    ----------
    pose : mapping of str to (n,) arrays
        ``yaw``, ``pitch``, ``roll`` in degrees (facetrack's ``pose.*``); absent ones are 0.
    gaze : (n,) array or None
        gaze_x (−1..1), or None when not estimated.
    n : int
        Number of frames.

    >>> a = angles({"roll": np.array([90.0])}, np.array([1.0]), 1)
    >>> np.round(a[0], 4).tolist()
    [0.0, 0.0, 1.5708, 0.4363, 0.0, 0.0, 0.4363, 0.0, 0.0]
    """
    out = np.zeros((n, len(HEAD_AND_EYES)))
    for j, axis in enumerate(("yaw", "pitch", "roll")):
        if axis in pose:
            out[:, j] = np.radians(np.asarray(pose[axis], dtype=np.float64))
    if gaze is not None:
        eye_yaw = math.radians(EYE_YAW_AT_GAZE_1) * np.asarray(gaze, dtype=np.float64)
        out[:, HEAD_AND_EYES.index("LeftEyeYaw")] = eye_yaw
        out[:, HEAD_AND_EYES.index("RightEyeYaw")] = eye_yaw
    return out
