"""The direct model-based flow against renders whose activations are known, and against
OpenCV's warps of the neutral frame."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from facetrack_cli.fem.model import static_response
from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.flow.direct import EYE_STEP, _median
from facetrack_cli.match.detect import FaceFinder
from facetrack_cli.pipeline import analyze
from facetrack_cli.pipeline.analyze import Analysis
from facetrack_cli.pipeline.synth import load_texture
from facetrack_cli.render.camera import Camera, Pose
from facetrack_cli.render.scene import FaceScene, Light, render

LABELS = Path(__file__).resolve().parents[2] / "fixtures" / "clip" / "labels"


def _grey(name: str) -> np.ndarray:
    image = cv2.imread(str(LABELS / name), cv2.IMREAD_GRAYSCALE)
    assert image is not None, name
    return image


@pytest.fixture(scope="module")
def analysis() -> Analysis:
    neutral = _grey("neutral_00.png")
    found = FaceFinder().find(neutral)[1]
    assert found is not None
    return Analysis(neutral, found[1], "neutral_00.png")


def test_stills_of_known_activations_are_measured(analysis: Analysis) -> None:
    """synth's still renders of every facial action (exact activations in labels.csv)."""
    table = pd.read_csv(LABELS / "labels.csv")
    table = table[table.image.str.endswith("_00.png")]
    flow = analysis.flow
    truth = table[[f"a.{m}" for m in MUSCLE_NAMES]].to_numpy()
    measured = np.array([flow.fit(_grey(name)).params.a for name in table.image])
    r = [np.corrcoef(truth[:, i], measured[:, i])[0, 1] for i in range(len(MUSCLE_NAMES))]
    assert np.mean(r) >= 0.97, dict(zip(MUSCLE_NAMES, np.round(r, 3), strict=True))
    assert min(r) >= 0.85, dict(zip(MUSCLE_NAMES, np.round(r, 3), strict=True))
    assert np.sqrt(np.mean((truth - measured) ** 2)) <= 0.08
    neutral = measured[list(table.image).index("neutral_00.png")]
    # the neutral frame against itself: the searched controls (gaze, lids) end at a
    # parabola's vertex through steps of EYE_STEP, within a small share of one
    assert np.abs(neutral).max() < EYE_STEP / 8


def test_both_lids_shut_keep_the_gaze_of_the_start(analysis: Analysis) -> None:
    """With both lids shut the frame does not show the irises: the gaze is the start's (the
    frame before's, along a video), not whatever the lids' skin correlates best with."""
    flow = analysis.flow
    gaze, lids = (MUSCLE_NAMES.index(m) for m in ("gaze_x", "orbicularis_oculi_l"))
    for start_gaze in (0.0, 0.3):
        start = flow.start()
        start.a[gaze] = start_gaze
        a = flow.fit(_grey("eyes_closed_00.png"), start).params.a
        assert a[lids] >= 0.9 and a[lids + 1] >= 0.9
        assert a[gaze] == start_gaze
    # an open eye's gaze is measured, whatever the start
    start = flow.start()
    start.a[gaze] = 0.3
    assert flow.fit(_grey("gaze_left_00.png"), start).params.a[gaze] >= 0.8


def test_half_shut_lids_are_read_at_their_closure() -> None:
    """Renders of both lids partly shut (nothing else moving), against a render of the
    neutral face whose eyes the detector found: each lid reads its activation within 0.12.
    Measured when set (2026-12-24): errors 0.00-0.08; with the eye centres as found (a pixel
    high, the lid margins with them) 0.23-0.39, every lid read shut by a quarter more."""
    model = analyze.build_face_model()  # the session's one (tests/conftest.py)
    scene = FaceScene.from_mesh(model.mesh, load_texture(None, model, np.random.default_rng(0)),
                                seed=0)
    camera = Camera(320, 240)

    def grey(lids: float) -> np.ndarray:
        a = np.zeros(len(MUSCLE_NAMES))
        a[[MUSCLE_NAMES.index(f"orbicularis_oculi_{s}") for s in "lr"]] = lids
        image = render(scene, static_response(model, a), 0.0, Pose(), Light(), camera)
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)

    neutral = grey(0.0)
    found = FaceFinder().find(neutral)[1]
    assert found is not None
    flow = Analysis(neutral, found[1], "neutral", model=model).flow
    lids = [MUSCLE_NAMES.index(f"orbicularis_oculi_{s}") for s in "lr"]
    for closure in (0.15, 0.3, 0.45):
        measured = flow.fit(grey(closure).astype(np.float32)).params.a[lids]
        assert np.abs(measured - closure).max() <= 0.12, (closure, measured)


def test_a_warped_neutral_frame_is_its_similarity(analysis: Analysis) -> None:
    """cv2.warpAffine moves the neutral frame by a known similarity and light: the fit
    recovers both and no activation."""
    flow = analysis.flow
    neutral = _grey("neutral_00.png").astype(np.float32)
    scale, roll, shift = 1.06, math.radians(4.0), np.array([3.5, -2.0])
    c = flow.centre
    R = scale * np.array([[math.cos(roll), -math.sin(roll)], [math.sin(roll), math.cos(roll)]])
    S = np.column_stack([R, c + shift - R @ c])
    frame = cv2.warpAffine(neutral, S, (neutral.shape[1], neutral.shape[0]),
                           flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    frame = 0.9 * frame + 12.0
    fit = flow.fit(frame)
    points = np.vstack([analysis.eyes.left, analysis.eyes.right, analysis.mouth])
    ones = np.ones((3, 1))
    moved = np.hstack([points, ones]) @ fit.matrix(c).T
    np.testing.assert_allclose(moved, np.hstack([points, ones]) @ S.T, atol=0.25)
    c0, c1 = fit.params.light[:2]
    grey = float(flow.levels[0].values.mean())
    assert (1 + c0) * grey + c1 == pytest.approx(0.9 * grey + 12.0, abs=1.0)
    assert c0 == pytest.approx(-0.1, abs=0.05)
    assert np.abs(fit.params.a).max() < 0.05
    assert fit.score > 0.99


def test_the_fit_is_deterministic(analysis: Analysis) -> None:
    frame = _grey("smile_00.png")
    one, two = analysis.flow.fit(frame), analysis.flow.fit(frame)
    assert np.array_equal(one.params.vector(), two.params.vector())


def test_the_robust_scale_is_numpys_median_exactly() -> None:
    """The fit's median of |residuals| (one partition) is ``np.median``'s value bit for bit,
    for odd and even counts, ties and a single value."""
    rng = np.random.default_rng(7)
    for n in (1, 2, 3, 10, 11, 1000, 1001):
        for values in (rng.standard_normal(n) * 50.0, np.round(rng.random(n) * 4.0)):
            x = np.abs(values)
            assert _median(x) == float(np.median(x))
