"""``facetrack synth``: render a take of the FEM face with exact ground truth.

The activations a(t) come from a timeline; the full finite-element dynamics
(M ü + D u̇ + K u = R, paper eq. 1) integrate them into node displacements; the
renderer draws each frame under smooth seeded pose and light curves. Alongside the
video: ``truth.csv`` (a, q, pose, light, ROIs per frame), ``labels/`` (apex frames of
every facial action for ``facetrack train``) and ``meta.json``.
"""

from __future__ import annotations

import json
import platform
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from facetrack_cli import __version__
from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.fem.dynamics import simulate_iter
from facetrack_cli.fem.expressions import (
    BUILTIN_TIMELINES,
    LIBRARY,
    Timeline,
    activation_vector,
    builtin_timeline,
    load_timeline,
)
from facetrack_cli.fem.model import FaceModel, build_face_model, static_response
from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.io.atomic import atomic_dir
from facetrack_cli.io.labels import REGIONS as ROI_REGIONS
from facetrack_cli.io.video import VideoSink
from facetrack_cli.progress import progress
from facetrack_cli.render.camera import Camera, Pose
from facetrack_cli.render.conditions import Conditions, condition_track
from facetrack_cli.render.degrade import degrade
from facetrack_cli.render.scene import FaceScene, Light, project_rois, render
from facetrack_cli.render.textures import photo_texture, procedural_texture

GAZE = MUSCLE_NAMES.index("gaze_x")
#: Spread of the label renders' head turn (yaw ±, pitch ± half) and light azimuth, degrees.
LABEL_TURN = 8.0
LABEL_LIGHT_SWING = 25.0
VIDEO_NAMES = {"ffv1": "video.mkv", "mp4v": "video.mp4"}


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
    codec: str = "ffv1"
    labels_per_expression: int = 6
    mesh_resolution: float = 1.0
    substeps: int = 4

    def to_dict(self) -> dict[str, object]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "conditions"}
        d["size"] = list(self.size)
        d["texture_landmarks"] = (
            None if self.texture_landmarks is None else list(self.texture_landmarks)
        )
        d["conditions"] = self.conditions.to_dict()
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


def read_photo(options: SynthOptions) -> tuple[np.ndarray, np.ndarray] | None:
    """The photo texture and its (3, 2) landmarks, checked; None for the procedural face."""
    if options.texture == "procedural":
        return None
    path = Path(options.texture)
    if not path.is_file():
        raise FacetrackError(f"--texture: {path}: no such file")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FacetrackError(f"--texture: {path}: not a readable image")
    if options.texture_landmarks is None:
        raise UsageProblem(
            "--texture-landmarks X1,Y1,X2,Y2,XM,YM is required with a photo --texture"
        )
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


def _label_pose(rng: np.random.Generator, index: int) -> tuple[Pose, Light]:
    """Pose and light variation for label renders; the first one is canonical.

    Scale, roll and shift are undone by the tracker's similarity alignment; head turns
    (yaw, pitch) and the light's direction change the face's appearance, so the labels
    spread over a few degrees of them and the networks learn that those changes are
    not expressions.
    """
    if index == 0:
        return Pose(), Light()
    pose = Pose(
        scale=1.0 + rng.uniform(-0.03, 0.03),
        roll=rng.uniform(-3.0, 3.0),
        yaw=rng.uniform(-LABEL_TURN, LABEL_TURN),
        pitch=rng.uniform(-LABEL_TURN / 2, LABEL_TURN / 2),
        tx=rng.uniform(-0.01, 0.01),
        ty=rng.uniform(-0.01, 0.01),
    )
    light = Light(
        gain=1.0 + rng.uniform(-0.08, 0.08),
        bias=rng.uniform(-6.0, 6.0),
        azimuth_deg=rng.uniform(-LABEL_LIGHT_SWING, LABEL_LIGHT_SWING),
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
    """K apex renders of every facial action, and ``labels.csv`` (image, expression, a, roi)."""
    folder.mkdir()
    rows = []
    names = sorted(LIBRARY)
    bar = progress(
        total=len(names) * options.labels_per_expression, desc="labels", unit="image", quiet=quiet
    )
    for expression in names:
        a = activation_vector(LIBRARY[expression])
        displacement = static_response(model, a)
        for k in range(options.labels_per_expression):
            pose, light = _label_pose(rng, k)
            image = render(scene, displacement, float(a[GAZE]), pose, light, camera)
            image = degrade(image, options.conditions.noise, options.conditions.blur, rng)
            name = f"{expression}_{k:02d}.png"
            if not cv2.imwrite(str(folder / name), image):
                raise FacetrackError(f"{folder / name}: could not write image")
            rois = project_rois(scene, displacement, float(a[GAZE]), pose, camera)
            row: dict[str, object] = {"image": name, "expression": expression}
            row.update({f"a.{m}": float(v) for m, v in zip(MUSCLE_NAMES, a, strict=True)})
            row.update(_roi_columns(rois))
            rows.append(row)
            bar.update(1)
    bar.close()
    pd.DataFrame(rows).to_csv(folder / "labels.csv", index=False, float_format="%.6f")


def synthesize(
    out: Path, options: SynthOptions, *, force: bool = False, quiet: bool = False
) -> SynthResult:
    """Render a take into ``out`` (written atomically as a whole folder).

    Parameters
    ----------
    out : destination folder; refused when non-empty unless ``force``.
    options : the take's settings (see :class:`SynthOptions`).
    """
    if not (np.isfinite(options.duration) and options.duration > 0):
        raise UsageProblem(f"--duration: must be a positive number, got {options.duration}")
    if not (np.isfinite(options.fps) and options.fps > 0):
        raise UsageProblem(f"--fps: must be a positive number, got {options.fps}")
    for name, value in options.conditions.to_dict().items():
        if not np.isfinite(value):
            raise UsageProblem(f"--{name.replace('_', '-')}: must be a finite number, got {value}")
    if options.codec not in VIDEO_NAMES:
        raise UsageProblem(f"--codec: unknown codec '{options.codec}' (ffv1 or mp4v)")
    n_frames = frame_count(options.duration, options.fps)
    if n_frames < 1:
        raise UsageProblem("--duration × --fps gives no frame")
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
    # The face (skin, brows, irises, background) has its own seed: takes of one face
    # differ in timeline, conditions and noise, not in who is in them.
    texture = load_texture(photo, model, np.random.default_rng(options.face))
    scene = FaceScene.from_mesh(model.mesh, texture, seed=options.face)
    width, height = options.size
    camera = Camera(width, height)

    times = np.arange(n_frames) / options.fps
    activations = timeline.activations(times)
    track = condition_track(options.conditions, times, rng_conditions)
    dt = 1.0 / options.fps

    with atomic_dir(out, replace=force) as tmp:
        video_path = tmp / VIDEO_NAMES[options.codec]
        rows = []
        bar = progress(total=n_frames, desc="synth", quiet=quiet)
        with VideoSink(video_path, options.fps, (width, height), codec=options.codec) as sink:
            frames = simulate_iter(model, activations, dt, substeps=options.substeps)
            for i, state in enumerate(frames):
                pose = Pose(
                    scale=track.scale[i],
                    roll=track.roll[i],
                    yaw=track.yaw[i],
                    pitch=track.pitch[i],
                    tx=track.tx[i],
                    ty=track.ty[i],
                )
                light = Light(gain=track.gain[i], bias=track.bias[i], azimuth_deg=track.azimuth[i])
                image = render(scene, state.displacement, state.gaze, pose, light, camera)
                sink.write(
                    degrade(image, options.conditions.noise, options.conditions.blur, rng_noise)
                )
                row: dict[str, float] = {"frame": i, "timestamp": times[i]}
                row.update({f"a.{m}": v for m, v in zip(MUSCLE_NAMES, activations[i], strict=True)})
                row.update({f"q.{m}": v for m, v in zip(MUSCLE_NAMES, state.q, strict=True)})
                row.update({k: float(v[i]) for k, v in track.columns().items()})
                row.update(
                    _roi_columns(project_rois(scene, state.displacement, state.gaze, pose, camera))
                )
                rows.append(row)
                bar.update(1)
        bar.close()
        truth = pd.DataFrame(rows)
        truth["frame"] = truth["frame"].astype(np.int64)
        truth.to_csv(tmp / "truth.csv", index=False, float_format="%.9g")
        write_labels(tmp / "labels", model, scene, camera, options, rng_labels, quiet)
        meta = {
            "facetrack_version": __version__,
            "command": "synth",
            "options": options.to_dict(),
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
