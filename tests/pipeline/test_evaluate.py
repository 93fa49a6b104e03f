"""evaluate(): alignment, exclusions, the JSON layout and every refusal."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from facetrack_cli.errors import FacetrackError
from facetrack_cli.io.states import read_states, write_states
from facetrack_cli.io.truth import read_truth
from facetrack_cli.metrics import compare, lag_frames, parabolic_offset
from facetrack_cli.pipeline.evaluate import evaluate

FPS = 30.0
MOVING = ["frontalis_inner_l", "orbicularis_oculi_l", "zygomatic_major_l", "jaw_open"]
STILL = "gaze_x"
SUMMARY_KEYS = {"mean_r", "mean_ccc", "mean_rmse", "median_lag_frames", "success_rate", "frames"}
MUSCLE_KEYS = {"rmse", "mae", "r", "ccc", "lag_frames", "lag_ms"}


def activation(f: np.ndarray, i: int) -> np.ndarray:
    """A smooth 0..1 curve per muscle (different period each)."""
    return 0.5 - 0.5 * np.cos(2 * np.pi * f / (45.0 + 11.0 * i))


def take(n: int = 240, delay: float = 2.0, failures: tuple[int, ...] = ()) -> tuple[
        pd.DataFrame, pd.DataFrame]:
    """Truth a = curves, q = 0.97 a; states x = a delayed by ``delay`` frames, y = a + 0.01."""
    f = np.arange(n)
    truth = pd.DataFrame({"frame": f, "timestamp": f / FPS})
    states = pd.DataFrame({"frame": f, "timestamp": f / FPS, "success": 1})
    states.loc[list(failures), "success"] = 0
    for i, m in enumerate([*MOVING, STILL]):
        a = activation(f, i) if m != STILL else np.zeros(n)
        truth[f"a.{m}"] = a
        truth[f"q.{m}"] = 0.97 * a
        states[f"y.{m}"] = a + 0.01
        states[f"x.{m}"] = np.interp(f - delay, f, a) if m != STILL else np.full(n, 0.001)
    return states, truth


def test_json_layout_is_exactly_the_contract() -> None:
    states, truth = take()
    report = evaluate(states, truth).to_dict()
    assert {"summary", "muscles", "config"} <= set(report)
    assert set(report["summary"]) == SUMMARY_KEYS
    assert set(report["muscles"]) == {*MOVING, STILL}
    for numbers in report["muscles"].values():
        assert set(numbers) == MUSCLE_KEYS
    assert report["config"]["estimate"] == "x" and report["config"]["reference"] == "a"
    json.dumps(report, allow_nan=False)  # strict JSON: NaN became null


def test_values_of_a_delayed_estimate() -> None:
    states, truth = take(delay=2.0)
    report = evaluate(states, truth)
    for m in MOVING:
        numbers = report.main.muscles[m]
        assert numbers.lag_frames == pytest.approx(2.0, abs=0.05)
        assert numbers.lag_ms == pytest.approx(numbers.lag_frames * 1000 / FPS)
        j = list(report.main.muscles).index(m)
        direct = compare(states[f"x.{m}"], truth[f"a.{m}"], max_lag_frames=30)
        assert numbers.rmse == pytest.approx(direct.rmse)
        assert numbers.r == pytest.approx(direct.r)
        np.testing.assert_array_equal(report.main.references[:, j], truth[f"a.{m}"])
    summary = report.main.summary
    assert summary.mean_r == pytest.approx(np.mean([report.main.muscles[m].r for m in MOVING]))
    assert summary.median_lag_frames == pytest.approx(2.0, abs=0.05)
    assert summary.frames == 240 and summary.success_rate == 1.0
    assert report.config["fps"] == pytest.approx(FPS)


def test_static_muscles_are_reported_but_left_out_of_the_means() -> None:
    states, truth = take()
    report = evaluate(states, truth)
    assert report.main.static == (STILL,)
    assert report.config["static_muscles"] == [STILL]
    still = report.to_dict()["muscles"][STILL]
    assert still["r"] is None and still["rmse"] == pytest.approx(0.001)
    rmses = [m.rmse for m in report.main.muscles.values()]
    assert report.main.summary.mean_rmse == pytest.approx(np.mean(rmses))


def test_a_muscle_that_barely_moves_is_static() -> None:
    states, truth = take()
    truth["a.jaw_open"] *= 0.005  # range 0.005 < the 0.01 threshold
    assert "jaw_open" in evaluate(states, truth).main.static


def test_every_pair_is_compared_and_says_its_reference() -> None:
    states, truth = take()
    report = evaluate(states, truth).to_dict()
    pairs = report["comparisons"]
    assert set(pairs) == {"x_vs_a", "x_vs_q", "y_vs_a", "y_vs_q"}
    for key, pair in pairs.items():
        assert key == f"{pair['estimate']}_vs_{pair['reference']}"
    assert pairs["x_vs_a"]["summary"] == report["summary"]
    assert pairs["y_vs_a"]["muscles"]["jaw_open"]["rmse"] == pytest.approx(0.01)
    assert pairs["y_vs_q"]["muscles"]["jaw_open"]["lag_frames"] == pytest.approx(0.0, abs=0.01)


def test_reference_q_makes_the_deformation_state_primary() -> None:
    states, truth = take()
    report = evaluate(states, truth, reference="q").to_dict()
    assert report["config"]["reference"] == "q"
    assert report["summary"] == report["comparisons"]["x_vs_q"]["summary"]


def test_observations_alone_can_be_scored() -> None:
    states, truth = take()
    states = states.drop(columns=[c for c in states.columns if c.startswith("x.")])
    report = evaluate(states, truth, estimate="y")
    assert report.primary == "y_vs_a" and "x_vs_a" not in report.comparisons


def test_failed_frames_are_excluded_and_counted() -> None:
    failures = tuple(range(50, 74))
    states, truth = take(failures=failures)
    states.loc[list(failures), [c for c in states.columns if c.startswith("x.")]] = 5.0
    report = evaluate(states, truth)
    ok = states["success"].to_numpy() == 1
    assert report.main.summary.success_rate == pytest.approx(1 - len(failures) / 240)
    for m in MOVING:
        x, a = states[f"x.{m}"].to_numpy(), truth[f"a.{m}"].to_numpy()
        got = report.main.muscles[m]
        assert got.rmse == pytest.approx(np.sqrt(np.mean((x[ok] - a[ok]) ** 2)))
        assert got.lag_frames == pytest.approx(lag_frames(x, a, 30, ok))
        assert got.lag_frames == pytest.approx(2.0, abs=0.05)
    np.testing.assert_array_equal(report.valid, ok)


def test_frames_align_by_number_not_by_row() -> None:
    states, truth = take()
    expected = evaluate(states, truth).to_dict()
    shuffled = states.sample(frac=1.0, random_state=np.random.RandomState(0))
    extra = truth.assign(frame=truth["frame"] + 240)
    longer_truth = pd.concat([truth.iloc[::-1], extra], ignore_index=True)
    got = evaluate(shuffled, longer_truth, allow_partial=True).to_dict()
    assert got["summary"] == expected["summary"] and got["muscles"] == expected["muscles"]
    assert got["coverage"] == {
        "paired_by": "frame", "frames_evaluated": 240, "frames_states": 240,
        "frames_truth": 480, "states_frames": [0, 239], "truth_frames": [0, 479],
        "partial": True}  # fmt: skip


def test_missing_frames_are_gaps_not_shifts() -> None:
    states, truth = take()
    dropped = states.drop(index=range(100, 110))
    report = evaluate(dropped, truth, allow_partial=True)
    assert report.coverage["frames_evaluated"] == 230 and report.coverage["partial"]
    assert (report.coverage["frames_states"], report.coverage["frames_truth"]) == (230, 240)
    assert report.main.summary.frames == 230
    assert report.main.summary.success_rate == 1.0
    assert not report.valid[100:110].any() and report.frames.size == 240
    for m in MOVING:
        assert report.main.muscles[m].lag_frames == pytest.approx(2.0, abs=0.05)


def test_fps_from_the_states_attributes_wins() -> None:
    states, truth = take()
    states.attrs["fps"] = 60.0
    report = evaluate(states, truth)
    m = report.main.muscles["jaw_open"]
    assert m.lag_ms == pytest.approx(m.lag_frames * 1000 / 60.0)
    assert evaluate(states, truth, fps=25.0).config["fps"] == 25.0


def test_without_timestamps_lag_ms_is_null() -> None:
    states, truth = take()
    report = evaluate(states.drop(columns="timestamp"), truth.drop(columns="timestamp"))
    assert report.config["fps"] is None
    assert math.isnan(report.main.muscles["jaw_open"].lag_ms)
    np.testing.assert_array_equal(report.timestamps, np.arange(240))


def test_no_success_column_means_every_frame_counts() -> None:
    states, truth = take()
    report = evaluate(states.drop(columns="success"), truth)
    assert report.main.summary.success_rate == 1.0
    assert report.config["success_column"] is False


def broken(kind: str) -> tuple[pd.DataFrame, pd.DataFrame, str]:
    states, truth = take(n=30)
    if kind == "states without frame":
        return states.drop(columns="frame"), truth, "states.csv: missing column 'frame'"
    if kind == "truth without frame":
        return states, truth.drop(columns="frame"), "truth.csv: missing column 'frame'"
    if kind == "no x":
        x = [c for c in states.columns if c.startswith("x.")]
        return states.drop(columns=x), truth, "states.csv: missing columns x.*"
    if kind == "no a":
        a = [c for c in truth.columns if c.startswith("a.")]
        return states, truth.drop(columns=a), "truth.csv: missing columns a.*"
    if kind == "no muscles in common":
        renamed = states.rename(columns=lambda c: c.replace("x.", "x.other_"))
        return renamed, truth, "no muscles in common"
    if kind == "no frames in common":
        return states.assign(frame=states["frame"] + 1000), truth, "no frames in common"
    if kind == "text value":
        states["x.jaw_open"] = states["x.jaw_open"].astype(object)
        states.loc[3, "x.jaw_open"] = "high"
        return states, truth, "column 'x.jaw_open' has a non-numeric value in data row 4"
    if kind == "repeated frame":
        states.loc[5, "frame"] = 4
        return states, truth, "states.csv: frame 4 appears more than once"
    if kind == "fractional frame":
        return states.assign(frame=states["frame"] + 0.5), truth, "non-integer value"
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", [
    "states without frame", "truth without frame", "no x", "no a", "no muscles in common",
    "no frames in common", "text value", "repeated frame", "fractional frame",
])
def test_bad_tables_are_refused_in_one_line(kind: str) -> None:
    states, truth, message = broken(kind)
    with pytest.raises(FacetrackError) as info:
        evaluate(states, truth, states_name="states.csv", truth_name="truth.csv")
    assert message in str(info.value)
    assert "\n" not in str(info.value) and info.value.exit_code == 1


def test_bad_parameters_are_value_errors() -> None:
    states, truth = take(n=30)
    with pytest.raises(ValueError, match="reference"):
        evaluate(states, truth, reference="z")
    with pytest.raises(ValueError, match="max_lag_frames"):
        evaluate(states, truth, max_lag_frames=-1)


# --- what is paired with what ------------------------------------------------------------------


def test_tables_covering_different_frames_are_refused_naming_both_ranges() -> None:
    states, truth = take(n=900)
    with pytest.raises(FacetrackError) as info:
        evaluate(states, truth.iloc[:100], states_name="s.csv", truth_name="t.csv")
    assert str(info.value) == (
        "s.csv: covers frames 0-899 (900 frames) but t.csv covers frames 0-99 (100 frames); "
        "only 100 frames are in both (--allow-partial scores those)")
    report = evaluate(states, truth.iloc[:100], allow_partial=True)
    assert report.coverage["frames_evaluated"] == report.main.summary.frames == 100
    assert (report.coverage["frames_states"], report.coverage["frames_truth"]) == (900, 100)


@pytest.mark.parametrize(("shift", "refused"), [(0.4, False), (0.6, True)])
def test_timestamps_of_a_frame_may_differ_by_less_than_half_a_frame(
    shift: float, refused: bool
) -> None:
    states, truth = take()
    truth["timestamp"] += shift / FPS
    if refused:
        with pytest.raises(FacetrackError, match=r"timestamps disagree .*\(frame 0: 0 s vs 0.02 s"):
            evaluate(states, truth)
    else:
        assert evaluate(states, truth).coverage["frames_evaluated"] == 240


def test_align_by_timestamp_pairs_each_truth_frame_with_the_nearest_state() -> None:
    """States at 60 fps, truth at 30: truth frame j is states frame 2j; odd states frames
    are half a truth frame from any truth frame and stay unpaired."""
    states, truth = take(n=240)
    fast = states.iloc[np.repeat(np.arange(240), 2)].reset_index(drop=True)
    fast["frame"] = np.arange(480)
    fast["timestamp"] = np.arange(480) / (2 * FPS)
    fast.loc[1::2, [c for c in fast.columns if c.startswith("x.")]] = 9.0  # never scored
    with pytest.raises(FacetrackError, match="timestamps disagree"):
        evaluate(fast, truth)
    report = evaluate(fast, truth, align="timestamp", allow_partial=True)
    assert report.coverage["frames_evaluated"] == 240
    np.testing.assert_array_equal(report.frames[report.valid], np.arange(0, 480, 2))
    for m in MOVING:
        x, a = states[f"x.{m}"].to_numpy(), truth[f"a.{m}"].to_numpy()
        assert report.main.muscles[m].rmse == pytest.approx(np.sqrt(np.mean((x - a) ** 2)))
    assert report.config["fps"] == pytest.approx(2 * FPS)


def test_bad_alignment_is_a_value_error() -> None:
    states, truth = take(n=30)
    with pytest.raises(ValueError, match="align"):
        evaluate(states, truth, align="row")


def noisy_take(n: int, delay: int, seed: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    """:func:`take` with noise on the estimates, failed frames and a missing value."""
    states, truth = take(n=n, delay=float(delay))
    rng = np.random.default_rng(seed)
    for column in [c for c in states.columns if c.startswith(("x.", "y."))]:
        states[column] += rng.normal(scale=0.02, size=n)
    states.loc[rng.choice(n, size=n // 10, replace=False), "success"] = 0
    states.loc[n // 3, f"x.{MOVING[0]}"] = np.nan
    return states, truth


@pytest.mark.parametrize("suffix", [".csv", ".exr"])
def test_files_scored_in_pieces_equal_the_whole_tables_and_the_oracles(
    tmp_path: Path, suffix: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """evaluate_files reads the files a few rows (CSV) or channels (EXR) at a time and holds
    one muscle's columns at a time: the same report as the whole tables give, and the
    metrics that np.corrcoef, a mean of squares and scipy's correlation give."""
    from scipy.signal import correlate, correlation_lags

    from facetrack_cli.io import states as states_io
    from facetrack_cli.pipeline import evaluate as evaluate_module

    states, truth = noisy_take(n=301, delay=3, seed=5)
    states_path, truth_path = tmp_path / f"states{suffix}", tmp_path / "truth.csv"
    write_states(states_path, states, {"fps": FPS})
    truth.to_csv(truth_path, index=False)
    whole = evaluate(read_states(states_path), read_truth(truth_path), max_lag_frames=8,
                     fps=FPS, states_name=str(states_path), truth_name=str(truth_path))

    monkeypatch.setattr(states_io, "SPILL_CSV_ROWS", 7)  # chunk boundaries inside the lags
    monkeypatch.setattr(states_io, "SPILL_EXR_CHANNELS", 2)

    def whole_table(*args: object, **kwargs: object) -> None:
        raise AssertionError("a clean file is read whole")

    monkeypatch.setattr(evaluate_module, "read_states", whole_table)
    monkeypatch.setattr(evaluate_module, "read_truth", whole_table)
    report = evaluate_module.evaluate_files(states_path, truth_path, max_lag_frames=8)
    assert report.to_dict() == whole.to_dict()
    assert all(c.estimates is None and c.references is None
               for c in report.comparisons.values())  # no column of the take is kept

    scored = read_states(states_path)  # this module's own import: the reader itself
    for m in MOVING:
        x = scored[f"x.{m}"].to_numpy(dtype=np.float64)
        a = truth[f"a.{m}"].to_numpy()
        ok = (scored["success"].to_numpy() == 1) & np.isfinite(x)
        got = report.main.muscles[m]
        assert got.frames == ok.sum()
        assert got.rmse == pytest.approx(np.sqrt(np.mean((x[ok] - a[ok]) ** 2)), rel=1e-12)
        assert got.r == pytest.approx(np.corrcoef(x[ok], a[ok])[0, 1], abs=1e-12)
        # Pearson's r per overlap of the valid frames, lag by lag, from scipy's sums
        valid, x0, a0 = ok.astype(np.float64), np.where(ok, x, 0.0), np.where(ok, a, 0.0)
        near = np.abs(correlation_lags(x.size, a.size)) <= 8
        n_k, s_x, s_a, s_xa, s_xx, s_aa = (correlate(u, v)[near] for u, v in (
            (valid, valid), (x0, valid), (valid, a0), (x0, a0), (x0**2, valid), (valid, a0**2)))
        c = (s_xa - s_x * s_a / n_k) / np.sqrt((s_xx - s_x**2 / n_k) * (s_aa - s_a**2 / n_k))
        i = int(np.argmax(c))
        assert correlation_lags(x.size, a.size)[near][i] == 3
        assert got.lag_frames == pytest.approx(3 + parabolic_offset(*c[i - 1:i + 2]), abs=1e-9)


def test_kept_signals_are_each_tables_own() -> None:
    """An analysis's q.* scored against the truth's q.*: the same column names, two tables."""
    states, truth = take(n=120)
    analysis = states[["frame", "timestamp", "success"]].assign(
        **{f"q.{m}": 0.5 * truth[f"q.{m}"] for m in MOVING})
    report = evaluate(analysis, truth, reference="q")
    q = report.comparisons["q_vs_q"]
    assert q.estimates is not None and q.references is not None
    np.testing.assert_array_equal(q.estimates, 0.5 * truth[[f"q.{m}" for m in MOVING]])
    np.testing.assert_array_equal(q.references, truth[[f"q.{m}" for m in MOVING]])
