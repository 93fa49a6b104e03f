"""Temporary files that a killed writer leaves (facetrack_cli.io.atomic.remove_partials)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from facetrack_cli.io.atomic import atomic_path, remove_partials

ROOT = Path(__file__).resolve().parents[2]


def test_the_leftovers_of_a_killed_writer_are_removed_and_nothing_else(tmp_path: Path) -> None:
    target = tmp_path / "take[1].csv"  # a glob character in the name
    # a writer that dies inside atomic_path: its clean-up never runs
    script = ("import os, sys; from facetrack_cli.io.atomic import atomic_path\n"
              "with atomic_path(sys.argv[1]) as tmp:\n"
              "    tmp.write_text('half'); os._exit(9)\n")  # fmt: skip
    done = subprocess.run([sys.executable, "-c", script, str(target)], cwd=ROOT, check=False)
    assert done.returncode == 9
    (left,) = tmp_path.iterdir()
    assert left.name.startswith(".take[1].") and left.name.endswith(".part.csv")
    with atomic_path(target) as tmp:
        tmp.write_text("whole")
    keep = [tmp_path / ".take[1].x.part.exr", tmp_path / ".take.x.part.csv",
            tmp_path / ".other.x.part.csv", tmp_path / ".take[1].b.x.part.csv"]  # fmt: skip
    for path in keep:
        path.write_text("another file's")
    assert remove_partials(target) == [left]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [target.name, *(p.name for p in keep)])
    assert target.read_text() == "whole"
