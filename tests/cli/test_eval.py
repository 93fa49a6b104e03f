"""``facetrack eval`` end to end on committed fixtures: the files it writes, and refusals."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from facetrack_cli.cli.main import cli
from facetrack_cli.errors import FacetrackError
from facetrack_cli.io.states import write_states

EVAL = Path(__file__).resolve().parents[2] / "fixtures" / "eval"
STATES = EVAL / "states.csv"
TRUTH = EVAL / "truth.csv"


def run(*args: object) -> tuple[int, str]:
    """Exit status and message as ``facetrack`` (cli.main.main) would give them."""
    result = CliRunner().invoke(cli, [str(a) for a in args])
    if isinstance(result.exception, FacetrackError):
        return result.exception.exit_code, str(result.exception)
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, result.output


def outputs(tmp_path: Path) -> list[str]:
    return ["--json", str(tmp_path / "r.json"), "--markdown", str(tmp_path / "r.md"),
            "--plots", str(tmp_path / "plots")]


def test_eval_writes_json_markdown_and_plots(tmp_path: Path) -> None:
    code, output = run("eval", STATES, "--truth", TRUTH, *outputs(tmp_path))
    assert code == 0, output
    report = json.loads((tmp_path / "r.json").read_text())
    truth, states = pd.read_csv(TRUTH), pd.read_csv(STATES)
    ok = states["success"].to_numpy() == 1
    # the fixture's x.* is the truth one frame late; frame 7 failed (success = 0)
    assert report["summary"]["frames"] == 20
    assert report["summary"]["success_rate"] == pytest.approx(19 / 20)
    for m in ("jaw_open", "zygomatic_major_l"):
        numbers = report["muscles"][m]
        x, a = states[f"x.{m}"].to_numpy(), truth[f"a.{m}"].to_numpy()
        assert numbers["rmse"] == pytest.approx(np.sqrt(np.mean((x[ok] - a[ok]) ** 2)))
        assert numbers["mae"] == pytest.approx(np.mean(np.abs(x[ok] - a[ok])))
        assert numbers["r"] == pytest.approx(np.corrcoef(x[ok], a[ok])[0, 1])
        assert numbers["lag_frames"] == pytest.approx(1.0, abs=0.1)
        assert numbers["lag_ms"] == pytest.approx(numbers["lag_frames"] * 1000 / 30, rel=1e-4)
    assert report["muscles"]["gaze_x"]["r"] is None
    assert report["config"]["static_muscles"] == ["gaze_x"]
    assert set(report["comparisons"]) == {"x_vs_a", "x_vs_q", "y_vs_a", "y_vs_q"}
    markdown = (tmp_path / "r.md").read_text()
    assert "| jaw_open |" in markdown and "![lag](plots/lag.png)" in markdown
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == [
        "jaw_gaze.png", "lag.png", "mouth.png"]
    assert "jaw_open" in output and "mean r" in output and "wrote" in output


def test_reference_q_scores_against_the_deformation_state(tmp_path: Path) -> None:
    code, _ = run("eval", STATES, "--truth", TRUTH, "--reference", "q", "--json",
                  tmp_path / "r.json", "--quiet")
    assert code == 0
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["config"]["reference"] == "q"
    assert report["summary"] == report["comparisons"]["x_vs_q"]["summary"]
    assert "x_vs_a" in report["comparisons"]


def test_quiet_prints_nothing(tmp_path: Path) -> None:
    code, output = run("eval", STATES, "--truth", TRUTH, "--quiet")
    assert code == 0 and output == ""


def test_exr_states_use_the_fps_in_their_header(tmp_path: Path) -> None:
    exr = tmp_path / "states.exr"
    write_states(exr, pd.read_csv(STATES), {"fps": 25.0})
    code, _ = run("eval", exr, "--truth", TRUTH, "--json", tmp_path / "r.json")
    assert code == 0
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["config"]["fps"] == 25.0
    jaw = report["muscles"]["jaw_open"]
    assert jaw["lag_ms"] == pytest.approx(jaw["lag_frames"] * 40.0)
    assert jaw["lag_frames"] == pytest.approx(1.0, abs=0.1)


@pytest.mark.parametrize(
    ("states", "truth", "message"),
    [
        ("states_no_common_frames.csv", "truth.csv", "no frames in common"),
        ("states_no_frame_column.csv", "truth.csv", "no 'frame' column"),
        ("states_no_estimate_columns.csv", "truth.csv", "missing columns x.*"),
        ("states_other_muscles.csv", "truth.csv", "no muscles in common"),
        ("states_text_value.csv", "truth.csv", "'x.jaw_open' has a non-numeric value"),
        ("states_repeated_frame.csv", "truth.csv", "frame 4 appears more than once"),
        ("states_empty.csv", "truth.csv", "not a readable CSV"),
        ("states_unreadable.csv", "truth.csv", "not a readable CSV"),
        ("states_unclosed_quote.csv", "truth.csv", "not a readable CSV"),
        ("states_corrupt.exr", "truth.csv", "not a readable EXR"),
        ("states.csv", "truth_no_activations.csv", "no activation (a.*) columns"),
        ("states.csv", "states_unreadable.csv", "not a readable CSV"),
    ],
)
def test_bad_input_one_line_exit_1_no_report(
    tmp_path: Path, states: str, truth: str, message: str
) -> None:
    code, text = run("eval", EVAL / states, "--truth", EVAL / truth, *outputs(tmp_path))
    assert code == 1
    assert message in text and "\n" not in text.strip()
    culprit = truth if states == "states.csv" else states
    assert text.startswith(str(EVAL / culprit) + ":")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "args",
    [
        ["eval", EVAL / "absent.csv", "--truth", TRUTH],
        ["eval", STATES],
        ["eval", STATES, "--truth", TRUTH, "--reference", "z"],
        ["eval", STATES, "--truth", TRUTH, "--max-lag", "0"],
        ["eval", STATES, "--truth", TRUTH, "--plots", STATES],
        ["eval", STATES, "--truth", TRUTH, "--align", "row"],
        ["eval", STATES, "--truth", TRUTH, "--truth-dir", EVAL],  # one take or a corpus
        ["eval", EVAL, "--truth", TRUTH],  # a folder of states needs --truth-dir
        ["eval", STATES, "--truth-dir", EVAL],  # and --truth-dir a folder
        ["eval", STATES, "--truth", TRUTH, "--jobs", "2"],  # --jobs scores a corpus
        ["eval", EVAL, "--truth-dir", EVAL, "--plots", EVAL / "plots"],
    ],
)
def test_usage_errors_exit_2(tmp_path: Path, args: list[object]) -> None:
    code, text = run(*args, "--json", tmp_path / "r.json")
    assert code == 2, text
    assert list(tmp_path.iterdir()) == []


def test_a_missing_output_folder_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    code, text = run("eval", STATES, "--truth", TRUTH, "--plots", tmp_path / "plots",
                     "--json", tmp_path / "no" / "such" / "r.json")
    assert code == 1 and "does not exist" in text
    assert list(tmp_path.iterdir()) == []


def test_the_installed_command_prints_one_line(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "facetrack_cli", "eval", str(EVAL / "states_no_common_frames.csv"),
         "--truth", str(TRUTH), "--json", str(tmp_path / "r.json")],
        capture_output=True, text=True, check=False,
    )
    assert done.returncode == 1
    assert done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("facetrack: error: ")
    assert "states_no_common_frames.csv: no frames in common" in lines[0]
    assert not (tmp_path / "r.json").exists()


# --- what was scored: frames and timestamps must pair -----------------------------------------


@pytest.mark.parametrize(
    ("truth", "words"),
    [
        ("truth_first_frames.csv", ["covers frames 0-19 (20 frames)", "frames 0-9 (10 frames)",
                                    "--allow-partial"]),
        ("truth_25fps.csv", ["timestamps disagree", "frame 3", "30 fps vs 25 fps",
                             "--align timestamp"]),
        ("truth_shifted.csv", ["timestamps disagree", "frame 0: 0 s vs 0.1 s"]),
        ("truth_renumbered.csv", ["no frames in common", "0-19 vs 100-119"]),
    ],
)  # fmt: skip
def test_states_and_truth_that_do_not_pair_are_refused(
    tmp_path: Path, truth: str, words: list[str]
) -> None:
    code, text = run("eval", STATES, "--truth", EVAL / truth, *outputs(tmp_path))
    assert code == 1 and "\n" not in text.strip()
    assert text.startswith(f"{STATES}:") and str(EVAL / truth) in text
    for word in words:
        assert word in text, (word, text)
    assert list(tmp_path.iterdir()) == []


def scored(states: pd.DataFrame, truth: pd.DataFrame, pairs: list[tuple[int, int]],
           muscle: str) -> tuple[float, int]:
    """RMSE of x.<muscle> against a.<muscle> over (states frame, truth row) pairs whose
    states row tracked (success = 1), computed here; and how many frames that is."""
    s = states.set_index("frame")
    errors = [s.loc[f, f"x.{muscle}"] - truth[f"a.{muscle}"].iloc[j]
              for f, j in pairs if s.loc[f, "success"] == 1]  # fmt: skip
    return float(np.sqrt(np.mean(np.square(errors)))), len(errors)


def test_allow_partial_scores_the_common_frames_and_says_so(tmp_path: Path) -> None:
    truth_path = EVAL / "truth_first_frames.csv"
    code, output = run("eval", STATES, "--truth", truth_path, "--allow-partial",
                       "--json", tmp_path / "r.json", "--markdown", tmp_path / "r.md")
    assert code == 0, output
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["coverage"] == {
        "paired_by": "frame", "frames_evaluated": 10, "frames_states": 20, "frames_truth": 10,
        "states_frames": [0, 19], "truth_frames": [0, 9], "partial": True}
    truth, states = pd.read_csv(truth_path), pd.read_csv(STATES)
    rmse, n = scored(states, truth, [(j, j) for j in range(10)], "jaw_open")
    assert report["muscles"]["jaw_open"]["rmse"] == pytest.approx(rmse)
    assert report["summary"]["frames"] == 10 and n == 9  # frame 7 failed
    line = ("frames: 10 evaluated of 20 in the states (0-19) and 10 in the truth (0-9), "
            "paired by frame (partial)")
    assert line in output
    assert line.capitalize() in (tmp_path / "r.md").read_text()


def test_align_timestamp_pairs_a_renumbered_truth_exactly(tmp_path: Path) -> None:
    code, output = run("eval", STATES, "--truth", EVAL / "truth_renumbered.csv",
                       "--align", "timestamp", "--json", tmp_path / "r.json")
    assert code == 0, output
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["coverage"]["paired_by"] == "timestamp"
    assert report["coverage"]["frames_evaluated"] == 20 and not report["coverage"]["partial"]
    truth, states = pd.read_csv(EVAL / "truth_renumbered.csv"), pd.read_csv(STATES)
    for m in ("jaw_open", "zygomatic_major_l"):
        rmse, _ = scored(states, truth, [(j, j) for j in range(20)], m)
        assert report["muscles"][m]["rmse"] == pytest.approx(rmse)
        assert report["muscles"][m]["lag_frames"] == pytest.approx(1.0, abs=0.1)


def test_align_timestamp_pairs_another_frame_rate_by_nearest_time(tmp_path: Path) -> None:
    truth_path = EVAL / "truth_25fps.csv"
    code, text = run("eval", STATES, "--truth", truth_path, "--align", "timestamp")
    assert code == 1 and "only 17 frames pair by timestamp" in text  # not one to one
    code, output = run("eval", STATES, "--truth", truth_path, "--align", "timestamp",
                       "--allow-partial", "--json", tmp_path / "r.json")
    assert code == 0, output
    report = json.loads((tmp_path / "r.json").read_text())
    # truth row j (t = j/25 s) is nearest to states frame k = round(1.2 j) (t = k/30 s),
    # 1/150 s or less away; k must exist (k <= 19)
    pairs = [(round(1.2 * j), j) for j in range(20) if round(1.2 * j) <= 19]
    assert len(pairs) == 17 == report["coverage"]["frames_evaluated"]
    truth, states = pd.read_csv(truth_path), pd.read_csv(STATES)
    rmse, _ = scored(states, truth, pairs, "jaw_open")
    assert report["muscles"]["jaw_open"]["rmse"] == pytest.approx(rmse)
    assert report["config"]["fps"] == pytest.approx(30.0, rel=1e-4)
