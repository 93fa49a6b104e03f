"""Accuracy and lag of estimated muscle states against ground truth.

Per muscle, on frames aligned by number: root-mean-square and mean absolute error,
Pearson's r, Lin's concordance correlation (which, unlike r, also penalizes offset and
scale), and the lag at which the estimate best correlates with the truth — the paper's
0.5–1 s delay is what facetrack's filters must remove. Every function takes plain arrays;
frames to leave out (tracking failures, NaN) are removed by :func:`compare`.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from dataclasses import asdict, dataclass

import numpy as np

# A signal whose range is below this (relative to its magnitude, at least 1) is flat:
# its correlations are undefined, and reported as NaN.
FLAT_TOLERANCE = 1e-9


def _vector(a: object) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).reshape(-1)


def is_flat(signal: object) -> bool:
    """True when a signal does not change (within :data:`FLAT_TOLERANCE`), or is empty.

    >>> is_flat([0.5, 0.5, 0.5]), is_flat([0.0, 0.1])
    (True, False)
    """
    x = _vector(signal)
    if x.size == 0:
        return True
    return bool(np.ptp(x) <= FLAT_TOLERANCE * max(1.0, float(np.max(np.abs(x)))))


def rmse(estimate: object, truth: object) -> float:
    """Root-mean-square error sqrt(mean((x̂ − x)²)); NaN for no frames.

    >>> rmse([1.0, 2.0, 3.0], [1.0, 2.0, 5.0])  # sqrt(4 / 3)
    1.1547005383792515
    """
    e = _vector(estimate) - _vector(truth)
    return math.sqrt(float(np.mean(np.square(e, out=e)))) if e.size else math.nan


def mae(estimate: object, truth: object) -> float:
    """Mean absolute error mean(|x̂ − x|); NaN for no frames.

    >>> mae([1.0, 2.0, 3.0], [1.0, 2.0, 5.0])
    0.6666666666666666
    """
    e = _vector(estimate) - _vector(truth)
    return float(np.mean(np.abs(e, out=e))) if e.size else math.nan


def pearson_r(estimate: object, truth: object) -> float:
    """Pearson correlation r = s_x̂x / (s_x̂ s_x); NaN when either signal is flat.

    >>> pearson_r([1.0, 2.0, 3.0], [10.0, 30.0, 50.0])
    1.0
    """
    return _correlations(_vector(estimate).copy(), _vector(truth).copy())[0]


def concordance(estimate: object, truth: object) -> float:
    """Lin's concordance correlation ρ_c = 2 s_x̂x / (s_x̂² + s_x² + (mean x̂ − mean x)²).

    Moments are population (1/N) moments (Lin 1989). ρ_c = 1 only when x̂ = x; an offset or
    a scale error lowers it where r stays 1. NaN when either signal is flat.

    >>> concordance([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    1.0
    >>> round(concordance([2.0, 3.0, 4.0], [1.0, 2.0, 3.0]), 12)  # (4/3) / (2/3 + 2/3 + 1)
    0.571428571429
    """
    return _correlations(_vector(estimate).copy(), _vector(truth).copy())[1]


def _correlations(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Pearson's r and Lin's ρ_c of two signals from their centred sums Σ dx·dy, Σ dx²,
    Σ dy², NaN when either is flat. ``x`` and ``y`` are centred in place: pass copies."""
    if is_flat(x) or is_flat(y):
        return math.nan, math.nan
    n = x.size
    mean_x, mean_y = x.mean(), y.mean()
    x -= mean_x
    y -= mean_y
    product = x * y
    s_xy = np.sum(product)
    s_xx = np.sum(np.multiply(x, x, out=product))
    s_yy = np.sum(np.multiply(y, y, out=product))
    r = float(s_xy / math.sqrt(float(s_xx * s_yy)))
    ccc = 2.0 * float(s_xy / n) / (float(s_xx / n) + float(s_yy / n)
                                   + float(mean_x - mean_y) ** 2)
    return max(-1.0, min(1.0, r)), ccc


def cross_correlation(
    estimate: object, truth: object, max_lag: int, valid: object | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Normalized cross-correlation c(k) for k = −K..K frames: Pearson's r per overlap.

    c(k) = r( x̂(t), x(t − k) ) over the frames t where both x̂(t) and x(t − k) exist and
    are valid, each side's mean removed over that overlap. Normalizing per overlap keeps
    the shrinking overlap at large |k| from biasing the peak toward k = 0 (a plain sum
    misplaces a 2.3-frame lag by ~0.25 frame on a few periods of a sine; this, by ~0.002).
    If x̂(t) = x(t − L), c peaks at k = L: positive k means the estimate trails the truth.

    Parameters
    ----------
    estimate, truth : array_like, shape (N,)
        Signals on consecutive frames.
    max_lag : int
        K, the largest shift searched (frames), ≥ 0.
    valid : array_like of bool, shape (N,), optional
        Frames to use (default: all).

    Returns
    -------
    lags : ndarray of int, shape (2K + 1,)
    c : ndarray, shape (2K + 1,)
        NaN where the overlap has fewer than 2 valid frames or a flat side.
    """
    x, y = _vector(estimate), _vector(truth)
    if x.shape != y.shape:
        raise ValueError(f"estimate and truth differ in length ({x.size} vs {y.size})")
    if max_lag < 0:
        raise ValueError(f"max_lag must be >= 0, got {max_lag}")
    ok = np.ones(x.size, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    n = x.size
    lags = np.arange(-max_lag, max_lag + 1)
    c = np.full(lags.size, np.nan)
    scratch = np.empty(n)  # the products summed, one lag's at a time
    for i, k in enumerate(lags.tolist()):
        if abs(k) >= n:
            continue
        # pairs (x̂(t), x(t − k)) for t = max(k, 0) .. n − 1 + min(k, 0)
        est = slice(max(k, 0), n + min(k, 0))
        ref = slice(max(-k, 0), n - max(k, 0))
        both = ok[est] & ok[ref]
        if np.count_nonzero(both) < 2:
            continue
        xs, ys = x[est][both], y[ref][both]
        xs -= xs.mean()
        ys -= ys.mean()
        product = scratch[:xs.size]
        norm = float(np.sum(np.multiply(xs, xs, out=product))
                     * np.sum(np.multiply(ys, ys, out=product)))
        if norm > 0:
            c[i] = float(np.sum(np.multiply(xs, ys, out=product))) / math.sqrt(norm)
    return lags, c


def parabolic_offset(left: float, centre: float, right: float) -> float:
    """Vertex of the parabola through (−1, left), (0, centre), (1, right).

    δ = (left − right) / (2 (left − 2 centre + right)); 0 when the three are collinear.

    >>> parabolic_offset(0.0, 1.0, 0.0) == 0
    True
    >>> round(parabolic_offset(1 - 1.3**2, 1 - 0.3**2, 1 - 0.7**2), 12)  # 1 − (k − 0.3)²
    0.3
    """
    curvature = float(left) - 2.0 * float(centre) + float(right)
    if curvature == 0:
        return 0.0
    return (float(left) - float(right)) / (2.0 * curvature)


def lag_frames(
    estimate: object, truth: object, max_lag: int, valid: object | None = None
) -> float:
    """Lag of the estimate behind the truth, in frames, from the cross-correlation peak.

    1. Choose the peak: the lag maximizing c(k) · (N − |k|) / N, the correlation weighted
       by its overlap. For a periodic truth (speech) every period gives an alias of the
       peak with nearly the same c(k); the weighting picks the alias nearest zero lag.
    2. Climb to the local maximum of c(k) itself from there (the weighting must not move
       the peak), and refine it to sub-frame precision by :func:`parabolic_offset` on its
       two neighbours. A peak at ±K (the lag may lie beyond the search) is not refined.

    Positive when the estimate trails. NaN when either signal is flat or no lag has a
    defined correlation.

    >>> t = np.arange(200.0)
    >>> round(lag_frames(np.sin(0.1 * (t - 3.0)), np.sin(0.1 * t), max_lag=10), 2)
    3.0
    >>> p = np.sin(2 * np.pi * t / 10)  # period 10: lags 2 and −8 correlate equally well
    >>> round(lag_frames(np.roll(p, 2), p, max_lag=9), 2)
    2.0
    """
    x, y = _vector(estimate), _vector(truth)
    ok = np.ones(x.size, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    if is_flat(x[ok]) or is_flat(y[ok]):
        return math.nan
    lags, c = cross_correlation(x, y, max_lag, ok)
    if not np.isfinite(c).any():
        return math.nan
    weighted = np.where(np.isfinite(c), c, -np.inf) * (x.size - np.abs(lags)) / x.size
    i = int(np.argmax(weighted))
    while True:
        neighbours = [j for j in (i - 1, i + 1) if 0 <= j < c.size and c[j] > c[i]]
        if not neighbours:
            break
        i = max(neighbours, key=lambda j: c[j])
    if 0 < i < c.size - 1 and np.isfinite(c[i - 1]) and np.isfinite(c[i + 1]):
        return float(lags[i]) + parabolic_offset(c[i - 1], c[i], c[i + 1])
    return float(lags[i])


@dataclass(frozen=True)
class MuscleMetrics:
    """Accuracy and lag of one muscle's estimate (errors in the signal's own units)."""

    rmse: float
    mae: float
    r: float
    ccc: float
    lag_frames: float
    lag_ms: float
    frames: int  # frames the errors were computed on

    def as_dict(self) -> dict[str, float]:
        """The reported numbers: rmse, mae, r, ccc, lag_frames, lag_ms (NaN kept)."""
        numbers = asdict(self)
        del numbers["frames"]
        return numbers


def compare(
    estimate: object,
    truth: object,
    *,
    valid: object | None = None,
    fps: float | None = None,
    max_lag_frames: int = 30,
) -> MuscleMetrics:
    """All metrics of one muscle's estimate x̂ against its truth x.

    Parameters
    ----------
    estimate, truth : array_like, shape (N,)
        Values on consecutive frames (frame i of both is the same video frame).
    valid : array_like of bool, shape (N,), optional
        Frames to score (e.g. ``success == 1``); non-finite values are left out as well.
    fps : float, optional
        Frame rate for ``lag_ms``; without it ``lag_ms`` is NaN.
    max_lag_frames : int
        Largest lag searched, capped at (N − 1) // 2 so that every overlap keeps at
        least half the frames.

    Examples
    --------
    >>> m = compare([0.0, 1.0, 0.0, 1.0], [0.0, 1.0, 0.0, 0.0], max_lag_frames=0)
    >>> m.rmse, m.mae, m.frames
    (0.5, 0.25, 4)
    """
    x, y = _vector(estimate), _vector(truth)
    if x.shape != y.shape:
        raise ValueError(f"estimate and truth differ in length ({x.size} vs {y.size})")
    ok = np.isfinite(x) & np.isfinite(y)
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool).reshape(-1)
    K = max(0, min(int(max_lag_frames), (x.size - 1) // 2))
    lag = lag_frames(x, y, K, ok)  # the frames not ok are never read
    lag_ms = lag * 1000.0 / fps if fps else math.nan
    scored_x, scored_y = x[ok], y[ok]
    errors = rmse(scored_x, scored_y), mae(scored_x, scored_y)
    r, ccc = _correlations(scored_x, scored_y)  # the copies, centred in place
    return MuscleMetrics(
        rmse=errors[0],
        mae=errors[1],
        r=r,
        ccc=ccc,
        lag_frames=lag,
        lag_ms=lag_ms,
        frames=int(np.count_nonzero(ok)),
    )


def success_rate(success: object) -> float:
    """Fraction of frames tracked successfully (``success`` = 1); NaN counts as failure.

    >>> success_rate([1, 1, 0, 1])
    0.75
    """
    s = _vector(success)
    return float(np.mean(s == 1)) if s.size else math.nan


def _mean(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan


def _median(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.median(finite)) if finite else math.nan


@dataclass(frozen=True)
class Summary:
    """One line for a whole take (see :func:`summarize`)."""

    mean_r: float
    mean_ccc: float
    mean_rmse: float
    median_lag_frames: float
    success_rate: float
    frames: int

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


def summarize(
    muscles: Mapping[str, MuscleMetrics],
    moving: Collection[str],
    success: float,
    frames: int,
) -> Summary:
    """Means over muscles: r, CCC and lag over the ``moving`` ones, RMSE over all.

    A muscle whose truth never moves has no defined correlation or lag; it still has an
    RMSE (the estimate should stay still too). NaN values are left out of each mean.
    """
    active = [name for name in muscles if name in moving]
    return Summary(
        mean_r=_mean([muscles[m].r for m in active]),
        mean_ccc=_mean([muscles[m].ccc for m in active]),
        mean_rmse=_mean([m.rmse for m in muscles.values()]),
        median_lag_frames=_median([muscles[m].lag_frames for m in active]),
        success_rate=success,
        frames=int(frames),
    )
