"""``facetrack track`` end to end on the fixture clip: the state files read back, accuracy
against the clip's truth, refusals and an interrupted run (many videos on Dask:
test_batch.py)."""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import OpenImageIO as oiio  # noqa: N813 (its documented alias)
import pandas as pd
import psutil
import pytest
from support.accuracy import mean_r
from support.processes import interrupt_stopped
from support.video import first_frames

from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.interp.rbf import RBFNetwork
from facetrack_cli.io.bundle import load_bundle, save_bundle
from facetrack_cli.io.states import read_exr_attributes, read_states
from facetrack_cli.io.video import VideoSink

Facetrack = Callable[..., Any]  # the `facetrack` fixture of conftest.py
FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"
CLIP = FIXTURES / "clip"
VIDEO = CLIP / "video.mp4"
BAD = FIXTURES / "bad"
REGIONS = ("brows", "eye_l", "eye_r", "mouth", "face")

#: Mean Pearson r between x.* and truth a.* over the muscles that move in the fixture clip
#: (all 17), measured with the default (local-template) model on the fixture of 2026-12-13
#: (renderer of 59998e1): none 0.945, ctkf 0.943, predictive 0.940, smooth 0.931. The
#: thresholds leave a margin of 0.05–0.06 below that.
MIN_MEAN_R = {"none": 0.89, "ctkf": 0.89, "predictive": 0.88, "smooth": 0.87}


def decode_count(video: Path) -> int:
    """How many frames OpenCV's FFmpeg backend decodes from ``video``."""
    capture = cv2.VideoCapture(str(video), cv2.CAP_FFMPEG)
    n = 0
    while capture.grab():
        n += 1
    capture.release()
    return n


@pytest.fixture(scope="module")
def truth() -> pd.DataFrame:
    return pd.read_csv(CLIP / "truth.csv")


@pytest.fixture(scope="module")
def tracked(
    tmp_path_factory: pytest.TempPathFactory, facetrack: Facetrack, clip_model: Path
) -> tuple[Path, Path]:
    """The fixture clip tracked once with the default filter: (CSV, EXR)."""
    out = tmp_path_factory.mktemp("tracked")
    csv, exr = out / "states.csv", out / "states.exr"
    outcome = facetrack("track", VIDEO, "-m", clip_model, "-o", csv, "--exr", exr, "--quiet")
    assert outcome.code == 0, outcome.stderr
    assert outcome.stdout.splitlines() == [f"wrote {csv}", f"wrote {exr}"]
    return csv, exr


def test_csv_columns_and_rows(tracked: tuple[Path, Path], clip_model: Path) -> None:
    states = pd.read_csv(tracked[0])
    templates = load_bundle(clip_model)[0]["templates"]
    columns = list(states.columns)
    k = len(MUSCLE_NAMES)
    assert columns[:4] == ["frame", "timestamp", "success", "confidence"]
    assert columns[4 : 4 + k] == [f"x.{m}" for m in MUSCLE_NAMES]
    expected = {f"y.{m}" for m in MUSCLE_NAMES}
    expected |= {f"score.{t}" for t in templates}
    expected |= {f"peak.{t}.{c}" for t in templates for c in "xy"}
    expected |= {f"roi.{r}.{c}" for r in REGIONS for c in "xywh"}
    rest = set(columns[4 + k :])
    assert expected <= rest
    assert all(c.startswith("pose.") for c in rest - expected)
    n = decode_count(VIDEO)
    assert len(states) == n == 120
    assert states["frame"].tolist() == list(range(n))
    np.testing.assert_allclose(states["timestamp"], np.arange(n) / 30.0, atol=1e-3)
    assert set(states["success"].unique()) <= {0, 1}
    assert states["confidence"].between(0, 1).all()


def test_tracked_rois_follow_the_truth(tracked: tuple[Path, Path], truth: pd.DataFrame) -> None:
    states = pd.read_csv(tracked[0])
    assert states["success"].all()
    for region in REGIONS:  # box centres, pixels (measured mean errors ≤ 3.7 px)
        for pos, size in (("x", "w"), ("y", "h")):
            tracked_centre = states[f"roi.{region}.{pos}"] + states[f"roi.{region}.{size}"] / 2
            true_centre = truth[f"roi.{region}.{pos}"] + truth[f"roi.{region}.{size}"] / 2
            assert np.abs(tracked_centre - true_centre).mean() < 6.0, (region, pos)


@pytest.mark.parametrize("kind", sorted(MIN_MEAN_R))
def test_estimates_correlate_with_the_truth(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path, truth: pd.DataFrame, kind: str
) -> None:
    csv = tmp_path / "states.csv"
    csv.write_text("an older run\n")  # --force replaces it
    outcome = facetrack("track", VIDEO, "-m", clip_model, "-o", csv, "--filter", kind,
                        "--force", "--quiet")  # fmt: skip
    assert outcome.code == 0, outcome.stderr
    states = pd.read_csv(csv)
    assert states["success"].all()
    r = mean_r(states, truth)
    assert r > MIN_MEAN_R[kind], f"{kind}: mean r {r:.3f}"


def test_exr_round_trip(tracked: tuple[Path, Path], clip_model: Path) -> None:
    csv, exr = tracked
    table = pd.read_csv(csv)
    back = read_states(exr)
    assert list(back.columns) == list(table.columns)
    pd.testing.assert_frame_equal(
        back.astype(np.float64), table.astype(np.float32).astype(np.float64), check_exact=True
    )
    attributes = read_exr_attributes(exr)
    assert list(attributes["muscles"]) == list(MUSCLE_NAMES)

    # an independent reader sees the same channels, values and header
    image = oiio.ImageInput.open(str(exr))
    assert image is not None, oiio.geterror()
    spec = image.spec()
    pixels = image.read_image(oiio.FLOAT)
    image.close()
    assert pixels is not None
    assert (spec.width, spec.height) == (len(table), 1)
    assert sorted(spec.channelnames) == sorted(table.columns)
    for j, name in enumerate(spec.channelnames):
        np.testing.assert_array_equal(pixels[0, :, j], table[name].to_numpy(np.float32))
    assert spec.getattribute("compression") == "zip"
    assert [a.type for a in spec.extra_attribs if a.name == "fps"] == [oiio.TypeDesc("double")]
    assert spec.getattribute("fps") == pytest.approx(30.0)
    # the factor the frames were resized by: none for the clip at its model's size
    assert [a.type for a in spec.extra_attribs if a.name == "frame_scale"] == [
        oiio.TypeDesc("double")]
    assert spec.getattribute("frame_scale") == 1.0 == attributes["frame_scale"][0]
    assert list(spec.getattribute("muscles")) == list(MUSCLE_NAMES)
    assert spec.getattribute("model_hash") == attributes["model_hash"]
    assert spec.getattribute("model_hash") == hashlib.sha256(clip_model.read_bytes()).hexdigest()
    assert spec.getattribute("source") == str(VIDEO)


# --- many videos ---------------------------------------------------------------------------


def test_another_process_writes_the_same_bytes(
    tracked: tuple[Path, Path], clip_model: Path, tmp_path: Path
) -> None:
    """Same inputs, same bytes: the clip tracked again in a fresh process (another hash
    seed, its own thread pools and allocations) gives the CSV and EXR of the run above."""
    csv, exr = tmp_path / "states.csv", tmp_path / "states.exr"
    done = subprocess.run(
        [sys.executable, "-m", "facetrack_cli", "track", str(VIDEO), "-m", str(clip_model),
         "-o", str(csv), "--exr", str(exr), "--quiet"],
        env={**os.environ, "PYTHONHASHSEED": "12345"}, capture_output=True, text=True,
        timeout=600, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert csv.read_bytes() == tracked[0].read_bytes()
    assert exr.read_bytes() == tracked[1].read_bytes()


def test_out_dir_refuses_videos_whose_outputs_collide(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path
) -> None:
    for folder in ("one", "two"):
        (tmp_path / folder).mkdir()
        shutil.copy(VIDEO, tmp_path / folder / "take.mp4")
    out = tmp_path / "states"
    outcome = facetrack("track", tmp_path / "one" / "take.mp4", tmp_path / "two" / "take.mp4",
                        "-m", clip_model, "--out-dir", out, "--quiet")  # fmt: skip
    outcome.assert_refused("stem")
    assert not out.exists() or list(out.iterdir()) == []


# --- refusals ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("video", "words"),
    [
        (BAD / "not_a_video.mkv", ["not a video"]),
        (BAD / "zero_bytes.mkv", ["empty"]),
        (BAD / "no_frames.mkv", ["no decodable"]),
        (BAD / "images_empty", ["no images"]),
        (BAD / "images_unreadable", ["frame0.png", "not an image"]),
        (BAD / "images_mixed_sizes", ["frame10.png", "same size"]),
        (BAD / "frame_too_small.mkv", ["frame size 24x12", "under 16 px"]),
        (BAD / "face_too_small.mkv", ["the face is 30x43 px after the factor 1",
                                      "smaller than the model's smallest template, 40x28 px"]),
    ],
)
def test_bad_videos_are_refused(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path, video: Path, words: list[str]
) -> None:
    csv = tmp_path / "states.csv"
    outcome = facetrack("track", video, "-m", clip_model, "-o", csv, "--exr",
                        tmp_path / "states.exr", "--quiet")  # fmt: skip
    outcome.assert_refused(video.name, *words)
    assert list(tmp_path.iterdir()) == []


@pytest.fixture
def truncated_take(tmp_path: Path) -> tuple[Path, int]:
    """A 30-frame HuffYUV take cut to 55 % of its bytes, and how many frames OpenCV decodes."""
    whole = tmp_path / "whole.mkv"
    with VideoSink(whole, 30.0, (320, 240), codec="huffyuv") as sink:
        for frame in first_frames(VIDEO, 30):
            sink.write(frame)
    truncated = tmp_path / "in" / "truncated.mkv"
    truncated.parent.mkdir()
    data = whole.read_bytes()
    truncated.write_bytes(data[: int(0.55 * len(data))])
    whole.unlink()
    n = decode_count(truncated)
    assert 0 < n < 29
    return truncated, n


def test_truncated_video_fails_and_keeps_partial_states(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path, truncated_take: tuple[Path, int]
) -> None:
    video, n = truncated_take
    csv, exr = tmp_path / "states.csv", tmp_path / "states.exr"
    outcome = facetrack("track", video, "-m", clip_model, "-o", csv, "--exr", exr, "--quiet")
    outcome.assert_refused(str(video), f"decoding stopped at frame {n} of 30",
                           "truncated or damaged", "states.partial.csv", "states.partial.exr")
    assert outcome.code == 1
    assert not csv.exists() and not exr.exists()
    partial = pd.read_csv(tmp_path / "states.partial.csv")
    assert len(partial) == n and partial["success"].all()
    assert len(read_states(tmp_path / "states.partial.exr")) == n


def test_allow_truncated_writes_the_states_as_asked(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path, truncated_take: tuple[Path, int]
) -> None:
    video, n = truncated_take
    csv, exr = tmp_path / "states.csv", tmp_path / "states.exr"
    outcome = facetrack("track", video, "-m", clip_model, "-o", csv, "--exr", exr,
                        "--allow-truncated", "--quiet")
    assert outcome.code == 0, outcome.stderr
    message = f"{video}: decoding stopped at frame {n} of 30 (truncated or damaged file)"
    assert f"warning: {message}" in outcome.stderr
    assert len(pd.read_csv(csv)) == n
    assert read_exr_attributes(exr)["truncated"] == message


def test_out_dir_marks_a_truncated_video_failed(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path
) -> None:
    out = tmp_path / "states"
    # fixtures/bad/truncated.mkv: the first half of a 16-frame FFV1 clip, 7 frames decode
    outcome = facetrack("track", BAD / "truncated.mkv", VIDEO, "-m", clip_model, "--out-dir", out,
                        "--quiet")
    assert outcome.code == 1
    lines = outcome.stdout.splitlines()
    assert lines[0].startswith("failed") and "decoding stopped at frame 7 of 16" in lines[0]
    assert lines[1].startswith("ok")
    assert sorted(p.name for p in out.iterdir()) == [
        "batch.csv", "truncated.partial.csv", "truncated.partial.exr", "video.csv", "video.exr"]
    batch = pd.read_csv(out / "batch.csv", keep_default_na=False)
    assert batch["status"].tolist() == ["failed", "ok"]
    assert "decoding stopped at frame 7 of 16" in batch["error"][0]


@pytest.mark.parametrize(
    ("bundle", "words"),
    [
        (BAD / "corrupt_bundle.ftm", ["not a zip"]),
        (BAD / "tampered_bundle.ftm", ["SHA-256"]),
        (BAD / "bundle_forged_size.ftm", ["arrays/weights.npy", "24 bytes", "3,000,000,128"]),
        (BAD / "bundle_deep_manifest.ftm", ["manifest.json", "nested 2000 levels"]),
        (BAD / "bundle_big_directory.ftm", ["directory", "67,108,864"]),
    ],
)
def test_corrupt_bundles_are_refused(
    facetrack: Facetrack, tmp_path: Path, bundle: Path, words: list[str]
) -> None:
    outcome = facetrack("track", VIDEO, "-m", bundle, "-o", tmp_path / "s.csv", "--quiet")
    outcome.assert_refused(str(bundle), *words)
    assert list(tmp_path.iterdir()) == []


def test_a_bundle_that_is_not_a_model_is_refused(facetrack: Facetrack, tmp_path: Path) -> None:
    other = tmp_path / "other.ftm"  # a sound bundle, but not of a model
    save_bundle(other, {"kind": "something-else"}, {"a": np.zeros(3)})
    outcome = facetrack("track", VIDEO, "-m", other, "-o", tmp_path / "s.csv", "--quiet")
    outcome.assert_refused(str(other), "not a facetrack model")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.ftm"]


def resaved(model: Path, target: Path, change: Callable[[dict[str, Any]], None]) -> Path:
    """``model`` saved again to ``target`` with its arrays changed in place by ``change``."""
    manifest, arrays = load_bundle(model)
    change(arrays)
    content = {k: v for k, v in manifest.items()
               if k not in ("schema_version", "facetrack_version", "created_by", "arrays")}
    save_bundle(target, content, arrays)
    return target


def test_a_bundle_without_solved_networks_tracks_the_same(
    facetrack: Facetrack, tracked: tuple[Path, Path], clip_model: Path, tmp_path: Path
) -> None:
    """A bundle written before they carried their networks' solved systems: the networks
    are solved on load, and the states are the same bytes."""
    def strip(arrays: dict[str, Any]) -> None:
        solved = [k for k in arrays if k.rsplit(".", 1)[-1] in RBFNetwork.SOLUTION]
        assert solved  # the fixture's bundle has them
        for key in solved:
            del arrays[key]

    older = resaved(clip_model, tmp_path / "older.ftm", strip)
    csv = tmp_path / "states.csv"
    outcome = facetrack("track", VIDEO, "-m", older, "-o", csv, "--quiet")
    assert outcome.code == 0, outcome.stderr
    assert csv.read_bytes() == tracked[0].read_bytes()


def test_a_solution_that_does_not_fit_its_network_is_refused(
    facetrack: Facetrack, clip_model: Path, tmp_path: Path
) -> None:
    def cut(arrays: dict[str, Any]) -> None:
        arrays["rbf.mouth.coeffs"] = arrays["rbf.mouth.coeffs"][:-1]

    bad = resaved(clip_model, tmp_path / "bad.ftm", cut)
    outcome = facetrack("track", VIDEO, "-m", bad, "-o", tmp_path / "s.csv", "--quiet")
    outcome.assert_refused(str(bad), "incomplete model bundle", "do not match")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.ftm"]


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["-m", "{tmp}/missing.ftm", "-o", "{tmp}/s.csv"], "missing.ftm"),
        (["-o", "{tmp}/s.csv"], "--model"),
        (["-m", "{model}"], "-o"),
        (["-m", "{model}", "-o", "{tmp}/s.csv", "--out-dir", "{tmp}/states"], "--out-dir"),
        (["-m", "{model}", "--out-dir", "{tmp}/states", "--jobs", "0"], "--jobs"),
        (["-m", "{model}", "-o", "{tmp}/s.csv", "--scheduler", "tcp://127.0.0.1:1"],
         "--scheduler"),
        (["-m", "{model}", "-o", "{tmp}/s.csv", "--filter", "kalman"], "--filter"),
    ],
)
def test_usage_errors(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path, args: list[str], option: str
) -> None:
    args = [a.format(tmp=tmp_path, model=clip_model) for a in args]
    outcome = facetrack("track", VIDEO, *args, "--quiet")
    assert outcome.code == 2 and "Traceback" not in outcome.stderr, outcome.stderr
    errors = [line for line in outcome.stderr.splitlines()
              if line.startswith(("Error:", "facetrack: error:"))]  # fmt: skip
    assert len(errors) == 1 and option in errors[0], outcome.stderr
    assert list(tmp_path.iterdir()) == []


def test_several_videos_need_out_dir(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path
) -> None:
    outcome = facetrack("track", VIDEO, VIDEO, "-m", clip_model, "-o", tmp_path / "s.csv")
    outcome.assert_refused("--out-dir")
    assert list(tmp_path.iterdir()) == []


def test_existing_output_without_force_is_refused_and_kept(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path
) -> None:
    csv = tmp_path / "states.csv"
    csv.write_text("mine\n")
    outcome = facetrack("track", VIDEO, "-m", clip_model, "-o", csv, "--quiet")
    outcome.assert_refused(str(csv), "--force")
    assert csv.read_text() == "mine\n"
    assert [p.name for p in tmp_path.iterdir()] == ["states.csv"]


def test_unwritable_output_directory_is_refused(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path
) -> None:
    csv = tmp_path / "missing" / "states.csv"
    outcome = facetrack("track", VIDEO, "-m", clip_model, "-o", csv, "--quiet")
    outcome.assert_refused(str(tmp_path / "missing"))
    assert list(tmp_path.iterdir()) == []


def test_a_failing_second_output_leaves_no_first_one(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path
) -> None:
    csv, exr = tmp_path / "states.csv", tmp_path / "missing" / "states.exr"
    outcome = facetrack("track", VIDEO, "-m", clip_model, "-o", csv, "--exr", exr, "--quiet")
    outcome.assert_refused(str(tmp_path / "missing"))
    assert list(tmp_path.iterdir()) == []


def test_output_with_an_unknown_extension_is_refused(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path
) -> None:
    out = tmp_path / "states.txt"
    outcome = facetrack("track", VIDEO, "-m", clip_model, "-o", out, "--quiet")
    outcome.assert_refused(str(out), ".csv or .exr")
    assert list(tmp_path.iterdir()) == []


# --- interrupted -----------------------------------------------------------------------------


def test_sigint_exits_1_in_one_line_and_writes_nothing(tmp_path: Path, clip_model: Path) -> None:
    """The interrupt provably arrives before any output exists: the process is stopped
    (SIGSTOP) as soon as it has the video open, checked to have written nothing, sent
    SIGINT and continued, so a loaded machine cannot let tracking finish first."""
    long = tmp_path / "long.mp4"
    frames = first_frames(VIDEO, 120)
    with VideoSink(long, 30.0, (320, 240), codec="mp4v") as sink:
        for frame in frames * 30:  # 2 min of video: many seconds of tracking
            sink.write(frame)
    csv, exr = tmp_path / "states.csv", tmp_path / "states.exr"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen(
        [sys.executable, "-m", "facetrack_cli", "track", str(long), "-m", str(clip_model),
         "-o", str(csv), "--exr", str(exr)],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        watched = psutil.Process(process.pid)
        deadline = time.monotonic() + 120
        while not any(f.path == str(long) for f in watched.open_files()):
            assert process.poll() is None, process.communicate()
            assert time.monotonic() < deadline, "the video was never opened"
            time.sleep(0.01)
        process.send_signal(signal.SIGSTOP)
        # stopped: nothing it does can overtake the checks below
        assert process.poll() is None, "tracking finished before the interrupt"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["long.mp4"]
        stdout, stderr = interrupt_stopped(process)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 1, (stdout, stderr)
    assert "Traceback" not in stderr
    assert stderr.strip().splitlines() == ["facetrack: interrupted; nothing was written"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["long.mp4"]


def test_a_bomb_is_refused_naming_the_entry_and_both_sizes(
    facetrack: Facetrack, tmp_path: Path, bomb: Path
) -> None:
    outcome = facetrack("track", VIDEO, "-m", bomb, "-o", tmp_path / "s.csv", "--quiet")
    outcome.assert_refused(str(bomb), "arrays/bomb.npy", "3,000,000,128", "1,073,741,824")
    assert outcome.code == 1 and list(tmp_path.iterdir()) == []
