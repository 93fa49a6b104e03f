"""Atomic outputs: errors raised while writing name the target, never the temporary name;
the temporary files a killed writer leaves are found and removed (by the next writer of
the target when they are this host's and their process has ended, by remove_partials
whatever their origin)."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.io.atomic import atomic_dir, atomic_path, remove_partials, scratch_dir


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
    """A writer that writes its target through another atomic writer (a temporary inside
    a temporary) still names the outer target."""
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


ROOT = Path(__file__).resolve().parents[2]


def killed_writer(target: Path) -> Path:
    """The temporary file a process killed inside ``atomic_path(target)`` left."""
    before = set(target.parent.iterdir())
    script = ("import os, sys; from facetrack_cli.io.atomic import atomic_path\n"
              "with atomic_path(sys.argv[1]) as tmp:\n"
              "    tmp.write_text('half'); os._exit(9)\n")  # fmt: skip
    done = subprocess.run([sys.executable, "-c", script, str(target)], cwd=ROOT, check=False)
    assert done.returncode == 9
    (left,) = set(target.parent.iterdir()) - before
    return left


def test_the_leftovers_of_a_killed_writer_are_removed_and_nothing_else(tmp_path: Path) -> None:
    target = tmp_path / "take[1].csv"  # a glob character in the name
    # a writer that dies inside atomic_path: its clean-up never runs
    left = killed_writer(target)
    assert left.name.startswith(".take[1].") and left.name.endswith(".part.csv")
    target.write_text("whole")
    keep = [tmp_path / ".take[1].x.part.exr", tmp_path / ".take.x.part.csv",
            tmp_path / ".other.x.part.csv", tmp_path / ".take[1].b.x.part.csv"]  # fmt: skip
    for path in keep:
        path.write_text("another file's")
    assert remove_partials(target) == [left]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [target.name, *(p.name for p in keep)])
    assert target.read_text() == "whole"


def test_a_temporary_name_says_which_host_and_process_write_it(tmp_path: Path) -> None:
    with atomic_path(tmp_path / "states.csv") as tmp:
        prefix, _, suffix = tmp.name.rpartition("-")
        host, pid = prefix.removeprefix(".states.").split("-")
        assert (len(host), pid, suffix.endswith(".part.csv")) == (8, str(os.getpid()), True)


def test_the_next_writer_removes_what_an_ended_writer_left_and_nothing_else(
        tmp_path: Path) -> None:
    """The temporary of a process killed mid-write goes when the target is written again;
    a running process's (this one's), another host's and another target's stay."""
    target = tmp_path / "b.csv"
    left = killed_writer(target)
    host, dead = left.name.split(".")[2].split("-")[:2]
    other_host = "0" * 8 if host != "0" * 8 else "1" * 8
    keep = [tmp_path / f".b.{host}-{os.getpid()}-running.part.csv",
            tmp_path / f".b.{other_host}-{dead}-elsewhere.part.csv",
            tmp_path / f".a.{host}-{dead}-another.part.csv",
            tmp_path / f".b.{host}-{dead}-other.part.exr"]  # fmt: skip
    for path in keep:
        path.write_text("another writer's")
    with atomic_path(target) as tmp:
        tmp.write_text("whole")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [target.name, *(p.name for p in keep)])
    assert target.read_text() == "whole"


def test_a_scratch_folder_a_killed_process_left_goes_with_the_next_and_nothing_else(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A process killed inside ``scratch_dir`` leaves its folder; the next one of that kind
    removes it, and its own on leaving. A running process's (this one's), another host's
    and another kind's stay."""
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", None)  # read TMPDIR again
    script = ("import os; from facetrack_cli.io.atomic import scratch_dir\n"
              "with scratch_dir('rows') as tmp:\n"
              "    (tmp / 'a.raw').write_bytes(b'x'); os._exit(9)\n")  # fmt: skip
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=env, check=False)
    assert done.returncode == 9
    (left,) = tmp_path.iterdir()
    assert left.name.startswith("facetrack-rows-") and (left / "a.raw").exists()
    host, dead = left.name.split("-")[2:4]
    other_host = "0" * 8 if host != "0" * 8 else "1" * 8
    keep = [f"facetrack-rows-{host}-{os.getpid()}-running",
            f"facetrack-rows-{other_host}-{dead}-elsewhere",
            f"facetrack-eval-{host}-{dead}-another"]
    for name in keep:
        (tmp_path / name).mkdir()
    with scratch_dir("rows") as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(f"facetrack-rows-{host}-")
        assert not left.exists()
        (tmp / "b.raw").write_bytes(b"y")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(keep)
