"""NCC against independent oracles (skimage float64, OpenCV, brute force) and its invariants."""

from __future__ import annotations

from functools import cache

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from skimage import color, data
from skimage.feature import match_template

import facetrack_cli.match.ncc as ncc_module
from facetrack_cli.match.ncc import NCCMatcher, WindowNorms, image_moments, ncc, next_fast_len


@cache
def photos() -> dict[str, np.ndarray]:
    """Real photographs as float32 grey in [0, 255], reduced to keep the tests fast."""
    def reduce(img: np.ndarray, factor: float) -> np.ndarray:
        size = (round(img.shape[1] * factor), round(img.shape[0] * factor))
        return cv2.resize(img.astype(np.float32), size, interpolation=cv2.INTER_AREA)
    return {"camera": reduce(data.camera(), 0.5),
            "astronaut": reduce(color.rgb2gray(data.astronaut()) * 255, 0.5),
            "coins": reduce(data.coins(), 0.75)}


def crops(img: np.ndarray, size: tuple[int, int], n: int, rng: np.random.Generator
          ) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """``n`` (h, w) crops of ``img`` at random corners (x, y), and the corners."""
    h, w = size
    H, W = img.shape
    corners = [(int(rng.integers(0, W - w + 1)), int(rng.integers(0, H - h + 1))) for _ in range(n)]
    return np.stack([img[y:y + h, x:x + w] for x, y in corners]), corners


def run(frames: np.ndarray, templates: np.ndarray) -> np.ndarray:
    """facetrack's ncc on (B, H, W) frames and (T, h, w) templates, as numpy (B, T, ...)."""
    return ncc(torch.from_numpy(frames)[:, None], torch.from_numpy(templates)[:, None]).numpy()


def textured(img: np.ndarray, size: tuple[int, int], fraction: float = 0.05) -> np.ndarray:
    """Mask of window placements whose standard deviation exceeds ``fraction`` of the image's."""
    h, w = size
    f = img.astype(np.float64)
    def box_mean(x: np.ndarray) -> np.ndarray:
        return cv2.boxFilter(x, -1, (w, h), anchor=(0, 0), borderType=cv2.BORDER_CONSTANT)
    var = box_mean(f * f) - box_mean(f) ** 2
    return var[:img.shape[0] - h + 1, :img.shape[1] - w + 1] > (fraction * img.std()) ** 2


def brute_force(frame: np.ndarray, template: np.ndarray) -> np.ndarray:
    """TM_CCOEFF_NORMED by its definition (Lewis eq. 2) in float64, NaN where undefined."""
    t = template.astype(np.float64) - template.mean()
    windows = np.lib.stride_tricks.sliding_window_view(frame.astype(np.float64), template.shape)
    centred = windows - windows.mean(axis=(-2, -1), keepdims=True)
    num = np.einsum("uvij,ij->uv", centred, t)
    den = np.sqrt((centred**2).sum(axis=(-2, -1)) * (t**2).sum())
    with np.errstate(invalid="ignore", divide="ignore"):
        return num / den


@pytest.mark.parametrize("name", ["camera", "astronaut", "coins"])
@pytest.mark.parametrize("size", [(24, 16), (48, 32), (33, 47)])
def test_equals_skimage_float64_on_photographs(name: str, size: tuple[int, int]) -> None:
    rng = np.random.default_rng(1)
    img = photos()[name]
    # Templates from a blurred, brightened copy, so scores span the whole range, not just 1.
    other = cv2.GaussianBlur(img, (5, 5), 1.5) * 1.3 + 7
    templates, _ = crops(other, size, 3, rng)
    got = run(img[None], templates)[0]
    mask = textured(img, size)
    for t, template in enumerate(templates):
        ref = match_template(img.astype(np.float64), template.astype(np.float64))
        assert got[t].shape == ref.shape
        assert np.abs(got[t] - ref)[mask].max() < 1e-4


@pytest.mark.parametrize("name", ["camera", "coins"])
def test_agrees_with_opencv(name: str) -> None:
    rng = np.random.default_rng(2)
    img = photos()[name]
    templates, _ = crops(img + rng.normal(0, 8, img.shape).astype(np.float32), (40, 30), 4, rng)
    got = run(img[None], templates)[0]
    mask = textured(img, (40, 30))
    for t, template in enumerate(templates):
        ref = cv2.matchTemplate(img, template, cv2.TM_CCOEFF_NORMED)
        assert np.abs(got[t] - ref)[mask].max() < 2e-3


def test_perfect_match_is_one_at_the_crop_and_inverted_is_minus_one() -> None:
    rng = np.random.default_rng(3)
    img = photos()["astronaut"]
    templates, corners = crops(img, (30, 20), 4, rng)
    scores = run(img[None], templates)[0]
    inverted = run(img[None], -templates)[0]
    for t, (x, y) in enumerate(corners):
        assert np.unravel_index(scores[t].argmax(), scores[t].shape) == (y, x)
        assert scores[t, y, x] == pytest.approx(1.0, abs=1e-5)
        assert inverted[t, y, x] == pytest.approx(-1.0, abs=1e-5)
        np.testing.assert_allclose(inverted[t], -scores[t], atol=1e-6)


@pytest.mark.parametrize(("gain", "offset"), [(3.0, 100.0), (0.01, -5.0), (-2.0, 40.0)])
def test_invariant_to_frame_gain_and_offset(gain: float, offset: float) -> None:
    rng = np.random.default_rng(4)
    img = photos()["coins"]
    templates, _ = crops(img, (32, 24), 3, rng)
    base = run(img[None], templates)
    changed = run((gain * img + offset)[None].astype(np.float32), templates)
    mask = textured(img, (32, 24))[None, None].repeat(3, axis=1)
    np.testing.assert_allclose(changed[mask], np.sign(gain) * base[mask], atol=2e-5)


def test_flat_frame_window_and_template_give_zero_not_nan() -> None:
    rng = np.random.default_rng(5)
    img = photos()["camera"].copy()
    img[:60, :80] = 117.0  # a flat patch inside a textured frame
    templates, _ = crops(photos()["astronaut"], (20, 16), 2, rng)
    templates = np.concatenate([templates, np.full((1, 20, 16), 9.0, np.float32)])
    frames = np.stack([img, np.full_like(img, 42.0)])
    scores = run(frames, templates)
    assert np.isfinite(scores).all()
    assert (scores[1] == 0).all()                       # flat frame
    assert (scores[0, :, :60 - 20 + 1, :80 - 16 + 1] == 0).all()  # windows inside the patch
    assert (scores[0, 2] == 0).all()                    # flat template
    assert np.abs(scores[0, :2]).max() > 0.5


def test_batched_equals_one_by_one() -> None:
    rng = np.random.default_rng(6)
    frames = np.stack([p[:120, :150] for p in photos().values()])
    templates, _ = crops(frames[0], (25, 19), 5, rng)
    batched = run(frames, templates)
    for b in range(len(frames)):
        for t in range(len(templates)):
            alone = run(frames[b:b + 1], templates[t:t + 1])[0, 0]
            np.testing.assert_allclose(batched[b, t], alone, atol=3e-5)


def test_matcher_module_agrees_with_function_and_caches_per_size() -> None:
    rng = np.random.default_rng(7)
    img = photos()["camera"]
    templates = torch.from_numpy(crops(img, (21, 17), 3, rng)[0])[:, None]
    matcher = NCCMatcher(templates)
    for frame in (img, img[:100, :131]):
        f = torch.from_numpy(np.ascontiguousarray(frame))[None, None]
        torch.testing.assert_close(matcher(f), ncc(f, templates), atol=1e-6, rtol=0)
        torch.testing.assert_close(matcher(f), matcher(f), atol=0, rtol=0)
    assert len(matcher._spectra) == 2


def test_chunks_bands_and_steps_equal_one_pass(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(8)
    frames = np.stack([p[:100, :120] for p in photos().values()])
    templates = torch.from_numpy(crops(frames[1], (18, 14), 5, rng)[0])[:, None]
    f = torch.from_numpy(frames)[:, None]
    whole = NCCMatcher(templates)(f)
    stepped = torch.cat([s.clone() for _, s in NCCMatcher(templates).chunks(f, 2)])
    monkeypatch.setattr(ncc_module, "CHUNK_BYTES", 1)  # one frame and one template pair at a time
    monkeypatch.setattr(ncc_module, "ENERGY_BAND", 7)  # window norms 7 rows at a time
    torch.testing.assert_close(NCCMatcher(templates)(f), whole, atol=1e-6, rtol=0)
    torch.testing.assert_close(stepped, whole, atol=1e-6, rtol=0)


@settings(max_examples=40, deadline=None)
@given(H=st.integers(3, 40), W=st.integers(3, 40), fh=st.floats(0.1, 1.0), fw=st.floats(0.1, 1.0),
       B=st.integers(1, 3), T=st.integers(1, 4), seed=st.integers(0, 2**32 - 1))
def test_random_shapes_equal_brute_force(H: int, W: int, fh: float, fw: float, B: int, T: int,
                                         seed: int) -> None:
    rng = np.random.default_rng(seed)
    h, w = max(2, round(H * fh)), max(2, round(W * fw))
    h, w = min(h, H), min(w, W)
    frames = rng.normal(50, 20, (B, H, W)).astype(np.float32)
    templates = rng.normal(0, 1, (T, h, w)).astype(np.float32)
    got = run(frames, templates)
    assert got.shape == (B, T, H - h + 1, W - w + 1) and got.dtype == np.float32
    assert np.isfinite(got).all() and np.abs(got).max() <= 1.0
    for b in range(B):
        for t in range(T):
            np.testing.assert_allclose(got[b, t], brute_force(frames[b], templates[t]), atol=1e-4)


def test_refuses_bad_shapes() -> None:
    frame = torch.zeros(1, 1, 10, 10)
    with pytest.raises(ValueError, match="frames"):
        ncc(torch.zeros(10, 10), torch.zeros(1, 1, 3, 3))
    with pytest.raises(ValueError, match="frames"):
        ncc(frame, torch.zeros(1, 1, 11, 3))
    with pytest.raises(ValueError, match="templates"):
        ncc(frame, torch.zeros(1, 2, 3, 3))
    with pytest.raises(ValueError, match="NaN"):
        ncc(frame, torch.full((1, 1, 3, 3), float("nan")))
    bad = torch.rand(3, 1, 10, 10)
    bad[1, 0, 4, 4] = float("inf")
    with pytest.raises(ValueError, match="frame 1"):
        ncc(bad, torch.rand(1, 1, 3, 3))


def test_next_fast_len_is_the_smallest_7_smooth_size() -> None:
    def smooth(m: int) -> bool:
        for p in (2, 3, 5, 7):
            while m % p == 0:
                m //= p
        return m == 1
    for n in range(1, 700):
        m = next_fast_len(n)
        assert m >= n and smooth(m) and not any(smooth(k) for k in range(n, m))


def test_window_norms_equal_float64_sums_and_flat_windows_are_exactly_zero() -> None:
    """Windows of three sizes cut from large-offset random images with flat patches: every
    placement's 1/‖f − f̄‖ equals the float64 definition (sliding windows, two passes), and
    placements inside a flat patch (or of a flat image) are exactly 0."""
    rng = np.random.default_rng(5)
    images = rng.normal(1000.0, 15.0, (3, 40, 50)).astype(np.float32)
    images[0, 5:25, 10:40] = 1003.0  # flat: holds every placement of window 0 in image 0
    images[2] = 7.0  # a flat image: its variance is 0, so every window of it is flat
    # the last two: 3×3 placements each, overlapping (one integral image for both)
    shapes = [((20, 30), (12, 18)), ((9, 9), (5, 3)), ((14, 40), (14, 40)),
              ((12, 14), (10, 12)), ((13, 15), (11, 13))]
    origins = [(10, 5), (0, 30), (8, 20), (12, 8), (14, 4)]  # (x, y) in the images
    norms = WindowNorms(origins, [s for s, _ in shapes], [t for _, t in shapes])
    assert norms.groups == [[0], [1], [2], [3, 4]]
    mean = images.reshape(3, -1).astype(np.float64).mean(axis=1)
    variance = images.reshape(3, -1).astype(np.float64).var(axis=1)
    centre = mean[:, None, None].astype(np.float32)
    cuts = [np.ascontiguousarray(images[:, y:y + H, x:x + W] - centre)
            for ((H, W), _), (x, y) in zip(shapes, origins, strict=True)]
    got = norms(cuts, images, mean.astype(np.float32), variance)
    expected = []
    for cut, (_, (h, w)) in zip(cuts, shapes, strict=True):
        windows = np.lib.stride_tricks.sliding_window_view(cut.astype(np.float64), (h, w),
                                                           axis=(1, 2))
        centred = windows - windows.mean(axis=(-2, -1), keepdims=True)
        energy = (centred**2).sum(axis=(-2, -1)).reshape(3, -1)
        flat = energy <= h * w * 1e-8 * variance[:, None]
        expected.append(np.where(flat, 0.0, 1.0 / np.sqrt(np.where(flat, 1.0, energy))))
    expected_all = np.concatenate(expected, axis=1)
    assert got.shape == expected_all.shape == (3, 9 * 13 + 5 * 7 + 1 + 2 * 9)
    assert got.dtype == np.float32
    assert not got[0, :9 * 13].any() and not got[2].any()
    np.testing.assert_allclose(got, expected_all, rtol=2e-6, atol=0)
    for (shape, template), origin, cut, alone in zip(shapes, origins, cuts, expected,
                                                     strict=True):
        own = WindowNorms([origin], [shape], [template])  # alone: band products
        np.testing.assert_allclose(own([cut], images, centre[:, 0, 0], variance), alone,
                                   rtol=2e-6, atol=0)


def test_image_moments_equal_float64_mean_and_variance() -> None:
    rng = np.random.default_rng(6)
    images = rng.normal(300.0, 40.0, (4, 30, 20)).astype(np.float32)
    mean, variance = image_moments(images)
    f = images.reshape(4, -1).astype(np.float64)
    np.testing.assert_allclose(mean, f.mean(axis=1), rtol=1e-7)
    np.testing.assert_allclose(variance, f.var(axis=1), rtol=1e-9)
    images[1, 3, 4] = np.nan
    with pytest.raises(ValueError, match="frame 1"):
        image_moments(images)
