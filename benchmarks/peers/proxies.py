"""MediaPipe FaceMesh landmarks → facetrack-comparable curves, agreement and shot statistics.

Pure numpy (runs in facetrack's venv on the worker's ``.npz``). FaceMesh's 468 landmark
indices used (its canonical mesh; "left" is the subject's left, the image's right on an
unmirrored frame, as facetrack's ``_l`` muscles):

- inner lips: 13 (upper), 14 (lower); mouth corners 61 (subject's right), 291 (left);
- right eye: corners 33 (outer), 133 (inner), lids 159 (upper), 145 (lower);
- left eye: corners 263 (outer), 362 (inner), lids 386 (upper), 374 (lower);
- inner brows: 107 (subject's right), 336 (left).

Every proxy is a ratio of in-image distances, so it does not change with the face's scale,
place or roll: the lips' gap and the mouth's width over the outer eye corners' distance, and
each eye's lid gap over its own corners' distance (an eye aspect ratio), and each inner
brow's height above its eye's inner corner over the outer eye corners' distance.

Such ratios still change with the head's turn out of the image plane (the brows lie in front
of the eyes, so a pitch moves them against the eye corners). :func:`head_pose` measures
FaceMesh's own turn from its 3-D landmarks, and :func:`pose_free` removes what that turn
explains from a curve, so that agreement can be read on the part of a proxy the head's turn
does not make.
"""

from __future__ import annotations

import numpy as np

UPPER_LIP, LOWER_LIP, MOUTH_R, MOUTH_L = 13, 14, 61, 291
EYE_R = (33, 133, 159, 145)  # outer, inner, upper lid, lower lid
EYE_L = (263, 362, 386, 374)
BROW_R, BROW_L = 107, 336
#: Landmarks that an expression hardly moves: the upper face oval (forehead, temples), the
#: nose's ridge and the eye corners; the jaw line, lips, lids and brows are left out.
RIGID = (10, 338, 297, 332, 284, 251, 389, 356, 454, 234, 127, 162, 21, 54, 103, 67, 109,
         6, 168, 197, 195, 5, 4, 1, 33, 133, 263, 362)

#: (proxy, facetrack muscle, expected sign of the correlation): an eye closes as
#: orbicularis_oculi contracts, so its opening falls.
PAIRS: tuple[tuple[str, str, int], ...] = (
    ("mouth_opening", "jaw_open", 1),
    ("eye_opening_l", "orbicularis_oculi_l", -1),
    ("eye_opening_r", "orbicularis_oculi_r", -1),
    ("mouth_width", "zygomatic_major_l", 1),
    ("mouth_width", "zygomatic_major_r", 1),
)

#: (proxy, muscle, sign) of the inner brows: the inner frontalis raises them. Apart from
#: ``PAIRS`` because FaceMesh places brows from the face's shape more than from the brows.
BROW_PAIRS: tuple[tuple[str, str, int], ...] = (
    ("brow_height_l", "frontalis_inner_l", 1),
    ("brow_height_r", "frontalis_inner_r", 1),
)


def _distance(points: np.ndarray, i: int, j: int) -> np.ndarray:
    return np.linalg.norm(points[:, i, :2] - points[:, j, :2], axis=1)


def landmark_proxies(landmarks: np.ndarray) -> dict[str, np.ndarray]:
    """Proxy curves of (frames, 468, 2 or 3) landmarks in pixels; NaN rows stay NaN.

    Returns
    -------
    dict of (frames,) float64 arrays: ``mouth_opening`` and ``mouth_width`` (over the outer
    eye corners' distance), ``eye_opening_l`` and ``eye_opening_r`` (lid gap over the eye's
    corners' distance), ``brow_height_l`` and ``brow_height_r`` (inner brow to the eye's
    inner corner, over the outer eye corners' distance).
    """
    points = np.asarray(landmarks, np.float64)
    ocular = _distance(points, EYE_R[0], EYE_L[0])
    out = {
        "mouth_opening": _distance(points, UPPER_LIP, LOWER_LIP) / ocular,
        "mouth_width": _distance(points, MOUTH_R, MOUTH_L) / ocular,
    }
    for side, (outer, inner, upper, lower) in (("r", EYE_R), ("l", EYE_L)):
        out[f"eye_opening_{side}"] = (_distance(points, upper, lower)
                                      / _distance(points, outer, inner))
    for side, brow, inner in (("r", BROW_R, EYE_R[1]), ("l", BROW_L, EYE_L[1])):
        out[f"brow_height_{side}"] = _distance(points, brow, inner) / ocular
    return out


def pearson(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson r over the frames where both are finite; NaN with < 3 such frames or no spread."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    keep = np.isfinite(a) & np.isfinite(b)
    if keep.sum() < 3:
        return float("nan")
    a, b = a[keep] - a[keep].mean(), b[keep] - b[keep].mean()
    denominator = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / denominator) if denominator > 0 else float("nan")


def head_pose(landmarks: np.ndarray, reference: int) -> np.ndarray:
    """(frames, 3) head turn of each frame against frame ``reference``: yaw, pitch and roll,
    degrees (intrinsic y, x, z Euler angles of the rotation), from (frames, 468, 3) landmarks.

    The rotation is the orthogonal Procrustes fit (Kabsch) of the :data:`RIGID` landmarks,
    centred, of the reference frame to each frame's; a frame with a missing landmark is NaN.
    """
    from scipy.spatial.transform import Rotation

    points = np.asarray(landmarks, np.float64)[:, RIGID, :3]
    points = points - points.mean(axis=1, keepdims=True)
    ref = points[reference]
    out = np.full((len(points), 3), np.nan)
    for t in np.flatnonzero(np.isfinite(points).all(axis=(1, 2))):
        U, _, Vt = np.linalg.svd(points[t].T @ ref)
        d = np.sign(np.linalg.det(U @ Vt))
        R = U @ np.diag([1.0, 1.0, d]) @ Vt  # points[t] ≈ ref @ R.T
        out[t] = Rotation.from_matrix(R).as_euler("YXZ", degrees=True)
    return out


def pose_free(curve: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """``curve`` (frames,) less its least-squares fit by the head turn ``pose`` (frames, 3):
    a constant, each angle, the squares of yaw and pitch and their product (a ratio of image
    distances changes with the turn's sign and with its cosine). NaN where either is."""
    curve = np.asarray(curve, np.float64)
    yaw, pitch, roll = np.asarray(pose, np.float64).T
    design = np.column_stack([np.ones(len(curve)), yaw, pitch, roll, yaw * yaw, pitch * pitch,
                              yaw * pitch])
    keep = np.isfinite(curve) & np.isfinite(design).all(axis=1)
    out = np.full(len(curve), np.nan)
    if keep.sum() > design.shape[1]:
        coef, *_ = np.linalg.lstsq(design[keep], curve[keep], rcond=None)
        out[keep] = curve[keep] - design[keep] @ coef
    return out


def shots(labels: np.ndarray) -> list[tuple[int, int, object]]:
    """Runs of equal consecutive labels: (first frame, end frame exclusive, label) each."""
    labels = np.asarray(labels)
    if len(labels) == 0:
        return []
    starts = np.flatnonzero(np.r_[True, labels[1:] != labels[:-1]])
    ends = np.r_[starts[1:], len(labels)]
    return [(int(s), int(e), labels[s].item()) for s, e in zip(starts, ends, strict=True)]


def calibrated_threshold(confidence: np.ndarray, own: np.ndarray) -> float:
    """The confidence threshold that best tells the labeled person's frames (``own``) from
    another's: of the confidences seen, the lowest with the highest balanced accuracy (mean
    of the two rates), moved halfway down to the next lower confidence seen, so that it keeps
    a margin on both sides (a take's own confidences often sit exactly at 1)."""
    values = np.unique(confidence)
    scores = [((confidence >= t)[own].mean() + (confidence < t)[~own].mean()) / 2
              for t in values]
    k = int(np.argmax(scores))
    return float(values[k] if k == 0 else (values[k - 1] + values[k]) / 2)
