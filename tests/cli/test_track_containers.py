"""``facetrack track`` (and ``eval``) on the fixture clip as other recorders store it: at a
variable frame rate, rotated with a display matrix; a container without video and a damaged
one.

The takes are made here with PyAV from the clip's own frames (read by OpenCV), so the truth
of every frame is known: a variable-rate take keeps a subset of the frames at their original
times, a rotated take stores them turned a quarter turn with the rotation that undoes it.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import cv2
import numpy as np
import pandas as pd
import pytest
from support.video import first_frames

Facetrack = Callable[..., Any]  # the `facetrack` fixture of conftest.py
FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"
CLIP = FIXTURES / "clip"
#: Frames of the 120-frame, 30 fps clip the variable-rate take keeps: gaps of one to five
#: frames, as a recorder that drops frames under load writes them.
KEPT = [i for i in range(120) if i % 7 not in (2, 3) and i % 11 != 5 and not 40 <= i < 44]
#: Mean r of x.* against the truth's a.* over the moving muscles, paired by timestamp: the
#: clip's own take scores 0.940 (tests/cli/test_track.py); this one measured 0.923 (.mp4) and
#: 0.920 (.mkv) (H.264 frames, 45 of the 120 missing), a margin of 0.05 as there.
MIN_MEAN_R = 0.87


def write_h264(path: Path, frames: list[np.ndarray], pts: list[int], time_base: Fraction,
               rotation: int = 0, lossless: bool = False) -> None:
    """``frames`` (BGR) to H.264 at presentation times ``pts`` × ``time_base``;
    ``rotation``: the display matrix's turn, degrees counter-clockwise (FFmpeg's sense).

    ``lossless``: only the frames' luma, made here (limited range, grey chroma) and coded with
    qp 0, so that what a decoder reads back is these bytes on any machine; otherwise FFmpeg's
    swscale makes the YUV, whose rounding depends on the CPU's vector units."""
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=30)
        stream.height, stream.width = frames[0].shape[:2]
        stream.pix_fmt = "yuv420p"
        quality = {"qp": "0"} if lossless else {"crf": "16"}
        stream.options = {**quality, "threads": "1"}
        stream.codec_context.time_base = time_base
        if rotation:
            stream.set_display_rotation(rotation)
        for image, t in zip(frames, pts, strict=True):
            frame = (av.VideoFrame.from_ndarray(i420(image), format="yuv420p") if lossless
                     else av.VideoFrame.from_ndarray(image, format="bgr24"))
            frame.pts, frame.time_base = t, time_base
            out.mux(stream.encode(frame))
        out.mux(stream.encode())


def i420(image: np.ndarray) -> np.ndarray:
    """A BGR frame as planar 4:2:0 YUV (the (3H/2, W) layout PyAV takes): its grey
    (OpenCV's BT.601 weights) in limited range, chroma 128."""
    height, width = image.shape[:2]
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float64)
    planes = np.full((height * 3 // 2, width), 128, np.uint8)
    planes[:height] = np.rint(16 + grey * (219 / 255)).astype(np.uint8)
    return planes


@pytest.fixture(scope="module")
def clip_frames() -> list[np.ndarray]:
    return first_frames(CLIP / "video.mp4", 120)


@pytest.mark.parametrize("suffix", [".mp4", ".mkv"])
def test_variable_frame_rate_take_is_timed_by_the_container(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path, clip_frames: list[np.ndarray],
    suffix: str,
) -> None:
    video = tmp_path / f"vfr{suffix}"
    write_h264(video, [clip_frames[i] for i in KEPT], KEPT, Fraction(1, 30))
    csv = tmp_path / "states.csv"
    outcome = facetrack("track", video, "-m", clip_model, "-o", csv, "--quiet")
    assert outcome.code == 0, outcome.stderr  # complete, although not 1/fps apart
    states = pd.read_csv(csv)
    assert len(states) == len(KEPT)
    # the times written, to the container's resolution (Matroska: 1 ms), and as PyAV reads them
    np.testing.assert_allclose(states["timestamp"], np.array(KEPT) / 30, atol=5e-4)
    with av.open(str(video)) as container:
        pts = [float(f.time) for f in container.decode(video=0)]
    np.testing.assert_allclose(states["timestamp"], pts, atol=1e-9)

    # eval pairs each row with the truth frame shown at its time, not its row number
    truth = CLIP / "truth.csv"
    report = tmp_path / "report.json"
    outcome = facetrack("eval", csv, "--truth", truth, "--align", "timestamp",
                        "--allow-partial", "--json", report, "--quiet")
    assert outcome.code == 0, outcome.stderr
    result = json.loads(report.read_text())
    assert result["coverage"]["paired_by"] == "timestamp"
    assert result["coverage"]["frames_evaluated"] == len(KEPT)
    assert result["summary"]["mean_r"] >= MIN_MEAN_R
    # by frame number the rows would meet the wrong truth; eval refuses and says why
    outcome = facetrack("eval", csv, "--truth", truth, "--allow-partial", "--quiet")
    outcome.assert_refused(str(csv), "timestamps disagree", "--align timestamp")


def test_rotated_take_is_tracked_upright(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path, clip_frames: list[np.ndarray]
) -> None:
    """A take stored a quarter turn clockwise, with rotate=270 (the display matrix turns it
    back), tracks as the upright take does, to the byte.

    Both are coded losslessly from the same luma, so the rotated file holds exactly the
    upright frames turned: any difference in the tables is the reader's. (Coded lossily, the
    turned frames' H.264 differs from the upright's, and the two tables part by 0.2 px here and
    1.1 px on another CPU after 32 frames.)"""
    frames = clip_frames[:32]
    upright, rotated = tmp_path / "upright.mp4", tmp_path / "rotated.mp4"
    pts = list(range(len(frames)))
    write_h264(upright, frames, pts, Fraction(1, 30), lossless=True)
    write_h264(rotated, [np.ascontiguousarray(np.rot90(f, k=-1)) for f in frames], pts,
               Fraction(1, 30), rotation=90, lossless=True)
    with av.open(str(rotated)) as container:
        stored = container.streams.video[0].codec_context
        assert (stored.width, stored.height) == (240, 320)  # stored on its side
    texts = []
    for video in (upright, rotated):
        csv = tmp_path / f"{video.stem}.csv"
        outcome = facetrack("track", video, "-m", clip_model, "-o", csv, "--quiet")
        assert outcome.code == 0, outcome.stderr
        texts.append(csv.read_text())
    states = pd.read_csv(tmp_path / "upright.csv")
    assert len(states) == 32 and states["success"].all()
    assert texts[1] == texts[0]


def test_a_container_without_video_is_refused(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path
) -> None:
    video = FIXTURES / "video" / "audio_only.mka"
    outcome = facetrack("track", video, "-m", clip_model, "-o", tmp_path / "states.csv",
                        "--quiet")
    outcome.assert_refused(str(video), "holds no video stream")
    assert outcome.code == 1
    assert list(tmp_path.iterdir()) == []


def test_a_damaged_video_fails_and_keeps_partial_states(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path
) -> None:
    """One damaged packet in the middle: the frames decoded are tracked, but the run says so
    (exit 1, states under a .partial name), as for a truncated file."""
    video = FIXTURES / "video" / "damaged_middle.mkv"
    csv = tmp_path / "states.csv"
    outcome = facetrack("track", video, "-m", clip_model, "-o", csv, "--quiet")
    outcome.assert_refused(str(video), "damaged packet skipped", "of 12 (damaged file)",
                           "states.partial.csv")
    assert outcome.code == 1
    assert not csv.exists()
    assert 0 < len(pd.read_csv(tmp_path / "states.partial.csv")) < 12
