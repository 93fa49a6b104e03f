"""``facetrack eval STATES/ --truth-dir TAKES/``: pairing by name, one table, the same rules
as one take, in this process and on a Dask ``LocalCluster``."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from facetrack_cli.io.states import write_states

Facetrack = Callable[..., Any]  # the `facetrack` fixture of conftest.py
EVAL = Path(__file__).resolve().parents[2] / "fixtures" / "eval"
MUSCLES = ("jaw_open", "zygomatic_major_l", "gaze_x")

# take -> truth fixture: a whole take, a truth of its first 10 frames, one at 25 fps
TAKES = {"t1": "truth.csv", "t2": "truth_first_frames.csv", "t3": "truth_25fps.csv"}


@pytest.fixture
def corpus(tmp_path: Path) -> tuple[Path, Path]:
    """states/<take>.csv for t1-t3 and 'lone' (no take), t4.exr (no CSV of that name), a
    batch.csv that is not a state file; takes/<take>/truth.csv for t1-t4 and 'orphan'."""
    states, takes = tmp_path / "states", tmp_path / "takes"
    states.mkdir()
    for name in [*TAKES, "lone"]:
        shutil.copy(EVAL / "states.csv", states / f"{name}.csv")
    (states / "batch.csv").write_text("video,frames\nx.mp4,3\n")
    write_states(states / "t4.exr", pd.read_csv(EVAL / "states.csv"), {"fps": 30.0})
    for name, truth in [*TAKES.items(), ("t4", "truth.csv"), ("orphan", "truth.csv")]:
        (takes / name).mkdir(parents=True)
        shutil.copy(EVAL / truth, takes / name / "truth.csv")
    return states, takes


def test_unpaired_names_are_refused_before_any_work(
    facetrack: Facetrack, corpus: tuple[Path, Path], tmp_path: Path
) -> None:
    states, takes = corpus
    outcome = facetrack("eval", states, "--truth-dir", takes, "--json", tmp_path / "c.json")
    outcome.assert_refused(str(states), "without a take (lone)", "without a state file (orphan)",
                           "--allow-partial")  # fmt: skip
    assert not (tmp_path / "c.json").exists()


def test_one_table_per_take_per_muscle_and_overall(
    facetrack: Facetrack, corpus: tuple[Path, Path], tmp_path: Path
) -> None:
    states, takes = corpus
    args = ["eval", states, "--truth-dir", takes, "--allow-partial"]
    outcome = facetrack(*args, "--json", tmp_path / "c.json", "--markdown", tmp_path / "c.md")
    outcome.assert_refused("1 of 4 takes failed")  # t3: timestamps disagree
    table = json.loads((tmp_path / "c.json").read_text())
    assert list(table["takes"]) == ["t1", "t2", "t3", "t4"]
    t4 = table["takes"]["t4"]
    assert t4["states"] == str(tmp_path / "states" / "t4.exr") and t4["status"] == "ok"
    assert t4["summary"]["mean_r"] == pytest.approx(table["takes"]["t1"]["summary"]["mean_r"],
                                                    rel=1e-5)  # float32 in the EXR
    t1, t2, t3 = (table["takes"][n] for n in ("t1", "t2", "t3"))
    assert t1["status"] == t2["status"] == "ok" and t3["status"] == "failed"
    assert "timestamps disagree" in t3["error"] and "truth.csv" in t3["error"]
    assert t1["coverage"]["frames_evaluated"] == 20 and not t1["coverage"]["partial"]
    assert t2["coverage"]["frames_evaluated"] == 10 and t2["coverage"]["partial"]
    assert table["unpaired"] == {"states": ["lone"], "takes": ["orphan"]}

    # pooled over the scored frames of t1, t2 and t4, computed here from the fixtures
    s, truth = pd.read_csv(EVAL / "states.csv"), pd.read_csv(EVAL / "truth.csv")
    ok = s["success"].to_numpy() == 1
    first = np.arange(20) < 10
    for m in MUSCLES:
        e = s[f"x.{m}"].to_numpy() - truth[f"a.{m}"].to_numpy()
        errors = np.concatenate([e[ok], e[ok & first], e[ok]])  # t1, t2, t4
        assert table["muscles"][m]["rmse"] == pytest.approx(np.sqrt(np.mean(errors**2)), rel=1e-5)
        assert table["muscles"][m]["mae"] == pytest.approx(np.mean(np.abs(errors)), rel=1e-5)
    r = [table["takes"][n]["muscles"]["jaw_open"]["r"] for n in ("t1", "t2", "t4")]
    assert table["muscles"]["jaw_open"]["r"] == pytest.approx(np.mean(r))
    assert table["muscles"]["gaze_x"]["r"] is None  # its truth never moves
    overall = table["overall"]
    assert (overall["frames"], overall["takes_scored"], overall["takes_failed"]) == (50, 3, 1)
    assert overall["success_rate"] == pytest.approx((19 + 9 + 19) / 50)

    lines = outcome.stdout.splitlines()
    assert lines[1].split()[:2] == ["t1", "ok"] and lines[3].split()[:2] == ["t3", "failed"]
    assert "10 of 20 / 10 (partial)" in lines[2]
    assert any(line.startswith("overall (3 takes scored, 1 failed)") for line in lines)
    markdown = (tmp_path / "c.md").read_text()
    for heading in ("## Takes", "## Muscles across takes", "## Overall", "## Unpaired"):
        assert heading in markdown
    assert "| jaw_open |" in markdown and "`orphan`" in markdown

    # the same table when the takes are scored on a LocalCluster of two processes
    again = facetrack(*args, "--json", tmp_path / "c2.json", "--jobs", "2", "--quiet")
    again.assert_refused("1 of 4 takes failed")
    assert json.loads((tmp_path / "c2.json").read_text()) == table
