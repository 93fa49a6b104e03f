"""Fixtures shared by the pipeline tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from facetrack_cli.pipeline.train import save, train

CLIP = Path(__file__).resolve().parents[2] / "fixtures" / "clip"


@pytest.fixture(scope="module")
def clip_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The default model on the fixture clip's labels (shared with tests/cli, same file name)."""
    path = tmp_path_factory.getbasetemp() / "clip-model.ftm"
    if not path.exists():
        save(train(CLIP / "labels", quiet=True), path)
    return path
