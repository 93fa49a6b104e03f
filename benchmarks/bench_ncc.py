"""Is facetrack's NCC faster than an OpenCV matchTemplate loop on the same work, and equal to it?

Run from the repository root: ``python benchmarks/bench_ncc.py``. Writes
``benchmarks/results/bench_ncc.{json,md}``.

Side by side in one run, on the same frames, templates and windows: facetrack's template bank
(``TemplateBank.match_full`` / ``.match``: NCC, peak and sub-pixel refinement of every template
in every frame), the same work as a loop of ``cv2.matchTemplate(TM_CCOEFF_NORMED)`` +
``cv2.minMaxLoc``, and ``skimage.feature.match_template`` + argmax.  Frames are a photograph
(skimage's astronaut, grey) at 320×240 and 640×480, moving by a few pixels from frame to frame;
templates are 48×32 (w×h) crops of the first frame with noise added; the windowed search is
±16 px, i.e. 80×64 windows, each template around its own centre; the region search is the
tracker's (``RegionSearch``): the templates fall into 5 regions whose members share a centre,
searched ±3 px, by today's engines (``method="auto"``: GEMMs or real FFTs per window)
and, taking turns call by call with them, by kornia's ``filter2d`` (``method="kornia"``).
The tracker's own windows (those of the three searches of a trained model's
``FaceTracker``, with its templates, on the first 8 frames of its take warped into the
canonical crop; bench_track's model and take unless ``--model``/``--video`` name others)
are timed the same way, every engine in turn, with the largest difference of kornia's score
maps from today's, and the numerators alone of today's engine beside kornia's other layouts
(``filter2d`` over a view with the frames as channels, ``filter2d`` with the roles of window
and template swapped, ``extract_tensor_patches`` + one GEMM, ``fft_conv``); ``--windows-only``
times just those and prints them; ``--cost-model`` times GEMMs against FFTs on random windows
and fits the ``GEMM_COST_RATIO`` by which ``"auto"`` picks between them.  Times are medians
after a warm-up, in ms per frame; torch and OpenCV use the same thread count, 2 then 1
(``--threads``; ``facetrack track`` matches on one thread while another decodes), and OpenMP
threads wait passively unless ``OMP_WAIT_POLICY`` says otherwise.  Targets (issue 7): ≥ 1.5×
the OpenCV loop windowed, ≥ 3× full frame.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

# Idle OpenMP threads sleep instead of spinning. Must precede the torch import. On this shared
# 2-core machine spinning threads starve each other: torch's 2-thread path ran 3–9× slower.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from skimage import color, data  # noqa: E402
from skimage.feature import match_template  # noqa: E402
from torch.nn import functional  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from common import interleaved, markdown_table, measure, write_results  # noqa: E402

from facetrack_cli.match.bank import TemplateBank  # noqa: E402
from facetrack_cli.match.ncc import FLAT_RTOL, NCCMatcher, frame_moments  # noqa: E402
from facetrack_cli.match.regions import GEMM_COST_RATIO, RegionSearch  # noqa: E402
from facetrack_cli.match.tracker import GROUP, FaceTracker  # noqa: E402
from facetrack_cli.pipeline.track import TrackModel, load_model  # noqa: E402

THREADS = (2, 1)
SIZES = ((320, 240), (640, 480))
TEMPLATE_COUNTS = (10, 20)
BATCHES = (1, 8, 32)
TEMPLATE_WH = (48, 32)
SEARCH = (16, 16)
#: The tracker's search: templates of a region share a centre, searched ±3 px.
REGIONS = 5
REGION_SEARCH = 3
TARGETS = {"full": 3.0, "windowed": 1.5, "region": 1.5}
#: Engines timed on the tracker's windows; "auto" is what the tracker runs today.
ENGINES = ("auto", "direct", "fft", "kornia")
#: The searches of FaceTracker.measure: (pass, tracker attribute); the coarse pass and the
#: full-face templates search the half-resolution crop, the local templates the full one.
PASSES = (("coarse", "_coarse_search"), ("fine", "_local_search"), ("fine face", "_face_search"))


def photo_frames(size: tuple[int, int], n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` grey float32 frames (n, H, W) of a photograph drifting by up to ±6 px."""
    W, H = size
    grey = (color.rgb2gray(data.astronaut()) * 255).astype(np.float32)
    big = cv2.resize(grey, (W + 16, H + 16), interpolation=cv2.INTER_AREA)
    shifts = rng.integers(0, 13, (n, 2))
    return np.stack([big[y:y + H, x:x + W] for x, y in shifts])


def make_templates(frame: np.ndarray, count: int, rng: np.random.Generator
                   ) -> tuple[list[np.ndarray], np.ndarray]:
    """``count`` noisy 48×32 crops of ``frame`` and their centres (count, 2) in it."""
    w, h = TEMPLATE_WH
    H, W = frame.shape
    margin = 24
    xs = rng.integers(margin, W - w - margin, count)
    ys = rng.integers(margin, H - h - margin, count)
    templates = [np.ascontiguousarray(frame[y:y + h, x:x + w]
                                      + rng.normal(0, 4, (h, w)).astype(np.float32))
                 for x, y in zip(xs, ys, strict=True)]
    return templates, np.column_stack([xs + (w - 1) / 2, ys + (h - 1) / 2])


def cv2_full(frames: np.ndarray, templates: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Peak score (B, T) and peak top-left corner (B, T, 2) of each template over each whole
    frame, OpenCV loop."""
    scores = np.empty((len(frames), len(templates)))
    corners = np.empty((len(frames), len(templates), 2))
    for b, frame in enumerate(frames):
        for t, template in enumerate(templates):
            _, scores[b, t], _, corners[b, t] = cv2.minMaxLoc(
                cv2.matchTemplate(frame, template, cv2.TM_CCOEFF_NORMED))
    return scores, corners


def window_corners(centres: np.ndarray, frame_shape: tuple[int, int]) -> np.ndarray:
    """Window corners (B, T, 2) int, as facetrack places them (shifted inside the frame)."""
    (w, h), (sx, sy), (H, W) = TEMPLATE_WH, SEARCH, frame_shape
    corner = np.round(centres - [(w - 1) / 2 + sx, (h - 1) / 2 + sy]).astype(int)
    return np.minimum(np.maximum(corner, 0), [W - w - 2 * sx, H - h - 2 * sy])


def cv2_windowed(frames: np.ndarray, templates: list[np.ndarray], centres: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Peak score and top-left corner of each template in its window, OpenCV loop (window
    placement included)."""
    (w, h), (sx, sy) = TEMPLATE_WH, SEARCH
    origins = window_corners(centres, frames.shape[1:])
    scores = np.empty((len(frames), len(templates)))
    corners = np.empty((len(frames), len(templates), 2))
    for b, frame in enumerate(frames):
        for t, template in enumerate(templates):
            x, y = origins[b, t]
            window = frame[y:y + h + 2 * sy, x:x + w + 2 * sx]
            _, scores[b, t], _, loc = cv2.minMaxLoc(
                cv2.matchTemplate(window, template, cv2.TM_CCOEFF_NORMED))
            corners[b, t] = (x + loc[0], y + loc[1])
    return scores, corners


def region_centres(centres: np.ndarray) -> np.ndarray:
    """(T, 2) centres with template t searched around the first template of region t % REGIONS."""
    return centres[np.arange(len(centres)) % REGIONS]


def cv2_region(frames: np.ndarray, templates: list[np.ndarray], centres: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """Peak score and top-left corner of each template searched ±REGION_SEARCH px around its
    (T, 2) centre, OpenCV loop over frames and templates."""
    (w, h), s = TEMPLATE_WH, REGION_SEARCH
    origins = np.rint(centres - [(w - 1) / 2, (h - 1) / 2]).astype(int) - s
    scores = np.empty((len(frames), len(templates)))
    corners = np.empty((len(frames), len(templates), 2))
    for b, frame in enumerate(frames):
        for t, template in enumerate(templates):
            x, y = origins[t]
            window = frame[y:y + h + 2 * s, x:x + w + 2 * s]
            _, scores[b, t], _, loc = cv2.minMaxLoc(
                cv2.matchTemplate(window, template, cv2.TM_CCOEFF_NORMED))
            corners[b, t] = (x + loc[0], y + loc[1])
    return scores, corners


def skimage_loop(frames: np.ndarray, templates: list[np.ndarray],
                 corners: np.ndarray | None = None) -> None:
    """skimage.feature.match_template + argmax, whole frames or windows."""
    (w, h), (sx, sy) = TEMPLATE_WH, SEARCH
    for b, frame in enumerate(frames):
        for t, template in enumerate(templates):
            if corners is not None:
                x, y = corners[b, t]
                frame_or_window = frame[y:y + h + 2 * sy, x:x + w + 2 * sx]
            else:
                frame_or_window = frame
            np.argmax(match_template(frame_or_window, template))


def agreement(frames: np.ndarray, ours: tuple[np.ndarray, np.ndarray],
              opencv: tuple[np.ndarray, np.ndarray]) -> dict[str, Any]:
    """How far facetrack's peaks are from OpenCV's, in score and position.

    ``peaks_moved`` counts (frame, template) pairs whose peaks are more than 1 px apart, and
    in brackets how many of those are OpenCV peaks on a flat window (std below FLAT_RTOL of the
    frame's), where OpenCV's float32 sums report a spurious score (often exactly 1) that the
    float64 reference (skimage) and facetrack score 0.
    """
    w, h = TEMPLATE_WH
    corner = ours[1] - [(w - 1) / 2, (h - 1) / 2]  # template centre → top-left corner
    moved = np.argwhere(np.abs(corner - opencv[1]).max(axis=-1) > 1)
    flat = sum(frames[b, y:y + h, x:x + w].std() <= FLAT_RTOL * frames[b].std()
               for b, t in moved for x, y in [opencv[1][b, t].astype(int)])
    diff = np.abs(ours[0] - opencv[0])
    return {"max_score_diff": float(diff.max()), "median_score_diff": float(np.median(diff)),
            "peaks_moved": f"{len(moved)}/{diff.size} ({flat} flat)"}


def ms_per_frame(stats: dict[str, float], batch: int) -> dict[str, float]:
    return {k: stats[k] * 1e3 / batch for k in ("median", "q1", "q3")}


def run_case(mode: str, frames: np.ndarray, templates: list[np.ndarray], centres: np.ndarray,
             bank: TemplateBank, matcher: NCCMatcher, repeats: int, with_skimage: bool
             ) -> dict[str, Any]:
    """One row: facetrack, OpenCV and (if asked) skimage on the same frames and templates."""
    batch = len(frames)
    frames_t = torch.from_numpy(frames)[:, None]
    corners = window_corners(centres, frames.shape[1:])
    maps = kornia = None
    if mode == "full":
        ours = measure(lambda: bank.match_full(frames), repeats)
        maps = measure(lambda: matcher(frames_t), repeats)
        opencv = measure(lambda: cv2_full(frames, templates), repeats)
        check = agreement(frames, bank.match_full(frames), cv2_full(frames, templates))
    elif mode == "region":
        shared = region_centres(centres[0])
        canvas = (frames.shape[2], frames.shape[1])
        search = RegionSearch(bank, shared, REGION_SEARCH, canvas)
        kornia_search = RegionSearch(bank, shared, REGION_SEARCH, canvas, "kornia")
        turns = interleaved({"ours": lambda: search(frames),
                             "kornia": lambda: kornia_search(frames),
                             "opencv": lambda: cv2_region(frames, templates, shared)}, repeats)
        ours, kornia, opencv = turns["ours"], turns["kornia"], turns["opencv"]
        check = agreement(frames, search(frames), cv2_region(frames, templates, shared))
    else:
        ours = measure(lambda: bank.match(frames, centres, SEARCH), repeats)
        opencv = measure(lambda: cv2_windowed(frames, templates, centres), repeats)
        check = agreement(frames, bank.match(frames, centres, SEARCH),
                          cv2_windowed(frames, templates, centres))
    sk = None
    if with_skimage:
        sk = measure(lambda: skimage_loop(frames, templates,
                                          corners if mode == "windowed" else None), 3)
    ft_ms, cv_ms = ms_per_frame(ours, batch), ms_per_frame(opencv, batch)
    row = {"threads": torch.get_num_threads(), "mode": mode,
           "frame": f"{frames.shape[2]}x{frames.shape[1]}",
           "templates": len(templates), "batch": batch, "facetrack_ms": ft_ms["median"],
           "facetrack_iqr_ms": ft_ms["q3"] - ft_ms["q1"],
           "ncc_maps_ms": ms_per_frame(maps, batch)["median"] if maps else "",
           "kornia_ms": ms_per_frame(kornia, batch)["median"] if kornia else "",
           "opencv_ms": cv_ms["median"], "opencv_iqr_ms": cv_ms["q3"] - cv_ms["q1"],
           "skimage_ms": ms_per_frame(sk, batch)["median"] if sk else "",
           "speedup_vs_opencv": cv_ms["median"] / ft_ms["median"], "target": TARGETS[mode],
           **check}
    row["met"] = "yes" if row["speedup_vs_opencv"] >= row["target"] else "no"
    if kornia:
        row["kornia_time_ratio"] = kornia["median"] / ours["median"]
    return row


def tracker_canvases(model_path: Path | None, video_path: Path | None
                     ) -> tuple[TrackModel, dict[str, np.ndarray], str]:
    """A trained model, the canvases its tracker searches in one group of frames (by search
    attribute) and a label of the inputs. The frames are the first group of the video, warped
    into the canonical crop at the similarities the tracker itself found in them (and
    halved by ``cv2.pyrDown``, as the tracker halves them). Without ``model_path``: the model
    and 320×240 take of ``bench_track.py`` (cached under benchmarks/.cache)."""
    import bench_track

    if model_path is None:
        take = bench_track.cached_take(bench_track.SIZES[0], 6.0)
        model_path, video_path = bench_track.cached_model(take), take / "video.mp4"
    elif video_path is None:
        raise SystemExit("bench_ncc: --model needs --video (frames of the model's size)")
    model = load_model(model_path)
    grey = bench_track.grey_frames(video_path, model, GROUP)
    tracker = FaceTracker(model.local, model.face, model.layout)
    crop = tracker._warp(grey, tracker.track(grey).S)
    half = np.stack([cv2.pyrDown(c) for c in crop])
    canvases = {"_coarse_search": half, "_local_search": crop, "_face_search": half}
    return model, canvases, f"{model_path.name} on {video_path}"


def kornia_gemm(cut: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Numerators (B, G, n, n) by kornia's ``extract_tensor_patches`` (im2col: every placement's
    h×w patch, (B, n², 1, h, w)) and one GEMM against the (h·w, G) template matrix."""
    from kornia.contrib import extract_tensor_patches

    (B, H, _), (G, _, h, w) = cut.shape, weights.shape
    n = H - h + 1
    patches = extract_tensor_patches(cut[:, None], (h, w)).view(B * n * n, h * w)
    return (patches @ weights.view(G, h * w).t()).view(B, n, n, G).permute(0, 3, 1, 2)


def kornia_channels(cut: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Numerators (B, G, n, n) by one ``filter2d`` call with the templates as its kernel
    batch and the frames as the channels of a G-sample view of the windows (each sample's
    channels share its kernel); filter2d's reshape copies the view, and its convolution is
    grouped (B·G groups of one channel) as in the pairs layout of the engine."""
    from kornia.filters import filter2d

    return filter2d(cut[None].expand(len(weights), *cut.shape), weights[:, 0],
                    padding="valid").transpose(0, 1)


def kornia_swapped(cut: torch.Tensor, padded: torch.Tensor) -> torch.Tensor:
    """Numerators (B, G, n, n) by ``filter2d`` with the roles swapped, so that each call is an
    ungrouped convolution: each frame's window is the one kernel, correlated with the
    templates zero-padded by 2s (``padded``, (G, 1, h + 4s, w + 4s)) as a batch of images;
    placement (u, v) of the numerator is that output's (2s − u, 2s − v)."""
    from kornia.filters import filter2d

    return torch.stack([filter2d(padded, window[None], padding="valid")[:, 0]
                        for window in cut]).flip(-2, -1)


def kornia_fft_conv(cut: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Numerators (B, 1, n, n) of a lone template by kornia's ``fft_conv`` (FFT correlation,
    ``padding="valid"``): kornia's FFT filter takes one kernel shared by the batch."""
    from kornia.filters import fft_conv

    return fft_conv(cut[:, None], weights[:, 0], padding="valid")


def window_kind_rows(model: TrackModel, canvases: dict[str, np.ndarray], repeats: int
                     ) -> list[dict[str, Any]]:
    """Every window of the tracker's three searches (each region's templates of one size,
    the trained model's own templates) searched by every engine in turn, in ms per frame, with
    kornia's time over today's (``auto``) and conv2d's in process CPU time (the steadier
    measure when other work shares the machine; one thread), and its largest score-map
    difference; then the numerators alone (Σ t'·f at every placement, the part the engines
    differ in) of today's engine beside kornia's other candidate layouts: im2col + GEMM, and
    the FFT filter for windows of one template. Last, one row per engine for the tracker's
    three searches together (FaceTracker(method=...))."""
    tracker = FaceTracker(model.local, model.face, model.layout)
    banks = {"_coarse_search": tracker._coarse, "_local_search": model.local,
             "_face_search": model.face}
    rows = []
    for pass_name, attribute in PASSES:
        full, images, bank = getattr(tracker, attribute), canvases[attribute], banks[attribute]
        s, size = full.search, (images.shape[2], images.shape[1])
        mean = frame_moments(torch.from_numpy(images)[:, None])[0].numpy()
        centred = images - mean[:, None, None]  # as RegionSearch.maps centres its windows
        for win in full.windows:
            members = full.order[win.start:win.start + len(win.weights)]
            (x0, y0), (h, w) = win.origin, win.template_size
            sub = TemplateBank([bank.names[t] for t in members], [bank.regions[t] for t in members],
                               [bank.templates[t] for t in members])
            centre = np.tile([x0 + s + (w - 1) / 2, y0 + s + (h - 1) / 2], (len(members), 1))
            searches = {e: RegionSearch(sub, centre, s, size, e) for e in ENGINES}
            today = searches["auto"].windows[0]
            cut = torch.from_numpy(np.ascontiguousarray(
                centred[:, y0:y0 + h + 2 * s, x0:x0 + w + 2 * s]))
            calls: dict[str, Callable[[], object]] = {
                e: functools.partial(search.maps, images) for e, search in searches.items()}
            padded = functional.pad(today.weights, (2 * s,) * 4)
            numerators: dict[str, Callable[[], torch.Tensor]] = {
                "numerator today": functools.partial(today.numerator, cut, s),
                "numerator kornia gemm": functools.partial(kornia_gemm, cut, today.weights),
                "numerator kornia channels": functools.partial(kornia_channels, cut,
                                                               today.weights),
                "numerator kornia swapped": functools.partial(kornia_swapped, cut, padded)}
            if len(members) == 1:
                numerators["numerator kornia fft_conv"] = functools.partial(
                    kornia_fft_conv, cut, today.weights)
            reference = numerators["numerator today"]().numpy()
            differences = {k: float(np.abs(f().numpy() - reference).max())
                           for k, f in numerators.items()}
            maps = {e: search.maps(images).numpy() for e, search in searches.items()}
            times = interleaved({**calls, **numerators}, repeats)
            ms = {e: 1e3 * t["median"] / len(images) for e, t in times.items()}
            cpu = {e: t["cpu_median"] for e, t in times.items()}
            row = {"threads": torch.get_num_threads(), "pass": pass_name,
                   "region": bank.regions[members[0]], "template_hw": f"{h}x{w}",
                   "templates": len(members), "search": s, "batch": len(images),
                   "today": "fft" if today.fft_size is not None else
                            "gemm" if today.gemm else "conv2d",
                   "auto_ms": ms["auto"], "conv2d_ms": ms["direct"], "fft_ms": ms["fft"],
                   "kornia_ms": ms["kornia"],
                   "kornia_vs_today_cpu": cpu["kornia"] / cpu["auto"],
                   "kornia_vs_conv2d_cpu": cpu["kornia"] / cpu["direct"],
                   "kornia_max_map_diff": float(np.abs(maps["kornia"] - maps["auto"]).max()),
                   "numerator_today_ms": ms["numerator today"],
                   **{f"{k}_vs_today_cpu": cpu[f"numerator kornia {k}"] / cpu["numerator today"]
                      for k in ("channels", "swapped", "gemm")},
                   **{f"{k}_max_diff": differences[f"numerator kornia {k}"]
                      for k in ("channels", "swapped", "gemm")}}
            if len(members) == 1:
                row["fft_conv_vs_today_cpu"] = (cpu["numerator kornia fft_conv"]
                                                / cpu["numerator today"])
                row["fft_conv_max_diff"] = differences["numerator kornia fft_conv"]
            rows.append(row)
            print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()},
                  flush=True)
    trackers = {e: FaceTracker(model.local, model.face, model.layout, method=e) for e in ENGINES}

    def all_searches(t: FaceTracker) -> None:
        for _, attribute in PASSES:
            getattr(t, attribute).maps(canvases[attribute])

    times = interleaved({e: functools.partial(all_searches, t) for e, t in trackers.items()},
                        repeats)
    ms = {e: 1e3 * t["median"] / GROUP for e, t in times.items()}
    cpu = {e: t["cpu_median"] for e, t in times.items()}
    rows.append({"threads": torch.get_num_threads(), "pass": "all three searches",
                 "templates": len(model.local) + len(model.face) + len(tracker._coarse),
                 "batch": GROUP, "today": "auto", "auto_ms": ms["auto"],
                 "conv2d_ms": ms["direct"], "fft_ms": ms["fft"], "kornia_ms": ms["kornia"],
                 "kornia_vs_today_cpu": cpu["kornia"] / cpu["auto"],
                 "kornia_vs_conv2d_cpu": cpu["kornia"] / cpu["direct"]})
    print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in rows[-1].items()},
          flush=True)
    return rows


#: The GEMM/FFT calibration's windows: template sizes (the tracker's, coarse to full face),
#: templates sharing a window, and search half-widths.
COST_SIZES = ((14, 20), (15, 56), (23, 38), (29, 112), (45, 75), (86, 60))
COST_TEMPLATES = (1, 5, 15)
COST_SEARCHES = (1, 3, 6, 9, 12, 16)


def cost_model_rows(repeats: int) -> list[dict[str, Any]]:
    """GEMMs against FFTs on random windows (RegionSearch's numerators, GROUP frames, one
    thread, taking turns): each window's time ratio beside the cost model's ratio
    (:func:`~facetrack_cli.match.regions.gemm_is_cheaper`), which GEMM_COST_RATIO divides."""
    rng = np.random.default_rng(0)
    rows = []
    for h, w in COST_SIZES:
        for G in COST_TEMPLATES:
            for s in COST_SEARCHES:
                bank = TemplateBank([f"t{g}" for g in range(G)], ["r"] * G,
                                    [rng.random((h, w), dtype=np.float32) for _ in range(G)])
                c = np.tile([[2 + s + (w - 1) / 2, 2 + s + (h - 1) / 2]], (G, 1))
                canvas = (w + 2 * s + 4, h + 2 * s + 4)
                win = {m: RegionSearch(bank, c, s, canvas, m).windows[0] for m in ("gemm", "fft")}
                cut = torch.from_numpy(rng.random((GROUP, h + 2 * s, w + 2 * s), dtype=np.float32))
                t = interleaved({m: functools.partial(v.numerator, cut, s) for m, v in win.items()},
                                repeats)
                assert win["fft"].fft_size is not None
                P, Q = win["fft"].fft_size
                n = 2 * s + 1
                cost = n * n * h * (w + 2 * s) / (P * Q * np.log2(P * Q))
                rows.append({"template_hw": f"{h}x{w}", "templates": G, "search": s,
                             "gemm_ms": t["gemm"]["cpu_median"] * 1e3 / GROUP,
                             "fft_ms": t["fft"]["cpu_median"] * 1e3 / GROUP,
                             "time_ratio": t["gemm"]["cpu_median"] / t["fft"]["cpu_median"],
                             "cost_ratio": float(cost)})
                print({k: (round(v, 3) if isinstance(v, float) else v)
                       for k, v in rows[-1].items()}, flush=True)
    return rows


def print_cost_model(rows: list[dict[str, Any]]) -> None:
    """The crossover of a log-log fit of time ratio on cost ratio, and for candidate values
    of GEMM_COST_RATIO the mean and worst time of the engine picked over the faster one."""
    time_ratio = np.array([r["time_ratio"] for r in rows])
    cost_ratio = np.array([r["cost_ratio"] for r in rows])
    slope, intercept = np.polyfit(np.log(cost_ratio), np.log(time_ratio), 1)
    print(f"fit: time ratio = {np.exp(intercept):.3g} * cost ratio^{slope:.2f}; "
          f"crossover at cost ratio {np.exp(-intercept / slope):.1f} "
          f"(GEMM_COST_RATIO today {GEMM_COST_RATIO})")
    best = np.minimum(time_ratio, 1.0)
    for candidate in (8, 12, 16, 20, 24):
        picked = np.where(cost_ratio < candidate, time_ratio, 1.0)
        wrong = int(((time_ratio < 1) != (cost_ratio < candidate)).sum())
        print(f"GEMM_COST_RATIO {candidate}: picked / fastest mean {np.mean(picked / best):.3f}, "
              f"worst {np.max(picked / best):.2f}, wrong {wrong} of {len(rows)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", default=",".join(map(str, THREADS)),
                        help="comma-separated torch/OpenCV thread counts to run (default 2,1)")
    parser.add_argument("--quick", action="store_true", help="320x240, batches 1 and 8 only")
    parser.add_argument("--window-repeats", type=int, default=101,
                        help="rounds of the engines on the tracker's windows (default 101)")
    parser.add_argument("--model", type=Path, default=None,
                        help="bundle whose tracker's windows are timed (default: bench_track's "
                             "model, trained on its 320x240 take)")
    parser.add_argument("--video", type=Path, default=None,
                        help="video of --model's frame size, whose first group is searched")
    parser.add_argument("--windows-only", action="store_true",
                        help="time only the tracker's windows and print them (writes no results)")
    parser.add_argument("--cost-model", action="store_true",
                        help="calibrate GEMM_COST_RATIO: GEMMs against FFTs on random windows, "
                             "one thread (writes no results)")
    args = parser.parse_args()
    if args.cost_model:
        torch.set_num_threads(1)
        print_cost_model(cost_model_rows(repeats=15))
        return
    model, canvases, inputs = tracker_canvases(args.model, args.video)
    thread_counts = [int(t) for t in args.threads.split(",")]
    sizes, batches = (SIZES[:1], BATCHES[:2]) if args.quick else (SIZES, BATCHES)
    rows: list[dict[str, Any]] = []
    kinds: list[dict[str, Any]] = []
    for threads in thread_counts:
        torch.set_num_threads(threads)
        cv2.setNumThreads(threads)
        rng = np.random.default_rng(0)  # the same frames, templates and centres at each count
        kinds += window_kind_rows(model, canvases, args.window_repeats)
        for size in [] if args.windows_only else sizes:
            all_frames = photo_frames(size, max(batches), rng)
            for count in TEMPLATE_COUNTS:
                templates, truth = make_templates(all_frames[0], count, rng)
                bank = TemplateBank([f"t{i}" for i in range(count)], ["face"] * count, templates)
                matcher = NCCMatcher(torch.from_numpy(np.stack(templates))[:, None])
                for batch in batches:
                    frames = np.ascontiguousarray(all_frames[:batch])
                    centres = truth[None] + rng.uniform(-4, 4, (batch, count, 2))
                    repeats = 7 if batch * count * size[0] < 200_000 else 4
                    # skimage has no batching or threads: one measurement (batch 1) suffices.
                    with_skimage = batch == 1 and threads == thread_counts[0]
                    for mode in ("full", "windowed", "region"):
                        row = run_case(mode, frames, templates, centres, bank, matcher, repeats,
                                       with_skimage and mode != "region")
                        rows.append(row)
                        print({k: (round(v, 3) if isinstance(v, float) else v)
                               for k, v in row.items()}, flush=True)
    columns = ["threads", "mode", "frame", "templates", "batch", "facetrack_ms", "ncc_maps_ms",
               "kornia_ms", "kornia_time_ratio", "opencv_ms", "skimage_ms", "speedup_vs_opencv",
               "target", "met", "median_score_diff", "max_score_diff", "peaks_moved"]
    kind_columns = ["threads", "pass", "region", "template_hw", "templates", "search", "batch",
                    "today", "auto_ms", "conv2d_ms", "fft_ms", "kornia_ms",
                    "kornia_vs_today_cpu", "kornia_vs_conv2d_cpu", "kornia_max_map_diff",
                    "numerator_today_ms", "channels_vs_today_cpu", "swapped_vs_today_cpu",
                    "gemm_vs_today_cpu", "fft_conv_vs_today_cpu", "channels_max_diff",
                    "swapped_max_diff", "gemm_max_diff", "fft_conv_max_diff"]
    kind_notes = (
        f"The tracker's windows ({inputs}): every window of FaceTracker.measure's three "
        "searches, with the trained templates that share it, on the first group's canonical "
        f"crops; RegionSearch.maps of one window of G templates, {GROUP} frames, engines "
        f"taking turns, {args.window_repeats} rounds; ms per frame; today: the engine 'auto' "
        "picks; kornia: filter2d (method 'kornia'). The *_cpu ratios are of process CPU time. "
        "numerator_today_ms: Σ t'·f of today's engine alone, beside kornia's other layouts: "
        "channels: one filter2d call, the templates as kernel batch, the frames as channels "
        "of a G-sample view; swapped: filter2d of the zero-padded templates with each window "
        "as the kernel (ungrouped); gemm: kornia's "
        "extract_tensor_patches (im2col) and one GEMM against the (h·w, G) templates; "
        "fft_conv: kornia.filters.fft_conv (one kernel per call: windows of one template); "
        "their *_max_diff from today's numerators. The last row: the three searches together "
        "(FaceTracker(method=...)).\n\n" + markdown_table(kinds, kind_columns))
    if args.windows_only:
        print(kind_notes)
        return
    notes = ("ms per frame, medians after a warm-up (IQR in the JSON). facetrack_ms: "
             "TemplateBank.match_full / .match (NCC + peak + sub-pixel refinement; windowed: "
             f"each template ±{SEARCH[0]} px around its own centre), RegionSearch for mode "
             f"region (the tracker's search: the templates of each of {REGIONS} regions share "
             f"one centre, ±{REGION_SEARCH} px); ncc_maps_ms: "
             "NCCMatcher returning every full-frame score map; opencv_ms: cv2.matchTemplate "
             "TM_CCOEFF_NORMED + minMaxLoc per template; kornia_ms: the region search on "
             "kornia's filter2d (RegionSearch method 'kornia'), kornia_time_ratio its time over "
             "facetrack_ms (taking turns with it); skimage_ms: match_template + argmax "
             "(batch 1 only). threads: torch and OpenCV threads of the row, "
             f"OMP_WAIT_POLICY={os.environ['OMP_WAIT_POLICY']}. "
             "Score diffs: |peak score − OpenCV's| (facetrack's peak is sub-pixel interpolated, "
             "so a little higher); peaks_moved: (frame, template) pairs whose peaks are > 1 px "
             "apart, and how many of those are OpenCV peaks on a flat window (its float32 sums "
             "give a spurious score, often 1.0, where skimage's float64 and facetrack give 0).\n\n"
             + kind_notes)
    write_results("bench_ncc", "NCC engine vs OpenCV and skimage (same frames and templates)",
                  rows, columns, notes, extra={"thread_counts": thread_counts,
                                               "omp_wait_policy": os.environ["OMP_WAIT_POLICY"],
                                               "template_wh": TEMPLATE_WH, "search": SEARCH,
                                               "regions": REGIONS,
                                               "region_search": REGION_SEARCH,
                                               "tracker_windows": kinds})


if __name__ == "__main__":
    main()
