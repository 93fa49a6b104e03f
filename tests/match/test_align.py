import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from facetrack_cli.match import align


@given(scale=st.floats(0.5, 2.0), angle=st.floats(-40, 40), tx=st.floats(-50, 50),
       ty=st.floats(-50, 50))
@settings(max_examples=40, deadline=None)
def test_fit_recovers_a_known_similarity(scale: float, angle: float, tx: float, ty: float) -> None:
    rng = np.random.default_rng(0)
    src = rng.uniform(0, 200, size=(1, 6, 2))
    S = align.similarity(scale, angle, tx, ty)
    dst = align.apply(S[None], src)
    fit = align.fit_similarity(src, dst, np.ones((1, 6)))
    np.testing.assert_allclose(fit[0], S, atol=1e-9)
    s, a, x, y = (float(v[0]) for v in align.decompose(fit))
    assert s == pytest.approx(scale) and a == pytest.approx(angle, abs=1e-9)


def test_fit_matches_opencv_partial_affine_on_noisy_points() -> None:
    rng = np.random.default_rng(1)
    src = rng.uniform(0, 300, size=(20, 2))
    S = align.similarity(1.2, 12.0, 5.0, -7.0)
    dst = align.apply(S, src) + rng.normal(0, 0.5, size=src.shape)
    fit = align.fit_similarity(src[None], dst[None], np.ones((1, 20)))[0]
    # OpenCV's least-squares (no RANSAC) 4-DOF fit is the same estimator
    cv, _ = cv2.estimateAffinePartial2D(src, dst, method=cv2.LMEDS)
    np.testing.assert_allclose(fit, cv, atol=0.05)
    np.testing.assert_allclose(fit[:, :2], S[:, :2], atol=0.01)
    np.testing.assert_allclose(fit[:, 2], S[:, 2], atol=0.5)


def test_zero_weights_give_identity() -> None:
    src = np.zeros((2, 3, 2))
    fit = align.fit_similarity(src, src + 5.0, np.zeros((2, 3)))
    np.testing.assert_array_equal(fit, np.tile(np.eye(2, 3), (2, 1, 1)))


def test_compose_is_function_composition() -> None:
    rng = np.random.default_rng(2)
    A = align.similarity(1.3, 10, 4, 5)
    B = align.similarity(0.8, -25, -3, 9)
    p = rng.uniform(-10, 10, size=(5, 2))
    expected = align.apply(A, align.apply(B, p))
    np.testing.assert_allclose(align.apply(align.compose(A, B), p), expected)


def test_warp_to_canonical_samples_the_frame_at_S_p() -> None:
    rng = np.random.default_rng(3)
    frame = cv2.GaussianBlur(rng.uniform(0, 255, (120, 160)).astype(np.float32), (0, 0), 2)
    S = align.similarity(1.1, 8.0, 20.0, 10.0)
    canon = align.warp_to_canonical(frame[None], S[None], (80, 60))[0]
    # bilinear sample of the frame at S(p) for a few interior canonical pixels
    for x, y in [(10, 10), (40, 30), (70, 50)]:
        fx, fy = align.apply(S, np.array([[x, y]], dtype=np.float64))[0]
        x0, y0 = int(np.floor(fx)), int(np.floor(fy))
        ax, ay = fx - x0, fy - y0
        expected = ((1 - ax) * (1 - ay) * frame[y0, x0] + ax * (1 - ay) * frame[y0, x0 + 1]
                    + (1 - ax) * ay * frame[y0 + 1, x0] + ax * ay * frame[y0 + 1, x0 + 1])
        assert canon[y, x] == pytest.approx(expected, abs=0.1)
