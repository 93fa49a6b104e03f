"""``facetrack analyze``: measure a video's muscle states by model-based optical flow (§3).

The paper trains its fast tracker on frames whose muscle actuations were *measured*, by the
physics-based optical-flow analysis of its reference [7], not named. ``analyze`` does that for
any video of one face:

1. **The neutral frame** (``--neutral N``, or ``auto``: of a few frames spread over the video,
   the one against which the others are best explained by positive activations: a frame
   showing an expression would need negative ones to explain a neutral face).
2. **Registration**: the generic face mesh placed on the neutral frame from its eyes (the
   detector of :mod:`facetrack_cli.match.detect`) and its lip line
   (:func:`~facetrack_cli.flow.registration.register`), the eyes then moved so that the
   lid margins lie on the frame's edges (:func:`~facetrack_cli.flow.registration.refine_eyes`).
3. **Measurement**: each frame against the neutral one by the direct model-based flow of
   :mod:`facetrack_cli.flow.direct`, warm-started from the frame before; a frame the fit
   does not explain (normalized correlation under :data:`MIN_SCORE`) is tried again from
   the eyes the detector finds in it, and marked ``success = 0`` if it still fails. The
   video is measured in units of :data:`UNIT` analysed frames, each starting afresh
   :data:`WARMUP` frames before its first one, so that units can run in parallel processes
   (``jobs``) and the output is the same whatever their number.
4. **Output**, a take folder that ``facetrack train`` reads as it reads a synthetic take:

   - ``analysis.csv`` — per analysed frame: ``frame``, ``timestamp``, ``success``,
     ``score`` (the fit's normalized correlation), ``residual`` (grey levels), ``q.<muscle>``
     (the measured deformation state, the quantity ``truth.csv``'s ``q.*`` holds),
     ``a.<muscle>`` (the activations, by the FEM dynamics' Kalman smoother over ``q.*``:
     :func:`smoothed`),
     ``roi.<region>.x|y|w|h`` (the neutral frame's boxes carried by the head's motion),
     ``pose.scale|roll|tx|ty`` (the image similarity from the neutral frame: scale factor,
     degrees counter-clockwise, pixels) and ``pose.yaw|pitch`` (degrees, against the
     neutral frame);
   - ``labels/`` — ``labels.csv`` and PNG frames: the neutral frame, and for each facial
     action of the library the frame that shows it most strongly in the template regions it
     moves (with its measured activations), which give ``train`` its templates;
   - ``video<suffix>`` — a link to the analysed video;
   - ``meta.json`` — the command, the registration and the options.
"""

from __future__ import annotations

import collections
import contextlib
import csv
import io
import json
import math
import multiprocessing
import multiprocessing.pool
import os
import signal
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.fem.expressions import LIBRARY, activation_vector
from facetrack_cli.fem.model import FaceModel, build_face_model
from facetrack_cli.fem.muscles import GAZE_NAME, MUSCLE_NAMES, activation_bounds
from facetrack_cli.flow.direct import DirectFlow, Fit, Params, pyramid
from facetrack_cli.flow.motion import mesh_motion
from facetrack_cli.flow.registration import Registration, refine_eyes, register
from facetrack_cli.interp.regions import DEFAULT_REGION_MAP
from facetrack_cli.io.atomic import atomic_dir, check_target
from facetrack_cli.io.labels import REGIONS, ROI_FIELDS, parse_box
from facetrack_cli.io.video import TruncatedVideo, VideoSource, open_video
from facetrack_cli.kalman.filters import make_filter
from facetrack_cli.kalman.model import MIN_NOISE, rate_intensity
from facetrack_cli.match.detect import Eyes, FaceFinder, find_mouth, region_boxes
from facetrack_cli.pipeline import segment_pool
from facetrack_cli.progress import progress

ANALYSIS_FILE = "analysis.csv"
#: Least normalized correlation of the warped frame with the neutral face for a frame's
#: measurement to count (``success``); below it the fit is retried from the detected eyes.
MIN_SCORE = 0.5
#: Frames spread over the video among which ``--neutral auto`` chooses.
NEUTRAL_CANDIDATES = 8
#: Least strength (projection on the action's unit vector, in units of the library's
#: activation) of the frame chosen to label a facial action.
MIN_LABEL_STRENGTH = 0.3
#: Regions whose ``--roi`` box of the neutral frame ``analyze`` takes.
ROI_REGIONS = ("face", "eye_l", "eye_r", "mouth")
POSE_COLUMNS = ("pose.scale", "pose.roll", "pose.tx", "pose.ty", "pose.yaw", "pose.pitch")
#: Analysed frames per unit of work (:class:`Unit`): a few dozen seconds of video, so that
#: a long video's units spread evenly over the processes while the warm-up stays small.
UNIT = 512
#: Analysed frames measured before a unit's first one and dropped: a unit starts from the
#: neutral frame's parameters, as the video's first frame does, and by its first kept frame
#: its fits start from the frame before, as in one pass.
WARMUP = 8


@dataclass(frozen=True)
class AnalysisResult:
    """What :func:`analyze` wrote."""

    folder: Path
    frames: int
    succeeded: int
    neutral: int
    labeled: list[str]


def _grey_frames(source: VideoSource, keep: Callable[[int], bool], last: int | None = None,
                 start: int = 0,
                 pass_over: bool = True) -> Iterator[tuple[int, float, np.ndarray]]:
    """(frame number, timestamp, grey frame copy) of the frames ``keep`` accepts, from frame
    ``start`` (reached as :meth:`VideoSource.batches` does with ``pass_over``) up to frame
    ``last`` (the pass ends there) or the video's end."""
    index = start
    for batch, stamps in source.batches(32, grey=True, start=start, pass_over=pass_over):
        for j in range(len(batch)):
            if keep(index):
                yield index, float(stamps[j]), np.array(batch[j])
            if index == last:
                return
            index += 1


def _find_eyes(finder: FaceFinder, grey: np.ndarray) -> Eyes | None:
    found = finder.find(grey)[1]
    return None if found is None else found[1]


class Analysis:
    """The registered neutral frame and the flow model that measures other frames against
    it (``analyze``'s frames, ``label``'s frames without an expression).

    Parameters
    ----------
    neutral : (H, W) uint8
        The neutral frame, grey.
    eyes : Eyes
        Its eyes, as :class:`~facetrack_cli.match.detect.FaceFinder` finds them (or given).
    place : str
        The frame as an error names it (``VIDEO: frame N``).
    mouth : (2,) float, optional
        The mouth centre in pixels; found from the eyes when not given.
    model : FaceModel, optional
        The face model (:func:`build_face_model`'s by default; it does not depend on the
        frame, so callers that analyse several frames pass one).

    Attributes
    ----------
    registration : Registration
        The mesh fitted to the neutral face (:func:`~facetrack_cli.flow.registration.register`).
    flow : DirectFlow
        The fit of a frame's activations, pose and lids (``flow.fit(grey, start)``).
    boxes : dict
        Template region boxes of the neutral frame, by region.

    Raises
    ------
    FacetrackError
        The face cannot be registered (eyes and mouth that no mesh fit places).
    """

    def __init__(self, neutral: np.ndarray, eyes: Eyes, place: str,
                 mouth: np.ndarray | None = None, model: FaceModel | None = None) -> None:
        size = (neutral.shape[1], neutral.shape[0])
        mouth = find_mouth(neutral, eyes) if mouth is None else np.asarray(mouth, np.float64)
        model = build_face_model() if model is None else model
        try:
            # the eye centres as found place the lid margins a pixel or so off the opening's
            # edges, which the lids' search would read as closing: moved onto the edges
            left, right = refine_eyes(model.mesh, neutral, eyes.left, eyes.right, mouth)
            self.registration: Registration = register(model.mesh, size, left, right, mouth)
        except ValueError as exc:
            raise FacetrackError(f"{place}: the face cannot be registered "
                                 f"({str(exc).removeprefix('register: ')})") from None
        self.eyes, self.mouth = eyes, mouth
        self.dynamics = model.reduced.to_arrays()
        self.flow = DirectFlow(mesh_motion(model, self.registration), neutral, eyes.distance)
        self.boxes = region_boxes(eyes)

    def from_eyes(self, eyes: Eyes) -> Params:
        """Start parameters whose similarity maps the neutral eyes onto ``eyes``."""
        ref = self.eyes
        scale = eyes.distance / ref.distance
        beta = eyes.roll - ref.roll
        M = scale * np.array([[math.cos(beta), -math.sin(beta)],
                              [math.sin(beta), math.cos(beta)]])
        c = self.flow.centre
        mid_ref, mid = (ref.left + ref.right) / 2, (eyes.left + eyes.right) / 2
        tau = mid - c - M @ (mid_ref - c)
        start = self.flow.start()
        start.similarity = np.array([scale - 1.0, beta, tau[0], tau[1]])
        return start


def _action_support(action: np.ndarray) -> np.ndarray:
    """(k,) bool: the muscles of every template region (:data:`DEFAULT_REGION_MAP`) that
    ``action`` moves, where its templates are cut."""
    support = np.zeros(len(MUSCLE_NAMES), dtype=bool)
    for muscles in DEFAULT_REGION_MAP.values():
        index = [MUSCLE_NAMES.index(m) for m in muscles]
        if np.any(action[index] != 0):
            support[index] = True
    return support


def _strength(a: np.ndarray, action: np.ndarray, support: np.ndarray) -> float:
    """How strongly ``a`` shows ``action`` in the regions it moves (``support``, a mask of
    muscles): its projection on the action's direction, less what lies off that direction
    there (both in units of the action's own activations). What other regions do is left
    out: a smile's mouth and eyes are its templates whatever the brows do, and a video of
    mixed actions rarely shows one alone."""
    a, action = a[support], action[support]
    norm = float(np.linalg.norm(action))
    along = float(a @ action) / norm
    off = float(np.linalg.norm(a - along * action / norm))
    return (along - off) / norm


def _choose_neutral(source: VideoSource, finder: FaceFinder, model: FaceModel,
                    quiet: bool) -> tuple[int, np.ndarray]:
    """The frame (number and grey image), of :data:`NEUTRAL_CANDIDATES` spread over the
    video, against which the others' measurements leave the least residual."""
    count = source.frame_count or 0
    if count <= 0:
        count = sum(len(b) for b, _ in source.batches(64, grey=True))
    step = max(1, count // NEUTRAL_CANDIDATES)
    wanted = set(range(0, count, step)[:NEUTRAL_CANDIDATES])
    candidates: list[tuple[int, np.ndarray, Eyes]] = []
    for index, _, grey in _grey_frames(source, wanted.__contains__, max(wanted)):
        eyes = _find_eyes(finder, grey)
        if eyes is not None:
            candidates.append((index, grey, eyes))
    if not candidates:
        raise FacetrackError(f"{source.path}: no frame of {len(wanted)} tried shows a face "
                             "with both eyes; pass --neutral with a frame that does")
    if len(candidates) == 1:
        return candidates[0][0], candidates[0][1]
    costs = []
    for index, grey, eyes in progress(candidates, desc="neutral", quiet=quiet, unit="frame"):
        try:
            analysis = Analysis(grey, eyes, f"{source.path}: frame {index}", model=model)
        except FacetrackError:
            costs.append(math.inf)
            continue
        residuals = [analysis.flow.fit(other, analysis.from_eyes(other_eyes)).residual
                     for j, other, other_eyes in candidates if j != index]
        costs.append(float(np.mean(residuals)))
    best = candidates[int(np.argmin(costs))]
    return best[0], best[1]


def _box_at(box: tuple[float, float, float, float], fit: Fit,
            centre: np.ndarray) -> tuple[float, float, float, float]:
    """A neutral-frame box carried by the fit's similarity (centre moved, size scaled)."""
    x, y, w, h = box
    S = fit.matrix(centre)
    cx, cy = S @ np.array([x + w / 2, y + h / 2, 1.0])
    s = 1.0 + float(fit.params.similarity[0])
    return (float(cx - s * w / 2), float(cy - s * h / 2), float(s * w), float(s * h))


def _row(index: int, stamp: float, fit: Fit, ok: bool, boxes: list) -> list[str]:
    p = fit.params
    alpha, beta, tx, ty = p.similarity
    pose = [1.0 + alpha, -math.degrees(beta), tx, ty, p.turn[0], p.turn[1]]
    return [str(index), f"{stamp:.6f}", str(int(ok)), f"{fit.score:.6f}",
            f"{fit.residual:.4f}", *(f"{v:.6f}" for v in p.a),
            *(f"{v:.3f}" for b in boxes for v in b), *(f"{v:.6f}" for v in pose)]


def smoothed(measured: np.ndarray, ok: np.ndarray, dynamics: dict[str, np.ndarray],
             dt: float) -> np.ndarray:
    """The FEM dynamics' Kalman smoother over the measured states (the paper's optimal
    estimation, §4): the activations ``a.*`` that drive the face to what each frame shows.

    Each channel's measurement noise is its measured states' own, estimated from their
    second differences (robustly: 1.4826 · MAD / √6, at least ``MIN_NOISE``), the rate's
    prior ``track``'s (:func:`~facetrack_cli.kalman.model.rate_intensity`). Frames with
    ``success`` 0 are predicted through.
    """

    good = measured[ok]
    if len(good) >= 3:
        second = np.diff(good, n=2, axis=0)
        noise = 1.4826 * np.median(np.abs(second - np.median(second, axis=0)), axis=0) / 6 ** 0.5
    else:
        noise = np.zeros(measured.shape[1])
    noise = np.maximum(noise, MIN_NOISE)
    estimator = make_filter("smooth", dynamics, noise, dt, q_intensity=rate_intensity())
    estimator.update(np.where(ok[:, None], measured, 0.0), ok)
    low, high = activation_bounds(MUSCLE_NAMES)
    return np.clip(np.asarray(estimator.finish()), low, high)


def _labels_csv(chosen: list[tuple[str, int, np.ndarray, np.ndarray, list]]) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["image", "expression", "template", *(f"a.{m}" for m in MUSCLE_NAMES),
                     *(f"roi.{r}.{c}" for r in REGIONS for c in ROI_FIELDS)])
    for name, index, a, _, boxes in chosen:
        writer.writerow([f"{name}_{index:06d}.png", name, "1", *(f"{v:.6f}" for v in a),
                         *(f"{v:.2f}" for b in boxes for v in b)])
    return out.getvalue()


def _inside(boxes: list, size: tuple[int, int]) -> bool:
    return all(x >= 0 and y >= 0 and x + w <= size[0] and y + h <= size[1]
               for x, y, w, h in boxes)


class Unit(NamedTuple):
    """Video frames ``begin`` to ``stop`` (exclusive; None: to the end) are measured in one
    pass from the neutral frame's parameters; the rows from frame ``seam`` on are kept."""

    begin: int
    seam: int
    stop: int | None


def plan_units(frame_count: int | None, every: int) -> list[Unit]:
    """The units of a video of ``frame_count`` frames analysed every ``every``-th: seams
    every :data:`UNIT` analysed frames, the last unit holding the rest (one unit when the
    container does not announce its length). They depend on the video and ``every`` only,
    so the analysis does not depend on how many processes run them.

    >>> plan_units(2400, 2)
    [Unit(begin=0, seam=0, stop=1024), Unit(begin=1008, seam=1024, stop=None)]
    """
    analysed = -(-(frame_count or 0) // every)
    seams = [i * UNIT * every for i in range(max(1, analysed // UNIT))]
    stops: list[int | None] = [*seams[1:], None]
    return [Unit(max(0, seam - WARMUP * every), seam, stop)
            for seam, stop in zip(seams, stops, strict=True)]


@dataclass
class _Measured:
    """A unit's measurement: its kept rows (without the smoothed ``a.*``), measured states,
    successes, its strongest frame per facial action, and the timestamps of its warm-up."""

    rows: list[list[str]] = field(default_factory=list)
    measured: list[np.ndarray] = field(default_factory=list)
    oks: list[bool] = field(default_factory=list)
    best: dict[str, tuple[float, int, np.ndarray, np.ndarray, list]] = field(
        default_factory=dict)
    warmup: list[str] = field(default_factory=list)
    #: the arguments of the pass's :class:`TruncatedVideo` (the last unit's only)
    shortfall: tuple[Any, ...] | None = None


def _measure_unit(source: VideoSource, analysis: Analysis, finder: FaceFinder, every: int,
                  unit: Unit, pass_over: bool = True,
                  on_frame: Callable[[], None] | None = None) -> _Measured:
    """Measure one unit's frames (``pass_over``: as :meth:`VideoSource.batches` reaches
    its first frame)."""
    flow = analysis.flow
    library = {}  # each action's activations and the muscles its strength is taken over
    for name, values in LIBRARY.items():
        if name != "neutral":
            vector = activation_vector(values)
            library[name] = (vector, _action_support(vector))
    out = _Measured()
    params = flow.start()
    previous: Params | None = None
    last = None if unit.stop is None else unit.stop - 1
    for index, stamp, grey in _grey_frames(source, lambda i: i % every == 0, last,
                                           unit.begin, pass_over):
        start = params.copy()
        if previous is not None:  # constant velocity of the head in the image
            start.similarity = 2 * params.similarity - previous.similarity
            start.turn = 2 * params.turn - previous.turn
        levels = pyramid(grey, flow.n_levels)
        fit = flow.fit(grey, start, levels, local=previous is not None)
        if fit.score < MIN_SCORE:
            found = _find_eyes(finder, grey)
            if found is not None:
                retry = flow.fit(grey, analysis.from_eyes(found), levels)
                if retry.score > fit.score:
                    fit = retry
        ok = fit.score >= MIN_SCORE
        previous, params = (params, fit.params) if ok else (None, params)
        if index < unit.seam:
            out.warmup.append(f"{stamp:.6f}")  # as the row of the unit before has it
            continue
        boxes = [_box_at(analysis.boxes[r], fit, flow.centre) for r in REGIONS]
        out.rows.append(_row(index, stamp, fit, ok, boxes))
        out.measured.append(fit.params.a)
        out.oks.append(ok)
        if ok and _inside(boxes, flow.size) and abs(fit.params.turn).max() < 5.0:
            a = fit.params.a
            for name, (vector, support) in library.items():
                s = _strength(a, vector, support)
                if s >= MIN_LABEL_STRENGTH and s > out.best.get(name, (-1.0,))[0]:
                    out.best[name] = (s, index, a.copy(), grey, boxes)
        if on_frame is not None:
            on_frame()
    short = source.shortfall() if unit.stop is None else None
    if short is not None:
        out.shortfall = (source.path, short.frames_read, short.frame_count, short.rejected)
    return out


@contextlib.contextmanager
def _one_thread() -> Iterator[None]:
    """BLAS and OpenCV on the calling thread alone while the block runs.

    A fit's products are small (thousands × 27) and its images a few hundred pixels wide:
    threads that wait for each other cost more than they share, and on a busy machine a
    call waits for its slowest thread's turn on a core. The units' processes are the
    parallelism; one BLAS thread's sums do not depend on the machine's cores.
    """
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
    finally:
        cv2.setNumThreads(threads)


def _start_worker() -> None:
    """A worker process's set-up: SIGINT ignored (Ctrl-C is the parent's to handle), and one
    thread for BLAS and OpenCV for its life (:func:`_one_thread`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    cv2.setNumThreads(1)
    threadpool_limits(limits=1, user_api="blas")


def _measure_in_worker(video: Path, analysis: Analysis, every: int, unit: Unit) -> _Measured:
    """One unit measured in a worker process, against the parent's own :class:`Analysis`
    (sent whole: building it again would cost the face model's assembly)."""
    return _measure_unit(open_video(video), analysis, FaceFinder(), every, unit)


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


@contextlib.contextmanager
def _worker_pool(n: int) -> Iterator[multiprocessing.pool.Pool | None]:
    """A pool of ``n`` worker processes (None for none, :func:`_start_worker`), forked from
    facetrack's worker server (:func:`~facetrack_cli.pipeline.segment_pool.worker_context`);
    an error or Ctrl-C in the block ends them at once, as their work is then not needed."""
    if n < 1:
        yield None
        return
    pool = None
    try:
        # a Ctrl-C while the pool starts (its first start waits for the server's imports),
        # once it has started: interrupted half made, the pool could not be ended, and the
        # workers the server then forked printed tracebacks
        with segment_pool.interrupt_deferred():
            pool = segment_pool.worker_context().Pool(n, initializer=_start_worker)
        yield pool
        pool.close()
    except BaseException:
        if pool is not None:
            pool.terminate()
        raise
    finally:
        if pool is not None:
            pool.join()


def _frames(unit: Unit, frame_count: int | None) -> int:
    """Video frames a unit passes over (its warm-up included); a unit to the end of a video
    of unknown length counts as the longest."""
    stop = unit.stop if unit.stop is not None else frame_count
    return sys.maxsize if stop is None else stop - unit.begin


def _measure_units(source: VideoSource, analysis: Analysis, finder: FaceFinder, every: int,
                   units: list[Unit], pool: multiprocessing.pool.Pool | None, workers: int,
                   quiet: bool) -> tuple[list[_Measured], tuple[Any, ...] | None]:
    """Every unit's measurement, in order, and the last unit's pass's shortfall (the
    arguments of :class:`TruncatedVideo`, or None): measured here and in the ``workers``
    processes of ``pool``.

    The units are handed out longest first to whichever process is free: a worker is handed
    its next unit as soon as it returns one (looked at between the frames measured here),
    and this process measures the next one as it finishes its own. Longest first, because
    the last unit holds up to twice :data:`UNIT` frames: taken last, it would leave the other
    processes idle while it ends alone.

    A worker reaches its first frame by passing over the packets before a keyframe
    undecoded, which numbers the frames as one pass does unless a damaged packet lies there:
    a unit whose warm-up's timestamps are not those the unit before it has for the same
    frames is measured again here, decoding every frame before it. Of the units the stream
    ends before, none is returned.
    """
    waiting = collections.deque(sorted(range(len(units)), reverse=True,
                                       key=lambda i: _frames(units[i], source.frame_count)))
    parts: dict[int, _Measured] = {}
    running: dict[int, multiprocessing.pool.AsyncResult] = {}
    total = source.frame_count and -(-source.frame_count // every)
    with progress(total=total or None, desc="analyze", quiet=quiet) as bar, _one_thread():

        def hand_out() -> None:
            for i, result in list(running.items()):
                if result.ready():
                    parts[i] = result.get()
                    del running[i]
                    bar.update(len(parts[i].rows))
            while pool is not None and waiting and len(running) < workers:
                i = waiting.popleft()
                running[i] = pool.apply_async(_measure_in_worker,
                                              (source.path, analysis, every, units[i]))

        def on_frame() -> None:
            bar.update(1)
            hand_out()

        hand_out()
        while waiting:
            i = waiting.popleft()
            parts[i] = _measure_unit(source, analysis, finder, every, units[i],
                                     on_frame=on_frame)
            hand_out()
        for i, result in running.items():
            parts[i] = result.get()
            bar.update(len(parts[i].rows))
        shortfall = parts[len(units) - 1].shortfall
        kept = [parts[0]]
        for i, unit in enumerate(units[1:], start=1):
            rows = kept[-1].rows
            if not rows or int(rows[-1][0]) + every < unit.seam:  # the stream ended before
                break
            part = parts[i]
            if part.warmup != [row[1] for row in rows if int(row[0]) >= unit.begin]:
                part = _measure_unit(source, analysis, finder, every, unit, pass_over=False)
                shortfall = part.shortfall if unit.stop is None else shortfall
            kept.append(part)
    return kept, shortfall


def parse_roi(text: str) -> tuple[str, tuple[float, float, float, float]]:
    """A ``--roi REGION=x,y,w,h`` value of the neutral frame (``face``, ``eye_l``, ``eye_r``
    or ``mouth``).

    >>> parse_roi("eye_l=170,90,20,14")
    ('eye_l', (170.0, 90.0, 20.0, 14.0))
    """
    if "@" in text:
        raise UsageProblem(f"--roi {text}: expected REGION=x,y,w,h (boxes of the neutral frame)")
    region, box = parse_box(text, f"--roi {text}")
    if region not in ROI_REGIONS:
        raise UsageProblem(f"--roi {text}: analyze takes the boxes of {', '.join(ROI_REGIONS)}")
    return region, box


def _given_landmarks(grey: np.ndarray, finder: FaceFinder,
                     rois: dict[str, tuple[float, float, float, float]],
                     place: str) -> tuple[Eyes | None, np.ndarray | None]:
    """The neutral frame's eyes (and mouth) from ``--roi`` boxes, or found."""
    def centre(box: tuple[float, float, float, float]) -> np.ndarray:
        return np.array([box[0] + box[2] / 2, box[1] + box[3] / 2])

    mouth = centre(rois["mouth"]) if "mouth" in rois else None
    if ("eye_l" in rois) != ("eye_r" in rois):
        raise UsageProblem("--roi: give both eye_l and eye_r, or neither")
    if "eye_l" in rois:
        return Eyes(left=centre(rois["eye_l"]), right=centre(rois["eye_r"])), mouth
    if "face" in rois:
        eyes = finder.eyes_in(grey, rois["face"])
        if eyes is None:
            raise FacetrackError(f"{place}: no eyes found in --roi face; give them with "
                                 "--roi eye_l=... --roi eye_r=...")
        return eyes, mouth
    return _find_eyes(finder, grey), mouth


def _registered(source: VideoSource, finder: FaceFinder, neutral: int | str,
                rois: dict[str, tuple[float, float, float, float]],
                quiet: bool) -> tuple[int, np.ndarray, Analysis]:
    """The neutral frame (``neutral``: its number, or ``auto``), its grey image and its
    :class:`Analysis`."""
    neutral_frame: np.ndarray | None
    model: FaceModel | None = None  # built once, for the candidates and the chosen frame
    if neutral == "auto":
        model = build_face_model()
        neutral_index, neutral_frame = _choose_neutral(source, finder, model, quiet)
    else:
        neutral_index = int(neutral)
        if neutral_index < 0:
            raise UsageProblem(f"--neutral: expected a frame number >= 0 or 'auto', got {neutral}")
        neutral_frame = next((g for _, _, g in _grey_frames(
            source, neutral_index.__eq__, neutral_index)), None)
    if neutral_frame is None:
        raise UsageProblem(f"{source.path}: --neutral {neutral_index} is past the video's "
                           f"last frame ({source.frames_read - 1})")
    place = f"{source.path}: frame {neutral_index}"
    for region, (x, y, w, h) in rois.items():
        if x + w > neutral_frame.shape[1] or y + h > neutral_frame.shape[0]:
            raise UsageProblem(f"--roi {region}: the box runs past the "
                               f"{neutral_frame.shape[1]}x{neutral_frame.shape[0]} frame")
    eyes, mouth = _given_landmarks(neutral_frame, finder, rois, place)
    if eyes is None:
        raise FacetrackError(f"{place}: no face with both eyes found in the neutral frame; "
                             "pass --neutral with a frame showing a frontal, neutral face "
                             "(or give its eyes with --roi)")
    return neutral_index, neutral_frame, Analysis(neutral_frame, eyes, place, mouth, model)


def analyze(video: str | os.PathLike[str], out: str | os.PathLike[str], *,
            neutral: int | str = "auto", every: int = 1, force: bool = False,
            quiet: bool = False,
            rois: dict[str, tuple[float, float, float, float]] | None = None,
            jobs: int | None = None) -> AnalysisResult:
    """Measure the muscle states of ``video``'s face, frame by frame; write a take folder.

    Parameters
    ----------
    video : path
        A video file or image folder showing one face, frontal in the neutral frame.
    out : path
        The take folder to write (must not exist or be empty, unless ``force``).
    neutral : int or "auto"
        The frame number of a neutral, frontal face, or ``auto`` (chosen among frames spread
        over the video, see the module docstring).
    every : int
        Analyse frames 0, every, 2·every, …
    force : bool
        Replace a non-empty ``out``.
    quiet : bool
        No progress bar.
    rois : dict, optional
        Boxes ``(x, y, w, h)`` of the neutral frame, by region (:func:`parse_roi`): ``face``
        (the eyes are searched in it), ``eye_l`` and ``eye_r`` (their centres are the eyes),
        ``mouth`` (its centre is the mouth's). They need a ``neutral`` frame number.
    jobs : int, optional
        Processes that measure the units (:func:`plan_units`); default: the cores this
        process may run on. The output is the same bytes for any number.

    Raises
    ------
    UsageProblem
        ``every`` < 1, a neutral frame outside the video, ``out`` not replaceable.
    FacetrackError
        The video is unreadable, or no face with both eyes is found in the neutral frame.
    """
    if every < 1:
        raise UsageProblem(f"--every: expected a whole number >= 1, got {every}")
    if jobs is not None and jobs < 1:
        raise UsageProblem(f"--jobs: expected a whole number >= 1, got {jobs}")
    rois = dict(rois or {})
    if rois and neutral == "auto":
        raise UsageProblem("--roi gives boxes of the neutral frame: name it with --neutral N")
    target = Path(out)
    check_target(target)
    if target.exists() and any(target.iterdir()) and not force:
        raise UsageProblem(f"{target}: exists and is not empty (use --force to replace it)")
    source = open_video(video)
    units = plan_units(source.frame_count, every)
    processes = max(1, min(jobs or _cores(), len(units)))
    # the workers start first: their imports overlap the neutral frame's registration here
    with _worker_pool(processes - 1) as pool:
        finder = FaceFinder()
        neutral_index, neutral_frame, analysis = _registered(source, finder, neutral, rois,
                                                             quiet)
        parts, shortfall = _measure_units(source, analysis, finder, every, units, pool,
                                          processes - 1, quiet)
    flow = analysis.flow
    neutral_boxes = [analysis.boxes[r] for r in REGIONS]
    rows = [row for part in parts for row in part.rows]
    if not rows:
        raise FacetrackError(f"{source.path}: no frames")
    if shortfall is not None:
        raise TruncatedVideo(*shortfall)
    measured = [a for part in parts for a in part.measured]
    oks = [ok for part in parts for ok in part.oks]
    succeeded = sum(oks)
    best: dict[str, tuple[float, int, np.ndarray, np.ndarray, list]] = {}
    for part in parts:  # in frame order: of equal strengths the first frame's, as in one pass
        for name, candidate in part.best.items():
            if candidate[0] > best.get(name, (-1.0,))[0]:
                best[name] = candidate

    k = len(flow.names)
    controls = smoothed(np.array(measured), np.array(oks), analysis.dynamics,
                        every / source.fps)
    rows = [row[:5 + k] + [f"{v:.6f}" for v in a] + row[5 + k:]
            for row, a in zip(rows, controls, strict=True)]
    chosen = [("neutral", neutral_index, flow.start().a, neutral_frame, neutral_boxes)]
    chosen += [(name, b[1], b[2], b[3], b[4]) for name, b in sorted(best.items())]
    header = ["frame", "timestamp", "success", "score", "residual",
              *(f"q.{m}" for m in flow.names), *(f"a.{m}" for m in flow.names),
              *(f"roi.{r}.{c}" for r in REGIONS for c in ROI_FIELDS), *POSE_COLUMNS]
    with atomic_dir(target, replace=force) as tmp:
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(rows)
        (tmp / ANALYSIS_FILE).write_text(buffer.getvalue(), encoding="utf-8")
        labels = tmp / "labels"
        labels.mkdir()
        for name, index, _, image, _ in chosen:
            if not cv2.imwrite(str(labels / f"{name}_{index:06d}.png"), image):
                raise FacetrackError(f"{target}: cannot write a label image")
        (labels / "labels.csv").write_text(_labels_csv(chosen), encoding="utf-8")
        link = tmp / ("video" + (source.path.suffix if source.path.is_file() else ""))
        os.symlink(source.path.resolve(), link)
        meta = {"command": "analyze", "states": "measured", "video": str(source.path.resolve()),
                "neutral": neutral_index, "every": every, "frames": len(rows),
                "succeeded": succeeded, "min_score": MIN_SCORE,
                "eyes": {"left": analysis.eyes.left.tolist(),
                         "right": analysis.eyes.right.tolist()},
                "mouth": analysis.mouth.tolist(),
                "registration": analysis.registration.to_dict(),
                "muscles": list(flow.names), "gaze": GAZE_NAME}
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    return AnalysisResult(folder=target, frames=len(rows), succeeded=succeeded,
                          neutral=neutral_index, labeled=[c[0] for c in chosen])
