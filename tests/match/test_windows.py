"""Windowed search against the full-frame NCC (itself checked against skimage/OpenCV)."""

from __future__ import annotations

from functools import cache

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from skimage import color, data

import facetrack_cli.match.windows as windows_module
from facetrack_cli.match.ncc import ncc
from facetrack_cli.match.peaks import subpixel_peak
from facetrack_cli.match.windows import METHODS, WindowMatcher, window_origins, windowed_ncc


@cache
def frames() -> np.ndarray:
    """Two real photographs (camera, astronaut) as float32 grey (2, 160, 200)."""
    def grey(img: np.ndarray) -> np.ndarray:
        return cv2.resize(img.astype(np.float32), (200, 160), interpolation=cv2.INTER_AREA)
    return np.stack([grey(data.camera()), grey(color.rgb2gray(data.astronaut()) * 255)])


def textured(img: np.ndarray, size: tuple[int, int], fraction: float = 0.05) -> np.ndarray:
    """Mask of window placements whose standard deviation exceeds ``fraction`` of the image's."""
    h, w = size
    f = img.astype(np.float64)
    def box_mean(x: np.ndarray) -> np.ndarray:
        return cv2.boxFilter(x, -1, (w, h), anchor=(0, 0), borderType=cv2.BORDER_CONSTANT)
    var = box_mean(f * f) - box_mean(f) ** 2
    return var[:img.shape[0] - h + 1, :img.shape[1] - w + 1] > (fraction * img.std()) ** 2


def check_against_full_frame(f: np.ndarray, templates: np.ndarray, centres: np.ndarray,
                             search: tuple[int, int], method: str = "auto") -> None:
    """Windowed scores equal the full-frame NCC at the same placements (within the NCC's float32
    accuracy, 1e-4 on textured windows); so do the peaks."""
    ft, tt = torch.from_numpy(f)[:, None], torch.from_numpy(templates)[:, None]
    found = windowed_ncc(ft, tt, torch.from_numpy(centres), search, method)
    full = ncc(ft, tt)
    (h, w), (sx, sy) = templates.shape[1:], search
    B, T = centres.shape[:2]
    assert found.scores.shape == (B, T, 2 * sy + 1, 2 * sx + 1)
    for b in range(B):
        mask = torch.from_numpy(textured(f[b], (h, w)))
        for t in range(T):
            x0, y0 = found.origins[b, t].tolist()
            assert 0 <= x0 <= f.shape[2] - w - 2 * sx and 0 <= y0 <= f.shape[1] - h - 2 * sy
            crop = full[b:b + 1, t:t + 1, y0:y0 + 2 * sy + 1, x0:x0 + 2 * sx + 1]
            inside = mask[y0:y0 + 2 * sy + 1, x0:x0 + 2 * sx + 1]
            torch.testing.assert_close(found.scores[b, t][inside], crop[0, 0][inside], atol=1e-4,
                                       rtol=0)
            value, xy = subpixel_peak(crop)
            centre = xy[0, 0] + torch.tensor([x0 + (w - 1) / 2, y0 + (h - 1) / 2])
            # the same peak where it is one: the search's value agrees, and no score away from
            # the best comes within the scores' accuracy of it (two near-equal maxima apart
            # are a tie either engine may break its own way)
            if abs(float(value[0, 0] - found.values[b, t])) < 1e-5 and clear_peak(crop[0, 0]):
                torch.testing.assert_close(found.peaks[b, t], centre, atol=2e-3, rtol=0)


def clear_peak(scores: torch.Tensor, margin: float = 1e-4) -> bool:
    """Whether the maximum of (H, W) ``scores`` exceeds every score outside its 3×3
    neighbourhood by more than ``margin``."""
    rest = scores.clone()
    r, c = divmod(int(torch.argmax(rest)), rest.shape[1])
    best = float(rest[r, c])
    rest[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2] = -torch.inf
    return bool(best - float(rest.max()) > margin)


@pytest.mark.parametrize("method", METHODS)
def test_equals_full_frame_on_photographs_including_borders(method: str) -> None:
    rng = np.random.default_rng(0)
    f = frames()
    h, w = 40, 28
    corners = [(12, 30), (150, 100), (0, 0), (172, 120)]
    templates = np.stack([f[0, y:y + h, x:x + w] for x, y in corners])
    truth = np.array([[x + (w - 1) / 2, y + (h - 1) / 2] for x, y in corners])
    centres = np.stack([truth + rng.uniform(-6, 6, truth.shape) for _ in range(2)])
    centres[1, 0] = (-30.0, 500.0)  # far outside: the window is moved inside the frame
    check_against_full_frame(f, templates, centres, (12, 9), method)


@pytest.mark.parametrize("method", ["direct", "fft"])
def test_templates_sharing_a_window_score_as_if_searched_alone(method: str) -> None:
    f = frames()
    # two regions of three templates each, every template of a region around one centre
    corners = [(40, 20), (42, 22), (38, 19), (120, 90), (118, 92), (121, 88)]
    templates = np.stack([f[1, y:y + 24, x:x + 30] for x, y in corners])
    centres = np.repeat(np.array([[54.5, 31.5], [134.5, 101.5]]), 3, axis=0)
    ft, tt = torch.from_numpy(f)[:, None], torch.from_numpy(templates)[:, None]
    together = windowed_ncc(ft, tt, torch.from_numpy(centres), (4, 4), method)
    for t in range(len(templates)):
        alone = windowed_ncc(ft, tt[t:t + 1], torch.from_numpy(centres[t:t + 1]), (4, 4), "fft")
        torch.testing.assert_close(together.scores[:, t], alone.scores[:, 0], atol=2e-6, rtol=0)
        torch.testing.assert_close(together.peaks[:, t], alone.peaks[:, 0], atol=1e-4, rtol=0)
    check_against_full_frame(f, templates, np.stack([centres] * 2), (4, 4), method)


def test_auto_method_follows_the_cost_model() -> None:
    t = torch.rand(2, 1, 45, 75)
    assert WindowMatcher(t, (3, 3)).method == "direct"
    assert WindowMatcher(t, (16, 16)).method == "fft"
    with pytest.raises(ValueError, match="method"):
        WindowMatcher(t, (3, 3), "conv")


def test_perfect_match_found_at_the_template_centre() -> None:
    f = frames()[:1]
    corners = [(40, 20), (120, 90), (90, 50)]
    templates = np.stack([f[0, y:y + 32, x:x + 24] for x, y in corners])
    truth = np.array([[x + 11.5, y + 15.5] for x, y in corners])
    guess = truth + np.array([[5.0, -4.0], [-7.0, 3.0], [0.0, 8.0]])
    found = windowed_ncc(torch.from_numpy(f)[:, None], torch.from_numpy(templates)[:, None],
                         torch.from_numpy(guess[None]), (8, 8))
    np.testing.assert_allclose(found.values[0].numpy(), 1.0, atol=1e-5)
    np.testing.assert_allclose(found.peaks[0].numpy(), truth, atol=0.3)
    assert (found.scores[0].flatten(1).max(1).values > 0.99999).all()


def test_batched_equals_one_by_one_and_shared_centres_broadcast() -> None:
    rng = np.random.default_rng(1)
    f = frames()
    templates = np.stack([f[1, 50:74, 60:76], f[1, 100:124, 20:36], f[0, 10:34, 150:166]])
    centres = rng.uniform([20, 20], [180, 140], (2, 3, 2))
    ft, tt = torch.from_numpy(f)[:, None], torch.from_numpy(templates)[:, None]
    batched = windowed_ncc(ft, tt, torch.from_numpy(centres), (10, 6))
    for b in range(2):
        for t in range(3):
            c = torch.from_numpy(centres[b:b + 1, t:t + 1])
            alone = windowed_ncc(ft[b:b + 1], tt[t:t + 1], c, (10, 6))
            torch.testing.assert_close(alone.scores[0, 0], batched.scores[b, t], atol=1e-5, rtol=0)
            assert torch.equal(alone.origins[0, 0], batched.origins[b, t])
    shared = windowed_ncc(ft, tt, torch.from_numpy(centres[0]), (10, 6))
    repeated = windowed_ncc(ft, tt, torch.from_numpy(np.stack([centres[0]] * 2)), (10, 6))
    assert torch.equal(shared.scores, repeated.scores) and torch.equal(shared.peaks, repeated.peaks)


def test_frame_pairs_in_small_chunks_equal_one_pass(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(2)
    f = torch.from_numpy(np.concatenate([frames(), frames()[::-1], frames()[:1]]))[:, None]
    templates = f[0, None, :, 60:84, 70:90].repeat(3, 1, 1, 1) + torch.rand(3, 1, 24, 20)
    centres = torch.from_numpy(rng.uniform([30, 30], [170, 130], (5, 3, 2)))
    whole = windowed_ncc(f, templates, centres, (9, 7))
    monkeypatch.setattr(windows_module, "WINDOW_CHUNK_BYTES", 1)  # two frames per chunk
    chunked = windowed_ncc(f, templates, centres, (9, 7))
    for a, b in zip(whole, chunked, strict=True):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=0)


def test_module_agrees_with_function_over_repeated_calls() -> None:
    f = torch.from_numpy(frames())[:, None]
    patch = f[0, :, 30:50, 40:56]
    templates = torch.stack((patch, -patch))
    matcher = WindowMatcher(templates, (7, 5))
    for centre in ([[47.5, 39.5], [60.0, 30.0]], [[100.0, 100.0], [10.0, 10.0]]):
        c = torch.tensor([centre, centre])
        a, b = matcher(f, c), windowed_ncc(f, templates, c, (7, 5))
        for x, y in zip(a, b, strict=True):
            assert torch.equal(x, y)


@pytest.mark.parametrize("method", ["direct", "fft"])
def test_flat_region_scores_zero_not_nan(method: str) -> None:
    f = frames()[:1].copy()
    f[0, :60, :80] = 3.0
    templates = np.stack([frames()[1, 20:40, 20:36]])
    found = windowed_ncc(torch.from_numpy(f)[:, None], torch.from_numpy(templates)[:, None],
                         torch.tensor([[[30.0, 25.0]]]), (5, 5), method)
    assert torch.isfinite(found.scores).all() and (found.scores == 0).all()
    assert found.values[0, 0] == 0


def test_window_origins_clamp_inside_the_frame() -> None:
    centres = torch.tensor([[[-50.0, -50.0], [500.0, 500.0], [20.0, 10.0]]])
    origins = window_origins(centres, (9, 7), (4, 3), (60, 80))
    # window is 15 rows × 15 columns: corners in [0, 80 - 15] × [0, 60 - 15]
    assert origins.tolist() == [[[0, 0], [65, 45], [20 - 3 - 4, 10 - 4 - 3]]]


def test_refuses_windows_larger_than_the_frame_and_bad_inputs() -> None:
    f = torch.zeros(1, 1, 30, 40)
    t = torch.rand(1, 1, 10, 10)
    with pytest.raises(ValueError, match="frames"):
        windowed_ncc(f, t, torch.zeros(1, 1, 2), (20, 2))
    with pytest.raises(ValueError, match="search"):
        windowed_ncc(f, t, torch.zeros(1, 1, 2), (-1, 2))
    with pytest.raises(ValueError, match="centres"):
        windowed_ncc(f, t, torch.zeros(2, 1, 2), (2, 2))
    with pytest.raises(ValueError, match="centres"):
        windowed_ncc(f, t, torch.full((1, 1, 2), float("nan")), (2, 2))
    with pytest.raises(ValueError, match="frame 0"):
        windowed_ncc(torch.full((1, 1, 30, 40), float("nan")), t, torch.zeros(1, 1, 2), (2, 2))


@settings(max_examples=30, deadline=None)
@given(h=st.integers(2, 30), w=st.integers(2, 30), sx=st.integers(0, 12), sy=st.integers(0, 12),
       T=st.integers(1, 3), seed=st.integers(0, 2**32 - 1))
def test_random_sizes_equal_full_frame(h: int, w: int, sx: int, sy: int, T: int,
                                       seed: int) -> None:
    """Both engines, whatever the cost model would pick."""
    rng = np.random.default_rng(seed)
    f = frames()[:, :80, :90]
    templates = rng.normal(0, 1, (T, h, w)).astype(np.float32)
    centres = rng.uniform(-10, 100, (2, T, 2))
    for method in ("direct", "fft"):
        check_against_full_frame(np.ascontiguousarray(f), templates, centres, (sx, sy), method)
