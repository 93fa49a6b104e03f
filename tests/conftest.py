"""Shared test fixtures."""

from __future__ import annotations

import functools
import os
import signal
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import settings

# Property tests draw the same examples on every run and keep no example database: a run of
# `make test` on CI is the run made here (a rare example found once would otherwise come back
# only on some machines, and a flaky failure cannot be told from a regression).
settings.register_profile("facetrack", derandomize=True, database=None)
settings.load_profile("facetrack")

FIXTURES = Path(__file__).resolve().parent.parent / "fixtures"


@pytest.fixture
def fixtures_dir() -> Path:
    """The committed fixtures folder (small inputs, good and deliberately broken)."""
    return FIXTURES


@pytest.fixture
def unwritable_dir(tmp_path: Path) -> Path:
    """A directory mkstemp cannot create files in, even for root (/sys) where possible."""
    if os.geteuid() != 0:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        return locked
    try:
        fd, name = tempfile.mkstemp(dir="/sys")
    except OSError:
        return Path("/sys")
    os.close(fd)
    os.unlink(name)
    pytest.skip("no unwritable directory available to root here")


@pytest.fixture(scope="session", autouse=True)
def one_face_model_per_resolution() -> Iterator[None]:
    """The pipelines (synth, train, analyze, the overlay, ``model info``) build the face
    model each run, a pure function of its arguments: in the tests' process each
    distinct call builds it once for the session (the FEM's own tests call it as it is)."""
    from facetrack_cli.fem.model import build_face_model
    from facetrack_cli.pipeline import analyze, overlay, synth, train
    from facetrack_cli.pipeline import model as model_info

    built = functools.cache(build_face_model)
    with pytest.MonkeyPatch.context() as patch:
        for module in (analyze, model_info, overlay, synth, train):
            patch.setattr(module, "build_face_model", built)
        yield


#: Modules run before the others, longest first: under pytest-xdist (``make test``, each
#: file on one worker) one worker starts on the end-to-end takes, the longest setup of the
#: suite, while the other takes the next longest, and the short files left at the end
#: even out when the workers finish.
FIRST = ("test_end_to_end.py", "test_batch.py", "test_segments.py", "test_track_people.py",
         "test_synth_process.py", "test_track.py", "test_analyze.py", "test_views.py")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The tests of :data:`FIRST` first, in its order, the rest in theirs (a stable sort)."""
    order = {name: k for k, name in enumerate(FIRST)}
    items.sort(key=lambda item: order.get(item.path.name, len(FIRST)))


# A shell starts background jobs with SIGINT ignored, and a process inherits that: the
# tests that interrupt facetrack with SIGINT would then see it ignored. A handler installed
# here is reset to the default in every process the tests start.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
