"""Streaming video input and atomic video output (facetrack_cli.io.video)."""

from __future__ import annotations

from pathlib import Path

import av
import cv2
import numpy as np
import pytest
from support.video import opencv_frames

from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.io import video
from facetrack_cli.io.video import (
    VideoSink,
    _Clock,
    _closed_keyframe,
    _keyframe_plan,
    _shrink,
    natural_key,
    open_video,
)

W, H = 32, 24


def random_frames(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.integers(0, 256, size=(n, H, W, 3), dtype=np.uint8)


def write_clip(path: Path, frames: np.ndarray, fps: float = 25.0, codec: str = "huffyuv"
               ) -> None:
    with VideoSink(path, fps=fps, size=(frames.shape[2], frames.shape[1]), codec=codec) as sink:
        for frame in frames:
            sink.write(frame)


def read_all(source, n: int) -> tuple[np.ndarray, np.ndarray]:
    frames, times = [], []
    for batch, stamps in source.batches(n):
        frames.append(batch.copy())
        times.append(stamps)
    return np.concatenate(frames), np.concatenate(times)




#: The lossless codecs: synth's HuffYUV, and FFV1, which older takes hold.
LOSSLESS = ["huffyuv", "ffv1"]


@pytest.mark.parametrize("codec", LOSSLESS)
def test_lossless_round_trip_is_bit_exact(tmp_path: Path, codec: str) -> None:
    frames = random_frames(np.random.default_rng(1), 10)
    path = tmp_path / "clip.mkv"
    write_clip(path, frames, fps=25.0, codec=codec)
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


@pytest.mark.parametrize("codec", LOSSLESS)
def test_grey_lossless_round_trip(tmp_path: Path, codec: str) -> None:
    grey = np.random.default_rng(6).integers(0, 256, size=(3, H, W), dtype=np.uint8)
    path = tmp_path / "grey.mkv"
    with VideoSink(path, fps=25.0, size=(W, H), codec=codec, is_color=False) as sink:
        for frame in grey:
            sink.write(frame)
    decoded, _ = read_all(open_video(path), 3)
    for channel in range(3):
        np.testing.assert_array_equal(decoded[..., channel], grey)


@pytest.mark.parametrize("codec", LOSSLESS)
@pytest.mark.parametrize("scale", [1.0, 0.5, 1.5, 1 / 3, 1 / 5])
def test_grey_batches_are_opencvs_grey_resized(tmp_path: Path, scale: float, codec: str) -> None:
    """For an RGB video (HuffYUV's ``bgr0``, FFV1's ``bgra``) and an image folder, grey
    batches are exactly what track made of colour frames before: ``cv2.COLOR_BGR2GRAY``,
    then an area resize."""
    frames = random_frames(np.random.default_rng(8), 5)
    path = tmp_path / "clip.mkv"
    write_clip(path, frames, codec=codec)
    with av.open(str(path)) as container:
        assert container.streams.video[0].codec_context.pix_fmt == {
            "huffyuv": "bgr0", "ffv1": "bgra"}[codec]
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
    with pytest.raises(FacetrackError, match=r"frame10\.png: image is 40x24") as info:
        read_all(source, 8)
    assert "same size" in str(info.value)


@pytest.mark.parametrize("name", ["truncated.mkv", "truncated_huffyuv.mkv"])
def test_truncated_video_decodes_what_it_can(fixtures_dir: Path, name: str) -> None:
    path = fixtures_dir / "bad" / name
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


def write_h264(path: Path, frames: np.ndarray, options: dict[str, str]) -> None:
    """An H.264 clip by libx264 through PyAV (yuv420p), with the encoder ``options``."""
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=25, options=options)
        stream.width, stream.height = frames.shape[2], frames.shape[1]
        stream.pix_fmt = "yuv420p"
        for frame in frames:
            out.mux(stream.encode(av.VideoFrame.from_ndarray(frame, format="bgr24")))
        out.mux(stream.encode())


def moving_frames(n: int) -> np.ndarray:
    """(n, 48, 64, 3) uint8 frames, each unlike the others, that a codec predicts well (a
    gradient sliding a pixel a frame, and noise fixed over the clip)."""
    yy, xx = np.mgrid[0:48, 0:64]
    noise = np.random.default_rng(11).integers(0, 40, (48, 64, 3))
    frames = [np.stack([(xx + t) * 3, yy * 4 + t, (xx + yy) * 2 + 5 * t], -1) + noise
              for t in range(n)]
    return (np.stack(frames) % 256).astype(np.uint8)


def passes_from(path: Path, starts: list[int]) -> None:
    """For each start k, the pass from k delivers the frames (BGR and grey, bytes) and times
    of a whole pass from frame k on, counts the frames before k and has no shortfall."""
    source = open_video(path)
    whole, whole_times = read_all(source, 5)
    whole_grey = np.concatenate([b.copy() for b, _ in source.batches(5, grey=True)])
    assert len(whole) == source.frame_count
    for k in starts:
        passed = [(b.copy(), t) for b, t in source.batches(3, start=k)]
        frames = np.concatenate([whole[:0], *(b for b, _ in passed)])
        times = np.concatenate([whole_times[:0], *(t for _, t in passed)])
        np.testing.assert_array_equal(frames, whole[k:], err_msg=f"start={k}")
        np.testing.assert_array_equal(times, whole_times[k:], err_msg=f"start={k}")
        grey = [b.copy() for b, _ in source.batches(4, grey=True, start=k)]
        np.testing.assert_array_equal(np.concatenate([whole_grey[:0], *grey]), whole_grey[k:],
                                      err_msg=f"start={k}")
        assert source.frames_read == len(whole)
        assert source.shortfall() is None


def test_h264_with_b_frames_starts_at_a_keyframe_with_exact_numbering(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Closed GOPs of 8 with 2 B-frames (decode order differs from display order): a pass
    from k decodes from the last keyframe at or before k, and gives a whole pass's frames."""
    path = tmp_path / "clip.mp4"
    write_h264(path, moving_frames(40), {"g": "8", "bf": "2", "x264-params": "scenecut=0"})
    with av.open(str(path)) as container:
        packets = [p for p in container.demux(container.streams.video[0]) if p.size]
    assert any(p.pts != p.dts for p in packets)  # reordered: B-frames
    assert [i for i, p in enumerate(packets) if p.is_keyframe] == [0, 8, 16, 24, 32]
    assert [(_keyframe_plan(path, k) or (None,))[0] for k in (0, 7, 8, 13, 30, 39)] == [
        None, None, 8, 8, 24, 32]
    passes_from(path, [1, 8, 13, 30, 39, 40])
    decoded = []

    def counted(packets, rejected=None):  # type: ignore[no-untyped-def]
        for frame in decode(packets, rejected):
            decoded.append(frame.pts)
            yield frame

    decode = video._decoded
    monkeypatch.setattr(video, "_decoded", counted)
    assert sum(len(batch) for batch, _ in open_video(path).batches(4, start=30)) == 10
    assert len(decoded) == 1 + 40 - 24  # open_video's first frame, then from keyframe 24 on


def test_only_a_keyframe_of_a_closed_gop_is_started_at() -> None:
    """Packet pts in decode order (H.264 with B-frames, written out by hand): a keyframe
    that a later packet shows before (an open GOP's leading B-frames) or an earlier one
    after is never started at; the last one of a closed GOP at or before the start is."""
    closed = [0, 3, 1, 2, 4, 7, 5, 6, 8, 9]  # I P B B | I P B B | I P: keys 0, 4, 8
    assert [_closed_keyframe(closed, [0, 4, 8], k) for k in (0, 3, 4, 7, 8, 9)] == [
        None, None, 4, 4, 8, 8]
    open_gop = [0, 3, 1, 2, 6, 4, 5, 9, 7, 8]  # I P B B I B B P B B: B 4, 5 after the I 6
    assert _closed_keyframe(open_gop, [0, 4], 9) is None
    assert _closed_keyframe([0, 2, 1, 4, 3, 5], [0, 3, 5], 5) == 5
    assert _closed_keyframe([0, 2, 1, 4, 3, 5], [0, 3], 5) is None  # packet 4 shows first
    assert _closed_keyframe([0, 1, 2, 3], [1, 2], 3) is None  # the stream starts mid-GOP
    assert _closed_keyframe([0, 1, 1, 3], [0, 3], 3) is None  # two frames at one time


def test_mp4v_ffv1_and_huffyuv_passes_start_at_a_keyframe(tmp_path: Path) -> None:
    frames = moving_frames(30)
    for name, codec in (("clip.mp4", "mp4v"), ("clip.mkv", "ffv1"), ("hfyu.mkv", "huffyuv")):
        write_clip(tmp_path / name, frames, codec=codec)
        passes_from(tmp_path / name, [1, 12, 17, 29])
        # OpenCV's writer makes every 12th frame a keyframe in mp4v and FFV1; HuffYUV codes
        # every frame on its own
        planned = [(_keyframe_plan(tmp_path / name, k) or (None,))[0] for k in (11, 17, 29)]
        assert planned == ([11, 17, 29] if codec == "huffyuv" else [None, 12, 24])


def test_a_keyframe_that_is_not_the_planned_one_is_not_decoded_from(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A keyframe reached by demuxing that is not the one planned (here: a plan for frame
    16 with the packets of 8 counted) is not decoded from: the pass reads the file from its
    first frame, and still gives a whole pass's frames."""
    path = tmp_path / "clip.mp4"
    write_h264(path, moving_frames(24), {"g": "8", "bf": "2", "x264-params": "scenecut=0"})
    plan = video._keyframe_plan(path, 20)
    assert plan is not None and plan[0] == 16
    monkeypatch.setattr(video, "_keyframe_plan", lambda p, k: (8, plan[1], plan[2]))
    passes_from(path, [20])
