"""Streaming video input and atomic video output (facetrack_cli.io.video)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from support.video import opencv_frames

from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.io.video import VideoSink, _Clock, _shrink, natural_key, open_video

W, H = 32, 24


def random_frames(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.integers(0, 256, size=(n, H, W, 3), dtype=np.uint8)


def write_clip(path: Path, frames: np.ndarray, fps: float = 25.0, codec: str = "ffv1") -> None:
    with VideoSink(path, fps=fps, size=(frames.shape[2], frames.shape[1]), codec=codec) as sink:
        for frame in frames:
            sink.write(frame)


def read_all(source, n: int) -> tuple[np.ndarray, np.ndarray]:
    frames, times = [], []
    for batch, stamps in source.batches(n):
        frames.append(batch.copy())
        times.append(stamps)
    return np.concatenate(frames), np.concatenate(times)




def test_ffv1_round_trip_is_bit_exact(tmp_path: Path) -> None:
    frames = random_frames(np.random.default_rng(1), 10)
    path = tmp_path / "clip.mkv"
    write_clip(path, frames, fps=25.0)
    source = open_video(path)
    assert source.path == path
    assert source.size == (W, H)
    assert source.fps == 25.0
    assert source.frame_count == 10
    decoded, times = read_all(source, 4)
    np.testing.assert_array_equal(decoded, frames)
    np.testing.assert_allclose(times, np.arange(10) / 25.0, atol=1e-3)  # mkv stores ms
    assert np.all(np.diff(times) > 0)
    assert source.frames_read == 10


@pytest.mark.parametrize("n", [1, 3, 10, 64])
def test_batches_of_any_size_concatenate_to_the_same_stream(tmp_path: Path, n: int) -> None:
    frames = random_frames(np.random.default_rng(2), 7)
    path = tmp_path / "clip.mkv"
    write_clip(path, frames)
    source = open_video(path)
    sizes = [len(batch) for batch, _ in source.batches(n)]
    assert sizes == [n] * (7 // n) + ([7 % n] if 7 % n else [])
    decoded, _ = read_all(source, n)
    np.testing.assert_array_equal(decoded, opencv_frames(path))


def test_batches_reuse_one_buffer_and_restart(tmp_path: Path) -> None:
    frames = random_frames(np.random.default_rng(3), 6)
    path = tmp_path / "clip.mkv"
    write_clip(path, frames)
    source = open_video(path)
    batches = [batch for batch, _ in source.batches(2)]
    assert all(np.shares_memory(batches[0], b) for b in batches[1:])  # constant memory
    again, _ = read_all(source, 5)  # a second pass starts from the first frame
    np.testing.assert_array_equal(again, frames)


def test_batch_size_must_be_positive(tmp_path: Path) -> None:
    path = tmp_path / "clip.mkv"
    write_clip(path, random_frames(np.random.default_rng(4), 2))
    with pytest.raises(ValueError, match="batch size"):
        next(open_video(path).batches(0))


def test_fps_override(tmp_path: Path) -> None:
    path = tmp_path / "clip.mkv"
    write_clip(path, random_frames(np.random.default_rng(5), 2), fps=25.0)
    assert open_video(path, fps=10.0).fps == 10.0
    with pytest.raises(ValueError, match="fps"):
        open_video(path, fps=0.0)


def test_mp4v_sink_writes_a_lossy_preview(tmp_path: Path) -> None:
    yy, xx = np.mgrid[0:48, 0:64]
    frames = np.stack([np.stack([xx * 4, yy * 5, xx + yy + 9 * t], -1) for t in range(5)])
    frames = frames.astype(np.uint8)
    path = tmp_path / "preview.mp4"
    with VideoSink(path, fps=30.0, size=(64, 48), codec="mp4v") as sink:
        for frame in frames:
            sink.write(frame)
    assert sink.frames_written == 5
    source = open_video(path)
    assert source.size == (64, 48)
    decoded, _ = read_all(source, 2)
    assert decoded.shape == frames.shape
    assert np.abs(decoded.astype(float) - frames).mean() < 8.0


def test_grey_ffv1_round_trip(tmp_path: Path) -> None:
    grey = np.random.default_rng(6).integers(0, 256, size=(3, H, W), dtype=np.uint8)
    path = tmp_path / "grey.mkv"
    with VideoSink(path, fps=25.0, size=(W, H), is_color=False) as sink:
        for frame in grey:
            sink.write(frame)
    decoded, _ = read_all(open_video(path), 3)
    for channel in range(3):
        np.testing.assert_array_equal(decoded[..., channel], grey)


@pytest.mark.parametrize("scale", [1.0, 0.5, 1.5, 1 / 3, 1 / 5])
def test_grey_batches_are_opencvs_grey_resized(tmp_path: Path, scale: float) -> None:
    """For an RGB video and an image folder, grey batches are exactly what track made of
    colour frames before: ``cv2.COLOR_BGR2GRAY``, then an area resize."""
    frames = random_frames(np.random.default_rng(8), 5)
    path = tmp_path / "clip.mkv"
    write_clip(path, frames)
    folder = tmp_path / "images"
    folder.mkdir()
    for i, frame in enumerate(frames):
        cv2.imwrite(str(folder / f"f{i}.png"), frame)
    expected = np.stack([
        cv2.resize(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY), None, fx=scale, fy=scale,
                   interpolation=cv2.INTER_AREA) for f in frames])
    for source in (open_video(path), open_video(folder)):
        grey = np.concatenate([b.copy() for b, _ in source.batches(2, grey=True, scale=scale)])
        np.testing.assert_array_equal(grey, expected)


def test_scale_is_for_grey_frames_only(tmp_path: Path) -> None:
    path = tmp_path / "clip.mkv"
    write_clip(path, random_frames(np.random.default_rng(9), 2))
    with pytest.raises(ValueError, match="scale"):
        next(open_video(path).batches(2, scale=0.5))
    with pytest.raises(ValueError, match="scale"):
        next(open_video(path).batches(2, grey=True, scale=0.0))


def test_sink_leaves_nothing_when_the_block_fails(tmp_path: Path) -> None:
    path = tmp_path / "clip.mkv"
    with pytest.raises(KeyboardInterrupt), VideoSink(path, fps=25.0, size=(W, H)) as sink:
        sink.write(np.zeros((H, W, 3), np.uint8))
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_sink_temporary_file_keeps_the_extension(tmp_path: Path) -> None:
    path = tmp_path / "clip.mkv"
    with VideoSink(path, fps=25.0, size=(W, H)) as sink:
        sink.write(np.zeros((H, W, 3), np.uint8))
        (temporary,) = [p for p in tmp_path.iterdir()]
        assert temporary.suffix == ".mkv" and temporary != path
    assert [p.name for p in tmp_path.iterdir()] == ["clip.mkv"]


def test_sink_refuses_missing_and_unwritable_directories(
    tmp_path: Path, unwritable_dir: Path
) -> None:
    with pytest.raises(FacetrackError, match="does not exist"):
        VideoSink(tmp_path / "nowhere" / "clip.mkv", fps=25.0, size=(W, H)).__enter__()
    target = unwritable_dir / "clip.mkv"
    with pytest.raises(FacetrackError, match=str(target)):
        VideoSink(target, fps=25.0, size=(W, H)).__enter__()


def test_sink_refuses_bad_frames_and_arguments(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="codec"):
        VideoSink(tmp_path / "a.mkv", fps=25.0, size=(W, H), codec="h264")
    with pytest.raises(ValueError, match="fps"):
        VideoSink(tmp_path / "a.mkv", fps=-1.0, size=(W, H))
    sink = VideoSink(tmp_path / "a.mkv", fps=25.0, size=(W, H))
    with pytest.raises(RuntimeError):
        sink.write(np.zeros((H, W, 3), np.uint8))
    with pytest.raises(ValueError, match="frame must be"), sink:
        sink.write(np.zeros((H + 1, W, 3), np.uint8))
    assert not (tmp_path / "a.mkv").exists()


def test_image_folder_natural_order_default_fps(tmp_path: Path) -> None:
    frames = random_frames(np.random.default_rng(7), 3)
    for name, frame in zip(["img1.png", "img2.bmp", "img10.tif"], frames, strict=True):
        cv2.imwrite(str(tmp_path / name), frame)
    (tmp_path / "notes.txt").write_text("ignored")
    (tmp_path / ".hidden.png").write_text("ignored")
    source = open_video(tmp_path)
    assert source.fps == 30.0
    assert source.frame_count == 3
    assert source.size == (W, H)
    decoded, times = read_all(source, 2)
    np.testing.assert_array_equal(decoded, frames)
    np.testing.assert_array_equal(times, np.arange(3) / 30.0)
    _, times = read_all(open_video(tmp_path, fps=10.0), 2)
    np.testing.assert_array_equal(times, np.arange(3) / 10.0)


def test_natural_key() -> None:
    names = ["f10.png", "F2.png", "f1.png", "f1b.png"]
    assert sorted(names, key=natural_key) == ["f1.png", "f1b.png", "F2.png", "f10.png"]


def test_clock_uses_container_times_and_falls_back_to_frame_over_fps() -> None:
    clock = _Clock(fps=4.0)
    assert [clock.next(None) for _ in range(5)] == [i / 4.0 for i in range(5)]
    clock = _Clock(fps=10.0)
    times = [clock.next(t) for t in (1.0, 1.1, float("nan"), 1.1, 1.05, 2.0, 1.9)]
    np.testing.assert_allclose(times, [1.0, 1.1, 1.2, 1.3, 1.4, 2.0, 2.1])
    assert np.all(np.diff(times) > 0)


@pytest.mark.parametrize(
    ("name", "problem"),
    [
        ("not_a_video.mkv", "not a video file"),
        ("zero_bytes.mkv", "empty"),
        ("no_frames.mkv", "no decodable video frame"),
        ("images_empty", "no images"),
        ("images_unreadable", "not an image"),
    ],
)
def test_bad_inputs_are_refused(fixtures_dir: Path, name: str, problem: str) -> None:
    path = fixtures_dir / "bad" / name
    with pytest.raises(FacetrackError, match=problem) as info:
        open_video(path)
    assert str(path) in str(info.value)
    assert info.value.exit_code == 1
    assert "\n" not in str(info.value)


def test_missing_path_is_a_usage_problem(tmp_path: Path) -> None:
    with pytest.raises(UsageProblem, match="no such") as info:
        open_video(tmp_path / "missing.mkv")
    assert info.value.exit_code == 2


def test_mixed_image_sizes_are_refused_naming_the_image(fixtures_dir: Path) -> None:
    source = open_video(fixtures_dir / "bad" / "images_mixed_sizes")
    with pytest.raises(FacetrackError, match=r"frame10\.png: image is 20x12") as info:
        read_all(source, 8)
    assert "same size" in str(info.value)


def test_truncated_video_decodes_what_it_can(fixtures_dir: Path) -> None:
    path = fixtures_dir / "bad" / "truncated.mkv"
    source = open_video(path)
    decoded, times = read_all(source, 4)
    assert source.frame_count is not None and 0 < len(decoded) < source.frame_count
    np.testing.assert_array_equal(decoded, opencv_frames(path))
    assert source.frames_read == len(decoded)
    assert np.all(np.diff(times) > 0)
    shortfall = source.shortfall()
    assert shortfall is not None
    assert (shortfall.frames_read, shortfall.frame_count) == (len(decoded), 16)
    assert str(shortfall) == (
        f"{path}: decoding stopped at frame 7 of 16 (truncated or damaged file)")


def test_a_complete_video_has_no_shortfall(fixtures_dir: Path) -> None:
    source = open_video(fixtures_dir / "clip" / "video.mp4")
    read_all(source, 32)
    assert source.frames_read == source.frame_count == 120
    assert source.shortfall() is None


@pytest.mark.parametrize("k", [3, 5, 7])
@pytest.mark.parametrize("size", [(720, 1280), (239, 321), (97, 98), (31, 47), (22, 20)])
def test_odd_integer_shrink_is_opencvs_area_resize(k: int, size: tuple[int, int]) -> None:
    """The box-filter shrink gives OpenCV's INTER_AREA bytes: whole blocks, the blocks the
    border cuts (where OpenCV's size rounds up) and every block sum 0 … 255·k²."""
    rng = np.random.default_rng(k)
    H, W = size
    sums = np.arange(k * k * 255 + 1)
    side = int(np.ceil(np.sqrt(sums.size)))
    blocks = np.zeros((side * side, k * k), np.int64)
    blocks[:sums.size] = np.clip(sums[:, None] - 255 * np.arange(k * k), 0, 255)
    every_sum = blocks.reshape(side, side, k, k).transpose(0, 2, 1, 3).reshape(side * k, -1)
    images = [rng.integers(0, 256, size, dtype=np.uint8),
              (np.add.outer(np.arange(H), 3 * np.arange(W)) % 256).astype(np.uint8),
              every_sum.astype(np.uint8)]
    for image in images:
        expected = cv2.resize(image, None, fx=1 / k, fy=1 / k, interpolation=cv2.INTER_AREA)
        np.testing.assert_array_equal(_shrink(image, k, expected.shape), expected)
