"""Sub-pixel peaks: exact on parabolas, a known fractional shift recovered through NCC."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from facetrack_cli.match.ncc import ncc
from facetrack_cli.match.peaks import subpixel_peak


def blob(shape: tuple[int, int], centre: tuple[float, float], sigma: float) -> np.ndarray:
    """A Gaussian blob (float32) centred at (x, y) pixels, pixel centres at integers."""
    y, x = np.mgrid[:shape[0], :shape[1]].astype(np.float64)
    r2 = (x - centre[0]) ** 2 + (y - centre[1]) ** 2
    return np.exp(-r2 / (2 * sigma**2)).astype(np.float32)


@pytest.mark.parametrize("shift", [(0.0, 0.0), (0.3, -0.2), (-0.45, 0.4), (2.25, 1.7), (0.5, 0.5)])
def test_recovers_a_fractional_shift_of_a_smooth_blob(shift: tuple[float, float]) -> None:
    rng = np.random.default_rng(0)
    template = blob((21, 21), (10.0, 10.0), 3.0)
    true_centre = (30.0 + shift[0], 27.0 + shift[1])
    frame = blob((61, 64), true_centre, 3.0) + rng.normal(0, 1e-3, (61, 64)).astype(np.float32)
    scores = ncc(torch.from_numpy(frame)[None, None], torch.from_numpy(template)[None, None])
    values, xy = subpixel_peak(scores)
    found = xy[0, 0].numpy() + 10.0  # template centre = corner + (w - 1) / 2
    assert np.abs(found - np.array(true_centre)).max() < 0.1
    assert values[0, 0] == pytest.approx(1.0, abs=2e-3)


@settings(max_examples=50, deadline=None)
@given(x0=st.floats(1.0, 8.0), y0=st.floats(1.0, 5.0), a=st.floats(0.05, 2.0),
       b=st.floats(0.05, 2.0), top=st.floats(-0.5, 0.9))
def test_exact_on_a_separable_parabola(x0: float, y0: float, a: float, b: float,
                                       top: float) -> None:
    y, x = np.mgrid[:7, :10].astype(np.float64)
    surface = top - a * (x - x0) ** 2 - b * (y - y0) ** 2
    ix, iy = int(np.argmax(surface.max(axis=0))), int(np.argmax(surface.max(axis=1)))
    values, xy = subpixel_peak(torch.from_numpy(surface)[None, None])
    # The vertex is recovered when the sampled maximum has both neighbours (it always has here
    # unless the true peak lies beyond the outermost half pixel).
    if 0 < ix < 9 and 0 < iy < 6:
        np.testing.assert_allclose(xy[0, 0].numpy(), [x0, y0], atol=1e-4)
        assert float(values[0, 0]) == pytest.approx(top, abs=1e-4)


def test_border_peaks_are_not_refined_past_the_map() -> None:
    scores = torch.zeros(1, 3, 5, 6)
    scores[0, 0, 0, 2], scores[0, 0, 0, 3] = 0.9, 0.5   # top edge: x refined, y stays 0
    scores[0, 1, 4, 5] = 0.7                             # corner: nothing to refine
    scores[0, 2] = -0.25                                 # flat map: first sample, no offset
    values, xy = subpixel_peak(scores)
    assert xy[0, 0, 1] == 0 and 2 < xy[0, 0, 0] < 2.5
    assert xy[0, 1].tolist() == [5.0, 4.0] and values[0, 1] == pytest.approx(0.7)
    assert xy[0, 2].tolist() == [0.0, 0.0] and values[0, 2] == pytest.approx(-0.25)
    assert torch.isfinite(values).all() and torch.isfinite(xy).all()


def test_batched_equals_one_by_one_and_values_stay_in_range() -> None:
    g = torch.Generator().manual_seed(1)
    scores = torch.rand(3, 4, 9, 11, generator=g) * 2 - 1
    scores[1, 2, 4, 5] = 1.0
    values, xy = subpixel_peak(scores)
    for b in range(3):
        for t in range(4):
            v, p = subpixel_peak(scores[b:b + 1, t:t + 1])
            assert v[0, 0] == values[b, t] and torch.equal(p[0, 0], xy[b, t])
            assert values[b, t] >= scores[b, t].max() and values[b, t] <= 1.0
    assert values[1, 2] == 1.0


def test_refuses_bad_shapes() -> None:
    with pytest.raises(ValueError, match="scores"):
        subpixel_peak(torch.zeros(3, 4, 5))
    with pytest.raises(ValueError, match="scores"):
        subpixel_peak(torch.zeros(1, 1, 0, 5))
