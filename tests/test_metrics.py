"""Metrics on closed-form signals, against formulas written out here."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from facetrack_cli.metrics import (
    MuscleMetrics,
    compare,
    concordance,
    cross_correlation,
    lag_frames,
    mae,
    pearson_r,
    rmse,
    success_rate,
    summarize,
)

FPS = 30.0


def sine(delay: float, n: int = 300, period: float = 40.0) -> np.ndarray:
    """sin(2π (t − delay) / period) on frames t = 0..n−1: trails sin(2πt/period) by delay."""
    return np.sin(2 * np.pi * (np.arange(n) - delay) / period)


@pytest.mark.parametrize("delay", [2.3, 0.0, 0.5, 7.8])
def test_a_delayed_sine_gives_its_delay_positive(delay: float) -> None:
    m = compare(sine(delay), sine(0.0), fps=FPS, max_lag_frames=15)
    assert m.lag_frames == pytest.approx(delay, abs=0.05)
    assert m.lag_ms == pytest.approx(m.lag_frames * 1000.0 / FPS)
    if delay:
        assert m.lag_frames > 0


def test_an_estimate_that_leads_has_negative_lag() -> None:
    assert lag_frames(sine(-2.3), sine(0.0), max_lag=15) == pytest.approx(-2.3, abs=0.05)


def test_lag_of_a_smooth_non_periodic_signal() -> None:
    t = np.arange(400.0)
    truth = np.exp(-(((t - 150) / 20) ** 2)) + 0.5 * np.exp(-(((t - 260) / 8) ** 2))
    estimate = np.interp(t - 2.3, t, truth)  # linear interpolation of the same curve
    assert lag_frames(estimate, truth, max_lag=20) == pytest.approx(2.3, abs=0.05)


def test_lag_ignores_invalid_frames() -> None:
    rng = np.random.default_rng(1)
    estimate, truth = sine(2.3), sine(0.0)
    valid = rng.uniform(size=estimate.size) > 0.15
    estimate[~valid] = 50.0  # garbage on failed frames must not matter
    assert lag_frames(estimate, truth, 15, valid) == pytest.approx(2.3, abs=0.05)


def test_lag_beyond_the_search_is_the_edge() -> None:
    assert lag_frames(sine(9.0, period=200.0), sine(0.0, period=200.0), max_lag=4) == 4.0


def test_a_periodic_truth_gives_the_alias_nearest_zero() -> None:
    # period 12: lags 3 and 3 − 12 = −9 correlate equally well over their overlaps
    assert lag_frames(sine(3.0, period=12.0), sine(0.0, period=12.0), max_lag=11) == (
        pytest.approx(3.0, abs=0.05)
    )
    assert lag_frames(sine(-3.0, period=12.0), sine(0.0, period=12.0), max_lag=11) == (
        pytest.approx(-3.0, abs=0.05)
    )


def test_cross_correlation_peaks_at_the_shift() -> None:
    rng = np.random.default_rng(2)
    truth = rng.normal(size=200)
    estimate = np.roll(truth, 3)  # estimate(t) = truth(t − 3)
    lags, c = cross_correlation(estimate, truth, 5)
    assert lags[np.argmax(c)] == 3 and c.max() == pytest.approx(1.0)


def test_r_of_a_linear_transform_is_one() -> None:
    truth = sine(0.0) + 0.3 * sine(5.0, period=17.0)
    assert pearson_r(2.5 * truth - 0.7, truth) == pytest.approx(1.0, abs=1e-12)
    assert pearson_r(-0.5 * truth + 3.0, truth) == pytest.approx(-1.0, abs=1e-12)


def ccc_formula(x: np.ndarray, y: np.ndarray) -> float:
    """Lin (1989): 2 s_xy / (s_x² + s_y² + (x̄ − ȳ)²), 1/N moments."""
    s_xy = np.mean((x - np.mean(x)) * (y - np.mean(y)))
    return float(2 * s_xy / (np.var(x) + np.var(y) + (np.mean(x) - np.mean(y)) ** 2))


def test_ccc_penalizes_offset_and_scale_where_r_does_not() -> None:
    rng = np.random.default_rng(3)
    truth = rng.uniform(0, 1, size=500)
    assert concordance(truth, truth) == pytest.approx(1.0)
    for estimate in (truth + 0.2, 1.5 * truth, 0.8 * truth + 0.1 + 0.05 * rng.normal(size=500)):
        assert concordance(estimate, truth) == pytest.approx(ccc_formula(estimate, truth))
        assert concordance(estimate, truth) < pearson_r(estimate, truth)
    # an offset d with equal variances: ρ_c = 2 s² / (2 s² + d²)
    s2 = np.var(truth)
    assert concordance(truth + 0.2, truth) == pytest.approx(2 * s2 / (2 * s2 + 0.04))


def test_rmse_and_mae_by_hand() -> None:
    estimate, truth = np.array([0.1, 0.5, 0.9, 0.0]), np.array([0.0, 0.5, 0.6, 0.4])
    # errors 0.1, 0, 0.3, −0.4
    assert rmse(estimate, truth) == pytest.approx(math.sqrt((0.01 + 0 + 0.09 + 0.16) / 4))
    assert mae(estimate, truth) == pytest.approx((0.1 + 0 + 0.3 + 0.4) / 4)


def test_failed_frames_are_excluded_from_errors() -> None:
    rng = np.random.default_rng(4)
    truth = rng.uniform(size=100)
    estimate = truth + 0.01 * rng.normal(size=100)
    success = rng.uniform(size=100) > 0.2
    corrupted = np.where(success, estimate, 9.0)
    got = compare(corrupted, truth, valid=success, max_lag_frames=5)
    assert got.frames == success.sum()
    assert got.rmse == pytest.approx(rmse(estimate[success], truth[success]))
    assert got.mae == pytest.approx(mae(estimate[success], truth[success]))
    assert got.r == pytest.approx(pearson_r(estimate[success], truth[success]))
    assert got.ccc == pytest.approx(ccc_formula(estimate[success], truth[success]))


def test_nan_values_are_left_out() -> None:
    truth = sine(0.0)
    estimate = sine(1.0)
    estimate[10:20] = np.nan
    got = compare(estimate, truth, max_lag_frames=5)
    ok = np.isfinite(estimate)
    assert got.frames == ok.sum() and got.rmse == pytest.approx(rmse(estimate[ok], truth[ok]))
    assert got.lag_frames == pytest.approx(1.0, abs=0.05)


def test_a_flat_truth_or_estimate_gives_nan_without_warnings() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        flat_truth = compare(sine(0.0), np.zeros(300), fps=FPS)
        flat_estimate = compare(np.full(300, 0.3), sine(0.0), fps=FPS)
        nothing = compare(np.zeros(0), np.zeros(0), fps=FPS)
    for m in (flat_truth, flat_estimate):
        assert math.isnan(m.r) and math.isnan(m.ccc)
        assert math.isnan(m.lag_frames) and math.isnan(m.lag_ms)
        assert math.isfinite(m.rmse)
    assert flat_truth.rmse == pytest.approx(math.sqrt(0.5), rel=1e-2)
    assert nothing.frames == 0 and math.isnan(nothing.rmse)


def test_lag_ms_needs_fps() -> None:
    assert math.isnan(compare(sine(1.0), sine(0.0)).lag_ms)


def test_success_rate() -> None:
    assert success_rate([1, 0, 1, 1, np.nan]) == pytest.approx(0.6)


def test_summary_leaves_static_muscles_out_of_correlation_means() -> None:
    def m(r: float, rmse_: float, lag: float) -> MuscleMetrics:
        return MuscleMetrics(rmse_, rmse_, r, r, lag, lag * 1000 / FPS, 10)

    muscles = {"a": m(0.9, 0.1, 1.0), "b": m(0.7, 0.3, 3.0), "still": m(math.nan, 0.2, math.nan),
               "c": m(0.5, 0.2, 2.0)}
    summary = summarize(muscles, moving={"a", "b"}, success=0.95, frames=10)
    assert summary.mean_r == pytest.approx(0.8) and summary.mean_ccc == pytest.approx(0.8)
    assert summary.mean_rmse == pytest.approx((0.1 + 0.3 + 0.2 + 0.2) / 4)
    assert summary.median_lag_frames == pytest.approx(2.0)
    assert set(summary.as_dict()) == {"mean_r", "mean_ccc", "mean_rmse", "median_lag_frames",
                                      "success_rate", "frames"}


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    gain=st.floats(0.1, 10.0),
    offset=st.floats(-5.0, 5.0),
)
def test_correlations_bounded_and_ccc_never_above_r(seed: int, gain: float, offset: float) -> None:
    rng = np.random.default_rng(seed)
    truth = rng.uniform(size=50)
    estimate = gain * truth + offset + rng.normal(size=50)
    r, ccc = pearson_r(estimate, truth), concordance(estimate, truth)
    assert -1.0 <= r <= 1.0
    assert abs(ccc) <= abs(r) + 1e-12
    assert lag_frames(gain * estimate + offset, truth, 5) == pytest.approx(
        lag_frames(estimate, truth, 5), abs=1e-9
    )


@pytest.mark.parametrize("seed", [0, 1])
def test_cross_correlation_is_pearson_r_of_each_overlap(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x, y = rng.normal(size=97), rng.normal(size=97)
    valid = rng.random(97) > 0.2
    lags, c = cross_correlation(x, y, 6, valid)
    for k, c_k in zip(lags.tolist(), c, strict=True):
        est, ref = slice(max(k, 0), 97 + min(k, 0)), slice(max(-k, 0), 97 - max(k, 0))
        both = valid[est] & valid[ref]
        assert c_k == pytest.approx(np.corrcoef(x[est][both], y[ref][both])[0, 1], abs=1e-12)


def test_metrics_leave_their_inputs_as_they_were() -> None:
    rng = np.random.default_rng(4)
    x, y = rng.normal(size=40), rng.normal(size=40)
    kept = x.copy(), y.copy()
    pearson_r(x, y), concordance(x, y), rmse(x, y), mae(x, y)
    compare(x, y, max_lag_frames=3)
    np.testing.assert_array_equal(x, kept[0])
    np.testing.assert_array_equal(y, kept[1])
    # r and CCC as the textbook formulas give them
    assert pearson_r(x, y) == pytest.approx(np.corrcoef(x, y)[0, 1], abs=1e-12)
    assert concordance(x, y) == pytest.approx(
        2 * np.cov(x, y, bias=True)[0, 1] / (x.var() + y.var() + (x.mean() - y.mean()) ** 2),
        abs=1e-12)
