"""Report rendering: terminal table, markdown, JSON dict and PNG plots."""

from __future__ import annotations

from pathlib import Path

import cv2
import matplotlib.image
import numpy as np
import pandas as pd
import pytest

from facetrack_cli.pipeline.evaluate import evaluate
from facetrack_cli.report import Report, format_markdown, format_table, write_plots

MUSCLES = ["frontalis_inner_l", "corrugator_r", "orbicularis_oculi_l", "zygomatic_major_l",
           "orbicularis_oris", "jaw_open", "gaze_x"]


@pytest.fixture
def report() -> Report:
    rng = np.random.default_rng(0)
    n = 120
    f = np.arange(n)
    truth = pd.DataFrame({"frame": f, "timestamp": f / 30.0})
    states = pd.DataFrame({"frame": f, "success": (f % 40 != 5).astype(int)})
    for i, m in enumerate(MUSCLES):
        a = 0.5 - 0.5 * np.cos(2 * np.pi * f / (30 + 7 * i)) if m != "gaze_x" else np.zeros(n)
        truth[f"a.{m}"] = a
        states[f"y.{m}"] = a + 0.02 * rng.normal(size=n)
        states[f"x.{m}"] = np.interp(f - 1.5, f, a)
    return evaluate(states, truth, states_name="s.csv", truth_name="t.csv")


def test_table_lists_every_muscle_and_the_summary(report: Report) -> None:
    text = format_table(report)
    lines = text.splitlines()
    assert lines[0] == "x (filtered estimate) vs a (activation)"
    for m in MUSCLES:
        row = next(line for line in lines if line and line.split()[0].rstrip("*") == m)
        if m == "gaze_x":
            assert row.startswith("gaze_x*") and "n/a" in row
        else:
            numbers = report.main.muscles[m]
            assert f"{numbers.rmse:.4f}" in row and f"{numbers.lag_frames:.2f}" in row
    s = report.main.summary
    assert f"mean r {s.mean_r:.3f}" in text and f"success {100 * s.success_rate:.1f} %" in text
    assert "y vs a:" in text  # the other comparison's summary line


def test_markdown_has_a_row_per_muscle_and_links_the_plots(report: Report) -> None:
    text = format_markdown(report, ["plots/brows.png", "plots/lag.png"])
    table = [line for line in text.splitlines() if line.startswith("| ") and "_" in line]
    assert {line.split("|")[1].strip().rstrip(" \\*") for line in table} >= set(MUSCLES)
    assert "![brows](plots/brows.png)" in text and "![lag](plots/lag.png)" in text
    assert "States `s.csv` against truth `t.csv`." in text
    assert "| y (RBF observation) vs a (activation) |" in text


def test_plots_are_readable_pngs_one_per_group_and_a_lag_chart(
    report: Report, tmp_path: Path
) -> None:
    written = write_plots(report, tmp_path)
    assert [p.name for p in written] == ["brows.png", "eyes.png", "mouth.png", "jaw_gaze.png",
                                         "lag.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in written)
    for path in written:
        image = matplotlib.image.imread(path)
        assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
        decoded = cv2.imread(str(path))
        assert decoded is not None and decoded.size > 0
        assert decoded.std() > 1  # something was drawn


def test_plots_are_byte_for_byte_reproducible(report: Report, tmp_path: Path) -> None:
    first, second = tmp_path / "1", tmp_path / "2"
    first.mkdir()
    second.mkdir()
    for a, b in zip(write_plots(report, first), write_plots(report, second), strict=True):
        data = a.read_bytes()
        assert data == b.read_bytes()
        assert b"matplotlib" not in data  # no version stamp in the metadata


def test_to_dict_nulls_nan(report: Report) -> None:
    d = report.to_dict()
    assert d["muscles"]["gaze_x"]["r"] is None
    assert d["comparisons"]["x_vs_a"]["static_muscles"] == ["gaze_x"]
