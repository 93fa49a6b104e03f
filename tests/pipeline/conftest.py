"""Fixtures shared by the pipeline tests."""

from __future__ import annotations

from pathlib import Path

import pytest
from support.cache import made_once, run_folder

from facetrack_cli.pipeline.train import save, train

CLIP = Path(__file__).resolve().parents[2] / "fixtures" / "clip"


@pytest.fixture(scope="module")
def clip_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The default model on the fixture clip's labels (shared with tests/cli, same file name)."""
    return made_once(run_folder(tmp_path_factory.getbasetemp()) / "clip-model.ftm",
                     lambda path: save(train(CLIP / "labels", quiet=True), path))
