"""Fixed-window region search against OpenCV's matchTemplate and the windowed NCC."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from skimage import color, data
from support.cache import made_once, run_folder
from support.video import first_frames

from facetrack_cli.match.bank import TemplateBank
from facetrack_cli.match.peaks import subpixel_peak
from facetrack_cli.match.regions import RegionSearch
from facetrack_cli.match.tracker import GROUP, FaceTracker, one_thread
from facetrack_cli.match.windows import windowed_ncc
from facetrack_cli.pipeline.track import TrackModel, load_model
from facetrack_cli.pipeline.train import save, train

CLIP = Path(__file__).resolve().parents[2] / "fixtures" / "clip"


@cache
def images() -> np.ndarray:
    """Three photographs as float32 grey (3, 120, 160), shifted copies of one another."""
    grey = (color.rgb2gray(data.astronaut()) * 255).astype(np.float32)
    base = cv2.resize(grey, (180, 140), interpolation=cv2.INTER_AREA)
    return np.stack([base[dy:dy + 120, dx:dx + 160] for dx, dy in ((5, 5), (7, 4), (3, 8))])


def face_like_bank() -> tuple[TemplateBank, np.ndarray]:
    """Two 'regions' of three templates each (one size per region) and a lone template."""
    f = images()[0]
    boxes = {"eye": [(30, 40, 28, 20), (31, 41, 28, 20), (29, 39, 28, 20)],
             "mouth": [(80, 70, 40, 24), (82, 71, 40, 24), (79, 72, 40, 24)],
             "brow": [(60, 20, 36, 12)]}
    centres = {"eye": (43.5, 49.5), "mouth": (99.5, 81.5), "brow": (77.5, 25.5)}
    names, regions, templates, c = [], [], [], []
    for region, bs in boxes.items():
        for k, (x, y, w, h) in enumerate(bs):
            names.append(f"{region}{k}")
            regions.append(region)
            templates.append(f[y:y + h, x:x + w] + np.float32(k))  # distinct offsets: no effect
            c.append(centres[region])
    # interleave the regions so that bank order differs from window order
    order = [0, 3, 6, 1, 4, 2, 5]
    bank = TemplateBank([names[i] for i in order], [regions[i] for i in order],
                        [templates[i] for i in order])
    return bank, np.array([c[i] for i in order])


@pytest.mark.parametrize("method", ["direct", "fft", "kornia"])
def test_scores_equal_opencv_match_template_in_each_window(method: str) -> None:
    bank, centres = face_like_bank()
    f = images()
    search = RegionSearch(bank, centres, 4, (160, 120), method)
    assert len(search.windows) == 3  # one per region: its templates share it
    maps = search.maps(f).numpy()
    for row, t in enumerate(search.order):
        template = bank.templates[t]
        h, w = template.shape
        x0 = int(np.rint(centres[t, 0] - (w - 1) / 2)) - 4
        y0 = int(np.rint(centres[t, 1] - (h - 1) / 2)) - 4
        for b in range(len(f)):
            window = f[b, y0:y0 + h + 8, x0:x0 + w + 8]
            expected = cv2.matchTemplate(window, template, cv2.TM_CCOEFF_NORMED)
            np.testing.assert_allclose(maps[b, row], expected, atol=2e-4)


@pytest.mark.parametrize("method", ["direct", "fft", "kornia"])
def test_peaks_and_values_equal_the_windowed_ncc_in_bank_order(method: str) -> None:
    bank, centres = face_like_bank()
    f = images()
    scores, peaks = RegionSearch(bank, centres, 4, (160, 120), method)(f)
    assert scores.shape == (3, len(bank)) and peaks.shape == (3, len(bank), 2)
    for t, template in enumerate(bank.templates):
        t_ = torch.from_numpy(template.copy())[None, None]
        found = windowed_ncc(torch.from_numpy(f)[:, None], t_, torch.from_numpy(centres[t:t + 1]),
                             (4, 4), "fft")
        np.testing.assert_allclose(scores[:, t], found.values[:, 0].numpy(), atol=2e-5)
        np.testing.assert_allclose(peaks[:, t], found.peaks[:, 0].numpy(), atol=2e-3)


def test_finds_a_known_shift_at_the_template_centre() -> None:
    f = images()
    template = f[0, 50:74, 60:90]
    bank = TemplateBank(["t"], ["r"], [template])
    # frame 1 is frame 0 moved by (−2, +1) px: so is the template's centre
    scores, peaks = RegionSearch(bank, np.array([[74.5, 61.5]]), 3, (160, 120))(f[:2])
    np.testing.assert_allclose(scores[:, 0], 1.0, atol=1e-5)
    np.testing.assert_allclose(peaks[:, 0], [[74.5, 61.5], [72.5, 62.5]], atol=0.05)
    value, xy = subpixel_peak(torch.from_numpy(
        cv2.matchTemplate(f[1], template, cv2.TM_CCOEFF_NORMED))[None, None])
    np.testing.assert_allclose(peaks[1, 0], xy[0, 0].numpy() + [14.5, 11.5], atol=0.05)


@pytest.mark.parametrize("method", ["direct", "fft", "kornia"])
def test_flat_windows_score_zero(method: str) -> None:
    f = images()[:1].copy()
    f[0, 30:80, 40:100] = 7.0
    bank = TemplateBank(["t"], ["r"], [images()[0, 10:30, 10:40]])
    scores, _ = RegionSearch(bank, np.array([[70.0, 55.0]]), 3, (160, 120), method)(f)
    assert scores[0, 0] == 0.0


def float64_ncc(window: np.ndarray, template: np.ndarray) -> np.ndarray:
    """TM_CCOEFF_NORMED of every placement of ``template`` in ``window`` by its definition
    (Lewis 1995, eq. 2), float64 sliding windows; 0 where the window is exactly flat."""
    t = template.astype(np.float64) - template.mean()
    windows = np.lib.stride_tricks.sliding_window_view(window.astype(np.float64), t.shape)
    centred = windows - windows.mean(axis=(-2, -1), keepdims=True)
    energy = (centred**2).sum(axis=(-2, -1))
    num = np.einsum("uvij,ij->uv", centred, t)
    return np.where(energy > 0, num / np.sqrt(np.where(energy > 0, energy, 1.0) * (t**2).sum()),
                    0.0)


def random_bank(rng: np.random.Generator, sizes: dict[str, tuple[tuple[int, int], int]],
                centres: dict[str, tuple[float, float]]) -> tuple[TemplateBank, np.ndarray]:
    """``count`` random normal templates of size (h, w) per region, all at its centre."""
    names, regions, templates, c = [], [], [], []
    for region, ((h, w), count) in sizes.items():
        for k in range(count):
            names.append(f"{region}{k}")
            regions.append(region)
            templates.append(rng.normal(0.0, 1.0, (h, w)).astype(np.float32))
            c.append(centres[region])
    return TemplateBank(names, regions, templates), np.array(c)


def assert_maps_equal_the_definition(search: RegionSearch, bank: TemplateBank,
                                     centres: np.ndarray, f: np.ndarray) -> None:
    """Every map of ``search`` on ``f`` equals :func:`float64_ncc` of its window; those of
    region "flat" are exactly 0 (and so is the definition there)."""
    s = search.search
    maps = search.maps(f).numpy()
    assert maps.shape == (len(f), len(bank), 2 * s + 1, 2 * s + 1)
    for row, t in enumerate(search.order):
        h, w = bank.templates[t].shape
        x0 = int(np.rint(centres[t][0] - (w - 1) / 2)) - s
        y0 = int(np.rint(centres[t][1] - (h - 1) / 2)) - s
        for b in range(len(f)):
            expected = float64_ncc(f[b, y0:y0 + h + 2 * s, x0:x0 + w + 2 * s], bank.templates[t])
            if bank.regions[t] == "flat":
                assert not expected.any() and not maps[b, row].any()
            else:
                np.testing.assert_allclose(maps[b, row], expected, atol=1e-6, rtol=0)


@pytest.mark.parametrize("method", ["auto", "gemm", "direct", "fft", "kornia"])
def test_every_engine_equals_the_float64_definition_on_random_windows(method: str) -> None:
    """Random frames with a flat patch, windows shared by 1 to 6 random templates: every map
    equals the float64 definition, and windows inside the patch score exactly 0."""
    rng = np.random.default_rng(14)
    f = rng.normal(100.0, 20.0, (3, 90, 120)).astype(np.float32)
    f[:, 50:90, 70:120] = 42.0  # flat: holds the whole window of region "flat"
    sizes = {"a": ((12, 18), 6), "b": ((20, 14), 3), "c": ((9, 30), 1), "flat": ((10, 16), 2)}
    centres = {"a": (30.0, 20.5), "b": (40.5, 60.0), "c": (95.5, 20.0), "flat": (95.0, 70.5)}
    bank, c = random_bank(rng, sizes, centres)
    search = RegionSearch(bank, c, 2, (120, 90), method)
    assert len(search.windows) == len(sizes)
    assert_maps_equal_the_definition(search, bank, c, f)


@pytest.mark.parametrize("search", [1, 3])
@pytest.mark.parametrize("method", ["auto", "gemm"])
def test_windows_of_several_sizes_at_one_place_share_a_product_and_equal_the_definition(
        method: str, search: int) -> None:
    """Templates of three sizes at one place (a views model's full-face templates) and one
    elsewhere: the three windows share one GEMM of zero-padded templates, the far one keeps
    its own; every map equals the float64 definition, its norms its own template's (from
    one integral image ±1 px, from each window's band products ±3 px)."""
    rng = np.random.default_rng(15)
    f = rng.normal(100.0, 20.0, (3, 90, 120)).astype(np.float32)
    f[:, 55:90, 80:120] = 42.0
    sizes = {"v1": ((20, 30), 3), "v2": ((21, 29), 2), "v3": ((19, 31), 1), "far": ((12, 18), 2),
             "flat": ((10, 16), 1)}
    centres = {"v1": (50.0, 40.0), "v2": (50.5, 40.0), "v3": (49.5, 40.5), "far": (100.0, 20.5),
               "flat": (100.0, 72.5)}
    bank, c = random_bank(rng, sizes, centres)
    search = RegionSearch(bank, c, search, (120, 90), method)
    assert len(search.windows) == 5 and len(search.products) == 3
    assert [len(p.weights) for p in search.products] == [6, 2, 1]
    assert_maps_equal_the_definition(search, bank, c, f)
    with one_thread():
        whole = search.maps(f).numpy()
        for frames in ([0], [2, 1]):
            np.testing.assert_allclose(search.maps(f[frames]).numpy(), whole[frames],
                                       rtol=0, atol=1e-6)


def test_engines_follow_the_cost_model() -> None:
    """GEMMs for the tracker's searches (±3 px; ±6 px, the coarse pass's); an FFT for a
    large template searched ±16 px, where a small one still goes to GEMMs."""
    f = images()[0]
    bank = TemplateBank(["big", "small"], ["a", "b"], [f[20:65, 20:95], f[60:74, 100:120]])
    c = np.array([[57.0, 42.0], [109.5, 66.5]])
    for search, gemm in ((3, [True, True]), (6, [True, True]), (16, [False, True])):
        windows = RegionSearch(bank, c, search, (160, 120)).windows
        assert [w.gemm for w in windows] == gemm, search
        assert [w.fft_size is None for w in windows] == gemm, search
    with pytest.raises(ValueError, match="method"):
        RegionSearch(bank, c, 3, (160, 120), "conv")


@pytest.mark.parametrize("method", ["auto", "gemm", "fft", "direct", "kornia"])
def test_a_frames_maps_do_not_depend_on_the_frames_searched_with_it(method: str) -> None:
    """On one thread (the tracker's), each frame's maps searched alone, in pairs and in the
    reversed batch are those of the whole batch within float32 rounding (the tracker
    measures a frame alone, or a few frames of a group with another view, and must read it
    as it does in its group): bit for bit on an Intel Xeon, up to 9e-8 apart on an AMD EPYC,
    where MKL sums a product's terms by its number of rows."""
    rng = np.random.default_rng(3)
    f = rng.normal(100.0, 20.0, (8, 90, 120)).astype(np.float32)
    sizes = {"a": ((12, 18), 5), "b": ((20, 30), 1), "c": ((9, 14), 11)}
    centres = {"a": (30.0, 20.5), "b": (60.5, 60.0), "c": (95.5, 20.0)}
    bank, c = random_bank(rng, sizes, centres)
    with one_thread():
        for s in (1, 3, 6):
            search = RegionSearch(bank, c, s, (120, 90), method)
            whole = search.maps(f).numpy()
            for frames in ([0], [7], [3, 5], [6, 2], list(range(7, -1, -1))):
                np.testing.assert_allclose(search.maps(f[frames]).numpy(), whole[frames],
                                           rtol=0, atol=1e-6)


def test_refuses_windows_off_the_canvas_and_bad_images() -> None:
    bank, centres = face_like_bank()
    with pytest.raises(ValueError, match="canvas"):
        RegionSearch(bank, centres, 40, (160, 120))
    with pytest.raises(ValueError, match="centres"):
        RegionSearch(bank, centres[:2], 4, (160, 120))
    with pytest.raises(ValueError, match="search"):
        RegionSearch(bank, centres, -1, (160, 120))
    search = RegionSearch(bank, centres, 4, (160, 120))
    with pytest.raises(ValueError, match="images"):
        search(images()[:, :100])
    with pytest.raises(ValueError, match="frame 0"):
        search(np.full((1, 120, 160), np.nan, np.float32))


@pytest.fixture(scope="module")
def clip_model(tmp_path_factory: pytest.TempPathFactory) -> TrackModel:
    """The default model on the fixture clip's labels (the file tests/pipeline and tests/cli
    share, trained once per session)."""
    path = made_once(run_folder(tmp_path_factory.getbasetemp()) / "clip-model.ftm",
                     lambda path: save(train(CLIP / "labels", quiet=True), path))
    return load_model(path)


def test_kornia_engine_equals_conv2d_and_opencv_on_the_trackers_windows(
        clip_model: TrackModel) -> None:
    """On the clip's first group, warped as the tracker warps it, every pass's search gives
    the same maps through kornia's filter2d as through today's GEMMs and cv2.matchTemplate;
    and the tracker's measurement (V(t), peaks, pose) does not change."""
    grey = np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in first_frames(
        CLIP / "video.mp4", GROUP)]).astype(np.float32)
    assert grey.shape[1:][::-1] == clip_model.size
    today = FaceTracker(clip_model.local, clip_model.face, clip_model.layout)
    ours = FaceTracker(clip_model.local, clip_model.face, clip_model.layout, method="kornia")
    S = today.track(grey).S
    crop = today._warp(grey, S)
    half = np.stack([cv2.pyrDown(c) for c in crop])
    engines = set()
    for name, images, bank in (("_coarse_search", half, today._coarse),
                               ("_local_search", crop, clip_model.local),
                               ("_face_search", half, clip_model.face)):
        search, kornia = getattr(today, name), getattr(ours, name)
        assert np.array_equal(search.order, kornia.order)
        engines |= {w.fft_size is None for w in search.windows}
        maps, maps_kornia = search.maps(images).numpy(), kornia.maps(images).numpy()
        np.testing.assert_allclose(maps_kornia, maps, atol=2e-5, rtol=0)
        s = search.search
        for win in kornia.windows:
            (x0, y0), (h, w) = win.origin, win.template_size
            for j, t in enumerate(kornia.order[win.start:win.start + len(win.weights)]):
                for b in range(GROUP):
                    window = images[b, y0:y0 + h + 2 * s, x0:x0 + w + 2 * s]
                    expected = cv2.matchTemplate(window, bank.templates[t], cv2.TM_CCOEFF_NORMED)
                    np.testing.assert_allclose(maps_kornia[b, win.start + j], expected,
                                               atol=2e-4)
    assert engines == {True}  # today's engine on every search of the tracker: GEMMs
    a, b = today.measure(grey, S), ours.measure(grey, S)
    np.testing.assert_allclose(b.scores, a.scores, atol=2e-5, rtol=0)
    np.testing.assert_allclose(b.peaks, a.peaks, atol=2e-3, rtol=0)
    np.testing.assert_allclose(b.S, a.S, atol=1e-4, rtol=0)


@pytest.mark.parametrize(("search", "frames"), [(1, 3), (3, 1), (4, 3), (7, 2)])
def test_gemm_engine_equals_the_float64_definition_both_ways(search: int, frames: int) -> None:
    """The Toeplitz GEMMs, row by row of placements (±1, ±3) and over copied bands (±4, ±7),
    for one frame or several: every map equals the float64 definition, a flat window scores
    exactly 0, and "auto" uses them wherever the cost model picks a direct correlation."""
    rng = np.random.default_rng(search)
    f = rng.normal(120.0, 25.0, (frames, 80, 110)).astype(np.float32)
    f[:, 45:80, 60:110] = 9.0
    sizes = {"wide": ((11, 31), 3), "tall": ((25, 9), 1), "flat": ((12, 14), 2)}
    centres = {"wide": (30.0, 18.5), "tall": (80.5, 22.0), "flat": (85.0, 62.5)}
    bank, c = random_bank(rng, sizes, centres)
    gemm = RegionSearch(bank, c, search, (110, 80), "gemm")
    assert all(w.gemm for w in gemm.windows)
    auto = RegionSearch(bank, c, search, (110, 80))
    assert [w.gemm for w in auto.windows] == [w.fft_size is None for w in auto.windows]
    assert_maps_equal_the_definition(gemm, bank, c, f)
