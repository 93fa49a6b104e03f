"""Fixtures of the command tests: the entry point as a user runs it, and a model trained once.

``facetrack`` runs :func:`facetrack_cli.cli.main.main` (the console script) inside click's
isolation, so exit statuses and stderr are exactly what a shell sees — including the
one-line ``facetrack: error: ...`` messages and any traceback that escapes.
"""

from __future__ import annotations

import sys
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from click.testing import CliRunner
from support.bombs import write_bomb
from support.cache import made_once, run_folder

from facetrack_cli.cli.main import main

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"
CLIP = FIXTURES / "clip"
BAD = FIXTURES / "bad"


@dataclass(frozen=True)
class Outcome:
    """What a shell sees of one ``facetrack`` run."""

    code: int
    stdout: str
    stderr: str

    @property
    def message(self) -> str:
        """The stderr text, which for a refusal must be a single line."""
        return self.stderr.strip()

    def assert_refused(self, *words: str) -> None:
        """Exit 1 or 2 with one stderr line that names ``words`` and shows no traceback."""
        assert self.code in (1, 2), (self.code, self.stdout, self.stderr)
        assert "Traceback" not in self.stderr + self.stdout, self.stderr
        lines = self.message.splitlines()
        assert len(lines) == 1, self.stderr
        for word in words:
            assert word in lines[0], (word, lines[0])


Facetrack = Callable[..., Outcome]


def run_facetrack(*args: object) -> Outcome:
    """Run ``facetrack ARGS...`` in process; an escaping exception becomes a traceback."""
    runner = CliRunner()
    argv = ["facetrack", *(str(a) for a in args)]
    with runner.isolation() as (out, err, _):
        saved, sys.argv = sys.argv, argv
        code = 0
        try:
            main()
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        except BaseException:  # what the interpreter would print before dying
            sys.stderr.write(traceback.format_exc())
            code = 1
        finally:
            sys.argv = saved
            sys.stdout.flush()
            sys.stderr.flush()
        return Outcome(code, out.getvalue().decode(), err.getvalue().decode())


@pytest.fixture(scope="session")
def facetrack() -> Facetrack:
    """``facetrack(*args) -> Outcome``: the command as a user runs it."""
    return run_facetrack


def trained_model(basetemp: Path) -> Path:
    """The bundle trained with the defaults on ``fixtures/clip/labels``, once per test run.

    Cached by file name in the folder the run's processes share
    (:func:`support.cache.run_folder` of the session's base temporary folder), so that every
    test module (``tests/pipeline/test_track.py`` trains the same way) shares it.
    """
    def make(path: Path) -> None:
        outcome = run_facetrack("train", CLIP / "labels", "-o", path, "--quiet")
        assert outcome.code == 0, outcome.stderr

    return made_once(run_folder(basetemp) / "clip-model.ftm", make)


@pytest.fixture(scope="session")
def clip_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Model bundle trained with the defaults on the fixture clip's labels."""
    return trained_model(tmp_path_factory.getbasetemp())


@pytest.fixture(scope="session")
def bomb(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3 MB bundle whose one listed array inflates to 3 GB (``support.bombs``)."""
    path = tmp_path_factory.mktemp("bomb") / "bomb.ftm"
    write_bomb(path, 3_000_000_000)
    return path
