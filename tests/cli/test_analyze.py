"""``facetrack analyze``: measured states of the fixture clip against its truth, a take folder
that train reads, determinism, and one-line refusals."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import psutil
import pytest
from support.processes import interrupt_stopped, killed_on_exit
from support.video import first_frames

from facetrack_cli.fem.expressions import LIBRARY, activation_vector
from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.io.labels import REGIONS, read_labels
from facetrack_cli.io.takes import read_take_frames
from facetrack_cli.io.video import VideoSink
from facetrack_cli.pipeline.analyze import _action_support, _strength
from tests.cli.conftest import BAD, CLIP, Facetrack, run_facetrack

VIDEO = CLIP / "video.mp4"
#: The clip's frame 20 shows a face at rest (all truth q.* under 0.05).
NEUTRAL = 20
EVERY = 3


@pytest.fixture(scope="module")
def take(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("analyze") / "take"
    outcome = run_facetrack("analyze", VIDEO, "-o", out, "--neutral", NEUTRAL, "--every", EVERY,
                            "--quiet")
    assert outcome.code == 0, outcome.stderr
    return out


def test_the_neutral_frame_is_at_rest() -> None:
    truth = pd.read_csv(CLIP / "truth.csv")
    assert truth.loc[NEUTRAL, [f"q.{m}" for m in MUSCLE_NAMES]].abs().max() < 0.05


def test_an_action_is_as_strong_whatever_other_regions_do() -> None:
    """A frame labels an action by its strength in the template regions the action moves: a
    smile with the brows raised is a smile, one with the mouth open is much less of one."""
    smile, brows, jaw = (activation_vector(LIBRARY[name])
                         for name in ("smile", "brow_raise", "mouth_open"))
    support = _action_support(smile)
    assert _strength(smile, smile, support) == pytest.approx(1.0)
    assert _strength(0.5 * smile, smile, support) == pytest.approx(0.5)
    assert _strength(smile + brows, smile, support) == pytest.approx(1.0)
    norm = float(np.linalg.norm(smile))
    assert _strength(smile + jaw, smile, support) == pytest.approx((norm - 1.0) / norm)


def test_measured_states_follow_the_truth(take: Path) -> None:
    """The clip's renderer knows what each frame shows (truth q.*); the analysis, which sees
    only the video, measures it."""
    analysis = pd.read_csv(take / "analysis.csv")
    assert list(analysis.frame) == list(range(0, 120, EVERY))
    assert analysis.success.all()
    truth = pd.read_csv(CLIP / "truth.csv").set_index("frame").loc[analysis.frame]
    columns = [f"q.{m}" for m in MUSCLE_NAMES]
    moving = [c for c in columns if truth[c].std() > 0.05]
    assert len(moving) >= 12
    r = {c: np.corrcoef(analysis[c], truth[c])[0, 1] for c in moving}
    shown = {c[2:]: round(float(v), 3) for c, v in r.items()}
    assert np.mean(list(r.values())) >= 0.93, shown
    assert min(r.values()) >= 0.7, shown
    error = analysis[columns].to_numpy() - truth[columns].to_numpy()
    assert np.sqrt(np.mean(error ** 2)) <= 0.07
    # the boxes stay on the truth's (the face hardly moves in the clip)
    for region in ("face", "mouth"):
        centre = analysis[f"roi.{region}.x"] + analysis[f"roi.{region}.w"] / 2
        true_centre = truth[f"roi.{region}.x"].to_numpy() + truth[f"roi.{region}.w"] / 2
        assert np.abs(centre.to_numpy() - true_centre.to_numpy()).max() < 6.0


def test_a_lid_held_shut_is_read_shut(tmp_path: Path) -> None:
    """A wink held shut for 0.6 s, rendered (truth q.*): the closed lid reads closed. The
    analysis predicts a closing lid from the neutral frame, whose lid skin lies beside the
    opening; drawn from the eyeball's pixels it covers, the shut lid looked open."""
    timeline = tmp_path / "wink.csv"
    timeline.write_text("time,action,intensity\n0,neutral,1\n0.3,neutral,1\n0.6,blink_l,1\n"
                        "1.2,blink_l,1\n1.5,neutral,1\n")
    take, out = tmp_path / "take", tmp_path / "analysis"
    made = run_facetrack("synth", "--out", take, "--duration", "1.5", "--seed", "11",
                         "--timeline", timeline, "--labels-per-expression", "1",
                         "--label-mixtures", "0", "--label-views", "none", "--quiet")
    assert made.code == 0, made.stderr
    outcome = run_facetrack("analyze", take / "video.mkv", "-o", out, "--neutral", "0",
                            "--quiet")
    assert outcome.code == 0, outcome.stderr
    analysis, truth = pd.read_csv(out / "analysis.csv"), pd.read_csv(take / "truth.csv")
    shut = truth["q.orbicularis_oculi_l"].to_numpy() >= 0.95
    assert shut.sum() >= 15
    assert analysis["q.orbicularis_oculi_l"][shut].min() >= 0.9
    assert analysis["q.orbicularis_oculi_r"][shut].abs().max() <= 0.1  # the other stays open


def test_the_take_folder_is_what_train_reads(take: Path) -> None:
    labels = read_labels(take / "labels", MUSCLE_NAMES, LIBRARY)
    assert labels.expressions[0] == "neutral"
    assert np.all(labels.activations[0] == 0.0)
    assert len(labels.expressions) >= 8  # the clip shows most of the library
    meta = json.loads((take / "meta.json").read_text())
    assert meta["command"] == "analyze" and meta["states"] == "measured"
    assert meta["neutral"] == NEUTRAL
    frames = read_take_frames(take, MUSCLE_NAMES, REGIONS, 2, (320, 240))
    assert list(frames.frames) == [f for f in range(0, 120, EVERY) if f % 2 == 0]
    analysis = pd.read_csv(take / "analysis.csv").set_index("frame")
    np.testing.assert_allclose(frames.activations[:, MUSCLE_NAMES.index("jaw_open")],
                               analysis.loc[frames.frames, "q.jaw_open"].clip(0, 1))


def _mean_r(states: Path, tmp_path: Path, facetrack: Facetrack) -> float:
    report = tmp_path / f"{states.stem}.json"
    outcome = facetrack("eval", states, "--truth", CLIP / "truth.csv", "--json", report,
                        "--quiet")
    assert outcome.code == 0, outcome.stderr
    return float(json.loads(report.read_text())["summary"]["mean_r"])


def test_measured_states_train_a_better_tracker_than_named_ones(
        take: Path, tmp_path: Path, facetrack: Facetrack) -> None:
    """The same frames (the analysis's labels), once with the library's values by name (what
    label gives) and once with their measured states and the analysed frames: each model
    tracks the clip, scored against its truth."""
    named = tmp_path / "named"
    named.mkdir()
    table = pd.read_csv(take / "labels" / "labels.csv")
    for image in table.image:
        shutil.copy(take / "labels" / image, named / image)
    table.drop(columns=[c for c in table.columns if c.startswith("a.")]).to_csv(
        named / "labels.csv", index=False)
    scores = {}
    for name, source in (("named", named), ("measured", take)):
        model = tmp_path / f"{name}.ftm"
        outcome = facetrack("train", source, "-o", model, "--quiet")
        assert outcome.code == 0, outcome.stderr
        states = tmp_path / f"{name}.csv"
        outcome = facetrack("track", VIDEO, "-m", model, "-o", states, "--quiet")
        assert outcome.code == 0, outcome.stderr
        scores[name] = _mean_r(states, tmp_path, facetrack)
    assert scores["measured"] >= scores["named"] + 0.05, scores
    assert scores["measured"] >= 0.9, scores


def test_same_video_same_bytes(take: Path, tmp_path: Path, facetrack: Facetrack) -> None:
    again = tmp_path / "again"
    outcome = facetrack("analyze", VIDEO, "-o", again, "--neutral", NEUTRAL, "--every", EVERY,
                        "--quiet")
    assert outcome.code == 0, outcome.stderr
    assert (again / "analysis.csv").read_bytes() == (take / "analysis.csv").read_bytes()
    assert (again / "labels" / "labels.csv").read_bytes() == \
        (take / "labels" / "labels.csv").read_bytes()


def test_units_in_two_processes_give_the_bytes_of_one(take: Path, tmp_path: Path,
                                                      facetrack: Facetrack,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """The clip cut into units of 16 analysed frames (seams at frames 0 and 48): measured in
    this process and in two, the same bytes. After the seam, a fresh start warmed up on 8
    frames measures the muscles as one pass does to within 0.03 (0.023 measured, the lip
    corners' depressor, whose optimum is the flattest); the gaze, searched from the frame
    before (so its noise depends on the path), within 0.12."""
    from facetrack_cli.pipeline import analyze

    monkeypatch.setattr(analyze, "UNIT", 16)
    assert [u.seam for u in analyze.plan_units(120, EVERY)] == [0, 48]
    outputs = {}
    for jobs in ("1", "2"):
        outputs[jobs] = tmp_path / f"jobs{jobs}"
        outcome = facetrack("analyze", VIDEO, "-o", outputs[jobs], "--neutral", NEUTRAL,
                            "--every", EVERY, "--jobs", jobs, "--quiet")
        assert outcome.code == 0, outcome.stderr
    assert (outputs["1"] / "analysis.csv").read_bytes() == \
        (outputs["2"] / "analysis.csv").read_bytes()
    assert (outputs["1"] / "labels" / "labels.csv").read_bytes() == \
        (outputs["2"] / "labels" / "labels.csv").read_bytes()
    units = pd.read_csv(outputs["1"] / "analysis.csv")
    one_pass = pd.read_csv(take / "analysis.csv")
    assert list(units.frame) == list(one_pass.frame)
    difference = (units - one_pass)[[f"q.{m}" for m in MUSCLE_NAMES]].abs().max()
    assert difference.drop("q.gaze_x").max() < 0.03, difference.round(4).to_dict()
    assert difference["q.gaze_x"] < 0.12  # 0.111 measured


def test_ctrl_c_while_the_workers_start_gives_one_line(tmp_path: Path) -> None:
    """A Ctrl-C while the workers' server imports (the pool's first start waits for it):
    one line, exit 1, no traceback from the workers it forks afterwards, no process left
    behind, nothing written. The process is stopped (SIGSTOP) in that window, sent SIGINT
    and continued, so that a loaded machine cannot move the signal past it."""
    video = tmp_path / "long.mp4"  # two units of analysed frames: one for a worker
    with VideoSink(video, 30.0, (320, 240), codec="mp4v") as sink:
        for frame in first_frames(VIDEO, 120) * 9:
            sink.write(frame)
    out = tmp_path / "take"
    process = subprocess.Popen(
        [sys.executable, "-m", "facetrack_cli", "analyze", str(video), "-o", str(out),
         "--neutral", str(NEUTRAL), "--every", "1", "--jobs", "2"],
        cwd=tmp_path, env={**os.environ, "OMP_NUM_THREADS": "1"}, stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    with killed_on_exit(process):
        watched = psutil.Process(process.pid)
        deadline = time.monotonic() + 120
        while not watched.children():  # the server, importing
            assert process.poll() is None, process.communicate()
            assert time.monotonic() < deadline, "the workers' server never started"
            time.sleep(0.01)
        time.sleep(0.3)  # into the pool's start, which waits for the server's imports
        process.send_signal(signal.SIGSTOP)
        family = watched.children(recursive=True)
        _, stderr = interrupt_stopped(process)
    assert process.returncode == 1, stderr
    assert stderr.strip().splitlines() == ["facetrack: interrupted; nothing was written"], stderr
    _, alive = psutil.wait_procs(family, timeout=30)
    assert alive == [], "a worker or the server outlived the command"
    assert not out.exists()


@pytest.mark.parametrize(("frames", "every"), [(1, 1), (511, 1), (1024, 1), (5000, 1),
                                               (5000, 3), (1537, 3)])
def test_units_cover_every_analysed_frame_once(frames: int, every: int) -> None:
    from facetrack_cli.pipeline.analyze import UNIT, WARMUP, plan_units

    units = plan_units(frames, every)
    kept = [f for i, u in enumerate(units) for f in range(u.seam, u.stop or frames, every)
            if i == len(units) - 1 or f < units[i + 1].seam]
    assert kept == list(range(0, frames, every))
    for u in units[:-1]:
        assert u.stop is not None and (u.stop - u.seam) // every == UNIT
    assert all(u.seam - u.begin == WARMUP * every for u in units[1:])


@pytest.mark.parametrize("args", [["--every", "0"], ["--neutral", "-3"], ["--neutral", "soon"],
                                  ["--jobs", "0"]])
def test_bad_options_are_usage_errors(args: list[str], tmp_path: Path,
                                      facetrack: Facetrack) -> None:
    out = tmp_path / "take"
    outcome = facetrack("analyze", VIDEO, "-o", out, "--quiet", *args)
    assert outcome.code == 2 and "Traceback" not in outcome.stderr, outcome.stderr
    assert f"Invalid value for '{args[0]}'" in outcome.stderr
    assert not out.exists()


def test_a_neutral_frame_past_the_end_is_refused(tmp_path: Path, facetrack: Facetrack) -> None:
    out = tmp_path / "take"
    outcome = facetrack("analyze", VIDEO, "-o", out, "--neutral", "500", "--quiet")
    outcome.assert_refused("video.mp4", "--neutral 500", "past the video's last frame (119)")
    assert outcome.code == 2
    assert not out.exists()


def test_a_neutral_frame_without_a_face_is_refused(tmp_path: Path, facetrack: Facetrack) -> None:
    out = tmp_path / "take"
    for neutral in ("0", "auto"):
        outcome = facetrack("analyze", BAD / "no_face.mkv", "-o", out, "--neutral", neutral,
                            "--quiet")
        outcome.assert_refused("no_face.mkv", "both eyes")
        assert outcome.code == 1
        assert not out.exists()


@pytest.mark.parametrize("name", ["not_a_video.mkv", "zero_bytes.mkv"])
def test_what_is_no_video_is_refused(name: str, tmp_path: Path, facetrack: Facetrack) -> None:
    outcome = facetrack("analyze", BAD / name, "-o", tmp_path / "take", "--quiet")
    outcome.assert_refused(name)


def test_an_existing_take_is_kept_without_force(take: Path, tmp_path: Path,
                                                facetrack: Facetrack) -> None:
    out = tmp_path / "take"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    outcome = facetrack("analyze", VIDEO, "-o", out, "--neutral", NEUTRAL, "--quiet")
    outcome.assert_refused("--force")
    assert (out / "keep.txt").read_text() == "mine"


@pytest.mark.parametrize(("folder", "words"), [
    ("take_analysis_bad_success", ["analysis.csv", "'success'", "data row 2"]),
    ("take_analysis_no_q", ["analysis.csv", "q.*"]),
])
def test_bad_analyses_are_refused_by_train(folder: str, words: list[str], tmp_path: Path,
                                           facetrack: Facetrack) -> None:
    outcome = facetrack("train", CLIP / "labels", "-o", tmp_path / "m.ftm", "--take",
                        BAD / folder, "--quiet")
    outcome.assert_refused(*words)
    assert not (tmp_path / "m.ftm").exists()


def test_eval_scores_an_analysis_and_refuses_it_as_truth(take: Path, tmp_path: Path,
                                                         facetrack: Facetrack) -> None:
    report = tmp_path / "report.json"
    outcome = facetrack("eval", take / "analysis.csv", "--truth", CLIP / "truth.csv",
                        "--allow-partial", "--json", report, "--quiet")
    assert outcome.code == 0, outcome.stderr
    scored = json.loads(report.read_text())
    assert scored["config"]["estimate"] == "q"
    assert scored["comparisons"]["q_vs_q"]["summary"]["mean_r"] >= 0.93
    assert scored["coverage"]["frames_evaluated"] == len(range(0, 120, EVERY))
    outcome = facetrack("eval", CLIP / "truth.csv", "--truth", take / "analysis.csv")
    outcome.assert_refused("analysis.csv", "no ground truth")


def test_the_python_api_returns_the_analysis(tmp_path: Path) -> None:
    from facetrack_cli import api

    table = api.analyze(VIDEO, tmp_path / "take", neutral=NEUTRAL, every=40)
    assert list(table.frame) == [0, 40, 80]
    assert table.equals(api.read_states(tmp_path / "take" / "analysis.csv"))
    assert {f"q.{m}" for m in MUSCLE_NAMES} <= set(table.columns)


def _box(frame: int, region: str) -> str:
    row = pd.read_csv(CLIP / "truth.csv").set_index("frame").loc[frame]
    return ",".join(f"{row[f'roi.{region}.{c}']:.1f}" for c in "xywh")


def test_eyes_given_by_roi_register_a_frame_the_detector_misses(
        tmp_path: Path, facetrack: Facetrack) -> None:
    """The clip's frame 0 (at rest too) shows no eye pair to the cascade; its eye boxes from
    the truth stand in."""
    outcome = facetrack("analyze", VIDEO, "-o", tmp_path / "nothing", "--neutral", "0",
                        "--quiet")
    outcome.assert_refused("frame 0", "both eyes", "--roi")
    out = tmp_path / "take"
    outcome = facetrack("analyze", VIDEO, "-o", out, "--neutral", "0", "--every", "20",
                        "--roi", f"eye_l={_box(0, 'eye_l')}", "--roi",
                        f"eye_r={_box(0, 'eye_r')}", "--quiet")
    assert outcome.code == 0, outcome.stderr
    analysis = pd.read_csv(out / "analysis.csv")
    assert analysis.success.all()
    truth = pd.read_csv(CLIP / "truth.csv").set_index("frame").loc[analysis.frame]
    error = np.abs(analysis["q.jaw_open"].to_numpy() - truth["q.jaw_open"].to_numpy())
    assert error.max() < 0.15


@pytest.mark.parametrize(("args", "words"), [
    (["--roi", "eye_l=150,90,20,14"], ["--neutral N"]),
    (["--neutral", "0", "--roi", "eye_l=150,90,20,14"], ["both eye_l and eye_r"]),
    (["--neutral", "0", "--roi", "brows=150,90,20,14"], ["face, eye_l, eye_r, mouth"]),
    (["--neutral", "0", "--roi", "face=300,200,80,80"], ["runs past", "320x240"]),
    (["--neutral", "0", "--roi", "face=30,20,80,80@3"], ["REGION=x,y,w,h"]),
])
def test_bad_rois_are_refused(args: list[str], words: list[str], tmp_path: Path,
                              facetrack: Facetrack) -> None:
    out = tmp_path / "take"
    outcome = facetrack("analyze", VIDEO, "-o", out, "--quiet", *args)
    outcome.assert_refused(*words)
    assert outcome.code == 2
    assert not out.exists()
