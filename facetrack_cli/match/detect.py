"""Find a face and its eyes in a still frame, and place the five region boxes from them.

``facetrack label`` needs the ``roi.*`` boxes of ``labels.csv`` (brows, eye_l, eye_r, mouth,
face) without a user measuring them. Detectors that ship with their weights do the finding:

- the face: scikit-image's LBP frontal-face cascade
  (:func:`skimage.data.lbp_frontal_face_cascade_filename`);
- the eyes: OpenCV's Haar eye cascade (``cv2.data.haarcascades``), searched inside the face
  candidate's upper part; in a frame whose eyes the cascade misses (closed eyes, most often)
  or pairs wrongly, the eye band of a reference frame in which they were found is matched
  instead (:func:`match_eyes`, :func:`band_score`).

The boxes are then placed from the eye centres alone, by fixed proportions in the *eye frame*
(origin halfway between the eyes, unit the distance between them, x along the eye line), so
every labeled frame's boxes have the same shape relative to the eyes and the face box, from
which ``facetrack train`` maps each frame into the canonical one, moves with the eyes rather
than with the face cascade's box (whose size varies from frame to frame on the same face).
``eye_l`` is the subject's own left eye, on the image right.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

Box = tuple[float, float, float, float]
"""``(x, y, w, h)`` in pixels: top-left corner and size."""

#: Region boxes in the eye frame: centre (cx, cy) and size (w, h), in units of the distance
#: between the eye centres; y points down the face. Measured on facetrack's own labels
#: (``fixtures/clip/labels``, whose boxes synth projected from the face model): centres are
#: the medians over the rows, sizes the 90th percentiles, so that a box holds the region in
#: nine expressions of ten (brows rise, the mouth opens).
PROPORTIONS: dict[str, tuple[float, float, float, float]] = {
    "brows": (0.0, -0.327, 2.041, 0.438),
    "eye_l": (0.5, 0.0, 0.712, 0.520),
    "eye_r": (-0.5, 0.0, 0.720, 0.520),
    "mouth": (0.0, 1.149, 1.235, 0.755),
    "face": (0.0, 0.388, 2.525, 3.574),
}

#: Face candidates are searched with the longer image side brought to at most this many
#: pixels: the LBP cascade's time grows with the image's area.
DETECT_SIDE = 480
#: The eye cascade runs on the face's upper part resized so the face is this wide: the eyes
#: of a 320 × 240 take's face are near the cascade's 20-pixel minimum, and enlarged it finds
#: more of them; the frames where it still fails (closed eyes, most often) go to
#: :func:`match_eyes`.
EYE_SEARCH_WIDTH = 200.0
#: Least NCC of the reference eye band for :func:`match_eyes` to accept a position.
MIN_BAND_SCORE = 0.5


@dataclass(frozen=True)
class Eyes:
    """The two eye centres, in pixels.

    Attributes
    ----------
    left : np.ndarray
        (2,) x, y of the subject's left eye (``eye_l``, on the image right).
    right : np.ndarray
        (2,) x, y of the subject's right eye (``eye_r``, on the image left).
    """

    left: np.ndarray
    right: np.ndarray

    @property
    def distance(self) -> float:
        """Pixels between the eye centres."""
        return float(np.hypot(*(self.left - self.right)))

    @property
    def roll(self) -> float:
        """Angle of the eye line (radians, image y down: clockwise positive)."""
        dx, dy = self.left - self.right
        return float(np.arctan2(dy, dx))


#: A second face of a frame counts as a person (:meth:`FaceFinder.people`) from this share of
#: the largest face's width: smaller cascade hits with an eye pair are texture (hair, a
#: patterned background) far more often than a person.
PERSON_SIZE = 0.5


class FaceFinder:
    """The face and eye cascades, loaded once."""

    def __init__(self) -> None:
        import skimage.data
        import skimage.feature

        self.face = skimage.feature.Cascade(skimage.data.lbp_frontal_face_cascade_filename())
        self.eye = cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_eye.xml")  # type: ignore[attr-defined]
        if self.eye.empty():
            raise RuntimeError("OpenCV's haarcascade_eye.xml did not load")

    def faces(self, grey: np.ndarray) -> list[Box]:
        """Face candidates of a (H, W) uint8 grey frame, largest first.

        All candidates the cascade finds (one neighbour suffices): on renders and real
        photos alike the strict setting (4 neighbours) missed frontal faces in 4 of 30
        fixture frames; the eyes decide between candidates (:meth:`find`).
        """
        _check_grey(grey)
        scale = min(1.0, DETECT_SIDE / max(grey.shape))
        small = grey if scale == 1.0 else cv2.resize(
            grey, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        side = min(small.shape)
        found = self.face.detect_multi_scale(
            img=small, scale_factor=1.1, step_ratio=1, min_size=(max(24, side // 6),) * 2,
            max_size=(side, side), min_neighbor_number=1)
        boxes = [(d["c"] / scale, d["r"] / scale, d["width"] / scale, d["height"] / scale)
                 for d in found]
        return sorted(boxes, key=lambda b: -b[2])

    def eyes_in(self, grey: np.ndarray, face: Box) -> Eyes | None:
        """The eye pair the Haar cascade finds in ``face``'s upper part, or None.

        The search area is the face box widened by a tenth on each side and its top 70 %
        (on the fixture renders the cascade's face box is centred near the eye line, so its
        upper half alone would cut the eyes). A pair must lie level (|dy| ≤ 0.2 dx), be
        0.25–0.75 of the face width apart, and among pairs the one nearest the face's
        centre line, most level and nearest 0.45 face widths apart wins.
        """
        _check_grey(grey)
        x, y, w, h = face
        x0, x1 = max(0, int(x - 0.1 * w)), min(grey.shape[1], int(x + 1.1 * w))
        y0, y1 = max(0, int(y)), min(grey.shape[0], int(y + 0.7 * h))
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None
        s = EYE_SEARCH_WIDTH / w
        crop = cv2.resize(grey[y0:y1, x0:x1], None, fx=s, fy=s, interpolation=cv2.INTER_CUBIC)
        found = self.eye.detectMultiScale(
            crop, scaleFactor=1.05, minNeighbors=2,
            minSize=(int(0.1 * w * s),) * 2, maxSize=(int(0.45 * w * s),) * 2)
        centres = [np.array([x0 + (ex + ew / 2) / s, y0 + (ey + eh / 2) / s])
                   for ex, ey, ew, eh in found]
        best: tuple[float, Eyes] | None = None
        for a in centres:  # a: image left = the subject's right eye
            for b in centres:
                dx, dy = b - a
                if not (0.25 * w <= dx <= 0.75 * w and abs(dy) <= 0.2 * dx):
                    continue
                cost = abs((a[0] + b[0]) / 2 - (x + w / 2)) / w + abs(dy) / dx + abs(dx / w - 0.45)
                if best is None or cost < best[0]:
                    best = (cost, Eyes(left=b, right=a))
        return None if best is None else best[1]

    def people(self, grey: np.ndarray, faces: list[Box] | None = None
               ) -> list[tuple[Box, Eyes]]:
        """The distinct faces of a frame, each with its eye pair, left to right.

        A candidate counts where the eye cascade finds a pair in it, it is at least
        :data:`PERSON_SIZE` of the largest such face's width, and its centre lies outside
        every face already counted (the cascade reports one face at several sizes), taken
        largest first. ``faces``: the candidates, if :meth:`faces` already gave them.
        """
        kept: list[tuple[Box, Eyes]] = []
        for face in self.faces(grey) if faces is None else faces:
            x, y, w, h = face
            if kept and w < PERSON_SIZE * kept[0][0][2]:
                break  # largest first: the rest are smaller still
            cx, cy = x + w / 2, y + h / 2
            if any(kx <= cx <= kx + kw and ky <= cy <= ky + kh
                   for (kx, ky, kw, kh), _ in kept):
                continue
            eyes = self.eyes_in(grey, face)
            if eyes is not None:
                kept.append((face, eyes))
        return sorted(kept, key=lambda k: k[0][0] + k[0][2] / 2)

    def find(self, grey: np.ndarray) -> tuple[list[Box], tuple[Box, Eyes] | None]:
        """All face candidates, and the largest with an eye pair the cascade finds (or None)."""
        faces = self.faces(grey)
        for face in faces:
            eyes = self.eyes_in(grey, face)
            if eyes is not None:
                return faces, (face, eyes)
        return faces, None


def eye_band(eyes: Eyes) -> Box:
    """The band around both eyes and brows used to match eyes across frames (pixels)."""
    d = eyes.distance
    centre = (eyes.left + eyes.right) / 2
    return (float(centre[0] - 1.0 * d), float(centre[1] - 0.6 * d), 2.0 * d, 1.2 * d)


def match_eyes(
    grey: np.ndarray, faces: list[Box], reference: np.ndarray, reference_eyes: Eyes
) -> tuple[Eyes, float] | None:
    """Eyes found by matching the reference frame's eye band inside the face candidates.

    For frames where the cascade finds no eye pair — closed eyes have no iris for it to see —
    the band of brows and eyes of a frame where it did (:func:`eye_band`) is searched by NCC
    (``TM_CCOEFF_NORMED``) within each face candidate widened by a quarter, at the reference's
    scale and roll; the reference's eye centres are moved by the best shift.

    Parameters
    ----------
    grey : np.ndarray
        (H, W) uint8 frame.
    faces : list of Box
        Face candidates in ``grey``.
    reference : np.ndarray
        (H', W') uint8 frame where ``reference_eyes`` were found.
    reference_eyes : Eyes

    Returns
    -------
    (Eyes, float) or None
        The eyes and the NCC score, or None when no candidate scores ``MIN_BAND_SCORE``.
    """
    _check_grey(grey)
    bx, by, bw, bh = (int(round(v)) for v in eye_band(reference_eyes))
    if bx < 0 or by < 0 or bx + bw > reference.shape[1] or by + bh > reference.shape[0]:
        return None
    band = reference[by:by + bh, bx:bx + bw]
    if grey.shape[0] < bh or grey.shape[1] < bw:
        return None
    scores = cv2.matchTemplate(grey, band, cv2.TM_CCOEFF_NORMED)
    # band centres allowed: inside a face candidate widened by a quarter on each side
    cy, cx = np.mgrid[0:scores.shape[0], 0:scores.shape[1]] + np.array([bh, bw])[:, None, None] / 2
    inside = np.zeros(scores.shape, dtype=bool)
    for x, y, w, h in faces:
        inside |= (abs(cx - (x + w / 2)) <= 0.75 * w) & (abs(cy - (y + h / 2)) <= 0.75 * h)
    best: tuple[float, np.ndarray] | None = None
    if inside.any():
        scores = np.where(inside, scores, -np.inf)
        py, px = np.unravel_index(int(np.argmax(scores)), scores.shape)
        if scores[py, px] >= MIN_BAND_SCORE:
            best = (float(scores[py, px]), np.array([px - bx, py - by], dtype=np.float64))
    if best is None:
        return None
    score, shift = best
    return Eyes(reference_eyes.left + shift, reference_eyes.right + shift), score


def band_score(grey: np.ndarray, eyes: Eyes, reference: np.ndarray, reference_eyes: Eyes) -> float:
    """NCC of the reference frame's eye band with this frame's, mapped onto the reference by
    the similarity that takes ``eyes`` onto ``reference_eyes``: how well an eye pair agrees
    with the reference's look, whatever the scale and roll (1 for the same view).

    Both frames are (H, W) uint8 grey; the band is :func:`eye_band` of ``reference_eyes``.
    """
    _check_grey(grey)
    # z' = a z + b on complex pixel positions: the similarity through both eye pairs
    a = complex(*(reference_eyes.left - reference_eyes.right)) / complex(*(eyes.left - eyes.right))
    b = complex(*reference_eyes.right) - a * complex(*eyes.right)
    M = np.array([[a.real, -a.imag, b.real], [a.imag, a.real, b.imag]])
    warped = cv2.warpAffine(grey, M, (reference.shape[1], reference.shape[0]),
                            flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    bx, by, bw, bh = (int(round(v)) for v in eye_band(reference_eyes))
    bx, by = max(bx, 0), max(by, 0)
    ours, theirs = warped[by:by + bh, bx:bx + bw], reference[by:by + bh, bx:bx + bw]
    return float(cv2.matchTemplate(ours, theirs, cv2.TM_CCOEFF_NORMED)[0, 0])


#: Where :func:`find_mouth` looks for the lip line below the eye line, in eye distances
#: (a face's eye-to-mouth distance is about 1.0–1.3 of its eye distance).
MOUTH_SEARCH = (0.7, 1.6)


def find_mouth(grey: np.ndarray, eyes: Eyes) -> np.ndarray:
    """The centre of the closed mouth's lip line, pixels: the darkest row of a band below the
    eyes, on the perpendicular through their midpoint.

    The band is half an eye distance wide and spans :data:`MOUTH_SEARCH` below the eye line,
    sampled in the eye line's frame (so a rolled head is searched along its own axis). Between
    closed lips the shadow of the slit is the darkest line of the lower face on photos and
    renders alike; a moustache above it would mislead the search.

    Returns
    -------
    (2,) array
        x, y of the lip line's midpoint (inside the frame, or the band's nearest row to it).
    """
    _check_grey(grey)
    d = eyes.distance
    c, s = np.cos(eyes.roll), np.sin(eyes.roll)
    origin = (eyes.left + eyes.right) / 2
    u = np.linspace(-0.25 * d, 0.25 * d, 15)
    v = np.arange(MOUTH_SEARCH[0] * d, MOUTH_SEARCH[1] * d, 0.5)
    U, V = np.meshgrid(u, v)
    x = (origin[0] + c * U - s * V).astype(np.float32)
    y = (origin[1] + s * U + c * V).astype(np.float32)
    band = cv2.remap(grey.astype(np.float32), x, y, cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)
    profile = cv2.GaussianBlur(band.mean(axis=1).reshape(-1, 1), (1, 0), sigmaX=0,
                               sigmaY=max(0.02 * d / 0.5, 0.5)).ravel()
    row = float(v[int(np.argmin(profile))])
    return np.array([origin[0] - s * row, origin[1] + c * row])


def region_boxes(eyes: Eyes) -> dict[str, Box]:
    """The five region boxes placed from the eyes by :data:`PROPORTIONS` (pixels).

    The box centres are rotated with the eye line; the boxes stay upright (``labels.csv``
    boxes are axis-aligned), their sizes scaled by the eye distance.

    >>> boxes = region_boxes(Eyes(left=np.array([150.0, 100.0]), right=np.array([100.0, 100.0])))
    >>> [round(v, 1) for v in boxes["eye_l"]]
    [132.2, 87.0, 35.6, 26.0]
    """
    d = eyes.distance
    c, s = np.cos(eyes.roll), np.sin(eyes.roll)
    origin = (eyes.left + eyes.right) / 2
    boxes = {}
    for region, (u, v, w, h) in PROPORTIONS.items():
        cx = origin[0] + d * (c * u - s * v)
        cy = origin[1] + d * (s * u + c * v)
        boxes[region] = (float(cx - d * w / 2), float(cy - d * h / 2), float(d * w), float(d * h))
    return boxes


def _check_grey(grey: np.ndarray) -> None:
    if grey.ndim != 2 or grey.dtype != np.uint8:
        raise ValueError(f"expected an (H, W) uint8 grey image, got {grey.shape} {grey.dtype}")
