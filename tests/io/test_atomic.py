"""Atomic outputs: errors raised while writing name the target, never the temporary name."""

from __future__ import annotations

import errno
from pathlib import Path

import pytest

from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.io.atomic import atomic_dir, atomic_path


def test_an_error_in_a_temporary_folder_names_the_target_folder(tmp_path: Path) -> None:
    target = tmp_path / "take"
    with pytest.raises(UsageProblem) as caught, atomic_dir(target) as tmp:
        raise UsageProblem(f"{tmp / 'labels' / 'smile_00.png'}: could not write image")
    assert str(caught.value) == f"{target / 'labels' / 'smile_00.png'}: could not write image"
    assert caught.value.exit_code == 2
    assert list(tmp_path.iterdir()) == []


def test_an_error_in_a_temporary_file_names_the_target_file(tmp_path: Path) -> None:
    target = tmp_path / "states.csv"
    with pytest.raises(FacetrackError) as caught, atomic_path(target) as tmp:
        raise FacetrackError(f"{tmp}: cannot write EXR (disk full)")
    assert str(caught.value) == f"{target}: cannot write EXR (disk full)"
    assert list(tmp_path.iterdir()) == []


def test_nested_temporary_files_are_named_by_the_outer_target(tmp_path: Path) -> None:
    """pipeline.track writes each state file through write_states inside an outer atomic_path."""
    target = tmp_path / "states.exr"
    with (
        pytest.raises(FacetrackError) as caught,
        atomic_path(target) as outer,
        atomic_path(outer) as inner,
    ):
        raise FacetrackError(f"{inner}: cannot write")
    assert str(caught.value) == f"{target}: cannot write"
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kind", ["file", "folder"])
def test_an_os_error_while_writing_becomes_one_line_about_the_target(
    tmp_path: Path, kind: str
) -> None:
    target = tmp_path / ("out.csv" if kind == "file" else "take")
    context = atomic_path(target) if kind == "file" else atomic_dir(target)
    with pytest.raises(FacetrackError) as caught, context as tmp:
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp))
    assert str(caught.value) == f"{target}: cannot write (No space left on device)"
    assert caught.value.exit_code == 1
    assert list(tmp_path.iterdir()) == []


def test_other_exceptions_pass_unchanged(tmp_path: Path) -> None:
    with pytest.raises(KeyError, match="x"), atomic_path(tmp_path / "a.txt"):
        raise KeyError("x")
    assert list(tmp_path.iterdir()) == []
