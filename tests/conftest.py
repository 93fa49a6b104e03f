"""Shared test fixtures."""

from __future__ import annotations

import functools
import os
import signal
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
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


def painted_once(paint: Callable[..., np.ndarray]) -> Callable[..., np.ndarray]:
    """``paint`` (:func:`~facetrack_cli.render.textures.procedural_texture`), each distinct
    call painted once: the same texture (a copy, for the caller to own) for the same mesh,
    generator state and size, and the generator left where the painting leaves it."""
    painted: dict[tuple[int, str, int], tuple[object, np.ndarray, dict[str, object]]] = {}

    def texture(mesh: object, rng: np.random.Generator, size: int = 1024) -> np.ndarray:
        key = (id(mesh), repr(rng.bit_generator.state), size)
        if key not in painted:  # the mesh is held too, so that its id is never reused
            painted[key] = (mesh, paint(mesh, rng, size), rng.bit_generator.state)
        _, image, after = painted[key]
        rng.bit_generator.state = after
        return image.copy()

    return texture


@pytest.fixture(scope="session", autouse=True)
def one_face_model_per_resolution() -> Iterator[None]:
    """The pipelines (synth, train, analyze, the overlay, ``model info``) build the face
    model, and synth and the overlay paint its procedural texture, each run, pure functions
    of their arguments: in the tests' process each distinct call is made once for the
    session (the FEM's and the renderer's own tests call them as they are)."""
    from facetrack_cli.fem.model import build_face_model
    from facetrack_cli.pipeline import analyze, overlay, synth, train
    from facetrack_cli.pipeline import model as model_info
    from facetrack_cli.render.textures import procedural_texture

    built = functools.cache(build_face_model)
    texture = painted_once(procedural_texture)
    with pytest.MonkeyPatch.context() as patch:
        for module in (analyze, model_info, overlay, synth, train):
            patch.setattr(module, "build_face_model", built)
        for module in (overlay, synth):
            patch.setattr(module, "procedural_texture", texture)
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
