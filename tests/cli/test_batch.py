"""``facetrack track --out-dir`` on Dask: a ``LocalCluster`` of worker processes (``--jobs``)
and a real ``dask scheduler`` with two ``dask worker`` processes, one of them killed while it
provably runs a task. The outputs must be the bytes of a sequential run of each video."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import distributed
import numpy as np
import pandas as pd
import psutil
import pytest
from support.processes import killed_on_exit
from support.video import first_frames

from facetrack_cli.io.states import read_exr_attributes, read_states
from facetrack_cli.io.video import VideoSink

Facetrack = Callable[..., Any]  # the `facetrack` fixture of conftest.py
ROOT = Path(__file__).resolve().parents[2]
CLIP = ROOT / "fixtures" / "clip"
VIDEO = CLIP / "video.mp4"
BAD = ROOT / "fixtures" / "bad"
FRAMES = 120  # fixtures/clip/README.md: the clip's length
WAIT = 120  # seconds: bound of every wait, so that a broken run fails instead of hanging


def corpus(folder: Path, names: list[str]) -> list[Path]:
    """Copies of the fixture clip under ``names`` (``.mkv``: the undecodable fixture)."""
    folder.mkdir()
    for name in names:
        source = BAD / "not_a_video.mkv" if name.endswith(".mkv") else VIDEO
        shutil.copy(source, folder / name)
    return [folder / n for n in names]


def batch_rows(path: Path) -> dict[str, dict[str, str]]:
    """batch.csv read with the csv module, by video."""
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        assert reader.fieldnames == ["video", "frames", "success_rate", "mean_confidence",
                                     "frame_scale", "seconds", "status", "error"]  # fmt: skip
        return {row["video"]: row for row in reader}


def partials(folder: Path) -> list[str]:
    """Temporary (hidden) files left in ``folder``."""
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


@pytest.fixture(scope="module")
def sequential(
    tmp_path_factory: pytest.TempPathFactory, facetrack: Facetrack, clip_model: Path
) -> Callable[[Path], tuple[Path, Path]]:
    """``reference(video)``: the CSV and EXR written by ``facetrack track VIDEO -o --exr``,
    the one-video command, run here in this process."""
    out = tmp_path_factory.mktemp("sequential")

    def reference(video: Path) -> tuple[Path, Path]:
        csv_path, exr_path = out / f"{video.stem}.csv", out / f"{video.stem}.exr"
        if not csv_path.exists():
            outcome = facetrack("track", video, "-m", clip_model, "-o", csv_path,
                                "--exr", exr_path, "--quiet", "--force")  # fmt: skip
            assert outcome.code == 0, outcome.stderr
        return csv_path, exr_path

    return reference


def test_local_cluster_gives_sequential_bytes_and_a_broken_video_fails_alone(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path, sequential: Any
) -> None:
    videos = corpus(tmp_path / "in", ["a.mp4", "b.mp4", "c.mkv"])
    out = tmp_path / "states"
    outcome = facetrack("track", *videos, "-m", clip_model, "--out-dir", out, "--jobs", "2",
                        "--quiet")  # fmt: skip
    outcome.assert_refused("1 of 3 videos failed")
    lines = outcome.stdout.splitlines()
    assert [line.split()[:2] for line in lines[:3]] == [
        ["ok", str(videos[0])], ["ok", str(videos[1])], ["failed", str(videos[2])]]
    assert "c.mkv" in lines[2] and "not a video" in lines[2]
    assert lines[3:] == ["3 videos: 2 ok, 1 failed", f"wrote {out / 'batch.csv'}"]
    assert sorted(p.name for p in out.iterdir()) == [
        "a.csv", "a.exr", "b.csv", "b.exr", "batch.csv"]
    for video in videos[:2]:
        csv_path, exr_path = sequential(video)
        assert (out / f"{video.stem}.csv").read_bytes() == csv_path.read_bytes()
        assert (out / f"{video.stem}.exr").read_bytes() == exr_path.read_bytes()

    # --jobs 1 runs in this process, with the same bytes
    alone = facetrack("track", *videos[:2], "-m", clip_model, "--out-dir", tmp_path / "one",
                      "--quiet")  # fmt: skip
    assert alone.code == 0, alone.stderr
    for name in ("a.csv", "a.exr", "b.csv", "b.exr"):
        assert (tmp_path / "one" / name).read_bytes() == (out / name).read_bytes()

    rows = batch_rows(out / "batch.csv")
    assert list(rows) == [str(v) for v in videos]
    states = pd.read_csv(out / "a.csv")
    for video in videos[:2]:
        row = rows[str(video)]
        assert row["status"] == "ok" and row["error"] == ""
        assert int(row["frames"]) == FRAMES == len(states)
        assert float(row["success_rate"]) == pytest.approx(states["success"].mean(), abs=5e-5)
        assert float(row["mean_confidence"]) == pytest.approx(states["confidence"].mean(),
                                                              abs=5e-5)  # fmt: skip
        assert float(row["seconds"]) > 0
        assert row["frame_scale"] == "1"  # the clip at its model's size: not resized
    bad = rows[str(videos[2])]
    assert bad["status"] == "failed" and "not a video" in bad["error"]
    assert bad["frames"] == bad["success_rate"] == bad["frame_scale"] == bad["seconds"] == ""

    stamps = {p.name: p.stat().st_mtime_ns for p in out.glob("[ab].*")}
    again = facetrack("track", *videos, "-m", clip_model, "--out-dir", out, "--jobs", "2",
                      "--quiet")  # fmt: skip
    again.assert_refused("1 of 3 videos failed")
    assert [line.split()[0] for line in again.stdout.splitlines()[:3]] == [
        "skipped", "skipped", "failed"]
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("[ab].*")} == stamps
    rows = batch_rows(out / "batch.csv")
    assert [r["status"] for r in rows.values()] == ["skipped", "skipped", "failed"]
    assert rows[str(videos[0])]["frames"] == str(FRAMES) and rows[str(videos[0])]["seconds"] == ""
    assert rows[str(videos[0])]["frame_scale"] == "1"  # from the EXR kept
    assert partials(out) == []


def long_videos(folder: Path, names: list[str]) -> list[Path]:
    """40 s copies of the fixture clip: tracking one takes seconds."""
    folder.mkdir()
    frames = first_frames(VIDEO, FRAMES)
    for name in names:
        with VideoSink(folder / name, 30.0, (320, 240), codec="mp4v") as sink:
            for frame in frames * 10:
                sink.write(frame)
    return [folder / n for n in names]


def two_long_videos_tracked(tmp_path: Path, clip_model: Path
                            ) -> tuple[list[Path], Path, subprocess.Popen[str]]:
    """Two :func:`long_videos`, the output folder, and ``facetrack track A B --out-dir OUT
    --jobs 2`` started on them (a local cluster of two workers)."""
    videos = long_videos(tmp_path / "in", ["a.mp4", "b.mp4"])
    out = tmp_path / "states"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    run = start("-m", "facetrack_cli", "track", *map(str, videos), "-m", str(clip_model),
                "--out-dir", str(out), "--jobs", "2", env=env, cwd=tmp_path)  # fmt: skip
    return videos, out, run


def test_ctrl_c_cancels_the_tasks_and_leaves_no_partial_output(
    tmp_path: Path, clip_model: Path
) -> None:
    videos, out, run = two_long_videos_tracked(tmp_path, clip_model)
    family: list[psutil.Process] = []
    try:
        client = psutil.Process(run.pid)
        deadline = time.monotonic() + WAIT
        while not any(f.path in map(str, videos) for p in client.children(True)
                      for f in _open_files(p)):  # fmt: skip
            assert run.poll() is None, run.communicate()
            assert time.monotonic() < deadline, "no worker ever opened a video"
            time.sleep(0.05)
        # a worker is tracking: freeze the cluster, so that no task can finish, and see
        # that none has (no output), then interrupt the client as Ctrl-C would
        family = client.children(True)
        for p in family:
            p.suspend()
        assert not out.exists() or not any(out.glob("*.csv"))
        run.send_signal(signal.SIGINT)
        for p in family:
            p.resume()
        _, stderr = run.communicate(timeout=WAIT)
    finally:
        for p in family:
            with contextlib.suppress(psutil.NoSuchProcess):
                p.resume()
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 1, stderr
    assert stderr.strip().splitlines() == [
        "facetrack: error: interrupted; 0 of 2 videos had finished, the others were "
        f"cancelled; finished videos keep their outputs in {out}"]
    _, alive = psutil.wait_procs(family, timeout=WAIT)
    assert alive == [], "the local cluster outlived the command"
    assert partials(out) == [] and not (out / "batch.csv").exists()
    for csv_path in out.glob("*.csv"):  # a task that ran on after the interrupt is whole
        assert len(read_states(csv_path)) == len(read_states(csv_path.with_suffix(".exr")))


def test_ctrl_c_while_the_cluster_starts_gives_one_line(
    tmp_path: Path, clip_model: Path
) -> None:
    """A Ctrl-C as the first worker process appears (the local cluster half started): one
    line, exit 1, no traceback from Dask or from the workers then starting, no process left
    behind, nothing written. Not stopped first (SIGSTOP) as the other Ctrl-C tests do: the
    defect was a race with the workers then starting, which run on while the command is
    stopped."""
    _, out, run = two_long_videos_tracked(tmp_path, clip_model)
    with killed_on_exit(run):
        client = psutil.Process(run.pid)
        deadline = time.monotonic() + WAIT
        # the workers fork from the server the command starts first: the server's child
        while not any(p.ppid() != run.pid for p in _children(client)):
            assert run.poll() is None, run.communicate()
            assert time.monotonic() < deadline, "no worker process ever started"
            time.sleep(0.01)
        family = _children(client)
        run.send_signal(signal.SIGINT)
        _, stderr = run.communicate(timeout=WAIT)
    assert run.returncode == 1, stderr
    lines = stderr.strip().splitlines()
    # held until the cluster has started, the interrupt ends it before any task, or it
    # lands as the tasks begin
    assert len(lines) == 1 and lines[0] in (
        "facetrack: interrupted; nothing was written",
        "facetrack: error: interrupted; 0 of 2 videos had finished, the others were "
        f"cancelled; finished videos keep their outputs in {out}"), stderr
    _, alive = psutil.wait_procs(family, timeout=WAIT)
    assert alive == [], "a process of the cluster outlived the command"
    assert not out.exists() or (partials(out) == [] and not any(out.glob("*.csv")))


def _children(process: psutil.Process) -> list[psutil.Process]:
    with contextlib.suppress(psutil.NoSuchProcess):
        return process.children(recursive=True)
    return []


def _open_files(process: psutil.Process) -> list[Any]:
    try:
        return process.open_files()
    except psutil.Error:  # it ended, or is not ours to look into
        return []


# --- a real cluster ---------------------------------------------------------------------------


def start(*args: str, env: dict[str, str], cwd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, *args], env=env, cwd=cwd, text=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip


def stop(process: subprocess.Popen[str]) -> None:
    """End ``process`` and every process it started (a worker's nanny and worker)."""
    try:
        family = [psutil.Process(process.pid), *psutil.Process(process.pid).children(True)]
    except psutil.NoSuchProcess:
        family = []
    for p in family:
        with contextlib.suppress(psutil.NoSuchProcess):
            p.send_signal(signal.SIGCONT)
            p.terminate()
    _, alive = psutil.wait_procs(family, timeout=30)
    for p in alive:
        with contextlib.suppress(psutil.NoSuchProcess):
            p.kill()
    process.wait(timeout=30)


@pytest.fixture
def cluster(tmp_path: Path) -> Iterator[str]:
    """A ``dask scheduler`` on 127.0.0.1 (its port chosen free by the system and read from
    its scheduler file) and two ``dask worker`` processes of one thread; the address once
    both workers have registered."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    info = tmp_path / "scheduler.json"
    processes = [start("-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
                       "--no-dashboard", "--scheduler-file", str(info),
                       env=env, cwd=tmp_path)]  # fmt: skip
    try:
        deadline = time.monotonic() + WAIT
        while not info.exists() or not info.read_text().strip().endswith("}"):
            assert processes[0].poll() is None, processes[0].communicate()
            assert time.monotonic() < deadline, "the scheduler never wrote its address"
            time.sleep(0.1)
        address = json.loads(info.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for _ in range(2):
            processes.append(start("-m", "dask", "worker", address, "--nthreads", "1",
                                   "--nworkers", "1", "--no-dashboard", "--host", "127.0.0.1",
                                   env=env, cwd=tmp_path))  # fmt: skip
        with distributed.Client(address, timeout=WAIT) as client:
            client.wait_for_workers(2, timeout=WAIT)
        yield address
    finally:
        for process in reversed(processes):
            stop(process)


def executing(client: distributed.Client) -> dict[str, list[str]]:
    """Keys of the tasks each worker is running right now (its own state, not the
    scheduler's plan)."""

    def running(dask_worker: distributed.Worker) -> list[str]:
        return [str(ts.key) for ts in dask_worker.state.executing]

    return client.run(running)  # type: ignore[no-any-return]


def test_a_worker_killed_mid_task_is_replaced_and_outputs_are_complete(
    tmp_path: Path, clip_model: Path, cluster: str, sequential: Any
) -> None:
    stems = [f"take{i}" for i in range(4)]
    videos = corpus(tmp_path / "in", [f"{s}.mp4" for s in stems])
    out = tmp_path / "states"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    run = start("-m", "facetrack_cli", "track", *map(str, videos), "-m", str(clip_model),
                "--out-dir", str(out), "--scheduler", cluster, "--quiet",
                env=env, cwd=tmp_path)  # fmt: skip
    killed = None
    try:
        with distributed.Client(cluster, timeout=WAIT) as client:
            deadline = time.monotonic() + WAIT
            while killed is None:
                assert run.poll() is None, ("the run ended before a worker was killed",
                                            run.communicate())  # fmt: skip
                assert time.monotonic() < deadline, "no worker was ever seen running a task"
                for worker, keys in executing(client).items():
                    if not keys:
                        continue
                    pid = client.run(os.getpid, workers=[worker])[worker]
                    victim = psutil.Process(pid)
                    victim.suspend()  # frozen: its task can neither finish nor write
                    stem = next(s for s in stems if keys[0].startswith(f"track-{s}-"))
                    if all((out / f"{stem}.{ext}").exists() for ext in ("csv", "exr")):
                        victim.resume()  # it finished just before; try another one
                        continue
                    victim.kill()
                    killed = stem
                    break
                time.sleep(0.05)
        _, stderr = run.communicate(timeout=3 * WAIT)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    rows = batch_rows(out / "batch.csv")
    assert run.returncode == 0, (stderr, [r["error"] for r in rows.values()])
    assert [rows[str(v)]["status"] for v in videos] == ["ok"] * len(videos)
    # one sequential run for all: a CSV holds no source path, and an EXR differs from
    # another video's only in its "source" attribute
    csv_path, reference = sequential(VIDEO)
    for video in videos:
        assert (out / f"{video.stem}.csv").read_bytes() == csv_path.read_bytes(), video
        exr = out / f"{video.stem}.exr"
        pd.testing.assert_frame_equal(read_states(exr), read_states(reference))
        attributes, expected = read_exr_attributes(exr), read_exr_attributes(reference)
        assert attributes.pop("source") == str(video.resolve())
        del expected["source"]
        np.testing.assert_equal(attributes, expected)
    assert partials(out) == []
    assert killed in stems


def test_local_workers_start_with_their_tasks_modules_imported() -> None:
    """A local cluster's workers are forked from facetrack's server, which imported what
    the tasks run, torch among it, not spawned to import it each."""
    from facetrack_cli.pipeline.cluster import connect
    from facetrack_cli.pipeline.segment_pool import WORKER_MODULES

    code = "{m for m in __import__('sys').modules}"
    with connect(2) as client:
        assert client is not None
        loaded = client.run(eval, code)
    assert len(loaded) == 2
    for modules in loaded.values():
        assert {*WORKER_MODULES, "torch"} <= modules


def test_a_run_in_one_process_does_not_import_dask() -> None:
    """The batch and corpus runners import Dask only when a cluster is used (one job and no
    scheduler run in this process): checked in a fresh interpreter's ``sys.modules``."""
    code = ("import sys, facetrack_cli.pipeline.batch, facetrack_cli.pipeline.corpus; "
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'dask', 'distributed'}))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True).stdout
    assert out.strip() == "[]"


def test_a_scheduler_where_nothing_listens_fails_in_one_line_naming_it(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path
) -> None:
    """A real Dask client against a local port the system just gave out and nothing holds
    (``tests/pipeline/test_cluster.py`` checks the timeout it is given)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        address = f"tcp://127.0.0.1:{s.getsockname()[1]}"
    out = tmp_path / "states"
    outcome = facetrack("track", VIDEO, "-m", clip_model, "--out-dir", out,
                        "--scheduler", address, "--quiet")
    outcome.assert_refused(f"--scheduler {address}: cannot connect within")
    assert outcome.code == 1 and (not out.exists() or list(out.iterdir()) == [])
