"""``facetrack export`` as a user runs it: files read back with the csv module, lost frames,
refusals that write nothing, and a tracked synthetic take against its truth."""

from __future__ import annotations

import csv
import math
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from facetrack_cli.io.states import read_states, write_states

Facetrack = Callable[..., Any]  # the `facetrack` fixture of conftest.py
FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"
CLIP = FIXTURES / "clip"
EXPORT = FIXTURES / "export"
STATES = EXPORT / "states.csv"


def read(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def seconds_of(code: str, fps: float) -> float:
    """``HH:MM:SS:FF.mmm`` read as Unreal's importer does (fractional frames)."""
    hours, minutes, secs, frames = code.split(":")
    return int(hours) * 3600 + int(minutes) * 60 + int(secs) + float(frames) / fps


def column(rows: list[dict[str, str]], name: str) -> np.ndarray:
    return np.array([float(r[name]) for r in rows])


def export(facetrack: Facetrack, states: Path, out: Path, *args: object) -> list[dict[str, str]]:
    outcome = facetrack("export", states, "-o", out, *args)
    assert outcome.code == 0, outcome.stderr
    assert "Traceback" not in outcome.stderr
    return read(out)


# --- what is written -------------------------------------------------------------------------


def test_live_link_rows_read_back(facetrack: Facetrack, tmp_path: Path) -> None:
    out = tmp_path / "take_livelink.csv"
    outcome = facetrack("export", STATES, "--format", "live-link", "-o", out)
    assert outcome.code == 0, outcome.stderr
    assert outcome.stdout.strip() == f"wrote {out} (6 frames at 30 fps, 3 lost held)"
    rows = read(out)
    with open(out, encoding="utf-8") as f:
        header = f.readline().rstrip("\n").split(",")
    assert header[:2] == ["Timecode", "BlendShapeCount"] and len(header) == 63
    assert [r["BlendShapeCount"] for r in rows] == ["61"] * 6
    stamps = pd.read_csv(STATES)["timestamp"].to_numpy()
    back = [seconds_of(r["Timecode"], 30.0) for r in rows]
    np.testing.assert_allclose(back, stamps, atol=1e-9)
    assert [r["Timecode"] for r in rows][:3] == [
        "00:00:00:00.000", "00:00:00:01.000", "00:00:00:02.000",
    ]  # fmt: skip


def test_lost_frames_held(facetrack: Facetrack, tmp_path: Path) -> None:
    # states.csv: row 0 lost, rows 1, 2 good, rows 3, 4 lost, row 5 good.
    rows = export(facetrack, STATES, tmp_path / "o.csv", "--format", "live-link")
    assert column(rows, "JawOpen").tolist() == [0.0, 0.2, 0.4, 0.4, 0.4, 0.1]
    assert column(rows, "EyeBlinkLeft").tolist() == [0.0, 0.1, 0.9, 0.9, 0.9, 0.0]
    assert column(rows, "MouthSmileLeft").tolist() == [0.0, 0.5, 0.7, 0.7, 0.7, 0.3]
    assert column(rows, "BrowInnerUp") == pytest.approx([0.0, 0.3, 0.4, 0.4, 0.4, 0.0])
    assert column(rows, "MouthPucker").tolist() == [0.0, 0.6, 0.8, 0.8, 0.8, 0.0]
    assert column(rows, "EyeLookOutLeft").tolist() == [0.0, 0.5, 0.0, 0.0, 0.0, 0.0]
    assert column(rows, "EyeLookOutRight").tolist() == [0.0, 0.0, 0.25, 0.25, 0.25, 0.5]
    roll = [math.radians(d) for d in (0.0, 10.0, -3.0, -3.0, -3.0, -5.0)]
    assert column(rows, "HeadRoll") == pytest.approx(roll, abs=1e-8)
    eye = [math.radians(25 * g) for g in (0.0, 0.5, -0.25, -0.25, -0.25, -0.5)]
    assert column(rows, "LeftEyeYaw") == pytest.approx(eye, abs=1e-8)
    assert column(rows, "RightEyeYaw") == pytest.approx(eye, abs=1e-8)
    assert column(rows, "HeadYaw").tolist() == [0.0] * 6  # no pose.yaw in the file


def test_lost_frames_neutral(facetrack: Facetrack, tmp_path: Path) -> None:
    rows = export(
        facetrack, STATES, tmp_path / "o.csv", "--format", "live-link", "--lost", "neutral"
    )
    assert column(rows, "JawOpen").tolist() == [0.0, 0.2, 0.4, 0.0, 0.0, 0.1]
    assert column(rows, "EyeBlinkLeft").tolist() == [0.0, 0.1, 0.9, 0.0, 0.0, 0.0]
    roll = [math.radians(d) for d in (0.0, 10.0, -3.0, 0.0, 0.0, -5.0)]
    assert column(rows, "HeadRoll") == pytest.approx(roll, abs=1e-8)
    for r in (rows[0], rows[3], rows[4]):
        assert {v for k, v in r.items() if k != "Timecode" and k != "BlendShapeCount"} == {
            "0.00000000"
        }


@pytest.mark.parametrize("suffix", [".csv", ".exr"])
@pytest.mark.parametrize("lost", ["hold", "neutral"])
def test_lost_stretches_across_blocks_show_the_last_good_row(
        facetrack: Facetrack, tmp_path: Path, suffix: str, lost: str) -> None:
    """A take of 3,000 rows, written and read a block at a time, whose lost stretches
    cross the blocks' bounds, one of them longer than a block: each row shows what a
    loop over the rows says (the last good row's value, or 0)."""
    n = 3000
    jaw = np.round(np.random.default_rng(3).random(n), 3).astype(np.float32)
    success = np.ones(n, np.int64)
    success[:5] = 0
    success[1000:1100] = 0
    success[2040:3000 - 7] = 0
    jaw[2500] = np.nan  # lost too, inside a lost stretch
    jaw[1500] = np.nan  # lost for want of an estimate
    table = pd.DataFrame({"frame": np.arange(n), "timestamp": np.arange(n) / 30.0,
                          "success": success, "x.jaw_open": jaw})
    states = tmp_path / f"states{suffix}"
    write_states(states, table, {"fps": 30.0})
    rows = export(facetrack, states, tmp_path / "o.csv", "--format", "live-link", "--lost", lost)
    expected, last = [], 0.0
    as_read = read_states(states)["x.jaw_open"].to_numpy(np.float64)  # a CSV's text
    for ok, value in zip(success, as_read, strict=True):
        good = ok == 1 and np.isfinite(value)
        last = value if good else (last if lost == "hold" else 0.0)
        expected.append(float(f"{last:.8f}"))
    assert column(rows, "JawOpen").tolist() == expected


def test_blendshapes_format(facetrack: Facetrack, tmp_path: Path) -> None:
    out = tmp_path / "take_arkit.csv"
    rows = export(facetrack, STATES, out, "--format", "blendshapes")
    with open(out, encoding="utf-8") as f:
        header = f.readline().rstrip("\n").split(",")
    assert header[:4] == ["frame", "timestamp", "eyeBlinkLeft", "eyeLookDownLeft"]
    assert header[-1] == "tongueOut" and len(header) == 54
    states = pd.read_csv(STATES)
    assert [int(r["frame"]) for r in rows] == states["frame"].tolist()
    assert column(rows, "timestamp").tolist() == states["timestamp"].tolist()
    assert column(rows, "jawOpen").tolist() == [0.0, 0.2, 0.4, 0.4, 0.4, 0.1]
    assert column(rows, "cheekPuff").tolist() == [0.0] * 6


def test_head_yaw_and_pitch_when_the_states_have_them(facetrack: Facetrack, tmp_path: Path) -> None:
    states = pd.read_csv(STATES)
    states["pose.yaw"] = [np.nan, 8.0, -4.0, np.nan, np.nan, 2.0]
    states["pose.pitch"] = [np.nan, -6.0, 3.0, np.nan, np.nan, 0.5]
    path = tmp_path / "posed.csv"
    states.to_csv(path, index=False)
    rows = export(facetrack, path, tmp_path / "o.csv", "--format", "live-link")
    yaw = [math.radians(d) for d in (0.0, 8.0, -4.0, -4.0, -4.0, 2.0)]
    pitch = [math.radians(d) for d in (0.0, -6.0, 3.0, 3.0, 3.0, 0.5)]
    assert column(rows, "HeadYaw") == pytest.approx(yaw, abs=1e-8)
    assert column(rows, "HeadPitch") == pytest.approx(pitch, abs=1e-8)


def test_exr_states_use_the_headers_frame_rate(facetrack: Facetrack, tmp_path: Path) -> None:
    states = pd.read_csv(STATES)
    states["frame"] = states["frame"] + 20  # frames 20..25 at 25 fps: the second second
    states["timestamp"] = states["frame"] / 25.0
    path = tmp_path / "states.exr"
    write_states(path, states, {"fps": 25.0})
    rows = export(facetrack, path, tmp_path / "o.csv", "--format", "live-link")
    assert [r["Timecode"] for r in rows] == [
        "00:00:00:20.000", "00:00:00:21.000", "00:00:00:22.000",
        "00:00:00:23.000", "00:00:00:24.000", "00:00:01:00.000",
    ]  # fmt: skip
    # float32 in the EXR (NaN where lost, held as from a CSV)
    assert column(rows, "JawOpen") == pytest.approx([0.0, 0.2, 0.4, 0.4, 0.4, 0.1], abs=1e-7)


def test_fps_option_sets_the_timecode_rate(facetrack: Facetrack, tmp_path: Path) -> None:
    rows = export(facetrack, STATES, tmp_path / "o.csv", "--format", "live-link", "--fps", "60")
    # 1/30 s at 60 frames/s is frame 2
    assert [r["Timecode"] for r in rows][:3] == [
        "00:00:00:00.000", "00:00:00:02.000", "00:00:00:04.000",
    ]  # fmt: skip


def test_one_frame_exports_with_fps(facetrack: Facetrack, tmp_path: Path) -> None:
    rows = export(facetrack, EXPORT / "one_frame.csv", tmp_path / "o.csv", "--format",
                  "live-link", "--fps", "30")  # fmt: skip
    assert [r["Timecode"] for r in rows] == ["00:00:00:01.000"]


def test_one_frame_needs_no_fps_without_a_timecode(facetrack: Facetrack, tmp_path: Path) -> None:
    out = tmp_path / "o.csv"
    outcome = facetrack("export", EXPORT / "one_frame.csv", "--format", "blendshapes", "-o", out)
    assert outcome.stdout.strip() == f"wrote {out} (1 frames, 0 lost held)"
    assert column(read(out), "mouthSmileLeft").tolist() == [0.5]


def test_force_overwrites(facetrack: Facetrack, tmp_path: Path) -> None:
    out = tmp_path / "o.csv"
    out.write_text("mine\n")
    rows = export(facetrack, STATES, out, "--format", "blendshapes", "--force", "--quiet")
    assert len(rows) == 6


def test_same_inputs_same_bytes(facetrack: Facetrack, tmp_path: Path) -> None:
    for name in ("a.csv", "b.csv"):
        export(facetrack, STATES, tmp_path / name, "--format", "live-link", "--quiet")
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()


# --- refusals: one line, nothing written -----------------------------------------------------


@pytest.mark.parametrize(
    ("fixture", "words"),
    [
        ("not_states.csv", ["not a facetrack state file", "x.<muscle>"]),
        ("other_muscles.csv", ["x.nose_wrinkle_l", "ARKit mapping"]),
        ("empty.csv", ["no frames"]),
        ("no_timestamp.csv", ["'timestamp'"]),
        ("timestamps_decreasing.csv", ["must increase", "data row 3"]),
        ("timestamps_repeated.csv", ["must increase", "data row 3"]),
        ("timestamps_text.csv", ["data row 2", "0.033s"]),
        ("one_frame.csv", ["--fps"]),
        ("states.txt", [".csv or .exr"]),
    ],
)
def test_bad_states_are_refused(
    facetrack: Facetrack, tmp_path: Path, fixture: str, words: list[str]
) -> None:
    outcome = facetrack(
        "export", EXPORT / fixture, "--format", "live-link", "-o", tmp_path / "o.csv"
    )
    outcome.assert_refused(str(EXPORT / fixture), *words)
    assert list(tmp_path.iterdir()) == []


def test_unknown_format_is_refused(facetrack: Facetrack, tmp_path: Path) -> None:
    outcome = facetrack("export", STATES, "--format", "fbx", "-o", tmp_path / "o.csv")
    assert outcome.code == 2
    outcome.assert_refused("facetrack: error:", "--format", "'fbx'")
    assert list(tmp_path.iterdir()) == []


def test_existing_output_needs_force(facetrack: Facetrack, tmp_path: Path) -> None:
    out = tmp_path / "o.csv"
    out.write_text("mine\n")
    outcome = facetrack("export", STATES, "--format", "live-link", "-o", out)
    outcome.assert_refused(str(out), "--force")
    assert out.read_text() == "mine\n"
    assert [p.name for p in tmp_path.iterdir()] == ["o.csv"]


def test_output_with_an_unknown_extension_is_refused(facetrack: Facetrack, tmp_path: Path) -> None:
    out = tmp_path / "take.fbx"
    outcome = facetrack("export", STATES, "--format", "live-link", "-o", out)
    outcome.assert_refused(str(out), ".csv")
    assert list(tmp_path.iterdir()) == []


def test_exporting_onto_the_states_is_refused(facetrack: Facetrack, tmp_path: Path) -> None:
    states = tmp_path / "states.csv"
    shutil.copy(STATES, states)
    outcome = facetrack("export", states, "--format", "live-link", "-o", states, "--force")
    outcome.assert_refused(str(states), "state file")
    assert states.read_bytes() == STATES.read_bytes()


def test_missing_output_folder_is_refused(facetrack: Facetrack, tmp_path: Path) -> None:
    out = tmp_path / "missing" / "o.csv"
    outcome = facetrack("export", STATES, "--format", "live-link", "-o", out)
    outcome.assert_refused(str(tmp_path / "missing"))
    assert list(tmp_path.iterdir()) == []


# --- a tracked synthetic take against its truth ----------------------------------------------

# Measured on fixtures/clip with the session's model (predictive filter), 2026-12-16:
# JawOpen RMSE 0.056 r 0.980, EyeBlinkLeft RMSE 0.029 r 0.994, MouthSmileLeft RMSE 0.048
# r 0.954 (the exported curves against a.* mapped by the expected table below).
MAX_RMSE = 0.08
MIN_R = 0.9


def test_tracked_take_matches_the_true_activations_mapped(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path
) -> None:
    states = tmp_path / "states.csv"
    outcome = facetrack("track", CLIP / "video.mp4", "-m", clip_model, "-o", states, "--quiet")
    assert outcome.code == 0, outcome.stderr
    rows = export(facetrack, states, tmp_path / "take_livelink.csv", "--format", "live-link")
    truth = pd.read_csv(CLIP / "truth.csv")
    assert len(rows) == len(truth)
    np.testing.assert_allclose(
        [seconds_of(r["Timecode"], 30.0) for r in rows], truth["timestamp"], atol=1e-6
    )
    expected = {
        "JawOpen": truth["a.jaw_open"],
        "EyeBlinkLeft": truth["a.orbicularis_oculi_l"],
        "MouthSmileLeft": truth["a.zygomatic_major_l"],
    }
    for curve, true in expected.items():
        got = column(rows, curve)
        rmse = float(np.sqrt(np.mean((got - true.to_numpy()) ** 2)))
        r = float(np.corrcoef(got, true)[0, 1])
        assert rmse < MAX_RMSE and r > MIN_R, (curve, rmse, r)
