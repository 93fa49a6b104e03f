"""``facetrack synth``: render a take of the FEM face with exact ground truth.

The activations a(t) come from a timeline; the full finite-element dynamics
(M ü + D u̇ + K u = R, paper eq. 1) integrate them into node displacements; the
renderer draws each frame under smooth seeded pose and light curves. Alongside the
video: ``truth.csv`` (a, q, pose, light, ROIs per frame), ``labels/`` (apex frames of
every facial action for ``facetrack train``) and ``meta.json``.

The three stages of a frame overlap on two cores: the FEM integrates later frames in a
process of its own (`FemProcess`), this one renders, and a thread encodes the frame before
(`EncoderThread`). Each stage keeps its order, so the bytes are those of doing them in turn.
A short take (at most :data:`FEM_HERE_FRAMES`) integrates its FEM here, between the frames.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import pickle
import platform
import queue
import signal
import threading
import traceback
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from importlib.metadata import version
from multiprocessing.connection import Connection
from multiprocessing.synchronize import Event as EventType
from pathlib import Path
from types import TracebackType

import cv2
import numpy as np
import pandas as pd

from facetrack_cli import __version__
from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.fem.dynamics import SimulationFrame, simulate_iter
from facetrack_cli.fem.expressions import (
    BUILTIN_TIMELINES,
    LIBRARY,
    Timeline,
    activation_vector,
    builtin_timeline,
    load_timeline,
    random_mixture,
)
from facetrack_cli.fem.model import FaceModel, build_face_model, static_response
from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.io.atomic import atomic_dir
from facetrack_cli.io.labels import REGIONS as ROI_REGIONS
from facetrack_cli.io.video import VideoSink
from facetrack_cli.progress import progress
from facetrack_cli.render.camera import Camera, Pose
from facetrack_cli.render.conditions import Conditions, ConditionTrack, condition_track
from facetrack_cli.render.degrade import degrade
from facetrack_cli.render.scene import FaceScene, Light, project_rois, render
from facetrack_cli.render.textures import photo_texture, procedural_texture

GAZE = MUSCLE_NAMES.index("gaze_x")
#: Spread of the label renders' head turn (yaw ±, pitch ± half) and light azimuth, degrees.
LABEL_TURN = 8.0
LABEL_LIGHT_SWING = 25.0
#: Spreads of the mixture labels' pose and light, taken in turn: (head turn, light swing,
#: scale of the misalignment and light-level draws), as for ``_label_pose``. Mixtures teach
#: the networks how combined actions look; half near the canonical pose and half spread like
#: the apex variants did better together than either alone, and spreading them over large
#: head turns did not help turned heads, which the head views do (``docs/design.md``,
#: "Mixture labels"; ``benchmarks/bench_generalize.py`` measures apex against mixtures).
MIXTURE_SPREADS = ((0.0, 0.0, 0.5), (LABEL_TURN, LABEL_LIGHT_SWING, 1.0))
#: Head views (yaw, pitch in degrees) labeled beside the front one: each gets templates and
#: networks of its own in ``facetrack train``, chosen while tracking by the estimated head
#: turn (paper refs. [3, 4], view-based recognition, carried to head pose).
#: The grid of yaw 0, ±10°, ±20° by pitch 0, ±10°: with views of yaw and of pitch alone, a
#: turn that also nods falls between them (``docs/design.md``, "Head views";
#: ``benchmarks/bench_generalize.py``, the turning takes).
LABEL_VIEWS = tuple((yaw, pitch) for yaw in (-20.0, -10.0, 0.0, 10.0, 20.0)
                    for pitch in (-10.0, 0.0, 10.0) if (yaw, pitch) != (0.0, 0.0))
#: Head-turn spread of a view's labels around the view, degrees (yaw ±, pitch ±): half the
#: grid's spacing, so that the views' labels meet.
VIEW_TURN = 5.0
VIDEO_NAMES = {"huffyuv": "video.mkv", "ffv1": "video.mkv", "mp4v": "video.mp4"}
#: How many frames the FEM process may run ahead of the renderer (about 50 kB each).
FEM_AHEAD = 8
#: Takes of at most this many frames integrate their FEM in this process: a second process
#: pays its start-up (an interpreter, the libraries, the model and its factorization) in CPU
#: and gains only while the video's frames render. Calibrated by ``benchmarks/bench_synth.py``
#: (its rows "synthesize, 2 s take (60 frames)": at 60 frames the two ways take the same time).
FEM_HERE_FRAMES = 60
#: How many rendered frames may wait for the encoder thread.
ENCODE_AHEAD = 4
#: Seconds between one process's checks on the other (still there? told to stop?).
POLL_S = 0.2
#: The FEM process's environment: one BLAS thread. Its work is serial (SuperLU's solves), and
#: idle BLAS threads spin, on the core the renderer needs.
FEM_ENVIRONMENT = {name: "1" for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                          "MKL_NUM_THREADS")}  # fmt: skip

# Limits of a take, checked by `check_options` before any work. 16x12 renders and encodes;
# mp4v refuses 8192 pixels wide (FFV1 still writes 8192x8192), and a 4096x4096 frame takes
# tens of seconds to render and gigabytes of memory (`benchmarks/bench_render.py` times a
# frame), so 4096 is both encoders' and a user's patience's bound. Both encoders keep 4:2:0 colour:
# OpenCV drops an odd last row or column (a 17x13 take decodes as 16x12), so sides are even.
MIN_SIDE, MAX_SIDE = 16, 4096
#: Frames per second: from one a second to a high-speed camera's 240.
MIN_FPS, MAX_FPS = 1.0, 240.0
#: Seconds: an hour. Frames: an hour at 60 frames/s. The truth rows are held until the take
#: is complete (a few kB a frame: under a gigabyte at the limit), and the limit is hours of
#: rendering (``benchmarks/bench_synth.py`` measures frames per second).
MAX_DURATION = 3600.0
MAX_FRAMES = 216_000
#: Largest labeled head turn, degrees: beyond it one eye is hidden.
MAX_VIEW = 45.0


@dataclass(frozen=True)
class SynthOptions:
    """Everything that decides a synthetic take (recorded in meta.json)."""

    seed: int = 0
    face: int = 0
    duration: float = 20.0
    fps: float = 30.0
    size: tuple[int, int] = (320, 240)
    timeline: str = "default"
    texture: str = "procedural"
    texture_landmarks: tuple[float, ...] | None = None
    conditions: Conditions = field(default_factory=Conditions)
    codec: str = "huffyuv"
    labels_per_expression: int = 6
    label_mixtures: int = 150
    label_views: tuple[tuple[float, float], ...] = LABEL_VIEWS
    labels_per_view: int = 2
    view_mixtures: int = 50
    mesh_resolution: float = 1.0
    substeps: int = 4

    def to_dict(self) -> dict[str, object]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "conditions"}
        d["size"] = list(self.size)
        d["texture_landmarks"] = (
            None if self.texture_landmarks is None else list(self.texture_landmarks)
        )
        d["conditions"] = self.conditions.to_dict()
        d["label_views"] = [list(v) for v in self.label_views]
        return d


@dataclass(frozen=True)
class SynthResult:
    out: Path
    video: Path
    truth: Path
    labels: Path
    frames: int


def frame_count(duration: float, fps: float) -> int:
    """Exactly round(duration × fps) frames."""
    return int(round(duration * fps))


def check_options(options: SynthOptions) -> int:
    """Refuse, before any work, options outside a take's limits (``MIN_SIDE`` ... ``MAX_FRAMES``),
    each by a message that names the option and the limit; the number of frames otherwise."""
    w, h = options.size
    if min(w, h) < MIN_SIDE:
        raise UsageProblem(f"--size {w}x{h}: at least {MIN_SIDE}x{MIN_SIDE} pixels")
    if max(w, h) > MAX_SIDE:
        raise UsageProblem(f"--size {w}x{h}: at most {MAX_SIDE}x{MAX_SIDE} pixels")
    if w % 2 or h % 2:
        raise UsageProblem(
            f"--size {w}x{h}: width and height must be even (the video stores colour at half "
            "resolution)"
        )
    if not (np.isfinite(options.duration) and options.duration > 0):
        raise UsageProblem(f"--duration: must be a positive number, got {options.duration}")
    if options.duration > MAX_DURATION:
        raise UsageProblem(f"--duration {options.duration:g}: at most {MAX_DURATION:g} s (1 h)")
    if not (np.isfinite(options.fps) and options.fps > 0):
        raise UsageProblem(f"--fps: must be a positive number, got {options.fps}")
    if not MIN_FPS <= options.fps <= MAX_FPS:
        raise UsageProblem(f"--fps {options.fps:g}: from {MIN_FPS:g} to {MAX_FPS:g} frames/s")
    for name, value in options.conditions.to_dict().items():
        if not (np.isfinite(value) and value >= 0):
            raise UsageProblem(
                f"--{name.replace('_', '-')}: must be a finite number >= 0, got {value}"
            )
    for name in ("seed", "face"):
        if getattr(options, name) < 0:
            raise UsageProblem(f"--{name}: must be >= 0, got {getattr(options, name)}")
    if options.labels_per_expression < 1:
        raise UsageProblem(
            f"--labels-per-expression: must be >= 1, got {options.labels_per_expression}"
        )
    for name in ("labels_per_view", "view_mixtures"):
        if getattr(options, name) < 0:
            raise UsageProblem(f"--{name.replace('_', '-')}: must be >= 0, "
                               f"got {getattr(options, name)}")
    for yaw, pitch in options.label_views:
        if not (abs(yaw) <= MAX_VIEW and abs(pitch) <= MAX_VIEW) or (yaw, pitch) == (0, 0):
            raise UsageProblem(f"--label-views: view {yaw:g}:{pitch:g} must be a turn of at "
                               f"most ±{MAX_VIEW:g}° other than the front view 0:0")
    if len(set(options.label_views)) != len(options.label_views):
        raise UsageProblem("--label-views: a view is listed twice")
    if options.codec not in VIDEO_NAMES:
        raise UsageProblem(f"--codec: unknown codec '{options.codec}' (huffyuv, ffv1 or mp4v)")
    n_frames = frame_count(options.duration, options.fps)
    if n_frames < 1:
        raise UsageProblem("--duration × --fps gives no frame")
    if n_frames > MAX_FRAMES:
        raise UsageProblem(
            f"--duration {options.duration:g} × --fps {options.fps:g} = {n_frames} frames: "
            f"at most {MAX_FRAMES}"
        )
    return n_frames


def resolve_timeline(name_or_path: str, duration: float, rng: np.random.Generator) -> Timeline:
    """A built-in timeline by name (scaled to ``duration``) or one read from a file."""
    if name_or_path in BUILTIN_TIMELINES:
        return builtin_timeline(name_or_path, duration, rng)
    path = Path(name_or_path)
    if path.suffix.lower() in (".csv", ".json") or path.exists():
        if not path.is_file():
            raise UsageProblem(f"--timeline: {path}: no such file")
        return load_timeline(path)
    known = ", ".join(BUILTIN_TIMELINES)
    raise UsageProblem(
        f"--timeline: unknown timeline '{name_or_path}' (built in: {known}, or a .csv/.json file)"
    )


def photo_landmarks(image: np.ndarray, path: Path) -> np.ndarray:
    """The (3, 2) landmarks of a portrait: the image-left eye, the image-right eye and the
    mouth's centre, found as ``label`` finds them (the face and eye cascades of
    :class:`~facetrack_cli.match.detect.FaceFinder`, the lip line by
    :func:`~facetrack_cli.match.detect.find_mouth`).

    Raises
    ------
    FacetrackError
        No face with both eyes in the photo (``--texture-landmarks`` gives them by hand).
    """
    from facetrack_cli.match.detect import FaceFinder, find_mouth

    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    found = FaceFinder().find(grey)[1]
    if found is None:
        raise FacetrackError(f"--texture: {path}: no face with both eyes found; give them "
                             "with --texture-landmarks X1,Y1,X2,Y2,XM,YM")
    eyes = found[1]
    return np.array([eyes.right, eyes.left, find_mouth(grey, eyes)], dtype=np.float64)


def read_photo(options: SynthOptions) -> tuple[np.ndarray, np.ndarray] | None:
    """The photo texture and its (3, 2) landmarks (given, checked, or else found in the
    photo by :func:`photo_landmarks`); None for the procedural face."""
    if options.texture == "procedural":
        return None
    path = Path(options.texture)
    if not path.is_file():
        raise FacetrackError(f"--texture: {path}: no such file")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FacetrackError(f"--texture: {path}: not a readable image")
    if options.texture_landmarks is None:
        return image, photo_landmarks(image, path)
    landmarks = np.asarray(options.texture_landmarks, dtype=np.float64).reshape(3, 2)
    h, w = image.shape[:2]
    inside = np.isfinite(landmarks).all() and (landmarks >= 0).all()
    if not inside or (landmarks[:, 0] > w - 1).any() or (landmarks[:, 1] > h - 1).any():
        raise UsageProblem(f"--texture-landmarks: a landmark lies outside {path} ({w}x{h} pixels)")
    return image, landmarks


def load_texture(
    photo: tuple[np.ndarray, np.ndarray] | None, model: FaceModel, rng: np.random.Generator
) -> np.ndarray:
    """The face texture in UV space: procedural, or the photo aligned by its landmarks."""
    if photo is None:
        return procedural_texture(model.mesh, rng)
    return photo_texture(*photo)


def _roi_columns(rois: dict[str, tuple[float, float, float, float]]) -> dict[str, float]:
    cols: dict[str, float] = {}
    for region in ROI_REGIONS:
        for key, value in zip("xywh", rois[region], strict=True):
            cols[f"roi.{region}.{key}"] = float(value)
    return cols


def frame_conditions(track: ConditionTrack, i: int) -> tuple[Pose, Light]:
    """The head pose and the light of frame ``i`` of a take."""
    pose = Pose(scale=track.scale[i], roll=track.roll[i], yaw=track.yaw[i],
                pitch=track.pitch[i], tx=track.tx[i], ty=track.ty[i])  # fmt: skip
    return pose, Light(gain=track.gain[i], bias=track.bias[i], azimuth_deg=track.azimuth[i])


def truth_row(
    i: int, timestamp: float, a: np.ndarray, state: SimulationFrame, track: ConditionTrack,
    scene: FaceScene, pose: Pose, camera: Camera,
) -> dict[str, float]:  # fmt: skip
    """Row ``i`` of truth.csv: frame, timestamp, a.*, q.*, pose.*, light.*, roi.*."""
    row: dict[str, float] = {"frame": i, "timestamp": timestamp}
    row.update({f"a.{m}": v for m, v in zip(MUSCLE_NAMES, a, strict=True)})
    row.update({f"q.{m}": v for m, v in zip(MUSCLE_NAMES, state.q, strict=True)})
    row.update({k: float(v[i]) for k, v in track.columns().items()})
    row.update(_roi_columns(project_rois(scene, state.displacement, state.gaze, pose, camera)))
    return row


def _label_pose(
    rng: np.random.Generator, index: int, turn: float = LABEL_TURN,
    light_swing: float = LABEL_LIGHT_SWING, wobble: float = 1.0, nod: float | None = None,
) -> tuple[Pose, Light]:  # fmt: skip
    """Pose and light variation for label renders; the first one is canonical.

    Scale, roll and shift are undone by the tracker's similarity alignment; head turns
    (yaw ±``turn``, pitch ±``nod``, half the turn by default) and the light's direction
    (±``light_swing``)
    change the face's appearance, so the labels spread over them and the networks learn
    that those changes are not expressions. ``wobble`` scales the scale, roll, shift and
    light-level draws (residual misalignment the alignment leaves).
    """
    if index == 0:
        return Pose(), Light()
    pose = Pose(
        scale=1.0 + wobble * rng.uniform(-0.03, 0.03),
        roll=wobble * rng.uniform(-3.0, 3.0),
        yaw=rng.uniform(-turn, turn),
        pitch=rng.uniform(-1.0, 1.0) * (turn / 2 if nod is None else nod),
        tx=wobble * rng.uniform(-0.01, 0.01),
        ty=wobble * rng.uniform(-0.01, 0.01),
    )
    light = Light(
        gain=1.0 + wobble * rng.uniform(-0.08, 0.08),
        bias=wobble * rng.uniform(-6.0, 6.0),
        azimuth_deg=rng.uniform(-light_swing, light_swing),
    )
    return pose, light


def write_labels(
    folder: Path,
    model: FaceModel,
    scene: FaceScene,
    camera: Camera,
    options: SynthOptions,
    rng: np.random.Generator,
    quiet: bool,
) -> None:
    """K apex renders of every facial action, mixtures, the same at other head views, and
    ``labels.csv`` (image, expression, template, view, pose.yaw|pitch, a, roi)."""
    folder.mkdir()
    rows = []
    names = sorted(LIBRARY)
    per_view = len(names) * options.labels_per_view + options.view_mixtures
    total = (len(names) * options.labels_per_expression + options.label_mixtures
             + len(options.label_views) * per_view)
    bar = progress(total=total, desc="labels", unit="image", quiet=quiet)
    view = "front"

    def add(name: str, expression: str, a: np.ndarray, pose: Pose, light: Light) -> None:
        displacement = static_response(model, a)
        image = render(scene, displacement, float(a[GAZE]), pose, light, camera)
        image = degrade(image, options.conditions.noise, options.conditions.blur, rng)
        (folder / name).parent.mkdir(exist_ok=True)
        if not cv2.imwrite(str(folder / name), image):
            raise FacetrackError(f"{folder / name}: could not write image")
        rois = project_rois(scene, displacement, float(a[GAZE]), pose, camera)
        # apexes of named actions give templates; mixtures only train the networks
        row: dict[str, object] = {"image": name, "expression": expression,
                                  "template": int(bool(expression)), "view": view,
                                  "pose.yaw": pose.yaw, "pose.pitch": pose.pitch}  # fmt: skip
        row.update({f"a.{m}": float(v) for m, v in zip(MUSCLE_NAMES, a, strict=True)})
        row.update(_roi_columns(rois))
        rows.append(row)
        bar.update(1)

    for expression in names:
        a = activation_vector(LIBRARY[expression])
        for k in range(options.labels_per_expression):
            add(f"{expression}_{k:02d}.png", expression, a, *_label_pose(rng, k))
    # After the apexes, so that their renders do not depend on how many mixtures follow.
    for k in range(options.label_mixtures):
        a = random_mixture(rng)
        pose, light = _label_pose(rng, k + 1, *MIXTURE_SPREADS[k % len(MIXTURE_SPREADS)])
        add(f"mixture_{k:03d}.png", "", a, pose, light)
    # Other head views, after the front one (whose renders they do not change): the view's
    # own pose first for every action (its neutral defines where its templates sit), then
    # renders turned a little around it, and mixtures.
    for yaw, pitch in options.label_views:
        view = view_name(yaw, pitch)
        if options.labels_per_view == 0:
            continue
        for expression in names:
            a = activation_vector(LIBRARY[expression])
            for k in range(options.labels_per_view):
                pose, light = _label_pose(rng, k, VIEW_TURN, nod=VIEW_TURN)
                add(f"{view}/{expression}_{k:02d}.png", expression, a,
                    replace(pose, yaw=pose.yaw + yaw, pitch=pose.pitch + pitch), light)
        for k in range(options.view_mixtures):
            a = random_mixture(rng)
            pose, light = _label_pose(rng, k + 1, VIEW_TURN, nod=VIEW_TURN)
            add(f"{view}/mixture_{k:03d}.png", "", a,
                replace(pose, yaw=pose.yaw + yaw, pitch=pose.pitch + pitch), light)
    bar.close()
    pd.DataFrame(rows).to_csv(folder / "labels.csv", index=False, float_format="%.6f")


def parse_views(views: str | Sequence[tuple[float, float]]) -> tuple[tuple[float, float], ...]:
    """``--label-views``: ``"default"`` (:data:`LABEL_VIEWS`), ``"none"``, ``"YAW:PITCH,..."``
    in degrees, or (yaw, pitch) pairs; UsageProblem for text that is none of these."""
    if not isinstance(views, str):
        return tuple((float(y), float(p)) for y, p in views)
    text = views.strip()
    if text == "default":
        return LABEL_VIEWS
    if text in ("none", ""):
        return ()
    pairs = []
    for part in text.split(","):
        try:
            yaw, pitch = (float(v) for v in part.split(":"))
        except ValueError:
            raise UsageProblem(f"--label-views: '{part}' is not YAW:PITCH in degrees "
                               "(e.g. -20:0,20:0,0:10), 'default' or 'none'") from None
        pairs.append((yaw, pitch))
    return tuple(pairs)


def view_name(yaw: float, pitch: float) -> str:
    """A head view's name in ``labels.csv``: ``yaw-20``, ``pitch+10``, ``yaw+10pitch-5``."""
    parts = [f"{axis}{value:+g}" for axis, value in (("yaw", yaw), ("pitch", pitch)) if value]
    return "".join(parts) or "front"


class _RemoteTraceback(Exception):
    """The traceback of an error raised in the FEM process, as the cause of its re-raise."""

    def __str__(self) -> str:
        return str(self.args[0])


@dataclass(frozen=True)
class _Failure:
    """An exception of the FEM process, sent to the parent to be raised there."""

    error: BaseException
    trace: str

    @classmethod
    def of(cls, error: BaseException) -> _Failure:
        try:
            pickle.dumps(error)
        except Exception:  # an exception that cannot travel is sent as its text
            error = RuntimeError(f"{type(error).__name__}: {error}")
        return cls(error, traceback.format_exc())


def _simulate_into(work: Connection, frames: multiprocessing.Queue, stop: EventType) -> None:
    """Body of the FEM process: receive (model, activations, dt, substeps) on ``work`` and put
    every frame of `simulate_iter` on ``frames``, then None; an exception is put as a
    `_Failure` instead.

    Ctrl-C is the parent's to handle: it sets ``stop`` whenever it leaves, and this process
    then returns, for a clean exit; so it does when its parent is gone (only the parent holds
    the sending end of ``work``, so its death also ends a receive with EOFError).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = multiprocessing.parent_process()

    def parent_reads() -> bool:
        return not stop.is_set() and (parent is None or parent.is_alive())

    def put(item: SimulationFrame | _Failure | None) -> bool:
        while parent_reads():
            try:
                frames.put(item, timeout=POLL_S)
                return True
            except queue.Full:
                pass
        return False

    try:
        model, activations, dt, substeps = work.recv()
        work.close()
        for state in simulate_iter(model, activations, dt, substeps=substeps):
            if not put(state):
                break
        else:
            put(None)
    except BaseException as exc:
        put(_Failure.of(exc))
    # Until the parent has read what it wants, the queue's thread may still be writing.
    while parent_reads():
        stop.wait(POLL_S)
    frames.cancel_join_thread()  # the rest has no reader: exit without waiting for one


def _send(connection: Connection, task: object) -> None:
    """Send ``task`` and close; a receiver that died first is reported by `FemProcess`."""
    with contextlib.suppress(OSError), connection:
        connection.send(task)


@contextlib.contextmanager
def _environment(values: dict[str, str]) -> Iterator[None]:
    """Set environment variables for the duration of the block."""
    saved = {name: os.environ.get(name) for name in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                del os.environ[name]
            else:
                os.environ[name] = value


class FemProcess:
    """`simulate_iter` computed ahead in a second process, so that the FEM integration of
    later frames runs on one core while this one renders and encodes the earlier ones.

    A context manager: iterate it inside the ``with`` block. The frames are the very arrays
    `simulate_iter` yields in this process (same code, same libraries, sent losslessly), so a
    take's bytes do not depend on where its FEM ran. An exception in the FEM process is
    raised again here (its traceback as the cause); a process that dies without one raises a
    FacetrackError; leaving the block early (an error, Ctrl-C) ends the process.

    The process is spawned, not forked, so it imports the ``__main__`` module again: a script
    that calls this must guard its work with ``if __name__ == "__main__":``.
    """

    def __init__(self, model: FaceModel, activations: np.ndarray, dt: float, substeps: int):
        context = multiprocessing.get_context("spawn")  # no fork of a threaded process
        self._receiver, sender = context.Pipe(duplex=False)
        self._frames: multiprocessing.Queue = context.Queue(maxsize=FEM_AHEAD)
        self._stop = context.Event()
        self._process = context.Process(
            target=_simulate_into, args=(self._receiver, self._frames, self._stop),
            name="facetrack-fem", daemon=True,
        )  # fmt: skip
        # The model goes through a pipe from a thread, not as an argument of the process:
        # the thread writes it while the new process starts up, where start() would wait.
        self._sender = threading.Thread(target=_send, args=(sender, (model, activations, dt,
                                        substeps)), name="facetrack-fem-send", daemon=True)

    def __enter__(self) -> FemProcess:
        with _environment(FEM_ENVIRONMENT):  # a spawned process inherits os.environ
            self._process.start()
        self._receiver.close()  # the process's own copy is the one left: its death breaks the pipe
        self._sender.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:  # fmt: skip
        self._stop.set()  # it puts no more frames and exits
        self._process.join(timeout=10 * POLL_S)  # a clean exit, if it comes
        if self._process.is_alive():
            self._process.terminate()
        self._process.join()
        self._sender.join()
        self._frames.close()

    def __iter__(self) -> Iterator[SimulationFrame]:
        while (item := self._get()) is not None:
            if isinstance(item, _Failure):
                raise item.error from _RemoteTraceback(item.trace)
            yield item

    def _get(self) -> SimulationFrame | _Failure | None:
        while True:
            try:
                return self._frames.get(timeout=POLL_S)
            except queue.Empty:
                if not self._process.is_alive():
                    break
        try:  # what it sent just before it ended
            return self._frames.get(timeout=POLL_S)
        except queue.Empty:
            raise FacetrackError(
                "the FEM simulation process ended unexpectedly "
                f"(exit code {self._process.exitcode})"
            ) from None


class EncoderThread:
    """`VideoSink.write` in a second thread, so that a frame is encoded while the next one is
    rendered (OpenCV lets go of the GIL while it encodes). Frames are written in the order
    given, so the video is the same as when they are written in turn.

    A context manager inside the sink's ``with`` block: its exit waits until every frame is
    written. An error of the sink is raised by the next `write`, or at the exit.
    """

    def __init__(self, sink: VideoSink):
        self._sink = sink
        self._frames: queue.Queue[np.ndarray | None] = queue.Queue(maxsize=ENCODE_AHEAD)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="facetrack-encode", daemon=True)

    def _run(self) -> None:
        while (frame := self._frames.get()) is not None:
            if self._error is None:  # after an error, only drain, so that write never blocks
                try:
                    self._sink.write(frame)
                except BaseException as exc:
                    self._error = exc

    def write(self, frame: np.ndarray) -> None:
        """Queue one frame for the sink (waits while ``ENCODE_AHEAD`` frames are queued)."""
        if self._error is not None:
            raise self._error
        self._frames.put(frame)

    def __enter__(self) -> EncoderThread:
        self._thread.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:  # fmt: skip
        self._frames.put(None)
        self._thread.join()
        if exc_type is None and self._error is not None:
            raise self._error


def synthesize(
    out: Path, options: SynthOptions, *, force: bool = False, quiet: bool = False,
    fem_process: bool | None = None,
) -> SynthResult:  # fmt: skip
    """Render a take into ``out`` (written atomically as a whole folder).

    Parameters
    ----------
    out : destination folder; refused when non-empty unless ``force``.
    options : the take's settings (see :class:`SynthOptions`).
    fem_process : integrate the FEM in a second process, ahead of the rendering
        (`FemProcess`); False integrates it here, between the frames; None (the default)
        chooses the process for takes longer than :data:`FEM_HERE_FRAMES`. The bytes
        written are the same either way.
    """
    n_frames = check_options(options)
    if fem_process is None:
        fem_process = n_frames > FEM_HERE_FRAMES
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not force:
        raise UsageProblem(f"--out: {out} is not empty (use --force to replace it)")
    if not out.parent.exists():
        raise FacetrackError(f"--out: parent directory {out.parent} does not exist")

    # One generator per purpose so that, for one seed, changing an option of one part
    # (say the texture) leaves the other parts' random draws as they were.
    seeds = np.random.SeedSequence(options.seed).spawn(4)
    rng_timeline, rng_conditions, rng_noise, rng_labels = (np.random.default_rng(s) for s in seeds)

    timeline = resolve_timeline(options.timeline, options.duration, rng_timeline)
    photo = read_photo(options)  # refuse a bad texture before the model is built
    model = build_face_model(resolution=options.mesh_resolution)
    times = np.arange(n_frames) / options.fps
    activations = timeline.activations(times)
    track = condition_track(options.conditions, times, rng_conditions)
    dt = 1.0 / options.fps

    with contextlib.ExitStack() as stack:
        states: Iterator[SimulationFrame]
        if fem_process:  # started first, to integrate while the scene is built
            fem = stack.enter_context(FemProcess(model, activations, dt, options.substeps))
            states = iter(fem)
        else:
            states = simulate_iter(model, activations, dt, substeps=options.substeps)
        # The face (skin, brows, irises, background) has its own seed: takes of one face
        # differ in timeline, conditions and noise, not in who is in them.
        texture = load_texture(photo, model, np.random.default_rng(options.face))
        scene = FaceScene.from_mesh(model.mesh, texture, seed=options.face)
        camera = Camera(*options.size)
        tmp = stack.enter_context(atomic_dir(out, replace=force))
        with VideoSink(tmp / VIDEO_NAMES[options.codec], options.fps, options.size,
                       codec=options.codec) as sink, EncoderThread(sink) as encoder:  # fmt: skip
            rows = []
            for i, state in enumerate(progress(states, total=n_frames, desc="synth", quiet=quiet)):
                pose, light = frame_conditions(track, i)
                image = render(scene, state.displacement, state.gaze, pose, light, camera)
                encoder.write(
                    degrade(image, options.conditions.noise, options.conditions.blur, rng_noise)
                )
                rows.append(truth_row(i, times[i], activations[i], state, track, scene, pose,
                                      camera))  # fmt: skip
        truth = pd.DataFrame(rows)
        truth["frame"] = truth["frame"].astype(np.int64)
        truth.to_csv(tmp / "truth.csv", index=False, float_format="%.9g")
        write_labels(tmp / "labels", model, scene, camera, options, rng_labels, quiet)
        meta = {
            "facetrack_version": __version__,
            "command": "synth",
            "options": options.to_dict(),
            **({} if photo is None else {"texture_landmarks": photo[1].round(2).tolist()}),
            "frames": n_frames,
            "muscles": list(MUSCLE_NAMES),
            "mesh": {
                "nodes": int(model.mesh.nodes.shape[0]),
                "triangles": int(model.mesh.triangles.shape[0]),
            },
            "libraries": {
                lib: version(lib)
                for lib in ("numpy", "scipy", "opencv-contrib-python-headless", "pandas")
            },
            "python": platform.python_version(),
        }
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    return SynthResult(
        out=out,
        video=out / VIDEO_NAMES[options.codec],
        truth=out / "truth.csv",
        labels=out / "labels",
        frames=n_frames,
    )
