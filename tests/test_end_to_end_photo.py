"""synth → train → track → eval on a photo face, its eyes and mouth found by synth itself.

The face is matplotlib's portrait of Grace Hopper (``synth --texture``, no
``--texture-landmarks``), rendered small (160×120) and short so that the check stays
CI-sized: a 4 s still ``random`` training take with its apex labels and a few mixtures,
then a held-out 5 s take of the default timeline (another seed), tracked with the causal
``predictive`` filter and scored against the renderer's true activations.

Thresholds are the values measured when they were set, minus a margin (noted beside them),
so that a regression anywhere on the photo path (landmarks, texture mapping, training,
tracking) shows here.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib.cbook
import numpy as np
import pytest

from facetrack_cli import api

# Measured (2026-12-24, AMD EPYC without AVX-512): predictive r 0.9678, RMSE 0.0293, success
# 100 %, lag +0.03 frames (another machine read r 0.9866 when the check was set). The CI-sized
# takes make r sensitive to the texture's landmarks: moved by half a pixel they read r
# 0.969–0.980, RMSE 0.0257–0.0293; the mouth given 55 px too low (half the eyes' distance to
# it: a misplaced texture) reads r 0.9505, RMSE 0.0352. The thresholds lie between.
MIN_R = 0.96
MAX_RMSE = 0.032
#: Eye centres (the image's left, then right) in ``grace_hopper.jpg`` (512×600), read off the
#: photo by hand; the detection must land within ``EYE_TOLERANCE`` eye distances of them.
HAND_EYES = np.array([[220.0, 188.0], [305.0, 185.0]])
EYE_TOLERANCE = 0.1


def _take(out: Path, duration: float, seed: int, timeline: str, mixtures: int) -> api.Take:
    photo = str(matplotlib.cbook.get_sample_data("grace_hopper.jpg", asfileobj=False))
    return api.synth(out, duration=duration, seed=seed, timeline=timeline, texture=photo,
                     size=(160, 120), labels_per_expression=1, label_mixtures=mixtures,
                     label_views="none")


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[api.Take, dict[str, float]]:
    root = tmp_path_factory.mktemp("photo")
    train_take = _take(root / "train", 4.0, 11, "random", mixtures=10)
    test_take = _take(root / "test", 5.0, 7, "default", mixtures=0)
    model = api.train(train_take.labels, takes=[train_take.folder])
    states = api.track(test_take.video, model, filter="predictive")
    return train_take, api.evaluate(states, test_take.truth).summary


def test_synth_finds_the_eyes_of_the_photo(run: tuple[api.Take, dict[str, float]]) -> None:
    found = np.array(json.loads(Path(run[0].meta).read_text())["texture_landmarks"])
    distance = np.linalg.norm(HAND_EYES[1] - HAND_EYES[0])
    assert np.linalg.norm(found[:2] - HAND_EYES, axis=1).max() <= EYE_TOLERANCE * distance


def test_a_photo_face_is_tracked_accurately(run: tuple[api.Take, dict[str, float]]) -> None:
    s = run[1]
    assert s["success_rate"] == 1.0
    assert s["mean_r"] >= MIN_R
    assert s["mean_rmse"] <= MAX_RMSE
    assert abs(s["median_lag_frames"]) <= 1.0
