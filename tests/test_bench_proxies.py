"""benchmarks/peers/proxies.py: MediaPipe landmark proxies, r and shots (no peer venv needed)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "peers" / "proxies.py"
_SPEC = importlib.util.spec_from_file_location("bench_proxies", _PATH)
assert _SPEC is not None and _SPEC.loader is not None
proxies = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(proxies)


def _face(gap: float, width: float, lids: tuple[float, float]) -> np.ndarray:
    """468 landmarks (pixels) with the outer eye corners 100 px apart, each eye 30 px wide,
    the lips ``gap`` apart, the mouth ``width`` wide and the lids ``lids`` (right, left) apart."""
    points = np.zeros((468, 3))
    eyes = (((33, 133, 159, 145), 0.0, 30.0, lids[0]),
            ((263, 362, 386, 374), 100.0, 70.0, lids[1]))
    for (outer, inner, upper, lower), x_outer, x_inner, lid in eyes:
        points[outer, :2], points[inner, :2] = (x_outer, 0.0), (x_inner, 0.0)
        centre = (x_outer + x_inner) / 2
        points[upper, :2], points[lower, :2] = (centre, -lid / 2), (centre, lid / 2)
    points[13, :2], points[14, :2] = (50.0, 60.0), (50.0, 60.0 + gap)
    points[61, :2], points[291, :2] = (50.0 - width / 2, 65.0), (50.0 + width / 2, 65.0)
    return points


def test_proxies_are_the_distance_ratios_whatever_the_similarity() -> None:
    rng = np.random.default_rng(3)
    face = _face(gap=12.0, width=55.0, lids=(9.0, 6.0))
    frames = []
    for _ in range(5):  # the same face at another scale, roll and place in each frame
        angle, scale, shift = rng.uniform(-0.5, 0.5), rng.uniform(0.5, 3.0), rng.uniform(-80, 80, 2)
        R = scale * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        moved = face.copy()
        moved[:, :2] = face[:, :2] @ R.T + shift
        frames.append(moved)
    frames.append(np.full((468, 3), np.nan))  # no face found
    out = proxies.landmark_proxies(np.stack(frames))
    for name, value in (("mouth_opening", 0.12), ("mouth_width", 0.55),
                        ("eye_opening_r", 9.0 / 30.0), ("eye_opening_l", 6.0 / 30.0)):
        np.testing.assert_allclose(out[name][:5], value, rtol=1e-9)
        assert np.isnan(out[name][5])


def test_pearson_skips_missing_frames_like_scipy_on_the_rest() -> None:
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=50), rng.normal(size=50)
    b += a
    a[[3, 10]], b[[7]] = np.nan, np.nan
    keep = np.isfinite(a) & np.isfinite(b)
    assert proxies.pearson(a, b) == pytest.approx(stats.pearsonr(a[keep], b[keep])[0])
    assert np.isnan(proxies.pearson(np.ones(10), np.arange(10.0)))  # no spread
    assert np.isnan(proxies.pearson(np.array([1.0, 2.0]), np.array([1.0, 3.0])))


def test_shots_are_runs_of_equal_labels() -> None:
    labels = np.array(["a", "a", "b", "b", "b", "a", "c"])
    assert proxies.shots(labels) == [(0, 2, "a"), (2, 5, "b"), (5, 6, "a"), (6, 7, "c")]
    assert proxies.shots(np.array([])) == []


def test_the_calibrated_threshold_separates_best_with_a_margin() -> None:
    confidence = np.array([0.9, 0.95, 0.99, 0.4, 0.1, 0.5, 0.92])
    own = np.array([True, True, True, False, False, False, False])
    # 0.9 accepts every own frame and one other (0.92): balanced accuracy (1 + 3/4) / 2;
    # 0.95 rejects 0.9 and 0.92: (2/3 + 1) / 2, lower; nothing does better than 0.9, and
    # halfway down to the next lower confidence (0.5) is 0.7
    assert proxies.calibrated_threshold(confidence, own) == pytest.approx(0.7)
    # perfectly separable: halfway between the others' highest and the own lowest
    assert proxies.calibrated_threshold(confidence[:6], own[:6]) == pytest.approx(0.7)
    assert proxies.calibrated_threshold(np.array([0.2, 1.0, 1.0]),
                                        np.array([False, True, True])) == pytest.approx(0.6)


def test_head_pose_recovers_the_turn_that_moved_the_landmarks() -> None:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(11)
    face = rng.normal(scale=40.0, size=(468, 3))
    turns = np.array([[0.0, 0.0, 0.0], [12.0, -5.0, 3.0], [-20.0, 8.0, -7.0], [4.0, 15.0, 0.5]])
    frames = [face @ Rotation.from_euler("YXZ", t, degrees=True).as_matrix().T
              + rng.uniform(-50, 50, 3) for t in turns]
    frames.append(np.full((468, 3), np.nan))
    pose = proxies.head_pose(np.stack(frames), reference=0)
    np.testing.assert_allclose(pose[:4], turns, atol=1e-9)
    assert np.isnan(pose[4]).all()
    # landmarks off the rigid set (lips, brows) do not move the estimate
    moved = np.stack(frames[:4]).copy()
    moved[:, [13, 14, 107, 336]] += 30.0
    np.testing.assert_allclose(proxies.head_pose(moved, reference=0), turns, atol=1e-9)


def test_pose_free_leaves_what_the_turn_does_not_explain() -> None:
    rng = np.random.default_rng(12)
    pose = rng.uniform(-15, 15, size=(300, 3))
    own = rng.normal(size=300)
    curve = 0.3 + 0.02 * pose[:, 0] - 0.001 * pose[:, 1] ** 2 + 0.01 * own
    curve[[4, 9]] = np.nan
    out = proxies.pose_free(curve, pose)
    assert np.isnan(out[[4, 9]]).all()
    keep = np.isfinite(out)
    # the residual of an ordinary least-squares fit is orthogonal to each regressor
    for column in (np.ones(300), pose[:, 0], pose[:, 2], pose[:, 0] * pose[:, 1]):
        assert abs(np.dot(out[keep], column[keep])) < 1e-8 * len(out)
    # and what is left is the curve's own part (less its chance projection on 7 columns)
    assert stats.pearsonr(out[keep], own[keep])[0] > 0.97
