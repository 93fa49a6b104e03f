"""How much ``track`` resizes a video's frames: the face sets the scale, not the frame.

The tracker measures every template in the canonical face frame, so a frame of any width,
height and aspect ratio can be tracked; what the resize decides is the size of the *face*
in the pixels the tracker sees. The model's templates were cut from faces of one size (the
neutral face of its training frames); its searches over scale (a new face is looked for
between 0.6 and 1.6 times that size) assume a face near it; and a face much larger than it is
better shrunk by area averaging, once, than sampled by the tracker's warps.

The factor is chosen once per video, before tracking (:func:`frame_scale`):

1. Before any face is found, the guess: the training frames' height over the video's, as a
   camera's field of view is set by the height (a synth take's face fills the same share of
   the frame's height at any aspect ratio, :mod:`facetrack_cli.render.camera`).
2. The first frame, and then one frame a second up to :data:`PROBE_FRAMES`, is searched at
   the guess for the face, as the tracker searches (0.6–1.6 times its trained size) and,
   where that finds none, over a wider range of scales (:data:`PROBE_SCALES`). A face found
   is confirmed by the tracker's own measurement (the model's face, not just any face),
   where the wide search brings it to its trained size.
3. The factor is the first of the guess, 1 (the video's own pixels) and the nearest odd whole
   shrink (1/3, 1/5, ...: exact, and the fastest resize) that puts the face within
   :data:`KEEP` of its trained size; else the factor that brings it to that size. Frames are
   not enlarged beyond their own pixels, unless the guess enlarges them (a video shorter
   than the training frames, as before): a face smaller than the model's then stays
   smaller, and the tracker is told its size (``face_scale``).

No face confirmed in those frames: the guess. Refused, as what cannot work: a frame with a
side under :data:`MIN_SIDE` pixels, and a face that after the factor is smaller than the
model's smallest template.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from facetrack_cli.errors import FacetrackError
from facetrack_cli.io.video import VideoSource
from facetrack_cli.match import align
from facetrack_cli.match.bank import TemplateBank
from facetrack_cli.match.tracker import FaceLayout, FaceTracker, one_thread

#: Frames narrower or shorter than this are refused (synth's smallest frame too).
MIN_SIDE = 16
#: A face within this ratio of its trained size (either way) at a candidate factor takes it
#: (``benchmarks/bench_shapes.py`` measures accuracy against the face's size at one factor).
KEEP = 1.25
#: Frames searched for the face before tracking: the first, then one a second.
PROBE_FRAMES = 5
#: Scales of the trained face the first search tries, at the guess (the tracker's own search
#: everywhere tries 0.6–1.6 in steps of 10 %; this one, in the same steps, reaches a face
#: letter-boxed into a 9:16 frame, 0.42, and one that fills a cropped frame's height).
PROBE_SCALES = np.geomspace(0.15, 2.5, 30)


@dataclass(frozen=True)
class FrameScale:
    """How a video's frames are resized for tracking.

    Attributes
    ----------
    factor : float
        Frames are resized by it (``cv2.resize(fx=factor, fy=factor)``, area averaging):
        tracker pixels per video pixel.
    face_scale : float
        The face's expected size in the resized frames, relative to its trained size
        (:class:`~facetrack_cli.match.tracker.FaceTracker`'s ``face_scale``): 1 unless the
        frames would have had to be enlarged beyond their own pixels.
    """

    factor: float
    face_scale: float = 1.0


def frame_scale(video: VideoSource, local: TemplateBank, face: TemplateBank,
                layout: FaceLayout, method: str = "auto") -> FrameScale:
    """The factor to resize ``video`` by, from the face's size against the trained face's
    (see the module docstring); ``local``, ``face`` and ``layout`` are the model's reference
    view, ``method`` the correlation engine of its searches
    (:class:`~facetrack_cli.match.regions.RegionSearch`).

    Raises
    ------
    FacetrackError
        A frame side under :data:`MIN_SIDE`; a face that after the factor is smaller than
        the model's smallest template (both sizes named).
    """
    width, height = video.size
    if min(width, height) < MIN_SIDE:
        raise FacetrackError(f"{video.path}: frame size {width}x{height} is under "
                             f"{MIN_SIDE} px, too small to track")
    guess = layout.size[1] / height
    with one_thread():  # as the tracker matches (FaceTracker's searches, one_thread)
        for frame in _probe_frames(video):
            native = _native_face_scale(frame, guess, local, face, layout, method)
            if native is not None:
                chosen = choose_factor(native, guess)
                _check_face_size(video, chosen, native, local, layout)
                return chosen
    return FrameScale(guess)


def choose_factor(native: float, guess: float) -> FrameScale:
    """The factor for a face ``native`` times its trained size in the video's own pixels.

    The first of ``guess``, 1 and the odd whole shrink nearest to the face's size (1/3,
    1/5, ...) that puts the face within :data:`KEEP` of its trained size; else the factor
    that brings it to its trained size, at most ``max(1, guess)`` (then ``face_scale`` is
    the size it leaves the face at).

    >>> choose_factor(1.02, 1.0), choose_factor(1.0, 240 / 568)
    (FrameScale(factor=1.0, face_scale=1.0), FrameScale(factor=1.0, face_scale=1.0))
    >>> choose_factor(2.9, 240 / 400).factor, choose_factor(0.5, 0.25).factor
    (0.3333333333333333, 1.0)
    """
    odd = 2 * math.floor((native - 1) / 2) + 1  # the odd whole numbers around the face's size
    shrinks = sorted((k for k in (odd, odd + 2) if k >= 3), key=lambda k: abs(math.log(native / k)))
    for factor in (guess, 1.0, *(1.0 / k for k in shrinks)):
        if abs(math.log(native * factor)) <= math.log(KEEP):
            return FrameScale(factor)
    limit = max(1.0, guess)
    if 1.0 / native <= limit:
        return FrameScale(1.0 / native)
    return FrameScale(limit, native * limit)


def _probe_frames(video: VideoSource) -> Iterator[np.ndarray]:
    """Grey frames (H, W) float32 at the video's own size: the first, then one a second,
    :data:`PROBE_FRAMES` at most (fewer in a shorter video)."""
    step = max(1, round(video.fps))
    wanted = {i * step for i in range(PROBE_FRAMES)}
    index = 0
    with contextlib.closing(video.batches(1, grey=True)) as batches:
        for frames, _ in batches:
            for frame in frames:
                if index in wanted:
                    yield frame.astype(np.float32)
                index += 1
            if index > max(wanted):
                return


def _resized(frame: np.ndarray, factor: float) -> np.ndarray:
    if factor == 1.0:
        return frame
    return cv2.resize(frame, None, fx=factor, fy=factor, interpolation=cv2.INTER_AREA)


def _native_face_scale(frame: np.ndarray, guess: float, local: TemplateBank,
                       face: TemplateBank, layout: FaceLayout, method: str) -> float | None:
    """The trained face's size in ``frame`` (the video's own pixels) relative to its trained
    size; None where it is not found (and confirmed) there.

    First the tracker's own search at the guess (0.6–1.6 times the trained size), measured
    there; where that finds no face, a search over :data:`PROBE_SCALES`, measured in the
    frame resized so that the face found has its trained size."""
    tracker = FaceTracker(local, face, layout, method=method)
    at_guess = _resized(frame, guess)
    S, _ = tracker.acquire(at_guess)
    m = tracker.measure(at_guess[None], S[None])
    if m.success[0]:
        return float(align.decompose(m.S[0])[0]) / guess
    S, _ = tracker.acquire(at_guess, scales=PROBE_SCALES)
    factor = guess / float(align.decompose(S)[0])  # the face found has its trained size
    m = tracker.measure(_resized(frame, factor)[None], (S * (factor / guess))[None])
    if not m.success[0]:
        return None
    return float(align.decompose(m.S[0])[0]) / factor


def _check_face_size(video: VideoSource, chosen: FrameScale, native: float,
                     local: TemplateBank, layout: FaceLayout) -> None:
    """Refuse a face that after the factor is narrower or shorter than the model's smallest
    (local) template: no window of the tracker could hold the template in it."""
    fw, fh = layout.boxes["face"][2:]
    w, h = fw * native * chosen.factor, fh * native * chosen.factor
    th, tw = min((t.shape for t in local.templates), key=lambda s: s[0] * s[1])
    if w < tw or h < th:
        raise FacetrackError(
            f"{video.path}: the face is {w:.0f}x{h:.0f} px after the factor "
            f"{chosen.factor:g} (frames are not enlarged beyond their own pixels), smaller "
            f"than the model's smallest template, {tw}x{th} px")
