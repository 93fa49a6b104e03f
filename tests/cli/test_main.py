import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from click.testing import CliRunner

from facetrack_cli import __version__
from facetrack_cli.cli import main as main_module
from facetrack_cli.cli.main import cli
from tests.cli.conftest import run_facetrack


def test_version() -> None:
    result = CliRunner().invoke(cli, ["--version"])
    assert result.exit_code == 0
    assert __version__ in result.output


def test_help_imports_no_heavy_library() -> None:
    code = (
        "import sys;"
        "from facetrack_cli.cli.main import cli;"
        "from click.testing import CliRunner;"
        "r = CliRunner().invoke(cli, ['--help']); assert r.exit_code == 0, r.output;"
        "heavy = {'torch', 'cv2', 'scipy', 'kornia', 'pandas', 'matplotlib'} & set(sys.modules);"
        "print(sorted(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def _raising(error: BaseException) -> Callable[..., None]:
    def command(*args: object, **kwargs: object) -> None:
        raise error

    return command


def _import_interrupted() -> ImportError:
    """The ImportError that a Ctrl-C while a compiled module initialises leaves."""
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as interrupt:
            raise ImportError("initialization failed") from interrupt
    except ImportError as error:
        return error


def test_a_ctrl_c_that_surfaces_as_another_error_is_an_interruption(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(main_module.cli, "main", _raising(_import_interrupted()))
    outcome = run_facetrack("track", "video.mp4")
    assert outcome.code == 1
    assert outcome.stderr.splitlines() == ["facetrack: interrupted; nothing was written"]


def test_an_error_of_facetracks_own_is_not_hidden_as_an_interruption(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A genuine failure (no Ctrl-C in its chain) still escapes with its traceback."""
    try:
        try:
            raise ValueError("a cause")
        except ValueError as cause:
            raise ImportError("initialization failed") from cause
    except ImportError as error:
        genuine = error
    monkeypatch.setattr(main_module.cli, "main", _raising(genuine))
    outcome = run_facetrack("track", "video.mp4")
    assert outcome.code == 1
    assert "Traceback" in outcome.stderr and "ImportError: initialization failed" in outcome.stderr


@pytest.mark.parametrize(("args", "words"), [
    (["track"], ["Missing argument 'VIDEOS...'", "'facetrack track --help'"]),
    (["track", "v.mp4", "-m", "missing.ftm", "-o", "s.csv"],
     ["'--model'", "missing.ftm", "does not exist"]),
    (["export", "s.csv", "-o", "a.csv", "--bogus"], ["No such option '--bogus'"]),
    (["bogus"], ["No such command 'bogus'", "'facetrack --help'"]),
])
def test_the_command_lines_own_errors_are_one_line(args: list[str], words: list[str],
                                                   tmp_path: Path) -> None:
    """A missing argument, a path that does not exist, an unknown option or command: exit 2
    and one line that says so and where the help is."""
    outcome = run_facetrack(*[str(tmp_path / a) if a.endswith((".ftm", ".mp4", ".csv")) else a
                              for a in args])
    outcome.assert_refused(*words)
    assert outcome.code == 2


def test_facetrack_alone_shows_the_help() -> None:
    outcome = run_facetrack()
    assert outcome.code == 2
    assert outcome.stderr.startswith("Usage: facetrack [OPTIONS] COMMAND")
    assert "Commands:" in outcome.stderr and "track" in outcome.stderr
