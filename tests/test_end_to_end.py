"""synth → train → track → eval on a short take, with thresholds set from measurements.

The model is trained on one still take of mixtures of actions, its labels (apexes of every
facial action, mixtures of them and head views, as ``facetrack synth`` writes by default)
and every 3rd frame of its video (``train TAKE_DIR``), and tracks other
takes of the same face (other seeds): the default timeline with head motion, a light change
and noise, a ``random`` timeline of mixtures of actions that training never showed, and one
whose head turns out of the image plane (yaw ±20°, pitch ±10°).
The thresholds are the values measured when they were set, minus a margin (each is
noted beside it), so a regression in any stage shows here.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from facetrack_cli.cli.main import cli

# Measured when set (this machine, 2026-12-17), trained on the training take's labels and
# its frames, with the lip-corner templates: predictive r 0.9835, RMSE 0.0247, lag +0.08
# frames; smooth r 0.985, RMSE 0.025, lag +0.01; raw observations (none) RMSE 0.026. Without
# the corners: predictive r 0.977, RMSE 0.029; smooth r 0.980; raw RMSE 0.030 (and on the
# labels alone, before `train TAKE_DIR`: predictive r 0.966, RMSE 0.041). The thresholds lie
# between the last two runs. With the glabella templates too (2026-12-17): predictive r
# 0.9863, RMSE 0.0213, lag +0.06; smooth r 0.988, RMSE 0.020; raw RMSE 0.023: the RMSE
# threshold lies between that run and the one before.
MIN_R_PREDICTIVE = 0.98
MAX_RMSE_PREDICTIVE = 0.023
MIN_R_SMOOTH = 0.982

# A random timeline (mixtures of actions) on a still take, measured when set (2026-12-17):
# predictive r 0.978, RMSE 0.033 with the lip-corner templates; without them r 0.932, RMSE
# 0.047 (the labels alone: r 0.945, RMSE 0.050: on this 10 s take the take's frames lower
# the error, and r with it); a model trained on apex labels alone (`--label-mixtures 0`,
# facetrack before mixture labels) r 0.924, RMSE 0.069. The thresholds lie between the
# first two, so losing the corners (or anything before them) shows. With the glabella
# templates too (2026-12-17): r 0.977, RMSE 0.035.
MIN_R_MIXTURES = 0.955
MAX_RMSE_MIXTURES = 0.040

# A random timeline turning yaw ±20° and pitch ±10°, measured when set (2026-12-16): the
# model trained with the default labels (head views) tracks every frame, RMSE 0.080, r 0.72,
# head-turn error median 0.32° (yaw) and 0.35° (pitch); the same labels' front view alone
# loses 33 % of the frames (turned beyond its templates) and has RMSE 0.101 on the others.
# Blending the views around a frame near the border of two views' cells (2026-12-17): RMSE
# 0.0795 → 0.0689, r 0.717 → 0.728; the thresholds lie between, so reading every frame with
# its nearest view alone again shows. The lip-corner templates (2026-12-17): RMSE 0.0666,
# r 0.735, too small a gain to move them. The glabella templates (2026-12-17): RMSE 0.0466,
# r 0.735; the RMSE threshold lies between that run and the one before.
MIN_R_TURNING = 0.72
MAX_RMSE_TURNING = 0.056
MAX_TURN_ERROR = 1.0  # degrees, median

# its labels and every 3rd frame of its mixtures of actions train the model
TRAIN = ["--duration", "20", "--seed", "11", "--timeline", "random", "--quiet"]
TURNING = ["--duration", "8", "--seed", "14", "--timeline", "random", "--pose-yaw", "20",
           "--pose-pitch", "10", "--labels-per-expression", "1", "--label-mixtures", "0",
           "--label-views", "none", "--quiet"]  # fmt: skip
MIXTURES = ["--duration", "10", "--seed", "13", "--timeline", "random",
            "--labels-per-expression", "1", "--label-mixtures", "0", "--label-views", "none",
            "--quiet"]  # fmt: skip
TEST = [
    "--duration",
    "8",
    "--seed",
    "12",
    "--timeline",
    "default",
    "--pose-scale",
    "0.08",
    "--pose-roll",
    "8",
    "--pose-shift",
    "0.03",
    "--light-gain",
    "0.15",
    "--noise",
    "1.5",
    "--labels-per-expression",
    "1",
    "--label-mixtures",
    "0",
    "--label-views",
    "none",
    "--quiet",
]


def run(*args: str) -> str:
    result = CliRunner().invoke(cli, list(args), catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result.output


@pytest.fixture(scope="module")
def takes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("e2e")
    run("synth", "--out", str(root / "train"), *TRAIN)
    run("synth", "--out", str(root / "test"), *TEST)
    run("synth", "--out", str(root / "mixtures"), *MIXTURES)
    run("synth", "--out", str(root / "turning"), *TURNING)
    run("train", str(root / "train"), "-o", str(root / "face.ftm"), "--quiet")
    return root


@functools.cache
def scores(root: Path, kind: str, take: str = "test") -> dict[str, float]:
    """``eval``'s summary of ``take`` tracked with the filter ``kind`` (tracked once per
    take and filter: several tests read the same run)."""
    states = root / f"{take}-{kind}.csv"
    report = root / f"{take}-{kind}.json"
    run(
        "track",
        str(root / take / "video.mkv"),
        "-m",
        str(root / "face.ftm"),
        "-o",
        str(states),
        "--filter",
        kind,
        "--quiet",
        "--force",
    )
    run(
        "eval",
        str(states),
        "--truth",
        str(root / take / "truth.csv"),
        "--json",
        str(report),
        "--quiet",
    )
    summary: dict[str, float] = json.loads(report.read_text())["summary"]
    return summary


def test_predictive_filter_is_accurate_and_at_most_a_frame_late(takes: Path) -> None:
    s = scores(takes, "predictive")
    assert s["success_rate"] == 1.0
    assert s["mean_r"] >= MIN_R_PREDICTIVE
    assert s["mean_rmse"] <= MAX_RMSE_PREDICTIVE
    assert abs(s["median_lag_frames"]) <= 1.0


def test_smoother_has_no_lag(takes: Path) -> None:
    s = scores(takes, "smooth")
    assert s["mean_r"] >= MIN_R_SMOOTH
    assert abs(s["median_lag_frames"]) <= 0.5


def test_smoothing_lowers_the_error_of_the_raw_observations(takes: Path) -> None:
    raw = scores(takes, "none")
    smooth = scores(takes, "smooth")
    assert smooth["mean_rmse"] < raw["mean_rmse"]


def test_mixtures_of_actions_are_read_as_mixtures(takes: Path) -> None:
    s = scores(takes, "predictive", "mixtures")
    assert s["success_rate"] == 1.0
    assert s["mean_r"] >= MIN_R_MIXTURES
    assert s["mean_rmse"] <= MAX_RMSE_MIXTURES
    assert abs(s["median_lag_frames"]) <= 1.0


def test_turning_heads_are_read_through_the_head_views(takes: Path) -> None:
    s = scores(takes, "predictive", "turning")
    assert s["success_rate"] == 1.0
    assert s["mean_r"] >= MIN_R_TURNING
    assert s["mean_rmse"] <= MAX_RMSE_TURNING
    assert abs(s["median_lag_frames"]) <= 1.0
    states = pd.read_csv(takes / "turning-predictive.csv")
    truth = pd.read_csv(takes / "turning" / "truth.csv")
    for axis in ("yaw", "pitch"):  # the head turn, estimated from the pose templates
        error = np.abs(states[f"pose.{axis}"] - truth[f"pose.{axis}"])
        assert np.median(error) <= MAX_TURN_ERROR, (axis, np.median(error))
