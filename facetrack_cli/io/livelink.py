"""ARKit blendshape curves as CSV: Epic's Live Link Face recording, and plain named curves.

Two layouts, one row per frame:

* **Live Link Face** — the CSV the Live Link Face iOS app records and that Unreal's
  LiveLinkFaceImporter, Blender (Faceit) and Maya importers read: ``Timecode``,
  ``BlendShapeCount`` (61), the 52 ARKit curves in PascalCase, then the nine head and eye
  angles :data:`HEAD_AND_EYES` in radians.
* **blendshapes** — ``frame``, ``timestamp`` (s), then the 52 curves under ARKit's own
  camelCase names (``ARFaceAnchor.BlendShapeLocation`` raw values) in ARKit's order.

Sources checked (2026-12-16):

* ARKit's order and names: Apple's ``ARFaceAnchor.BlendShapeLocation`` page (left eye, right
  eye, mouth and jaw, eyebrows, cheeks, nose, tongue), the same order as Unreal's
  ``EARFaceBlendShape`` enum (``ARTrackable.h``: ``JawLeft`` = 15, ``JawRight`` = 16, then
  ``HeadYaw`` … ``RightEyeRoll`` = 52 … 60, hence BlendShapeCount 61).
* The app's column order differs from ARKit's in two places: ``JawRight, JawLeft`` and
  ``MouthRight, MouthLeft``. Seen in a header copied from a real capture (a test of
  ``livelink_csv.py`` in a public repository) and in importers that read the columns by
  position (a Blender add-on's ``LIVE_LINK_FACE_HEADER``; Faceit's ``EpicMocapImporter``
  slices ``row[2:54]`` for the curves, ``row[54:57]`` for the head, ``row[57:63]`` for the
  eyes). Writing the app's order keeps those importers right; importers that match by name
  (Unreal's, Maya's) accept either.
* ``BlendShapeCount``: the name Unreal's ``LiveLinkFaceImporterFactory.cpp`` checks
  (``BLENDSHAPECOUNT_COLUMN_NAME``; FString compares case-insensitively, and some captures
  spell it ``BlendshapeCount``).
* Timecode ``HH:MM:SS:FF.mmm``: Unreal's importer parses the last field as *fractional
  frames* (``Atof("02.944")`` = 2.944 frames) and converts with ``seconds + frames / rate``,
  the rate inferred as 30 or 60 frames/s (60 once a frame number exceeds 30); Faceit does the
  same at 60. So ``.mmm`` is thousandths of a frame, not milliseconds. Takes at other rates
  carry the right timecode but Unreal will time them as 30 or 60 frames/s.
* Head and eye angles in radians: Faceit's ``EpicMocapImporter`` sets rotation units to
  ``'RAD'`` for these recordings. (Unreal's in-engine ARKit face support, a different path,
  puts degrees / 180 in its curves; no source showed the app doing so.)
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from facetrack_cli.io.atomic import atomic_path
from facetrack_cli.progress import progress

ARKIT_BLENDSHAPES: tuple[str, ...] = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft",
    "eyeSquintLeft", "eyeWideLeft",
    "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight",
    "eyeSquintRight", "eyeWideRight",
    "jawForward", "jawLeft", "jawRight", "jawOpen",
    "mouthClose", "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight",
    "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft", "mouthFrownRight",
    "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight",
    "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper",
    "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight",
    "mouthUpperUpLeft", "mouthUpperUpRight",
    "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    "cheekPuff", "cheekSquintLeft", "cheekSquintRight",
    "noseSneerLeft", "noseSneerRight",
    "tongueOut",
)  # fmt: skip
"""The 52 ARKit blendshapes, ARKit's names and order (Apple's BlendShapeLocation page)."""

HEAD_AND_EYES: tuple[str, ...] = (
    "HeadYaw", "HeadPitch", "HeadRoll",
    "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll",
    "RightEyeYaw", "RightEyePitch", "RightEyeRoll",
)  # fmt: skip
"""The angle columns after the curves in a Live Link Face CSV (radians)."""

BLENDSHAPE_COUNT = len(ARKIT_BLENDSHAPES) + len(HEAD_AND_EYES)  # 61, as the app writes

# The two pairs the app writes right-before-left (see the module docstring).
_APP_SWAPS = (("jawLeft", "jawRight"), ("mouthLeft", "mouthRight"))


def _app_order() -> tuple[str, ...]:
    names = list(ARKIT_BLENDSHAPES)
    for left, right in _APP_SWAPS:
        i, j = names.index(left), names.index(right)
        names[i], names[j] = names[j], names[i]
    return tuple(n[0].upper() + n[1:] for n in names)


LIVE_LINK_BLENDSHAPES: tuple[str, ...] = _app_order()
"""The 52 curves as the Live Link Face app names and orders its columns."""

LIVE_LINK_HEADER: tuple[str, ...] = (
    "Timecode", "BlendShapeCount", *LIVE_LINK_BLENDSHAPES, *HEAD_AND_EYES,
)  # fmt: skip

# Column j of the app's layout is column _APP_COLUMNS[j] of an ARKit-ordered array.
_APP_COLUMNS = np.array(
    [ARKIT_BLENDSHAPES.index(n[0].lower() + n[1:]) for n in LIVE_LINK_BLENDSHAPES]
)

_TOLERANCE = 0.0005  # of a frame: half the timecode's resolution


def timecode(seconds: np.ndarray, fps: float) -> list[str]:
    """Live Link Face timecodes ``HH:MM:SS:FF.mmm`` of times in seconds from the video's start.

    ``FF`` is the frame within the second at ``fps`` and ``.mmm`` the fraction of a frame in
    thousandths, so ``HH*3600 + MM*60 + SS + (FF + mmm/1000) / fps`` gives the time back to
    half a thousandth of a frame.

    Parameters
    ----------
    seconds : (n,) array
        Non-negative times in seconds.
    fps : float
        The take's frame rate (> 0).

    >>> timecode(np.array([0.0, 1 / 30, 1.0, 3661.5 + 0.4 / 30]), 30.0)
    ['00:00:00:00.000', '00:00:00:01.000', '00:00:01:00.000', '01:01:01:15.400']
    """
    t = np.asarray(seconds, dtype=np.float64)
    if t.ndim != 1 or not np.isfinite(t).all() or (t < 0).any():
        raise ValueError("timecode needs a 1-D array of finite, non-negative seconds")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"frame rate must be positive, got {fps}")
    # A time a hair below a whole second belongs to the next one (float timestamps k/fps).
    whole = np.floor(t + _TOLERANCE / fps)
    # the frames into the second, in thousandths of a frame
    frames = np.rint(np.maximum(t - whole, 0.0) * fps * 1000).astype(np.int64)
    return [
        f"{s // 3600:02d}:{s // 60 % 60:02d}:{s % 60:02d}:{f // 1000:02d}.{f % 1000:03d}"
        for s, f in zip(whole.astype(np.int64).tolist(), frames.tolist(), strict=True)
    ]


def _check(curves: np.ndarray, n: int, name: str = "curves", k: int = 52) -> np.ndarray:
    curves = np.asarray(curves, dtype=np.float64)
    if curves.shape != (n, k):
        raise ValueError(f"{name}: expected shape ({n}, {k}), got {curves.shape}")
    return curves


#: Rows formatted at once: their Python floats and text, a few MB, are all the writer holds.
_ROWS_PER_WRITE = 1024


def _write_rows(
    path: Path, header: Iterable[str], rows: Iterator[tuple[list[str], np.ndarray]], n: int,
    quiet: bool,
) -> None:
    """Header, then per row its lead and its values as ``%.8f``, atomically; ``rows``
    yields the leads and values of consecutive blocks of rows, ``n`` in all.

    One ``%`` per row over Python floats, rather than a csv.writer over per-value
    f-strings, which is slower on hour-long takes. No field needs quoting: names and
    timecodes hold no commas.
    """
    with (
        atomic_path(path) as tmp,
        open(tmp, "w", encoding="utf-8", newline="") as f,
        progress(total=n, desc="export", quiet=quiet) as bar,
    ):
        f.write(",".join(header) + "\n")
        written = 0
        for lead, values in rows:
            row = "%s," + ",".join(["%.8f"] * values.shape[1]) + "\n"
            for start in range(0, len(lead), _ROWS_PER_WRITE):
                block = values[start : start + _ROWS_PER_WRITE].tolist()
                f.write("".join(row % (lead[start + i], *v) for i, v in enumerate(block)))
                bar.update(len(block))
            written += len(lead)
        if written != n:
            raise ValueError(f"{n} rows expected, {written} given")


def _blocks(
    n: int, blocks: Iterable[tuple[np.ndarray, ...]]
) -> Iterator[tuple[int, int, tuple[np.ndarray, ...]]]:
    """Each block with the rows it covers, (start, stop, arrays)."""
    start = 0
    for arrays in blocks:
        stop = start + len(arrays[0])
        if stop > n:
            raise ValueError(f"more than the {n} rows of the timestamps")
        yield start, stop, arrays
        start = stop


def write_live_link(
    path: str | os.PathLike[str],
    seconds: np.ndarray,
    fps: float,
    blocks: Iterable[tuple[np.ndarray, np.ndarray]],
    quiet: bool = True,
) -> None:
    """Write a Live Link Face CSV atomically.

    Parameters
    ----------
    path : path-like
        The .csv to write.
    seconds : (n,) array
        Frame times since the take's start (s), for the timecode.
    fps : float
        The take's frame rate.
    blocks : iterable of (curves, angles)
        Consecutive blocks of the n rows (one block: the whole take), each ``curves``
        (B, 52), blendshape weights in :data:`ARKIT_BLENDSHAPES` order (0–1), written in
        the app's order, and ``angles`` (B, 9), :data:`HEAD_AND_EYES` in radians. Blocks
        let a long take be written without its whole table of curves held.
    quiet : bool
        No progress bar.
    """
    seconds = np.asarray(seconds, dtype=np.float64)
    n = seconds.shape[0]
    timecode(seconds[:0], fps)  # refuses a bad frame rate before anything is written

    def rows() -> Iterator[tuple[list[str], np.ndarray]]:
        for start, stop, (curves, angles) in _blocks(n, blocks):
            B = stop - start
            values = np.hstack([_check(curves, B)[:, _APP_COLUMNS],
                                _check(angles, B, "angles", len(HEAD_AND_EYES))])
            lead = [f"{code},{BLENDSHAPE_COUNT}" for code in timecode(seconds[start:stop], fps)]
            yield lead, values

    _write_rows(Path(path), LIVE_LINK_HEADER, rows(), n, quiet)


def write_blendshapes(
    path: str | os.PathLike[str],
    frames: np.ndarray,
    seconds: np.ndarray,
    blocks: Iterable[np.ndarray],
    quiet: bool = True,
) -> None:
    """Write ``frame, timestamp`` and the 52 ARKit curves (camelCase) atomically.

    Parameters
    ----------
    path : path-like
        The .csv to write.
    frames : (n,) int array
        Frame numbers.
    seconds : (n,) array
        Timestamps (s), written exactly (shortest round-trip repr).
    blocks : iterable of (B, 52) arrays
        Consecutive blocks of the n rows' blendshape weights in :data:`ARKIT_BLENDSHAPES`
        order (one block: the whole take).
    quiet : bool
        No progress bar.
    """
    frames = np.asarray(frames, dtype=np.int64)
    seconds = np.asarray(seconds, dtype=np.float64)
    n = frames.shape[0]
    if seconds.shape != (n,):
        raise ValueError(f"seconds: expected shape ({n},), got {seconds.shape}")

    def rows() -> Iterator[tuple[list[str], np.ndarray]]:
        for start, stop, (curves,) in _blocks(n, ((c,) for c in blocks)):
            lead = [f"{f},{t!r}" for f, t in zip(frames[start:stop].tolist(),
                                                 seconds[start:stop].tolist(), strict=True)]
            yield lead, _check(curves, stop - start)

    _write_rows(Path(path), ("frame", "timestamp", *ARKIT_BLENDSHAPES), rows(), n, quiet)
