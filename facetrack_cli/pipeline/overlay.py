"""``facetrack track --overlay``: a preview of the tracking, as in the paper's Fig. 7 and 8.

Each preview frame is two panels of the input's size side by side (output 2W × H):

* left, the input frame (Fig. 8 (a)–(b)) with the five ROI boxes, one colour per region, a
  legend giving each region's best-scoring template and its peak NCC score, and the frame's
  success/confidence in the bottom-left corner — the panel gets a red border when the face is
  lost (success = 0);
* right, the finite-element face rendered frontally in the tracked state (Fig. 7 (b)): the
  static response K u = F X̂ of the estimates ``x.*`` (NaN, as on lost frames, → the neutral
  face; activations clipped to [0, 1], gaze to [-1, 1]), with bar gauges of the estimates.

The input is re-read as a stream in batches and every preview frame is written as soon as it
is drawn, so memory does not grow with the length of the video. The face model and its scene
are built once per process and reused (tests/pipeline/test_overlay.py checks both).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from facetrack_cli.errors import FacetrackError
from facetrack_cli.fem.model import FaceModel, build_face_model, static_response
from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.io.video import VideoSink, VideoSource, open_video
from facetrack_cli.match.tracker import ROI_REGIONS
from facetrack_cli.pipeline.trackmodel import TrackModel
from facetrack_cli.progress import progress
from facetrack_cli.render.camera import Camera, Pose
from facetrack_cli.render.scene import FaceScene, Light, render
from facetrack_cli.render.textures import procedural_texture

#: BGR colour of each region's ROI box (and of its legend line and gauges).
REGION_COLOURS: dict[str, tuple[int, int, int]] = {
    "brows": (0, 255, 255),  # yellow
    "eye_l": (255, 0, 255),  # magenta
    "eye_r": (255, 255, 0),  # cyan
    "mouth": (0, 255, 0),  # green
    "face": (255, 255, 255),  # white
}
LOST_COLOUR = (0, 0, 255)
OK_COLOUR = (0, 255, 0)
GAUGE_BACKGROUND = (40, 40, 40)
#: Texture side for the preview face: the face panel shows the skin at well under 512 texels.
TEXTURE_SIZE = 512
BATCH = 16
GAZE = MUSCLE_NAMES.index("gaze_x")


@dataclass(frozen=True)
class Gauge:
    """One bar gauge: a bar from the centre line toward the image left for the subject's right
    muscles (``left``) and one toward the image right for the subject's left (``right``); an
    unpaired muscle is listed on both sides and draws a symmetric bar."""

    label: str
    left: tuple[str, ...]
    right: tuple[str, ...]
    left_region: str
    right_region: str


GAUGES = (
    Gauge(
        "brow",
        ("frontalis_inner_r", "frontalis_outer_r"),
        ("frontalis_inner_l", "frontalis_outer_l"),
        "brows",
        "brows",
    ),
    Gauge("frown", ("corrugator_r",), ("corrugator_l",), "brows", "brows"),
    Gauge("lid", ("orbicularis_oculi_r",), ("orbicularis_oculi_l",), "eye_r", "eye_l"),
    Gauge("sneer", ("levator_labii_r",), ("levator_labii_l",), "mouth", "mouth"),
    Gauge("smile", ("zygomatic_major_r",), ("zygomatic_major_l",), "mouth", "mouth"),
    Gauge("down", ("depressor_anguli_r",), ("depressor_anguli_l",), "mouth", "mouth"),
    Gauge("purse", ("orbicularis_oris",), ("orbicularis_oris",), "mouth", "mouth"),
    Gauge("jaw", ("jaw_open",), ("jaw_open",), "mouth", "mouth"),
)


@dataclass(frozen=True)
class Frames:
    """The per-frame quantities the preview draws, taken from the tracking table once.

    Attributes
    ----------
    success : (N,) bool
    confidence : (N,) float
    X : (N, 17) float
        Estimates x.* in ``MUSCLE_NAMES`` order (NaN where missing or lost).
    rois : (N, 5, 4) float
        ``roi.<region>.x|y|w|h`` in ``ROI_REGIONS`` order, pixels.
    best : (N, 5) object
        Best-scoring template action per region ("" when none scored).
    best_score : (N, 5) float
        Its peak NCC score (NaN when none scored).
    """

    success: np.ndarray
    confidence: np.ndarray
    X: np.ndarray
    rois: np.ndarray
    best: np.ndarray
    best_score: np.ndarray

    def __len__(self) -> int:
        return len(self.success)


def best_templates(
    scores: np.ndarray, regions: list[str], names: list[str]
) -> tuple[np.ndarray, np.ndarray]:
    """The best-scoring template of each ROI region, per frame.

    Parameters
    ----------
    scores : (N, T) float
        Peak NCC scores V(t) of the T templates (NaN allowed).
    regions : list of str, length T
        Region of each template.
    names : list of str, length T
        Template names ``<region>.<action>``.

    Returns
    -------
    best : (N, 5) object
        Action of the best template per ``ROI_REGIONS`` entry ("" if none scored).
    score : (N, 5) float
        Its score (NaN if none scored).

    Examples
    --------
    >>> s = np.array([[0.2, 0.9, 0.5], [np.nan, np.nan, 0.4]])
    >>> best, score = best_templates(s, ["mouth", "mouth", "face"],
    ...                              ["mouth.neutral", "mouth.smile", "face.neutral"])
    >>> best[:, [3, 4]].tolist(), score[:, 3].tolist()
    ([['smile', 'neutral'], ['', 'neutral']], [0.9, nan])
    """
    scores = np.asarray(scores, dtype=np.float64)
    if scores.ndim != 2 or scores.shape[1] != len(regions) or len(regions) != len(names):
        raise ValueError(
            f"scores: expected shape (N, {len(regions)}) with {len(names)} names, "
            f"got {scores.shape}"
        )
    n = len(scores)
    best = np.full((n, len(ROI_REGIONS)), "", dtype=object)
    best_score = np.full((n, len(ROI_REGIONS)), np.nan)
    for k, region in enumerate(ROI_REGIONS):
        cols = [j for j, r in enumerate(regions) if r == region]
        if not cols:
            continue
        S = scores[:, cols]
        scored = np.isfinite(S).any(axis=1)
        j = np.argmax(np.where(np.isfinite(S), S, -np.inf), axis=1)
        actions = np.array(
            [names[cols[i]].split(".", 1)[-1] for i in range(len(cols))], dtype=object
        )
        best[scored, k] = actions[j[scored]]
        best_score[scored, k] = S[scored, j[scored]]
    return best, best_score


def frames_of(table: pd.DataFrame, model: TrackModel) -> Frames:
    """Gather what the preview draws from the tracking table (see :class:`Frames`)."""
    n = len(table)

    def column(name: str) -> np.ndarray:
        if name in table:
            return table[name].to_numpy(np.float64)
        return np.full(n, np.nan)

    names = list(model.manifest["templates"])
    scores = np.column_stack([column(f"score.{t}") for t in names]) if names else np.empty((n, 0))
    best, best_score = best_templates(scores, list(model.manifest["template_regions"]), names)
    return Frames(
        success=table["success"].to_numpy() > 0,
        confidence=table["confidence"].to_numpy(np.float64),
        X=np.column_stack([column(f"x.{m}") for m in MUSCLE_NAMES]),
        rois=np.stack(
            [np.column_stack([column(f"roi.{r}.{c}") for c in "xywh"]) for r in ROI_REGIONS],
            axis=1,
        ),
        best=best,
        best_score=best_score,
    )


def activations_of(x: np.ndarray) -> np.ndarray:
    """The state to render from one row of estimates x (17,): NaN → neutral (0), activations
    clipped to [0, 1] and gaze_x to [-1, 1] (the ranges of ``contracts.md``).

    >>> x = np.full(17, np.nan); x[0], x[1], x[GAZE] = 1.2, -0.1, -1.5
    >>> activations_of(x)[[0, 1, 2, GAZE]].tolist()
    [1.0, 0.0, 0.0, -1.0]
    """
    a = np.nan_to_num(np.asarray(x, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    gaze = np.clip(a[GAZE], -1.0, 1.0)
    a = np.clip(a, 0.0, 1.0)
    a[GAZE] = gaze
    return a


@functools.cache
def face_scene() -> tuple[FaceModel, FaceScene]:
    """The face model and its rendering scene, built once per process."""
    face = build_face_model()
    texture = procedural_texture(face.mesh, np.random.default_rng(0), size=TEXTURE_SIZE)
    return face, FaceScene.from_mesh(face.mesh, texture)


class FaceRenderer:
    """Renders the face panel for a row of estimates, reusing the last image when the state
    repeats (as it does through a stretch of lost frames)."""

    def __init__(self, size: tuple[int, int]) -> None:
        self.face, self.scene = face_scene()
        self.camera = Camera(*size)
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 BGR render of the static response to the estimates ``x`` (17,)."""
        a = activations_of(x)
        if self._last is None or not np.array_equal(self._last[0], a):
            displacement = static_response(self.face, a)  # K u = F a (paper eq. 1, static)
            image = render(
                self.scene,
                displacement,
                float(a[GAZE]),
                Pose(),
                Light(),
                self.camera,
                supersample=1,
            )
            self._last = (a, image)
        return self._last[1].copy()


@dataclass(frozen=True)
class Style:
    """Line widths and text sizes for a panel of a given height (tuned at 240 rows)."""

    height: int

    @property
    def thickness(self) -> int:
        return max(2, round(self.height / 120))

    @property
    def line(self) -> int:
        """Text line height, pixels."""
        return max(7, round(self.height / 20))

    @property
    def font_scale(self) -> float:
        """FONT_HERSHEY_PLAIN scale whose capitals fill about 70 % of a text line."""
        (_, capital), _ = cv2.getTextSize("H", cv2.FONT_HERSHEY_PLAIN, 1.0, 1)
        return 0.7 * self.line / capital

    def text(
        self, image: np.ndarray, text: str, origin: tuple[int, int], colour: tuple[int, int, int]
    ) -> None:
        """Text with a one-pixel dark outline, legible over skin and background alike.

        (The outline is the text stamped at the 4 neighbouring offsets: a thicker stroke
        would also widen the glyph advance.)
        """
        x, y = origin
        for dx, dy in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            cv2.putText(
                image,
                text,
                (x + dx, y + dy),
                cv2.FONT_HERSHEY_PLAIN,
                self.font_scale,
                (0, 0, 0),
                1,
                cv2.LINE_AA,
            )
        cv2.putText(
            image, text, origin, cv2.FONT_HERSHEY_PLAIN, self.font_scale, colour, 1, cv2.LINE_AA
        )

    def text_width(self, text: str) -> int:
        (w, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_PLAIN, self.font_scale, 1)
        return int(w)


def draw_tracking(image: np.ndarray, frames: Frames, i: int, style: Style) -> None:
    """Draw frame ``i``'s ROI boxes, legend and status onto ``image`` (H, W, 3) in place."""
    h, w = image.shape[:2]
    t = style.thickness
    for k, region in enumerate(ROI_REGIONS):
        x, y, bw, bh = frames.rois[i, k]
        if not np.all(np.isfinite((x, y, bw, bh))) or bw <= 0 or bh <= 0:
            continue
        top_left = (round(x), round(y))
        bottom_right = (round(x + bw - 1), round(y + bh - 1))
        cv2.rectangle(image, top_left, bottom_right, REGION_COLOURS[region], t)
    for k, region in enumerate(ROI_REGIONS):
        action = frames.best[i, k] or "-"
        score = frames.best_score[i, k]
        value = f"{score:.2f}" if np.isfinite(score) else "-"
        style.text(
            image, f"{action} {value}", (2 * t, (k + 1) * style.line), REGION_COLOURS[region]
        )
    ok = bool(frames.success[i])
    confidence = frames.confidence[i]
    status = f"{'ok' if ok else 'LOST'} conf {confidence:.2f}"
    style.text(image, status, (2 * t, h - 2 * t - 1), OK_COLOUR if ok else LOST_COLOUR)
    if not ok:
        border = 3 * t
        cv2.rectangle(image, (0, 0), (w - 1, h - 1), LOST_COLOUR, 2 * border)


def gauge_bars(x: np.ndarray) -> list[tuple[str, list[tuple[float, str]]]]:
    """Each gauge's label and signed bars (fraction of the half width in [-1, 1], region
    whose colour it takes) for the estimates x (17,); NaN values give no bar.

    Paired muscles: the subject's right toward the image left (negative), the left toward the
    image right, as they appear in the image; an unpaired muscle gives a symmetric pair;
    gaze is one signed bar (+1, toward +x, fully right).

    >>> x = np.zeros(17); x[MUSCLE_NAMES.index("jaw_open")] = 0.5; x[GAZE] = -0.25
    >>> gauge_bars(x)[-2:]
    [('jaw', [(-0.5, 'mouth'), (0.5, 'mouth')]), ('gaze', [(-0.25, 'face')])]
    """
    index = {m: j for j, m in enumerate(MUSCLE_NAMES)}
    out: list[tuple[str, list[tuple[float, str]]]] = []
    for gauge in GAUGES:
        bars = []
        for muscles, region, sign in (
            (gauge.left, gauge.left_region, -1.0),
            (gauge.right, gauge.right_region, 1.0),
        ):
            value = float(np.mean([x[index[m]] for m in muscles]))
            if np.isfinite(value):
                bars.append((sign * float(np.clip(value, 0.0, 1.0)), region))
        out.append((gauge.label, bars))
    gaze = float(x[GAZE])
    out.append(("gaze", [(float(np.clip(gaze, -1.0, 1.0)), "face")] if np.isfinite(gaze) else []))
    return out


def draw_gauges(image: np.ndarray, x: np.ndarray, style: Style) -> None:
    """Bar gauges of the estimates x (17,) (see `gauge_bars`) at the panel's left, in place."""
    h, w = image.shape[:2]
    gauges = gauge_bars(x)
    label_w = max(style.text_width(label) for label, _ in gauges)
    half = max(8, w // 12)
    row_h = style.line
    x0, y0 = style.thickness, max(0, (h - row_h * len(gauges)) // 2)
    centre = x0 + label_w + 3 + half
    cv2.rectangle(
        image, (x0 - 1, y0 - 1), (centre + half + 1, y0 + row_h * len(gauges)), GAUGE_BACKGROUND, -1
    )
    for r, (label, bars) in enumerate(gauges):
        top = y0 + r * row_h + 1
        bottom = top + max(1, row_h - 3)
        style.text(image, label, (x0, bottom), (230, 230, 230))
        cv2.line(image, (centre, top), (centre, bottom), (160, 160, 160), 1)
        for fraction, region in bars:
            length = round(fraction * half)
            if length:
                step = 1 if length > 0 else -1  # the bar starts beside the centre line
                cv2.rectangle(
                    image,
                    (centre + step, top),
                    (centre + length, bottom),
                    REGION_COLOURS[region],
                    -1,
                )


def compose(
    frame: np.ndarray, frames: Frames, i: int, renderer: FaceRenderer, style: Style
) -> np.ndarray:
    """One preview frame (H, 2W, 3) uint8: the annotated input beside the tracked face."""
    left = frame.copy()
    draw_tracking(left, frames, i, style)
    right = renderer(frames.X[i])
    draw_gauges(right, frames.X[i], style)
    return np.concatenate([left, right], axis=1)


def write_overlay(
    video: Path, table: pd.DataFrame, model: TrackModel, overlay: Path, quiet: bool
) -> None:
    """Write the tracking preview of ``video`` to ``overlay`` (mp4v, written atomically).

    Parameters
    ----------
    video : Path
        The tracked video (re-read as a stream).
    table : pandas.DataFrame
        Its tracking table (one row per frame: success, confidence, x.*, score.*, roi.*).
    model : TrackModel
        The model it was tracked with (template names and regions).
    overlay : Path
        Output ``.mp4``: frames of 2W × H pixels at the input's frame rate.
    quiet : bool
        No progress bar.

    Raises
    ------
    FacetrackError
        The video does not give one frame per table row, or the file cannot be written.
    """
    source = open_video(video)
    frames = frames_of(table, model)
    renderer = FaceRenderer(source.size)
    style = Style(source.size[1])
    _write_preview(source, len(frames), 2, overlay, quiet,
                   lambda frame, i: compose(frame, frames, i, renderer, style))


def _write_preview(source: VideoSource, n: int, panels: int, overlay: Path, quiet: bool,
                   draw: Callable[[np.ndarray, int], np.ndarray]) -> None:
    """Re-read ``source`` and write ``draw(frame, i)`` (H, panels·W, 3) for each of its
    frames to ``overlay``; the video must give exactly ``n`` frames, one per table row."""
    video = source.path
    width, height = source.size
    i = 0
    with (
        progress(total=n, desc=f"overlay {Path(video).name}", quiet=quiet) as bar,
        VideoSink(overlay, source.fps, (panels * width, height), codec="mp4v") as sink,
    ):
        for batch, _ in source.batches(BATCH):
            for frame in batch:
                if i >= n:
                    raise FacetrackError(f"{video}: has more frames than its tracking table ({n})")
                sink.write(draw(frame, i))
                i += 1
            bar.update(len(batch))
        if i != n:
            raise FacetrackError(
                f"{video}: gave {i} frames on re-reading, its tracking table has {n}")


#: Box colours of the people of a several-person overlay (BGR), in the order given.
PERSON_COLOURS = ((80, 200, 255), (255, 160, 60), (120, 230, 120), (200, 120, 255),
                  (60, 220, 220), (230, 230, 230))


def draw_people(image: np.ndarray, people: dict[str, Frames], i: int, style: Style) -> None:
    """Draw frame ``i``'s face box of every person found in it, with their name and
    confidence, onto ``image`` (H, W, 3) in place; a person not found is listed as lost."""
    t = style.thickness
    face = ROI_REGIONS.index("face")
    for k, (name, frames) in enumerate(people.items()):
        colour = PERSON_COLOURS[k % len(PERSON_COLOURS)]
        ok = bool(frames.success[i])
        style.text(image, f"{name} {'ok' if ok else 'LOST'} {frames.confidence[i]:.2f}",
                   (2 * t, (k + 1) * style.line), colour if ok else LOST_COLOUR)
        x, y, bw, bh = frames.rois[i, face]
        if not ok or not np.all(np.isfinite((x, y, bw, bh))) or bw <= 0 or bh <= 0:
            continue
        cv2.rectangle(image, (round(x), round(y)), (round(x + bw - 1), round(y + bh - 1)),
                      colour, t)
        style.text(image, name, (round(x), max(style.line, round(y) - t)), colour)


def write_people_overlay(
    video: Path, tables: dict[str, pd.DataFrame], models: dict[str, TrackModel], overlay: Path,
    quiet: bool,
) -> None:
    """Write the preview of several people tracked in ``video`` to ``overlay`` (mp4v,
    atomic): the input with every person's face box and name, then each person's tracked
    face model with its gauges, side by side ((1 + P)·W × H pixels).

    Raises
    ------
    FacetrackError
        The video does not give one frame per table row, or the file cannot be written.
    """
    source = open_video(video)
    people = {name: frames_of(table, models[name]) for name, table in tables.items()}
    renderer = FaceRenderer(source.size)
    height = source.size[1]
    style = Style(height)
    corner = (2 * style.thickness, height - 2 * style.thickness - 1)

    def draw(frame: np.ndarray, i: int) -> np.ndarray:
        left = frame.copy()
        draw_people(left, people, i, style)
        panels = [left]
        for k, (name, frames) in enumerate(people.items()):
            face = renderer(frames.X[i])
            draw_gauges(face, frames.X[i], style)
            style.text(face, name, corner, PERSON_COLOURS[k % len(PERSON_COLOURS)])
            panels.append(face)
        return np.concatenate(panels, axis=1)

    _write_preview(source, len(next(iter(people.values()))), 1 + len(people), overlay, quiet,
                   draw)
