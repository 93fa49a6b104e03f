"""facetrack from Python: the functions the commands call, for notebooks and scripts.

Each command is a thin layer over this module or over the very pipeline functions used here
(``facetrack synth`` → :func:`synth`, ``train`` → :func:`train`, ``track`` and :func:`track`
→ ``pipeline.track.load_model`` and ``track_video``, ``eval`` and :func:`evaluate` →
``pipeline.evaluate.evaluate``), so a take, a model, states and a report are the same from
either side. Bad input raises the same :class:`~facetrack_cli.errors.FacetrackError`, with the
same one-line message, that the command prints after ``facetrack: error:``; messages name
options as the command spells them (``--size``, ``--force``). Progress bars are off unless
``quiet=False``.

Heavy libraries (torch, OpenCV, scipy) are imported inside the functions, so importing this
module costs no more than ``facetrack --help``.

Examples
--------
A take, a model trained on its labels, the states tracked in its video and their scores::

    from facetrack_cli import api
    take = api.synth("take1", duration=20, seed=1)
    model = api.train(take.labels)
    model.save("face.ftm")
    states = api.track(take.video, model, filter="predictive")    # or "face.ftm"
    report = api.evaluate(states, take.truth)
    report.summary["mean_r"], report.muscles.loc["jaw_open", "lag_ms"]
    api.write_states(states, "states.exr")
    api.read_states("states.exr").attrs["fps"]
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.limits import check_json_depth, read_text, reason, shown

if TYPE_CHECKING:
    import pandas as pd

    from facetrack_cli.pipeline.track import TrackModel
    from facetrack_cli.report import Report

__all__ = [
    "Model",
    "Take",
    "analyze",
    "evaluate",
    "load_model",
    "open_take",
    "read_states",
    "synth",
    "track",
    "train",
    "write_states",
]

PathLike = str | os.PathLike[str]
#: Most bytes of a take's ``meta.json``: synth writes about 2 KB of options and versions.
MAX_META_BYTES = 1 << 20


@dataclass(frozen=True)
class Take:
    """A synthetic take: the folder ``facetrack synth`` writes.

    Attributes
    ----------
    folder : Path
    video : Path
        ``video.mkv`` (lossless HuffYUV or FFV1) or ``video.mp4`` (mp4v).
    truth : Path
        ``truth.csv``: per frame ``frame, timestamp, a.*, q.*, pose.*, light.*, roi.*``.
    labels : Path
        ``labels/``: apex renders of every facial action and ``labels.csv``, for :func:`train`.
    meta : Path
        ``meta.json``: the options, seed and library versions.
    frames : int
        Frames in the video: round(duration × fps).
    """

    folder: Path
    video: Path
    truth: Path
    labels: Path
    meta: Path
    frames: int


def synth(
    out: PathLike,
    *,
    duration: float = 20.0,
    fps: float = 30.0,
    size: tuple[int, int] = (320, 240),
    seed: int = 0,
    face: int = 0,
    timeline: str = "default",
    texture: str = "procedural",
    texture_landmarks: tuple[float, ...] | None = None,
    pose_scale: float = 0.0,
    pose_roll: float = 0.0,
    pose_yaw: float = 0.0,
    pose_pitch: float = 0.0,
    pose_shift: float = 0.0,
    light_gain: float = 0.0,
    light_bias: float = 0.0,
    light_direction: float = 0.0,
    noise: float = 0.0,
    blur: float = 0.0,
    codec: str = "huffyuv",
    labels_per_expression: int = 6,
    label_mixtures: int = 150,
    label_views: str | Sequence[tuple[float, float]] = "default",
    labels_per_view: int = 2,
    view_mixtures: int = 50,
    force: bool = False,
    quiet: bool = True,
) -> Take:
    """Render a take of the FEM face with exact ground truth into the folder ``out``.

    The options are those of ``facetrack synth`` (see ``facetrack synth --help``), with the
    same limits, checked before any work: sides even, 16 to 4096 pixels; fps 1 to 240;
    duration up to 3600 s and 216,000 frames. The folder is written atomically.

    Parameters
    ----------
    out : path-like
        Output folder; refused when it is not empty, unless ``force``.
    duration : float
        Seconds of video.
    fps : float
        Frames per second.
    size : (int, int)
        Frame width and height in pixels.
    seed : int
        Seed of the timeline, the pose and light curves, the noise and the label poses.
    face : int
        Which procedural face (skin, brows, eyes, background).
    timeline : str
        ``"default"``, ``"speech"``, ``"blinks"``, ``"random"`` or a CSV/JSON keyframe file.
    texture : str
        ``"procedural"`` or the path of a frontal portrait photo.
    texture_landmarks : tuple of 6 float, optional
        Photo pixels of the image-left eye, image-right eye and mouth (X1, Y1, X2, Y2, XM, YM);
        required with a photo.
    pose_scale, pose_shift : float
        ± relative face size change; ± head translation as a fraction of the frame size.
    pose_roll, pose_yaw, pose_pitch, light_direction : float
        ± degrees.
    light_gain, light_bias : float
        ± relative image gain; ± grey levels of offset.
    noise, blur : float
        Sensor noise sigma (grey levels); Gaussian blur sigma (pixels).
    codec : {"huffyuv", "ffv1", "mp4v"}
        Lossless HuffYUV or FFV1 (``video.mkv``) or mp4v (``video.mp4``).
    labels_per_expression : int
        Training renders per facial action.
    label_mixtures : int
        Training renders of random mixtures of actions (they train the networks, not the
        templates).
    label_views : str or sequence of (yaw, pitch)
        Head views labeled beside the front one, degrees: ``"default"`` (yaw ±10° and ±20°,
        pitch ±10°), ``"none"``, a text ``"YAW:PITCH,..."`` or pairs.
    labels_per_view, view_mixtures : int
        Renders per facial action at each of those views, and mixtures at each.
    force : bool
        Replace a non-empty ``out``.
    quiet : bool
        No progress bar (the default here).

    Returns
    -------
    Take

    Notes
    -----
    The FEM integration runs ahead of the renderer in a spawned process, which imports the
    ``__main__`` module again: a script must call this under ``if __name__ == "__main__":``
    (a notebook or an interactive session needs nothing). Same options and seed, same bytes.
    """
    from facetrack_cli.pipeline.synth import SynthOptions, parse_views, synthesize
    from facetrack_cli.render.conditions import Conditions

    conditions = Conditions(
        pose_scale=pose_scale,
        pose_roll=pose_roll,
        pose_yaw=pose_yaw,
        pose_pitch=pose_pitch,
        pose_shift=pose_shift,
        light_gain=light_gain,
        light_bias=light_bias,
        light_direction=light_direction,
        noise=noise,
        blur=blur,
    )
    options = SynthOptions(
        seed=seed,
        face=face,
        duration=duration,
        fps=fps,
        size=(int(size[0]), int(size[1])),
        timeline=timeline,
        texture=texture,
        texture_landmarks=None if texture_landmarks is None else tuple(texture_landmarks),
        conditions=conditions,
        codec=codec,
        labels_per_expression=labels_per_expression,
        label_mixtures=label_mixtures,
        label_views=parse_views(label_views),
        labels_per_view=labels_per_view,
        view_mixtures=view_mixtures,
    )
    result = synthesize(Path(out), options, force=force, quiet=quiet)
    return Take(
        folder=result.out,
        video=result.video,
        truth=result.truth,
        labels=result.labels,
        meta=result.out / "meta.json",
        frames=result.frames,
    )


def open_take(folder: PathLike) -> Take:
    """The :class:`Take` in an existing folder written by ``facetrack synth``.

    Raises
    ------
    UsageProblem
        ``folder`` does not exist.
    FacetrackError
        ``meta.json`` is missing or unreadable, or a file of the take is missing.
    """
    from facetrack_cli.pipeline.synth import VIDEO_NAMES

    root = Path(folder)
    if not root.is_dir():
        raise UsageProblem(f"{root}: no such take folder")
    meta = root / "meta.json"
    try:
        text = read_text(meta, MAX_META_BYTES, "a take's meta.json", encoding="utf-8")
        check_json_depth(text, meta)
        record = json.loads(text)
        frames, codec = record["frames"], record["options"]["codec"]
        if isinstance(frames, bool) or not isinstance(frames, int) or frames < 0:
            raise ValueError(f"frames = {shown(frames)} is not a whole number of frames")
        video = root / VIDEO_NAMES[codec]
    except FileNotFoundError:
        raise FacetrackError(f"{meta}: not found (a take folder from facetrack synth)") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise FacetrackError(f"{meta}: not a take's meta.json ({reason(exc)})") from None
    take = Take(root, video, root / "truth.csv", root / "labels", meta, frames)
    for path in (take.video, take.truth, take.labels):
        if not path.exists():
            raise FacetrackError(f"{path}: missing from the take")
    return take


def analyze(video: PathLike, out: PathLike, *, neutral: int | str = "auto", every: int = 1,
            force: bool = False, quiet: bool = True, jobs: int | None = 1) -> pd.DataFrame:
    """Measure the muscle states of ``video``'s face (``facetrack analyze``) into the take
    folder ``out``, and return its ``analysis.csv`` as a DataFrame.

    ``train(out, ...)`` then learns from the measured frames as from a synthetic take. The
    options are the command's (see :func:`facetrack_cli.pipeline.analyze.analyze`).
    ``jobs``: processes (None: the cores, as the command's default). Here one by default:
    more are worker processes, which import the calling script as spawned ones do, so a
    script must call under ``if __name__ == "__main__":``; the bytes are the same for any number.

    Raises
    ------
    UsageProblem
        ``every`` < 1, ``neutral`` past the video's end, ``out`` not empty without ``force``.
    FacetrackError
        An unreadable video, or no face with both eyes in the neutral frame.
    """
    from facetrack_cli.pipeline.analyze import ANALYSIS_FILE
    from facetrack_cli.pipeline.analyze import analyze as run

    result = run(video, out, neutral=neutral, every=every, force=force, quiet=quiet, jobs=jobs)
    return read_states(result.folder / ANALYSIS_FILE)


class Model:
    """A trained model: templates, RBF networks and reduced FEM dynamics (a ``.ftm`` bundle).

    Made by :func:`train` or :func:`load_model`; it holds the bundle's exact bytes, so a model
    tracks the same whether it is passed as itself or as the file :meth:`save` wrote.

    Attributes
    ----------
    manifest : dict
        The bundle's manifest (muscles, templates, training size, leave-one-out errors, ...).
    summary : str
        Templates per region and leave-one-out error per muscle, as ``facetrack train`` prints.
    hash : str
        SHA-256 (hex) of the bundle's bytes: the ``model_hash`` of the states it tracks.
    """

    def __init__(self, bundle: bytes, loaded: TrackModel) -> None:
        from facetrack_cli.pipeline.train import training_summary

        self._bundle = bundle
        self._loaded = loaded
        self.manifest: dict[str, Any] = loaded.manifest
        self.summary = training_summary(loaded.manifest)
        self.hash = hashlib.sha256(bundle).hexdigest()

    @property
    def muscles(self) -> list[str]:
        """The muscles (control parameters) the model estimates, in column order."""
        return list(self._loaded.muscles)

    def save(self, path: PathLike, *, force: bool = False) -> Path:
        """Write the bundle to ``path`` (``.ftm``), atomically; refuse an existing file unless
        ``force``. Returns the path."""
        from facetrack_cli.io.atomic import atomic_path

        target = _check_output(path, (".ftm",), force)
        with atomic_path(target) as tmp:
            tmp.write_bytes(self._bundle)
        return target

    def __repr__(self) -> str:
        return (f"Model({len(self.muscles)} muscles, {len(self.manifest['templates'])} templates,"
                f" hash {self.hash[:12]})")  # fmt: skip


def load_model(path: PathLike) -> Model:
    """The :class:`Model` in a bundle written by ``facetrack train`` or :meth:`Model.save`."""
    from facetrack_cli.io.bundle import check_bundle

    source = Path(path)
    check_bundle(source)  # before tracking's imports, which a hostile bundle never needs
    from facetrack_cli.pipeline.track import load_model as load

    loaded = load(source)  # checks the bundle (and names it) before it is read again
    return Model(source.read_bytes(), loaded)


def train(
    labels: PathLike,
    *,
    output: PathLike | None = None,
    force: bool = False,
    templates: str = "local",
    smoothing: float | None = None,
    region_map: PathLike | None = None,
    takes: Sequence[PathLike] = (),
    take_every: int = 3,
    engine: str = "auto",
    quiet: bool = True,
) -> Model:
    """Learn templates and RBF networks from a labels folder (``facetrack train``).

    Parameters
    ----------
    labels : path-like
        Folder with ``labels.csv`` and its images (e.g. :attr:`Take.labels`), or a take
        that ``synth`` wrote (its ``labels/``, and its own frames as if in ``takes``).
    output : path-like, optional
        Also write the bundle here (``.ftm``); checked before training.
    force : bool
        Overwrite an existing ``output``.
    templates : {"local", "full", "both"}
        Which templates' scores feed the networks: brows, eyes and mouth, the full face, or all.
    smoothing : float, optional
        RBF smoothing, >= 0 (0 interpolates the training frames exactly); by default each
        network chooses its own by leave-one-out error.
    region_map : path-like, optional
        JSON ``{region: [muscles]}`` (default: brows, eyes, mouth).
    takes : sequence of path-like
        Takes ``synth`` wrote (video and ``truth.csv``) whose frames also train the networks.
    take_every : int
        Of each take, every k-th frame.
    engine : {"auto", "gemm", "fft", "conv", "kornia"}
        Correlation engine of the searches that score the training frames (manifest
        ``engine``); ``"auto"`` picks GEMMs or FFTs per window by their cost.
    quiet : bool
        No progress bar (the default here).

    Returns
    -------
    Model
    """
    from facetrack_cli.io.bundle import save_bundle
    from facetrack_cli.pipeline.track import load_model as load
    from facetrack_cli.pipeline.train import train as run
    from facetrack_cli.pipeline.train import training_sources

    target = None if output is None else _check_output(output, (".ftm",), force)
    labels_dir, sources = training_sources(Path(labels), [Path(t) for t in takes])
    result = run(
        labels_dir,
        takes=sources,
        take_every=take_every,
        engine=engine,
        templates=templates,
        smoothing=smoothing,
        region_map_path=None if region_map is None else Path(region_map),
        quiet=quiet,
    )
    # The model is its bundle: written once, read back by the loader track uses.
    with tempfile.TemporaryDirectory(prefix="facetrack-") as folder:
        bundle = Path(folder) / "model.ftm"
        save_bundle(bundle, result.manifest, result.arrays)
        model = Model(bundle.read_bytes(), load(bundle))
    if target is not None:
        model.save(target, force=True)  # refused up front if it existed without force
    return model


def track(
    video: PathLike,
    model: Model | PathLike | Sequence[PathLike] | Mapping[str, Model | PathLike],
    *, filter: str = "predictive", engine: str = "auto", quiet: bool = True,
) -> Any:
    """Track muscle states in a video (``facetrack track``): V(t) → Y(t) → X̂(t).

    Parameters
    ----------
    video : path-like
        A video file FFmpeg decodes, or a folder of numbered images.
    model : Model, path-like, sequence of path-like, or mapping of str to either
        A :class:`Model`, or the path of a ``.ftm`` bundle: one person. Several people in
        one video, one model each: their bundles' paths (each person named after the file's
        stem, as ``facetrack track -m a.ftm -m b.ftm`` names them), or ``{name: model}``.
    filter : {"none", "ctkf", "predictive", "smooth"}
        Raw Y(t), the paper's continuous Kalman filter, lag-free prediction, or offline
        smoothing.
    engine : {"auto", "gemm", "fft", "conv", "kornia"}
        Correlation engine of the template searches: GEMMs or FFTs per window by their cost,
        Toeplitz GEMMs, FFTs, ``conv2d`` or kornia's ``filter2d``; all give the same scores
        within float32 rounding.
    quiet : bool
        No progress bar (the default here).

    Returns
    -------
    pandas.DataFrame, or dict of str to pandas.DataFrame
        One person: one row per frame, the columns of the state CSV: ``frame``,
        ``timestamp`` (s), ``success`` (0/1), ``confidence`` (0–1), ``x.*`` (estimates),
        ``y.*`` (observations), ``score.*``, ``peak.*.x|y`` and ``roi.*.x|y|w|h`` (the video's
        pixels, whatever the resize), ``pose.scale|roll|tx|ty`` (``scale``: the face's size
        against the model's trained face in the frames as resized, ÷ ``frame_scale`` for the
        video's pixels; ``tx|ty`` in the video's pixels), and ``pose.yaw|pitch`` (degrees)
        from a model with head views.
        ``attrs``: ``fps``, ``source``, ``model_hash``, ``facetrack_version``, ``muscles``,
        ``filter``, ``engine``, ``frame_scale`` (the factor the frames were resized by,
        chosen from the face's size; what the EXR header holds).
        Several people: each one's table by name, ``attrs`` also holding ``person``.

    Raises
    ------
    FacetrackError
        A model given twice, or two people of one name (usage).
    """
    from facetrack_cli.pipeline.people import person_names
    from facetrack_cli.pipeline.track import TrackOptions, track_people, track_video
    from facetrack_cli.pipeline.track import load_model as load

    def loaded(m: Model | PathLike) -> TrackModel:
        return m._loaded if isinstance(m, Model) else load(Path(m))

    options = TrackOptions(filter=filter, quiet=quiet, engine=engine)
    if isinstance(model, Model | str | os.PathLike):
        table, attrs = track_video(Path(video), loaded(model), options)
        table.attrs.update(attrs)
        return table
    if isinstance(model, Mapping):
        models = {str(name): loaded(m) for name, m in model.items()}
    else:
        paths = [Path(m) for m in model]
        models = {name: loaded(p) for name, p in zip(person_names(paths), paths, strict=True)}
    out = {}
    for name, (table, attrs) in track_people(Path(video), models, options).items():
        table.attrs.update(attrs)
        out[name] = table
    return out


def evaluate(
    states: pd.DataFrame | PathLike,
    truth: pd.DataFrame | PathLike,
    *,
    reference: str = "a",
    max_lag: int = 30,
    allow_partial: bool = False,
    align: str = "frame",
) -> Report:
    """Score tracked states against the ground truth (``facetrack eval``).

    Parameters
    ----------
    states : pandas.DataFrame or path-like
        :func:`track`'s table, or a state file (CSV or EXR).
    truth : pandas.DataFrame or path-like
        A take's ``truth.csv`` (e.g. :attr:`Take.truth`), or its table.
    reference : {"a", "q"}
        Score ``x.*`` against the activations (the paper's state) or the deformation state.
    max_lag : int
        Lag search range, frames either way.
    allow_partial : bool
        Score the frames both cover when states and truth cover different frames (refused
        otherwise); ``report.to_dict()["coverage"]`` says how many.
    align : {"frame", "timestamp"}
        Pair rows by frame number (their timestamps must agree within half a frame) or one
        to one by nearest timestamp.

    Returns
    -------
    Report
        ``report.summary``: dict of mean_r, mean_ccc, mean_rmse, median_lag_frames,
        success_rate, frames; ``report.muscles``: DataFrame, one row per muscle (rmse, mae,
        r, ccc, lag_frames, lag_ms); ``report.to_dict()`` is ``facetrack eval --json``'s
        document. Lags in ms use the states' ``attrs["fps"]`` when present (EXR files and
        :func:`track`'s tables), else the timestamps.
    """
    from facetrack_cli.io.truth import read_truth
    from facetrack_cli.pipeline.evaluate import evaluate as run

    if max_lag < 1:
        raise UsageProblem(f"--max-lag: must be >= 1, got {max_lag}")
    states_table = read_states(states) if isinstance(states, str | os.PathLike) else states
    truth_table = read_truth(truth) if isinstance(truth, str | os.PathLike) else truth
    return run(
        states_table,
        truth_table,
        reference=reference,
        max_lag_frames=max_lag,
        allow_partial=allow_partial,
        align=align,
        states_name=str(states) if isinstance(states, str | os.PathLike) else "states",
        truth_name=str(truth) if isinstance(truth, str | os.PathLike) else "truth",
    )


def read_states(path: PathLike) -> pd.DataFrame:
    """A state file (CSV or EXR) as a DataFrame; an EXR's header attributes in ``attrs``.

    See :func:`facetrack_cli.io.states.read_states`.
    """
    from facetrack_cli.io.states import read_states as read

    return read(path)


def write_states(states: pd.DataFrame, path: PathLike) -> Path:
    """Write :func:`track`'s table as ``.csv`` or ``.exr`` (its ``attrs`` in the EXR header),
    atomically, as ``facetrack track -o/--exr`` does. Returns the path."""
    from facetrack_cli.io.states import write_states as write

    write(path, states, states.attrs)
    return Path(path)


def _check_output(path: PathLike, suffixes: tuple[str, ...], force: bool) -> Path:
    """The output path, refused before any work if it exists (unless ``force``), has another
    extension, or lies in a missing or read-only folder."""
    from facetrack_cli.io.atomic import check_target

    target = Path(path)
    if target.exists() and not force:
        raise UsageProblem(f"{target} exists (use --force to overwrite)")
    check_target(target, suffixes)
    return target
