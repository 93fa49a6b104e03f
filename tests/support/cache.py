"""Files that several test modules share, made once per test run (and once for all the
pytest-xdist workers of a run, which then share the folder they are made in)."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from filelock import FileLock


def run_folder(basetemp: Path) -> Path:
    """The folder every process of this test run shares: the session's base temporary
    folder, or under pytest-xdist the folder that holds every worker's."""
    return basetemp.parent if os.environ.get("PYTEST_XDIST_WORKER") else basetemp


def made_once(path: Path, make: Callable[[Path], object]) -> Path:
    """``path``, made by ``make(path)`` unless it exists; one process makes it while the
    others wait. ``make`` must write ``path`` atomically or not at all."""
    with FileLock(f"{path}.lock"):
        if not path.exists():
            make(path)
    return path
