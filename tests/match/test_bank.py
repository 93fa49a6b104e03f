"""Template bank: multi-size matching equals per-template calls and OpenCV; array round trip."""

from __future__ import annotations

from functools import cache

import cv2
import numpy as np
import pytest
import torch
from skimage import color, data

from facetrack_cli.match.bank import TemplateBank, extract_template
from facetrack_cli.match.ncc import ncc
from facetrack_cli.match.peaks import subpixel_peak
from facetrack_cli.match.windows import windowed_ncc

BOXES = {"brows": (60, 40, 48, 20), "eye_l": (110, 60, 32, 24), "eye_r": (50, 62, 32, 24),
         "mouth": (70, 110, 48, 32), "face": (40, 30, 120, 120)}


@cache
def frames() -> np.ndarray:
    """Three real photographs as float32 grey (3, 180, 200)."""
    def grey(img: np.ndarray) -> np.ndarray:
        return cv2.resize(img.astype(np.float32), (200, 180), interpolation=cv2.INTER_AREA)
    return np.stack([grey(data.astronaut()[..., 1]), grey(color.rgb2gray(data.astronaut()) * 255),
                     grey(data.camera())])


def make_bank() -> TemplateBank:
    """One template per region (sizes 20×48, 24×32 twice, 32×48, 120×120), from frame 0."""
    f = frames()[0]
    names = [f"neutral/{r}" for r in BOXES]
    return TemplateBank(names, list(BOXES), [extract_template(f, b) for b in BOXES.values()])


def corners_to_centres(bank: TemplateBank) -> np.ndarray:
    """True centres (T, 2) of the bank's templates in frame 0."""
    return np.array([[x + (w - 1) / 2, y + (h - 1) / 2] for x, y, w, h in BOXES.values()])


def test_groups_by_size() -> None:
    bank = make_bank()
    assert {k: v.tolist() for k, v in bank.groups.items()} == {
        (20, 48): [0], (24, 32): [1, 2], (32, 48): [3], (120, 120): [4]}


def test_match_full_equals_per_template_calls_and_opencv() -> None:
    bank = make_bank()
    f = frames()
    scores, peaks = bank.match_full(f)
    assert scores.shape == (3, 5) and peaks.shape == (3, 5, 2)
    for t, template in enumerate(bank.templates):
        h, w = template.shape
        maps = ncc(torch.from_numpy(f)[:, None], torch.tensor(template)[None, None])
        values, xy = subpixel_peak(maps)
        np.testing.assert_allclose(scores[:, t], values[:, 0].numpy(), atol=1e-5)
        np.testing.assert_allclose(peaks[:, t], xy[:, 0].numpy() + [(w - 1) / 2, (h - 1) / 2],
                                   atol=1e-3)
        for b in range(3):
            ref = cv2.matchTemplate(f[b], template, cv2.TM_CCOEFF_NORMED)
            _, best, _, (x, y) = cv2.minMaxLoc(ref)
            assert np.floor(peaks[b, t] - [(w - 1) / 2, (h - 1) / 2] + 0.5).tolist() == [x, y]
            assert best - 2e-3 <= scores[b, t] <= 1.0
    np.testing.assert_allclose(scores[0], 1.0, atol=1e-5)
    np.testing.assert_allclose(peaks[0], corners_to_centres(bank), atol=0.3)


def test_match_windowed_equals_per_template_calls() -> None:
    bank = make_bank()
    f = frames()
    rng = np.random.default_rng(0)
    centres = corners_to_centres(bank) + rng.uniform(-5, 5, (3, 5, 2))
    scores, peaks = bank.match(f, centres, search=(8, 6))
    for t, template in enumerate(bank.templates):
        h, w = template.shape
        # The 120×120 face fits the 180-row frame with at most (180 - 120) // 2 = 30 rows of
        # search, so (8, 6) is kept for every template here.
        found = windowed_ncc(torch.from_numpy(f)[:, None], torch.tensor(template)[None, None],
                             torch.from_numpy(centres[:, t:t + 1]), (8, 6))
        np.testing.assert_allclose(scores[:, t], found.values[:, 0].numpy(), atol=1e-5)
        np.testing.assert_allclose(peaks[:, t], found.peaks[:, 0].numpy(), atol=1e-3)
    np.testing.assert_allclose(scores[0], 1.0, atol=1e-5)
    np.testing.assert_allclose(peaks[0], corners_to_centres(bank), atol=0.3)
    shared, shared_peaks = bank.match(f, centres[0], search=(8, 6))
    repeated, repeated_peaks = bank.match(f, np.stack([centres[0]] * 3), search=(8, 6))
    assert np.array_equal(shared, repeated) and np.array_equal(shared_peaks, repeated_peaks)


def test_search_is_reduced_to_what_fits_the_frame() -> None:
    bank = make_bank()
    f = frames()[:1]
    centres = corners_to_centres(bank)
    scores, peaks = bank.match(f, centres, search=(50, 50))  # the face window cannot be 220 px
    full_scores, full_peaks = bank.match_full(f)
    np.testing.assert_allclose(scores[0, 4], full_scores[0, 4], atol=1e-5)
    np.testing.assert_allclose(peaks[0, 4], full_peaks[0, 4], atol=1e-3)


def test_plain_array_round_trip() -> None:
    bank = make_bank()
    arrays, names, regions = bank.to_arrays()
    assert all(isinstance(a, np.ndarray) and a.dtype.kind in "fiu" for a in arrays.values())
    assert names == bank.names and regions == list(BOXES)
    back = TemplateBank.from_arrays({k: v.copy() for k, v in arrays.items()}, names, regions)
    assert back.names == bank.names and back.regions == bank.regions
    for a, b in zip(back.templates, bank.templates, strict=True):
        assert a.dtype == np.float32 and np.array_equal(a, b)
    for x, y in zip(back.match_full(frames()[:1]), bank.match_full(frames()[:1]), strict=True):
        assert np.array_equal(x, y)


def test_from_arrays_refuses_inconsistent_arrays() -> None:
    arrays, names, regions = make_bank().to_arrays()
    with pytest.raises(ValueError, match="missing"):
        TemplateBank.from_arrays({"template_pixels": arrays["template_pixels"]}, names, regions)
    with pytest.raises(ValueError, match="do not match"):
        TemplateBank.from_arrays({**arrays, "template_pixels": arrays["template_pixels"][:-1]},
                                 names, regions)
    with pytest.raises(ValueError, match="do not match"):
        TemplateBank.from_arrays(arrays, names[:-1], regions[:-1])
    with pytest.raises(ValueError, match="bad shapes"):
        TemplateBank.from_arrays({**arrays, "template_shapes": arrays["template_shapes"] * 0.5},
                                 names, regions)


def test_scaled_resizes_like_opencv_and_finds_the_scaled_frame() -> None:
    bank = make_bank()
    half = bank.scaled(0.5)
    for a, b in zip(half.templates, bank.templates, strict=True):
        expected = cv2.resize(b, (round(b.shape[1] / 2), round(b.shape[0] / 2)),
                              interpolation=cv2.INTER_AREA)
        assert np.array_equal(a, expected)
    double = bank.scaled(2.0)
    assert [t.shape for t in double.templates] == [(2 * h, 2 * w) for h, w in
                                                   (t.shape for t in bank.templates)]
    big = cv2.resize(frames()[0], (400, 360), interpolation=cv2.INTER_LINEAR)
    scores, peaks = double.match_full(big[None])
    assert (scores > 0.95).all()
    np.testing.assert_allclose(peaks[0], 2 * corners_to_centres(bank) + 0.5, atol=0.6)
    with pytest.raises(ValueError, match="factor"):
        bank.scaled(0.0)


def test_extract_template_copies_and_refuses_boxes_outside() -> None:
    img = frames()[0]
    t = extract_template(img, (10.2, 20.7, 30, 15))
    assert t.dtype == np.float32 and t.shape == (15, 30)
    assert np.array_equal(t, img[21:36, 10:40])
    t[:] = 0
    assert img[21, 10] != 0 or img[21:36, 10:40].any()
    for box in [(-1, 0, 5, 5), (190, 0, 20, 5), (0, 0, 0, 5), (0, 0, 5, float("nan"))]:
        with pytest.raises(ValueError, match="box"):
            extract_template(img, box)


def test_refuses_bad_banks_and_inputs() -> None:
    t = np.ones((4, 4), np.float32)
    with pytest.raises(ValueError, match="as many"):
        TemplateBank(["a", "b"], ["eye_l"], [t, t])
    with pytest.raises(ValueError, match="unique"):
        TemplateBank(["a", "a"], ["eye_l", "eye_r"], [t, t])
    with pytest.raises(ValueError, match="'a'"):
        TemplateBank(["a"], ["eye_l"], [np.ones((2, 2, 2))])
    with pytest.raises(ValueError, match="NaN"):
        TemplateBank(["a"], ["eye_l"], [np.full((3, 3), np.nan)])
    bank = make_bank()
    with pytest.raises(ValueError, match="larger than"):
        bank.match_full(frames()[:, :100, :100])
    with pytest.raises(ValueError, match="centres"):
        bank.match(frames(), np.zeros((3, 4, 2)), (4, 4))
    with pytest.raises(ValueError, match="frames"):
        bank.match_full(frames()[0])
