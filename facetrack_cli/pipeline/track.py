"""``facetrack track``: video → V(t) → Y(t) → X̂(t), streamed in batches (paper §3–4).

Per batch of frames: the tracker warps them into the canonical face frame and
measures every template (scores V and peaks), the radial-basis networks map V to the
motor observations Y, and the chosen filter turns Y into the muscle estimates X̂.
Memory stays flat in video length: frames are read and dropped batch by batch, and
only the per-frame output rows (a few hundred float32 values) are kept.
"""

from __future__ import annotations

import contextlib
import hashlib
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from queue import Empty, Queue
from typing import Any, NamedTuple

import numpy as np
import pandas as pd

from facetrack_cli import __version__
from facetrack_cli.errors import FacetrackError
from facetrack_cli.fem.muscles import activation_bounds
from facetrack_cli.interp.rbf import LocalNetworks, RBFNetwork
from facetrack_cli.io.atomic import atomic_path
from facetrack_cli.io.bundle import bundle_hash, load_bundle, load_bundle_bytes
from facetrack_cli.io.states import write_states
from facetrack_cli.io.video import TruncatedVideo, VideoSource, open_video
from facetrack_cli.kalman.filters import make_filter
from facetrack_cli.kalman.model import MIN_NOISE, rate_intensity
from facetrack_cli.match import align
from facetrack_cli.match.bank import TemplateBank
from facetrack_cli.match.regions import COMMAND_ENGINES
from facetrack_cli.match.tracker import (
    GROUP,
    ROI_REGIONS,
    TRUSTED_CONFIDENCE,
    FaceLayout,
    FaceTracker,
    one_thread,
)
from facetrack_cli.match.views import POSE_REGION, Readings, ViewTracker
from facetrack_cli.pipeline.scaling import FrameScale, frame_scale
from facetrack_cli.progress import progress

FILTERS = ("none", "ctkf", "predictive", "smooth")
#: Share of the leave-one-out error the filters take as white measurement noise. The
#: leave-one-out error measures interpolation between labeled expressions, much of it
#: slow bias that filtering cannot remove; taken whole it made the filters smooth too
#: much. Measured on two synthetic takes (RMSE of smooth / predictive): at 1.0,
#: 0.037 / 0.045 and 0.037 / 0.046; at 0.5, 0.034 / 0.041 and 0.039 / 0.046.
NOISE_FRACTION = 0.5
#: Frames below this confidence do not update the filters (they are predicted).
MIN_CONFIDENCE = TRUSTED_CONFIDENCE


@dataclass
class ViewModel:
    """One head view of a model: its templates, where they sit, and its networks."""

    name: str
    yaw: float
    pitch: float
    local: TemplateBank
    face: TemplateBank
    layout: FaceLayout
    networks: LocalNetworks


@dataclass
class TrackModel:
    """Everything track needs, loaded from a bundle. ``local``, ``face``, ``layout`` and
    ``networks`` are the reference (front) view's, ``views`` every view's (the reference
    first), ``pose`` the head-turn network of a model with several views."""

    path: Path
    manifest: dict[str, Any]
    local: TemplateBank
    face: TemplateBank
    layout: FaceLayout
    networks: LocalNetworks
    feature_index: np.ndarray
    dynamics: dict[str, np.ndarray]
    loo: np.ndarray
    muscles: list[str]
    hash: str
    views: list[ViewModel]
    pose: RBFNetwork | None
    pose_index: np.ndarray

    def tracker(self, face_scale: float = 1.0, engine: str = "auto") -> ViewTracker:
        """A fresh tracker for one video, with a face tracker per view; ``face_scale``: the
        face's expected size in the frames (:class:`~facetrack_cli.match.tracker.FaceTracker`),
        ``engine``: the correlation engine of its searches, by its name in
        :data:`~facetrack_cli.match.regions.COMMAND_ENGINES`."""
        method = COMMAND_ENGINES[engine]
        trackers = [FaceTracker(v.local, v.face, v.layout, method=method, face_scale=face_scale)
                    for v in self.views]
        pose = self.pose
        index = self.pose_index
        estimate = None if pose is None else (lambda scores: pose.predict(scores[:, index]))
        return ViewTracker(trackers, np.array([[v.yaw, v.pitch] for v in self.views]), estimate)

    def observe(self, readings: Readings) -> np.ndarray:
        """Y(t) (B, k) = Σ_v w_v · f_v(V_v(t)): the networks f_v of the views around each
        frame's head turn on their own scores, weighted as ``readings`` says (a frame
        inside a view's cell, and every frame of a one-view model: its view's alone)."""
        W = readings.weights
        Y = np.zeros((len(W), len(self.muscles)))
        for v, scores in readings.scores.items():
            idx = np.flatnonzero(W[:, v] > 0)
            if idx.size:
                Y[idx] += W[idx, v, None] * self.views[v].networks.predict(
                    scores[idx][:, self.feature_index])
        return Y

    @property
    def size(self) -> tuple[int, int]:
        w, h = self.manifest["training_size"]
        return int(w), int(h)


def load_model(path: Path) -> TrackModel:
    """Read and check a bundle written by ``facetrack train``."""
    manifest, arrays = load_bundle(path)
    return _model(path, manifest, arrays, bundle_hash(path))


def model_from_bytes(data: bytes, path: Path) -> TrackModel:
    """:func:`load_model` from the bundle's bytes (``path`` names it in messages): the
    same model and the same ``hash``, for workers that receive the bundle once."""
    manifest, arrays = load_bundle_bytes(data, path)
    return _model(path, manifest, arrays, hashlib.sha256(data).hexdigest())


def _view(manifest: dict[str, Any], arrays: dict[str, np.ndarray], prefix: str,
          name: str, yaw: float, pitch: float, boxes: dict[str, Any]) -> ViewModel:
    """One view of a bundle: arrays ``<prefix>bank.*``, ``<prefix>rbf.*``,
    ``<prefix>layout.centres`` (the reference view's prefix is empty)."""
    def part(key: str) -> dict[str, np.ndarray]:
        head = f"{prefix}{key}."
        return {k[len(head):]: v for k, v in arrays.items() if k.startswith(head)}

    names, regions = manifest["templates"], manifest["template_regions"]
    n_local = regions.index("face")
    local = TemplateBank.from_arrays(part("bank.local"), names[:n_local], regions[:n_local])
    face = TemplateBank.from_arrays(part("bank.face"), names[n_local:], regions[n_local:])
    layout = FaceLayout(
        size=tuple(manifest["training_size"]),
        centres=arrays[f"{prefix}layout.centres"],
        boxes={r: tuple(b) for r, b in boxes.items()},
        face_template=int(manifest["face_template"]),
    )
    networks = LocalNetworks.from_arrays(manifest["muscles"], part("rbf"))
    return ViewModel(name, yaw, pitch, local, face, layout, networks)


def _model(
    path: Path, manifest: dict[str, Any], arrays: dict[str, np.ndarray], digest: str
) -> TrackModel:
    if manifest.get("kind") != "facetrack-model":
        raise FacetrackError(f"{path}: not a facetrack model bundle")
    try:
        listed = manifest.get("views") or [{"name": "front", "yaw": 0.0, "pitch": 0.0,
                                            "boxes": manifest["boxes"]}]
        views = [_view(manifest, arrays, "" if k == 0 else f"view{k}.", v["name"],
                       float(v["yaw"]), float(v["pitch"]), v["boxes"])
                 for k, v in enumerate(listed)]
        pose_arrays = {k[len("pose.rbf."):]: v for k, v in arrays.items()
                       if k.startswith("pose.rbf.")}
        pose = RBFNetwork.from_arrays(pose_arrays) if pose_arrays else None
        pose_index = np.array([i for i, r in enumerate(manifest["template_regions"])
                               if r == POSE_REGION], dtype=np.int64)
        if (pose is None) != (len(views) == 1):
            raise ValueError("the head-turn network and the views disagree")
        feature_index = np.array(
            [manifest["templates"].index(n) for n in manifest["feature_templates"]], dtype=np.int64
        )
        loo = arrays["loo_error"]
        dynamics = {k.split(".", 1)[1]: v for k, v in arrays.items() if k.startswith("dynamics.")}
    except (KeyError, ValueError, TypeError) as exc:
        raise FacetrackError(f"{path}: incomplete model bundle ({exc})") from None
    ref = views[0]
    return TrackModel(
        path=Path(path),
        manifest=manifest,
        local=ref.local,
        face=ref.face,
        layout=ref.layout,
        networks=ref.networks,
        feature_index=feature_index,
        dynamics=dynamics,
        loo=loo,
        muscles=list(manifest["muscles"]),
        hash=digest,
        views=views,
        pose=pose,
        pose_index=pose_index,
    )


@dataclass(frozen=True)
class TrackOptions:
    filter: str = "predictive"
    batch: int = 16
    quiet: bool = False
    #: Write the states of a truncated video under the requested names and succeed; by
    #: default they go to ``<name>.partial.<ext>`` and the run fails (:func:`track_one`).
    allow_truncated: bool = False
    #: Processes for one video, each tracking a segment of it (None: every core for a
    #: long video, :mod:`facetrack_cli.pipeline.segments`).
    jobs: int | None = 1
    #: The correlation engine of the template searches, a name of
    #: :data:`~facetrack_cli.match.regions.COMMAND_ENGINES` ("auto": GEMMs or FFTs per
    #: window by the cost model).
    engine: str = "auto"


def prefetch(
    batches: Iterable[tuple[np.ndarray, np.ndarray]],
    convert: Callable[[np.ndarray], np.ndarray],
    depth: int = 2,
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Decode ahead in a background thread, so that on two cores decoding and matching
    overlap: FFmpeg (PyAV) and OpenCV release the GIL while decoding and resizing, and
    ``convert`` runs there too. ``convert`` must return new arrays, as the
    reader reuses its buffer."""
    queue: Queue[tuple[np.ndarray, np.ndarray] | BaseException | None] = Queue(maxsize=depth)
    stop = threading.Event()

    def produce() -> None:
        try:
            for frames, stamps in batches:
                if stop.is_set():
                    return
                queue.put((convert(frames), np.array(stamps)))
            queue.put(None)
        except BaseException as exc:  # handed to the consumer, raised there
            queue.put(exc)

    worker = threading.Thread(target=produce, name="decode", daemon=True)
    worker.start()
    try:
        while (item := queue.get()) is not None:
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        while worker.is_alive():  # unblock a producer waiting on a full queue
            try:
                queue.get_nowait()
            except Empty:
                worker.join(timeout=0.05)


def regroup(
    batches: Iterable[tuple[np.ndarray, np.ndarray]], size: int
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Re-chunk a stream of (frames, timestamps) batches into groups of exactly ``size``
    frames (the last one may be shorter), so results do not depend on the read size.
    The batches must not be overwritten afterwards (see :func:`prefetch`); a group that
    lies within one batch is a view of it."""
    frames_buf: list[np.ndarray] = []
    stamps_buf: list[np.ndarray] = []
    pending = 0
    for frames, stamps in batches:
        frames_buf.append(frames)
        stamps_buf.append(np.asarray(stamps))
        pending += len(frames)
        if pending < size:
            continue
        f = frames_buf[0] if len(frames_buf) == 1 else np.concatenate(frames_buf)
        t = stamps_buf[0] if len(stamps_buf) == 1 else np.concatenate(stamps_buf)
        start = 0
        while pending - start >= size:
            yield f[start:start + size], t[start:start + size]
            start += size
        frames_buf, stamps_buf = [f[start:]], [t[start:]]
        pending -= start
    if pending:
        yield np.concatenate(frames_buf), np.concatenate(stamps_buf)


def check_engine(engine: str) -> None:
    """Refuse an ``--engine`` that is not a name of
    :data:`~facetrack_cli.match.regions.COMMAND_ENGINES` (a usage error)."""
    if engine not in COMMAND_ENGINES:
        raise FacetrackError(f"--engine: unknown engine '{engine}' "
                             f"({', '.join(COMMAND_ENGINES)})", 2)


def video_scale(video: VideoSource, model: TrackModel, engine: str = "auto") -> FrameScale:
    """How ``video``'s frames are resized for ``model``: the face's size against the face
    of the model's training frames, found in its first frames with the reference view
    (:func:`~facetrack_cli.pipeline.scaling.frame_scale`) searched by ``engine``."""
    return frame_scale(video, model.local, model.face, model.layout, COMMAND_ENGINES[engine])


def measure_video(
    video_path: Path, model: TrackModel, options: TrackOptions,
    scale: FrameScale | None = None,
) -> tuple[pd.DataFrame, float, TruncatedVideo | None]:
    """Scores V, peaks, ROIs, pose and observations Y for every frame decoded; the fps; and
    whether decoding stopped before the container's frame count (a truncated file).
    ``scale``: how the frames are resized (None: :func:`video_scale`)."""
    video = open_video(video_path)
    if scale is None:
        scale = video_scale(video, model, options.engine)
    bar = progress(total=video.frame_count, desc=Path(video_path).name, quiet=options.quiet)
    try:
        chunks = measure_rows(video, model, options, scale, on_group=bar.update)
    finally:
        bar.close()
    if not chunks:
        raise FacetrackError(f"{video_path}: no frames decoded")
    table = _table(chunks, model.muscles, model.manifest["templates"], model.pose is not None)
    return table, float(video.fps), video.shortfall()


def measure_rows(
    video: VideoSource,
    model: TrackModel,
    options: TrackOptions,
    scale: FrameScale,
    start: int = 0,
    stop: int | None = None,
    on_group: Callable[[int], object] = lambda n: None,
    pass_over: bool = True,
) -> list[Rows]:
    """The rows of frames ``start`` to ``stop`` (None: the end) of ``video``, resized as
    ``scale`` says and tracked from a fresh tracker at ``start``; ``on_group(n)`` after
    each group of n frames.
    ``start`` and ``stop`` should be multiples of :data:`GROUP`, so that the groups are
    those of a whole pass. ``pass_over``: as :meth:`~facetrack_cli.io.video.VideoSource.
    batches` reaches ``start`` (False: decoding every frame before it)."""
    tracker = model.tracker(scale.face_scale, options.engine)
    bounds = activation_bounds(model.muscles)
    chunks: list[Rows] = []
    left = None if stop is None else stop - start
    # one torch and OpenCV thread for matching; the second core decodes ahead (prefetch)
    with one_thread():
        grey = prefetch(video.batches(options.batch, grey=True, scale=scale.factor,
                                      start=start, pass_over=pass_over),
                        lambda frames: frames.astype(np.float32))
        for frames, stamps in regroup(grey, GROUP):
            if left is not None:
                frames, stamps = frames[:left], stamps[:left]
                left -= len(frames)
            if len(frames):
                chunks.append(_measure_group(tracker, model, frames, stamps, scale.factor,
                                             bounds))
                on_group(len(frames))
            if left == 0:
                break
    return chunks


def _measure_group(
    tracker: ViewTracker,
    model: TrackModel,
    frames: np.ndarray,
    stamps: np.ndarray,
    scale: float,
    bounds: tuple[np.ndarray, np.ndarray],
) -> Rows:
    """One group's rows from its grey frames: confidence, observations, scores, peaks,
    ROIs and pose side by side (:func:`value_columns`), as one float32 block. The scores,
    peaks and ROIs are those of the view each frame was tracked with; Y(t) and the
    confidence blend the views around its head turn (:meth:`TrackModel.observe`)."""
    m, readings, pose = tracker.track(frames)
    B = len(frames)
    # Y(t) observes bounded controls: an extrapolating network is held to the range
    Y = np.clip(model.observe(readings), *bounds)
    rois = tracker.rois(m.S, readings.view)
    s, angle, tx, ty = align.decompose(m.S)
    values = np.concatenate(
        [
            m.confidence[:, None],
            np.where(m.success[:, None], Y, np.nan),
            m.scores,
            m.peaks.reshape(B, -1) / scale,
            np.concatenate([rois[r] for r in ROI_REGIONS], axis=1) / scale,
            np.stack([s, angle, tx / scale, ty / scale], axis=1),
            pose if model.pose is not None else np.empty((B, 0)),
        ],
        axis=1,
        dtype=np.float32,
    )
    return Rows(np.asarray(stamps, dtype=np.float64), m.success.astype(np.int64), values)


def estimate(table: pd.DataFrame, model: TrackModel, kind: str, fps: float) -> np.ndarray:
    """X̂(t): the chosen filter over the observations Y(t) of ``table`` (paper §4), within
    the controls' bounds (:func:`~facetrack_cli.fem.muscles.activation_bounds`)."""
    if kind not in FILTERS:
        raise FacetrackError(f"--filter: unknown filter '{kind}'", 2)
    Y = table[[f"y.{m}" for m in model.muscles]].to_numpy(np.float64)
    # Frames the tracker itself doubts are predicted through rather than taken in: a
    # momentary mislocation (confidence well under the usual 0.7–1) would otherwise
    # pass straight into the estimate.
    success = table["success"].to_numpy().astype(bool)
    valid = success & (table["confidence"].to_numpy() >= MIN_CONFIDENCE)
    # the leave-one-out error is the measurement noise; a perfect fit must not make the
    # filter trust Y(t) blindly
    noise = np.maximum(np.nan_to_num(NOISE_FRACTION * model.loo, nan=MIN_NOISE), MIN_NOISE)
    estimator = make_filter(kind, model.dynamics, noise, 1.0 / fps, q_intensity=rate_intensity())
    X = estimator.update(Y, success if kind == "none" else valid)
    if kind == "smooth":
        X = np.asarray(estimator.finish())
    # The controls are bounded; a filter that predicts through a stretch of doubtful frames
    # can carry past a bound. Holding X̂ to the range only brings it nearer the truth.
    X = np.clip(np.asarray(X, dtype=np.float32), *activation_bounds(model.muscles))
    return np.where(success[:, None], X, np.nan)


def with_estimates(table: pd.DataFrame, X: np.ndarray, muscles: list[str]) -> pd.DataFrame:
    """The state table with the ``x.*`` columns placed after ``confidence``."""
    x = pd.DataFrame({f"x.{m}": X[:, j] for j, m in enumerate(muscles)}, index=table.index)
    head = table[["frame", "timestamp", "success", "confidence"]]
    return pd.concat([head, x, table.drop(columns=head.columns)], axis=1)


def track_video(
    video_path: Path, model: TrackModel, options: TrackOptions
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Track one video; the per-frame table and the attributes for the state file (with
    ``frame_scale``, the factor its frames were resized by (:func:`video_scale`), and
    ``truncated``, the one-line message, when decoding stopped early) and ``engine``, the
    correlation engine of its searches (``options.engine``)."""
    if options.filter not in FILTERS:
        raise FacetrackError(f"--filter: unknown filter '{options.filter}'", 2)
    check_engine(options.engine)
    scale = video_scale(open_video(video_path), model, options.engine)
    table, fps, shortfall = _measure_all(video_path, model, options, scale)
    X = estimate(table, model, options.filter, fps)
    attrs = {
        "fps": fps,
        "source": str(video_path),
        "model_hash": model.hash,
        "facetrack_version": __version__,
        "muscles": model.muscles,
        "filter": options.filter,
        "frame_scale": scale.factor,
        "engine": options.engine,
    }
    if shortfall is not None:
        attrs["truncated"] = str(shortfall)
    return with_estimates(table, X, model.muscles), attrs


def _measure_all(
    video_path: Path, model: TrackModel, options: TrackOptions, scale: FrameScale
) -> tuple[pd.DataFrame, float, TruncatedVideo | None]:
    """:func:`measure_video`, in parallel segments when ``options.jobs`` asks for them."""
    if options.jobs == 1:
        return measure_video(video_path, model, options, scale)
    from facetrack_cli.pipeline import segments

    frame_count = open_video(video_path).frame_count
    count = segments.segment_count(frame_count, options.jobs)
    if count == 1 or frame_count is None:
        return measure_video(video_path, model, options, scale)
    return segments.measure_segments(
        video_path, model, options, segments.plan(frame_count, count), scale)


class Rows(NamedTuple):
    """Rows of the state table for a run of frames (see :func:`_table`)."""

    timestamp: np.ndarray  # (B,) float64
    success: np.ndarray  # (B,) int64
    values: np.ndarray  # (B, len(value_columns(...))) float32


def value_columns(muscles: list[str], templates: list[str], turns: bool = False) -> list[str]:
    """The float32 columns of a state table, in order, after ``frame, timestamp, success``;
    ``pose.yaw|pitch`` with ``turns`` (a model with head views estimates them)."""
    return [
        "confidence",
        *(f"y.{m}" for m in muscles),
        *(f"score.{t}" for t in templates),
        *(f"peak.{t}.{c}" for t in templates for c in "xy"),
        *(f"roi.{r}.{c}" for r in ROI_REGIONS for c in "xywh"),
        *(f"pose.{c}" for c in ("scale", "roll", "tx", "ty")),
        *(f"pose.{c}" for c in ("yaw", "pitch") if turns),
    ]


def _table(chunks: list[Rows], muscles: list[str], templates: list[str],
           turns: bool = False) -> pd.DataFrame:
    """The per-frame table from the groups' rows, which are released as they are copied:
    the table's float32 values are one block, held once (memory flat in video length
    but for that block)."""
    columns = value_columns(muscles, templates, turns)
    n = sum(len(c.timestamp) for c in chunks)
    # column-major: each column (an EXR channel) is contiguous, written without a copy
    values = np.empty((n, len(columns)), np.float32, order="F")
    stamps = np.empty(n)
    success = np.empty(n, np.int64)
    pending = deque(chunks)
    chunks.clear()
    start = 0
    while pending:
        rows = pending.popleft()
        stop = start + len(rows.timestamp)
        values[start:stop], stamps[start:stop], success[start:stop] = (
            rows.values, rows.timestamp, rows.success)
        start = stop
    table = pd.DataFrame(values, columns=columns, copy=False)
    table.insert(0, "frame", np.arange(n, dtype=np.int64))
    table.insert(1, "timestamp", stamps)
    table.insert(2, "success", success)
    return table


def write_outputs(
    table: pd.DataFrame, attrs: dict[str, Any], csv: Path | None, exr: Path | None
) -> None:
    """Write the CSV and/or EXR state files: both land, or neither does."""
    with contextlib.ExitStack() as stack:
        for target in (csv, exr):
            if target is not None:
                write_states(stack.enter_context(atomic_path(target)), table, attrs)


def partial_name(target: Path) -> Path:
    """``states.csv`` → ``states.partial.csv``: where a truncated video's states go."""
    return target.with_name(f"{target.stem}.partial{target.suffix}")


def write_tracked(
    table: pd.DataFrame,
    attrs: dict[str, Any],
    options: TrackOptions,
    csv: Path | None,
    exr: Path | None,
) -> None:
    """Write a tracked video's state files; a truncated video's only under names that say so.

    If decoding stopped before the container's frame count (``attrs["truncated"]``), the
    states of the frames decoded are written as ``states.partial.csv`` for ``states.csv``
    and :class:`FacetrackError` says so — unless ``options.allow_truncated``, which writes
    them under the names asked (``table.attrs["truncated"]`` then holds the message).
    """
    if "truncated" in attrs and not options.allow_truncated:
        partial = [partial_name(t) for t in (csv, exr) if t is not None]
        write_outputs(table, attrs, *(partial_name(t) if t else None for t in (csv, exr)))
        raise FacetrackError(
            f"{attrs['truncated']}; the states of the {len(table)} frames decoded are in "
            f"{' and '.join(str(p) for p in partial)} (--allow-truncated writes them as asked)")
    table.attrs["truncated"] = attrs.get("truncated")
    write_outputs(table, attrs, csv, exr)


def track_one(
    video: Path,
    model_path: Path,
    options: TrackOptions,
    csv: Path | None = None,
    exr: Path | None = None,
    overlay: Path | None = None,
) -> pd.DataFrame:
    """Track ``video`` with the bundle at ``model_path`` and write the requested files
    (:func:`write_tracked`: a truncated video's under names that say so, and no overlay)."""
    model = load_model(model_path)
    table, attrs = track_video(video, model, options)
    write_tracked(table, attrs, options, csv, exr)
    if overlay is not None:
        from facetrack_cli.pipeline.overlay import write_overlay

        write_overlay(video, table, model, overlay, quiet=options.quiet)
    return table
