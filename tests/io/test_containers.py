"""Containers as users record them (facetrack_cli.io.video): variable frame rate, rotation
metadata, odd sizes, 4:2:0 / 4:4:4, grey and colour pixel formats, and a file without video.

The fixtures are in ``fixtures/video`` (``make_fixtures.py`` there made them with PyAV). The
oracles are read here, independently of facetrack: the presentation times the fixtures were
written with, PyAV's own decode of each frame to RGB and the BT.601 luma weights applied with
numpy, OpenCV's capture (which turns frames upright by itself), and the upright content the
rotated fixtures were made from.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import av
import cv2
import numpy as np
import pytest
from support.video import opencv_frames

from facetrack_cli.errors import FacetrackError
from facetrack_cli.io.video import VideoSource, open_video

VIDEO = Path(__file__).resolve().parents[2] / "fixtures" / "video"
#: The times (ms) vfr.mp4 and vfr.mkv were written with (make_fixtures.VFR_PTS_MS), literally.
VFR_MS = [0, 40, 80, 120, 160, 200, 960, 1000, 1040, 1050, 1060, 1070]
#: Largest difference (grey levels) allowed between facetrack's grey and numpy's BT.601 grey
#: of PyAV's RGB decode. Limited-range luma is mapped to full range through a rounded table
#: (±0.5), the RGB decode rounds each channel (≤ 0.5 in the weighted sum) and FFmpeg's YUV→RGB
#: path has its own fixed-point rounding. Measured: 0.97 (4:2:0, 4:4:4), 0.5 (RGB), 0 (grey),
#: 1.52 (full-range 4:2:0 H.264).
GREY_TOLERANCE = 2


def generator() -> ModuleType:
    """fixtures/video/make_fixtures.py, for the content the fixtures were made from."""
    spec = importlib.util.spec_from_file_location("make_fixtures", VIDEO / "make_fixtures.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def read_all(source: VideoSource, grey: bool, n: int = 5) -> tuple[np.ndarray, np.ndarray]:
    frames, times = [], []
    for batch, stamps in source.batches(n, grey=grey):
        frames.append(batch.copy())
        times.append(stamps)
    return np.concatenate(frames), np.concatenate(times)


def pyav_frames(path: Path) -> list[av.VideoFrame]:
    with av.open(str(path)) as container:
        return list(container.decode(video=0))


def bt601_grey(frame: av.VideoFrame) -> np.ndarray:
    """Grey of PyAV's RGB decode with the BT.601 luma weights, in float."""
    rgb = frame.to_ndarray(format="rgb24").astype(np.float64)
    return rgb @ np.array([0.299, 0.587, 0.114])


# --- variable frame rate -------------------------------------------------------------------


@pytest.mark.parametrize("name", ["vfr.mp4", "vfr.mkv"])
def test_variable_frame_rate_keeps_the_container_times(name: str) -> None:
    path = VIDEO / name
    source = open_video(path)
    frames, times = read_all(source, grey=True)
    assert len(frames) == len(VFR_MS)
    np.testing.assert_allclose(times, np.array(VFR_MS) / 1000, atol=1e-6)
    # and the presentation times PyAV reads, frame by frame
    np.testing.assert_allclose(times, [float(f.time) for f in pyav_frames(path)], atol=1e-9)
    # frame / fps would be wrong by more than 0.3 s (3 frame periods) here
    assert np.abs(times - np.arange(len(times)) / source.fps).max() > 0.3
    # a complete pass, although the frames are not 1/fps apart (Matroska stores no count)
    assert source.shortfall() is None


def test_variable_frame_rate_fps_is_the_average_rate() -> None:
    """Not the 100 fps of the burst nor the time base: about 12 frames over 1.07 s."""
    source = open_video(VIDEO / "vfr.mp4")
    assert source.fps == pytest.approx(len(VFR_MS) / (VFR_MS[-1] / 1000), rel=0.1)
    assert source.frame_count == 12


# --- rotation ------------------------------------------------------------------------------


@pytest.mark.parametrize("degrees", [90, 180, 270])
def test_rotated_video_is_delivered_upright(degrees: int) -> None:
    path = VIDEO / f"rotate{degrees}.mp4"
    capture = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    assert capture.get(cv2.CAP_PROP_ORIENTATION_META) == degrees  # the fixture is what it says
    capture.release()
    width, height = generator().UPRIGHT
    upright = generator().upright_grey(width, height)
    stored = pyav_frames(path)[0]
    assert (stored.width, stored.height) == ((height, width) if degrees != 180 else (width, height))

    source = open_video(path)
    assert source.size == (width, height)
    assert source.rotation == degrees
    grey, _ = read_all(source, grey=True)
    assert grey.shape == (3, height, width)
    # lossless luma: only the range mapping's rounding is left
    assert np.abs(grey.astype(int) - upright).max() <= 1
    bgr, _ = read_all(source, grey=False)
    np.testing.assert_array_equal(bgr, opencv_frames(path))  # OpenCV turns it upright too


# --- sizes and pixel formats ---------------------------------------------------------------

FORMATS = [
    ("odd_ffv1_yuv420p.mkv", "yuv420p", (321, 239)),
    ("odd_ffv1_yuv444p.mkv", "yuv444p", (321, 239)),
    ("odd_ffv1_gray.mkv", "gray", (321, 239)),
    ("odd_ffv1_bgr0.mkv", "bgr0", (321, 239)),
    ("odd_h264_yuv444p.mp4", "yuv444p", (321, 239)),
    ("h264_yuvj420p.mp4", "yuvj420p", (322, 238)),
]


@pytest.mark.parametrize(("name", "pix_fmt", "size"), FORMATS)
def test_every_pixel_format_gives_the_same_grey(
    name: str, pix_fmt: str, size: tuple[int, int]
) -> None:
    path = VIDEO / name
    reference = pyav_frames(path)
    assert reference[0].format.name == pix_fmt
    source = open_video(path)
    assert source.size == size
    grey, _ = read_all(source, grey=True)
    assert grey.shape == (len(reference), size[1], size[0])
    for ours, frame in zip(grey, reference, strict=True):
        assert np.abs(ours - bt601_grey(frame)).max() <= GREY_TOLERANCE
    # colour frames are PyAV's BGR decode as it is; their grey (the old path: BGR, then
    # COLOR_BGR2GRAY, both rounded) is the grey above within the same tolerance (measured ≤ 2)
    bgr, _ = read_all(source, grey=False)
    np.testing.assert_array_equal(bgr, [f.to_ndarray(format="bgr24") for f in reference])
    for colour, ours in zip(bgr, grey, strict=True):
        grey_of_colour = cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY).astype(int)
        assert np.abs(grey_of_colour - ours).max() <= GREY_TOLERANCE


@pytest.mark.parametrize("name", ["odd_ffv1_yuv420p.mkv", "odd_ffv1_yuv444p.mkv",
                                  "odd_ffv1_gray.mkv", "odd_ffv1_bgr0.mkv"])
def test_lossless_grey_is_the_grey_of_the_frames_written(name: str) -> None:
    """FFV1 keeps the stored samples; the grey is that of the pattern written, within the
    rounding of its conversion to YUV (the luma of 4:2:0 is not subsampled)."""
    make = generator()
    written = [make.pattern(321, 239, t) for t in range(2)]
    grey, _ = read_all(open_video(VIDEO / name), grey=True)
    for ours, image in zip(grey, written, strict=True):
        expected = image.astype(np.float64) @ np.array([0.114, 0.587, 0.299])  # BGR
        assert np.abs(ours - expected).max() <= 2


def test_limited_range_is_mapped_to_full_range(tmp_path: Path) -> None:
    """Black and white in limited range (16 and 235) come out as 0 and 255."""
    path = tmp_path / "levels.mp4"
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=25)
        stream.width, stream.height, stream.pix_fmt = 32, 16, "yuv444p"
        stream.options = {"qp": "0"}
        image = np.zeros((16, 32), np.uint8)
        image[:, 16:] = 255
        out.mux(stream.encode(av.VideoFrame.from_ndarray(image, format="gray")))
        out.mux(stream.encode())
    (stored,) = pyav_frames(path)
    luma = stored.to_ndarray(format="yuv444p")[0]
    assert (luma[0, 0], luma[0, -1]) == (16, 235)  # limited range in the file
    grey, _ = read_all(open_video(path), grey=True)
    assert (grey[0, :, :16] == 0).all() and (grey[0, :, 16:] == 255).all()


# --- containers that cannot be read --------------------------------------------------------


def test_a_file_without_video_is_refused_in_one_line() -> None:
    path = VIDEO / "audio_only.mka"
    with av.open(str(path)) as container:  # a readable container, with audio only
        assert container.streams.audio and not container.streams.video
    with pytest.raises(FacetrackError, match="holds no video stream") as info:
        open_video(path)
    assert str(path) in str(info.value)
    assert info.value.exit_code == 1
    assert "\n" not in str(info.value)


def test_a_damaged_packet_is_skipped_and_reported() -> None:
    """400 bytes overwritten in the middle: the frames before and after decode, and the pass
    says that the stream was damaged (Matroska stores no frame count and the last frame is
    there, so only the rejected packet tells)."""
    path = VIDEO / "damaged_middle.mkv"
    source = open_video(path)
    frames, times = read_all(source, grey=True)
    assert 0 < len(frames) < 12 and source.frame_count == 12  # frames in flight are lost too
    assert np.all(np.diff(times) > 0)
    shortfall = source.shortfall()
    assert shortfall is not None and shortfall.rejected >= 1
    assert str(shortfall).startswith(f"{path}: ")
    assert "damaged packet" in str(shortfall) and str(shortfall).endswith("(damaged file)")
    # the frames that decode are the frames written at those times (25 fps, lossless, each
    # frame coded on its own)
    make = generator()
    for ours, t in zip(frames, times, strict=True):
        image = make.pattern(64, 48, int(round(t * 25)))
        grey = image.astype(np.float64) @ np.array([0.114, 0.587, 0.299])
        assert np.abs(ours - grey).max() <= 2


def test_fixtures_are_small() -> None:
    sizes = {p.name: p.stat().st_size for p in VIDEO.iterdir() if p.suffix in {".mp4", ".mkv",
                                                                              ".mka"}}
    assert len(sizes) == 13
    assert max(sizes.values()) < 100_000


def test_frame_times_need_no_frame_rate() -> None:
    """Times are those of the container even when the caller overrides the frame rate."""
    _, times = read_all(open_video(VIDEO / "vfr.mp4", fps=10.0), grey=True)
    np.testing.assert_allclose(times, np.array(VFR_MS) / 1000, atol=1e-6)
