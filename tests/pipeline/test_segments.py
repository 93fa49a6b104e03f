"""Segments of one video tracked in parallel (facetrack_cli.pipeline.segments) and the
frame-exact start they rely on (``VideoSource.batches(n, start=...)``)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import av
import cv2
import numpy as np
import pandas as pd
import psutil
import pytest
from support.processes import interrupt_stopped

from facetrack_cli.io.video import VideoSink, open_video
from facetrack_cli.match.tracker import GROUP
from facetrack_cli.pipeline import segment_pool, segments
from facetrack_cli.pipeline.rowstore import RowStore, StoredTable
from facetrack_cli.pipeline.scaling import FrameScale
from facetrack_cli.pipeline.track import (
    MIN_NOISE,
    TrackModel,
    TrackOptions,
    load_model,
    measure_rows,
    measure_video,
)

VIDEO = Path(__file__).resolve().parents[2] / "fixtures" / "clip" / "video.mp4"
N = 300
#: The fixture clip's frames at the model's size (trained on its own labels), as
#: :func:`~facetrack_cli.pipeline.track.video_scale` finds them.
ITS_SIZE = FrameScale(1.0)


def numbered(i: int) -> np.ndarray:
    """A 320×240 frame showing ``i`` in 12 large binary blocks (survives lossy codecs)."""
    frame = np.zeros((240, 320, 3), np.uint8)
    for b in range(12):
        if (i >> b) & 1:
            frame[(b // 6) * 60:(b // 6) * 60 + 50, (b % 6) * 50:(b % 6) * 50 + 45] = 255
    return frame


def number(frame: np.ndarray) -> int:
    centres = [((b // 6) * 60 + 25, (b % 6) * 50 + 22) for b in range(12)]
    return sum(1 << b for b, (y, x) in enumerate(centres) if frame[y, x].mean() > 128)


@pytest.fixture(scope="module", params=["mp4v", "h264", "ffv1", "hfyu"])
def numbered_video(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Path:
    folder = tmp_path_factory.mktemp(request.param)
    if request.param == "h264":  # OpenCV cannot write H.264; libx264 through PyAV (B-frames)
        path = folder / "v.mp4"
        with av.open(str(path), "w") as out:
            stream = out.add_stream("libx264", rate=30)
            stream.width, stream.height, stream.pix_fmt = 320, 240, "yuv420p"
            for i in range(N):
                out.mux(stream.encode(av.VideoFrame.from_ndarray(numbered(i), format="bgr24")))
            out.mux(stream.encode())
        return path
    path = folder / ("v.mp4" if request.param == "mp4v" else "v.mkv")
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*request.param.upper()), 30,
                             (320, 240))
    for i in range(N):
        writer.write(numbered(i))
    writer.release()
    return path


def whole(video: Path, start: int = 0) -> tuple[np.ndarray, np.ndarray]:
    frames, stamps = zip(*((f.copy(), t) for f, t in open_video(video).batches(7, start=start)),
                         strict=True)
    return np.concatenate(frames), np.concatenate(stamps)


def test_a_pass_from_a_frame_reads_exactly_the_frames_of_a_whole_pass(numbered_video: Path) -> None:
    frames, stamps = whole(numbered_video)
    assert [number(f) for f in frames] == list(range(N))
    for start in (1, 8, 13, 120, 250, N - 1):
        part, part_stamps = whole(numbered_video, start)
        np.testing.assert_array_equal(part, frames[start:])  # the same decoded pixels
        np.testing.assert_array_equal(part_stamps, stamps[start:])


def test_plan_cuts_at_groups_with_the_overlap_before_each_seam() -> None:
    plan = segments.plan(18_000, 2, overlap=60)
    assert plan == [segments.Segment(0, 0, 9000), segments.Segment(8936, 9000, None)]
    plan = segments.plan(1001, 3, overlap=8)
    assert [s.seam for s in plan] == [0, 328, 664] and all(s.seam % GROUP == 0 for s in plan)
    assert [s.begin for s in plan] == [0, 320, 656]
    assert segments.segment_count(None, 2) == 1
    assert segments.segment_count(segments.MIN_FRAMES - 1, None) == 1
    assert segments.segment_count(segments.MIN_FRAMES, 2) == 2
    assert segments.segment_count(200, 4, overlap=64) == 1  # each longer than two overlaps


def pose_and_y(table: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    return table[["pose.tx", "pose.ty"]].to_numpy(), table.filter(like="y.").to_numpy()


SEAM = 56  # where plan() cuts the 120-frame clip in two


@pytest.mark.parametrize("overlap, converged", [(32, True), (0, False)])
def test_a_segment_started_before_its_seam_measures_what_a_whole_pass_does(
    clip_model: Path, overlap: int, converged: bool, tmp_path: Path
) -> None:
    """Tolerances: the pose within a quarter pixel in the first group after the seam, and
    the observations Y within the filters' noise floor (MIN_NOISE, RMS): a difference
    below it is one the filters cannot tell from measurement noise. A tracker that
    acquires the face at the seam itself (no overlap) is 1.7 px and 0.015 off."""
    model = load_model(clip_model)
    sequential, _, _ = measure_video(VIDEO, model, TrackOptions(quiet=True))
    (segment,) = [s for s in segments.plan(120, 2, overlap) if s.seam == SEAM]
    store = RowStore(tmp_path / "rows", list(sequential.columns[3:]), SEAM - segment.begin)
    measure_rows(open_video(VIDEO), model, TrackOptions(quiet=True), ITS_SIZE, store.append,
                 segment.begin, segment.stop)
    part = StoredTable([store]).frame()
    pose, y = pose_and_y(sequential.iloc[SEAM:])
    part_pose, part_y = pose_and_y(part)
    pose_error = np.abs(part_pose - pose)[:GROUP].max()
    y_rms = np.sqrt(np.nanmean((part_y - y) ** 2))
    assert (pose_error < 0.25 and y_rms < MIN_NOISE) == converged, (pose_error, y_rms)


def joined(video: Path, model: TrackModel, options: TrackOptions,
           plan: list[segments.Segment], directory: Path) -> pd.DataFrame:
    """:func:`segments.measure_segments`'s table, in memory."""
    directory.mkdir()
    table, fps, shortfall = segments.measure_segments(video, model, options, plan, ITS_SIZE,
                                                      directory)
    frame = table.frame()
    frame.attrs.update(fps=fps, shortfall=shortfall)
    return frame


def test_joined_segments_from_worker_processes_are_the_whole_table_and_repeat(
    clip_model: Path, tmp_path: Path,
) -> None:
    model = load_model(clip_model)
    options = TrackOptions(quiet=True)
    sequential, fps, _ = measure_video(VIDEO, model, options)
    plan = segments.plan(120, 2, overlap=32)
    table = joined(VIDEO, model, options, plan, tmp_path / "a")
    assert table.attrs == {"fps": fps, "shortfall": None}
    assert list(table.columns) == list(sequential.columns)
    np.testing.assert_array_equal(table["frame"], np.arange(120))
    np.testing.assert_array_equal(table["timestamp"], sequential["timestamp"])
    pd.testing.assert_frame_equal(table.iloc[:SEAM], sequential.iloc[:SEAM], check_exact=True)
    (pose, y), (joined_pose, joined_y) = (pose_and_y(t.iloc[SEAM:]) for t in (sequential, table))
    assert np.abs(joined_pose - pose)[:GROUP].max() < 0.25  # the tolerances of the test above
    assert np.sqrt(np.nanmean((joined_y - y) ** 2)) < MIN_NOISE
    again = joined(VIDEO, model, options, plan, tmp_path / "b")
    pd.testing.assert_frame_equal(again, table, check_exact=True)  # deterministic


class OffByOnePool:
    """A pool whose one worker numbers the frames one lower than a whole pass, as a worker
    that passed over a damaged packet undecoded would (the packet gave no frame to a whole
    pass): it tracks, in this process, the segment one frame later than asked."""

    def apply_async(self, function, args):  # type: ignore[no-untyped-def]
        video, model, options, scale, segment, directory, columns = args
        later = segments.Segment(segment.begin + 1, segment.seam + 1, segment.stop)
        result = function(video, model, options, scale, later, directory, columns)
        return type("Result", (), {"get": lambda self: result})()

    def close(self) -> None: ...
    def terminate(self) -> None: ...
    def join(self) -> None: ...


def test_a_worker_numbering_its_frames_unlike_a_whole_pass_is_tracked_again(
    clip_model: Path, monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
) -> None:
    """The overlap's timestamps differ from those the first segment has for the same frames;
    the join tracks that segment again, decoding every frame before it, and the table is
    the one of clean workers."""
    model = load_model(clip_model)
    options = TrackOptions(quiet=True)
    plan = segments.plan(120, 2, overlap=32)
    clean = joined(VIDEO, model, options, plan, tmp_path / "clean")
    monkeypatch.setattr(segments, "_workers", lambda n, model_path=None: OffByOnePool())
    columns = list(clean.columns[3:])
    late, _ = segments._measure(VIDEO, model.path, options, ITS_SIZE, segments.Segment(
        plan[1].begin + 1, plan[1].seam + 1, None), tmp_path / "late", columns)
    first = RowStore(tmp_path / "first", columns)
    measure_rows(open_video(VIDEO), model, options, ITS_SIZE, first.append, 0, plan[1].seam)
    assert not segments._continues(first, plan[0], plan[1], late.skipped)
    table = joined(VIDEO, model, options, plan, tmp_path / "off")
    assert table.attrs["shortfall"] is None
    table.attrs.clear()
    clean.attrs.clear()
    pd.testing.assert_frame_equal(table, clean, check_exact=True)


def long_video(path: Path) -> Path:
    """The fixture clip four times over: 480 frames, two segments with ``--jobs 2``."""
    frames = [f[0].copy() for f, _ in open_video(VIDEO).batches(1)]
    with VideoSink(path, 30.0, (320, 240), codec="mp4v") as sink:
        for frame in frames * 4:
            sink.write(frame)
    return path


def test_workers_started_early_hold_the_model_and_are_the_ones_the_segments_take(
    tmp_path: Path, clip_model: Path,
) -> None:
    assert segment_pool.GROUP == GROUP
    long = long_video(tmp_path / "long.mp4")
    with segment_pool.started_early(long, clip_model, 2):
        assert segment_pool._early is not None
        pool = segment_pool._early[1]
        assert segment_pool.start(1, clip_model) is pool and segment_pool._early is None
    try:  # taken, so the block left it running: its worker loaded the model while it waited
        assert pool.apply(segment_pool.loaded, (clip_model,)).hash == load_model(clip_model).hash
    finally:
        pool.terminate()
        pool.join()
    with segment_pool.started_early(long, clip_model, 2):
        workers = [psutil.Process(p.pid) for p in segment_pool._early[1]._pool]  # type: ignore
    _, alive = psutil.wait_procs(workers, timeout=30)
    assert alive == [] and segment_pool._early is None  # nothing took it: ended with the block
    for video, jobs in ((long, 1), (VIDEO, None), (VIDEO, 2), (tmp_path / "none.mp4", 2)):
        with segment_pool.started_early(video, clip_model, jobs):  # one segment, or no video
            assert segment_pool._early is None


def test_segment_pool_imports_no_torch() -> None:
    """The command starts the workers before its own imports of the tracker."""
    code = ("import sys, facetrack_cli.pipeline.segment_pool; "
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'torch', 'kornia'}))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True).stdout
    assert out.strip() == "[]"


def test_workers_start_with_the_tracker_imported_by_their_server() -> None:
    """A worker is forked from the server that imported :data:`WORKER_MODULES` once, not
    started as an interpreter that imports them again; it is not this process's fork."""
    loaded = "set(__import__('sys').modules)"
    with segment_pool.worker_context().Pool(2) as pool:
        modules = pool.map(eval, [loaded] * 2)
        parents = set(pool.map(eval, ["__import__('os').getppid()"] * 2))
    assert all({*segment_pool.WORKER_MODULES, "torch"} <= m for m in modules)
    assert os.getpid() not in parents


def test_the_workers_server_ignores_ctrl_c_from_its_start() -> None:
    """The server starts with SIGINT ignored (a terminal's Ctrl-C reaches the whole group,
    and would print a traceback from the server's imports), and so do its workers before
    any initializer of theirs runs."""
    with segment_pool.worker_context().Pool(1) as pool:
        handler = pool.apply(eval, ("__import__('signal').getsignal(2)",))
    assert handler == signal.SIG_IGN
    assert signal.getsignal(signal.SIGINT) is not signal.SIG_IGN  # this process's is back


def test_a_ctrl_c_while_the_server_starts_is_this_processs(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from multiprocessing import forkserver

    start = forkserver.ensure_running
    seen: list[int] = []

    def interrupted_start() -> None:
        start()
        os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(forkserver, "ensure_running", interrupted_start)
    previous = signal.signal(signal.SIGINT, lambda number, frame: seen.append(number))
    try:
        segment_pool.worker_context()
    finally:
        signal.signal(signal.SIGINT, previous)
    assert seen == [signal.SIGINT]
    assert segment_pool.SERVER_VARIABLE not in os.environ  # only the server's start had it


def test_ctrl_c_ends_the_workers_and_exits_in_one_line(tmp_path: Path, clip_model: Path) -> None:
    """Provably mid-run: the process is stopped (SIGSTOP) once it has a worker, sent SIGINT
    and continued; then it and every worker it had are gone, with the one-line message."""
    long = long_video(tmp_path / "long.mp4")
    csv = tmp_path / "states.csv"
    process = subprocess.Popen(
        [sys.executable, "-m", "facetrack_cli", "track", str(long), "-m", str(clip_model),
         "-o", str(csv), "--jobs", "2"],
        cwd=tmp_path, env={**os.environ, "OMP_NUM_THREADS": "1"}, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        watched = psutil.Process(process.pid)
        deadline = time.monotonic() + 120
        while not (workers := watched.children(recursive=True)):
            assert process.poll() is None, process.communicate()
            assert time.monotonic() < deadline, "no worker was started"
            time.sleep(0.01)
        process.send_signal(signal.SIGSTOP)
        assert process.poll() is None and not csv.exists()
        stdout, stderr = interrupt_stopped(process)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 1, (stdout, stderr)
    assert stderr.strip().splitlines() == ["facetrack: interrupted; nothing was written"], stderr
    _, alive = psutil.wait_procs(workers, timeout=30)
    assert not alive and not csv.exists()
