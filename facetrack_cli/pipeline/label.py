"""``facetrack label``: a labels folder for ``facetrack train`` from a user's own footage.

The user names a few frames of a video (by number or time) or a few photos and the facial
action each shows; this writes those frames as PNGs and ``labels.csv`` in the contract of
:func:`facetrack_cli.io.labels.read_labels`: the expression, its activations from the
library (:data:`~facetrack_cli.fem.expressions.LIBRARY`, scaled by an optional intensity), and
the five region boxes, found by :mod:`facetrack_cli.match.detect` and placed from the eyes so
that every frame's boxes have the same shape relative to them. ``--roi`` overrides a box.

The neutral frame is required (``train`` takes it as the canonical face) and comes first: in
frames where the eye cascade misses the eyes (closed eyes), its eye band is matched instead.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.fem.expressions import LIBRARY
from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.io.atomic import atomic_dir, atomic_path
from facetrack_cli.io.labels import LABELS_FILE, MAX_LABEL_ROWS, REGIONS, ROI_FIELDS, parse_box
from facetrack_cli.io.video import IMAGE_SUFFIXES, open_video
from facetrack_cli.limits import read_text, shown
from facetrack_cli.match.detect import (
    Box,
    Eyes,
    FaceFinder,
    band_score,
    match_eyes,
    region_boxes,
)
from facetrack_cli.progress import progress

#: Most bytes of a ``--keyframes`` file: 1 MiB holds far more rows than a labels folder may
#: (each row labels one frame, at most ``MAX_LABEL_ROWS``).
MAX_KEYFRAMES_BYTES = 1 << 20
#: Largest frame number a label may name: no video has a billionth frame (115 days at
#: 100 frames/s), and a number of thousands of digits is refused before it is converted.
MAX_FRAME = 10**9
#: Colours (BGR) of the region boxes on the contact sheet.
SHEET_COLOURS = {
    "brows": (0, 200, 255),
    "eye_l": (0, 255, 0),
    "eye_r": (255, 160, 0),
    "mouth": (255, 0, 255),
    "face": (0, 0, 255),
}
SHEET_TILE_WIDTH = 320
SHEET_COLUMNS = 4


@dataclass(frozen=True)
class LabelSpec:
    """One labeled frame as the user gave it.

    Attributes
    ----------
    kind : {"frame", "time", "image"}
    where : int, float or str
        Frame number, time in seconds or image file name (in the source folder).
    expression : str
        A :data:`~facetrack_cli.fem.expressions.LIBRARY` name, or :data:`MEASURED` (none
        given: the frame's activations are measured against the neutral frame).
    intensity : float
        Scale of the expression's activations, in (0, 1].
    origin : str
        Where it was given, for messages: ``--frame 43=neutral`` or ``keys.csv line 3``.
    """

    kind: str
    where: int | float | str
    expression: str
    intensity: float
    origin: str


@dataclass(frozen=True)
class RoiOverride:
    """``--roi REGION=x,y,w,h@FRAME``: one box of one labeled frame (or image name)."""

    region: str
    box: Box
    key: int | str
    origin: str


@dataclass
class LabeledFrame:
    """A labeled frame, its boxes and how they were found."""

    spec: LabelSpec
    key: int | str  # frame index, or the image's name
    image: np.ndarray  # (H, W, 3) uint8 BGR
    boxes: dict[str, Box] = field(default_factory=dict)
    found: str = ""
    #: (k,) activations measured by the analysis (a label that names no expression)
    measured: np.ndarray | None = None
    #: the eye centres its boxes were placed from
    eyes: Eyes | None = None

    @property
    def place(self) -> str:
        """``frame 43`` or ``image grin.jpg``, for messages."""
        return f"frame {self.key}" if isinstance(self.key, int) else f"image {self.key}"


@dataclass(frozen=True)
class LabelResult:
    frames: list[LabeledFrame]
    summary: str


_SPEC = re.compile(r"^(?P<where>[^=]+?)(?:=(?P<expression>[A-Za-z0-9_]+)"
                   r"(?::(?P<intensity>[^:]+))?)?$")
#: The expression of a label that names none: ``--frame N`` alone.
MEASURED = "measured"


def parse_spec(kind: str, text: str) -> LabelSpec:
    """A ``--frame N[=EXPR[:I]]``, ``--time T[=EXPR[:I]]`` or ``--image NAME[=EXPR[:I]]``
    value; without an expression the frame's activations are measured (:data:`MEASURED`).

    >>> spec = parse_spec("frame", "55=mouth_open:0.7")
    >>> spec.where, spec.expression, spec.intensity
    (55, 'mouth_open', 0.7)
    >>> parse_spec("frame", "80").expression
    'measured'
    """
    origin = f"--{kind} {text}"
    match = _SPEC.match(text.strip())
    if match is None:
        raise UsageProblem(f"{origin}: expected {kind.upper()}[=EXPRESSION[:INTENSITY]]")
    intensity = match["intensity"]
    return _spec(kind, match["where"].strip(), match["expression"] or MEASURED, intensity,
                 origin, UsageProblem)


def _spec(kind: str, where_text: str, expression: str, intensity_text: str | None, origin: str,
          error: type[FacetrackError]) -> LabelSpec:
    where: int | float | str = where_text
    if kind == "frame":
        if not re.fullmatch(r"\d+", where_text):
            raise error(f"{origin}: frame {shown(where_text)} is not a frame number (0, 1, ...)")
        if len(where_text.lstrip("0")) > len(str(MAX_FRAME)) or int(where_text) > MAX_FRAME:
            raise error(f"{origin}: frame {shown(where_text)} is past {MAX_FRAME:,}, the last "
                        "frame a label may name")
        where = int(where_text)
    elif kind == "time":
        try:
            where = float(where_text)
        except ValueError:
            raise error(f"{origin}: time {shown(where_text)} is not a number of seconds") from None
        if not (math.isfinite(where) and where >= 0):
            raise error(f"{origin}: time {shown(where_text)} is not a time ≥ 0 s")
    if expression not in LIBRARY and expression != MEASURED:
        raise error(f"{origin}: unknown expression {shown(expression)} "
                    f"(known: {', '.join(sorted(LIBRARY))})")
    intensity = 1.0
    if intensity_text:
        try:
            intensity = float(intensity_text)
        except ValueError:
            raise error(f"{origin}: intensity {shown(intensity_text)} is not a number") from None
        if not 0.0 < intensity <= 1.0:
            raise error(f"{origin}: intensity {shown(intensity_text)} is outside (0, 1]")
    return LabelSpec(kind, where, expression, intensity, origin)


def read_keyframes(path: Path) -> list[LabelSpec]:
    """Labels from a CSV with a ``frame`` or ``time`` column, ``expression`` and optionally
    ``intensity`` (empty = 1); refusals name the file and line (the header is line 1)."""
    try:
        text = read_text(path, MAX_KEYFRAMES_BYTES, "a keyframe file")
    except (OSError, UnicodeDecodeError) as e:
        raise FacetrackError(f"{path}: cannot read as UTF-8 text ({e})") from None
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        records = ((reader.line_num, [c.strip() for c in r]) for r in reader)
        rows = [(line, cells) for line, cells in records if any(cells)]
        if len(rows) > MAX_LABEL_ROWS + 1:
            raise FacetrackError(f"{path}: {len(rows) - 1:,} keyframe rows, more than the "
                                 f"{MAX_LABEL_ROWS:,} labels a folder may hold")
    except csv.Error as e:
        raise FacetrackError(f"{path} line {reader.line_num}: malformed CSV ({e})") from None
    if not rows:
        raise FacetrackError(
            f"{path}: empty (expected a header: frame|time, expression[, intensity])")
    header = rows[0][1]
    kinds = [k for k in ("frame", "time") if k in header]
    if len(kinds) != 1 or "expression" not in header:
        raise FacetrackError(f"{path} line 1: expected columns frame or time (one of them), "
                             f"expression[, intensity]; got {', '.join(header)}")
    kind = kinds[0]
    where, expression = header.index(kind), header.index("expression")
    intensity = header.index("intensity") if "intensity" in header else None
    specs = []
    for line, cells in rows[1:]:
        if len(cells) != len(header):
            raise FacetrackError(f"{path} line {line}: {len(cells)} fields, but the header has "
                                 f"{len(header)}")
        specs.append(_spec(kind, cells[where], cells[expression],
                           cells[intensity] if intensity is not None else None,
                           f"{path} line {line}", FacetrackError))
    if not specs:
        raise FacetrackError(f"{path}: no keyframe rows (only a header)")
    return specs


def parse_roi(text: str) -> RoiOverride:
    """A ``--roi REGION=x,y,w,h@FRAME`` value (FRAME: a frame number or an image name).

    >>> parse_roi("mouth=120,140,60,30@43").box
    (120.0, 140.0, 60.0, 30.0)
    """
    origin = f"--roi {text}"
    match = re.fullmatch(r"([^@]+)@(.+)", text.strip())
    if match is None or "=" not in match.group(1):
        raise UsageProblem(f"{origin}: expected REGION=x,y,w,h@FRAME")
    box, key = match.groups()
    region, (x, y, w, h) = parse_box(box, origin)
    return RoiOverride(region, (x, y, w, h), int(key) if key.isdigit() else key, origin)


def _load_video_frames(source: Path, specs: Sequence[LabelSpec], quiet: bool) -> list[LabeledFrame]:
    """Decode ``source`` once, keeping the labeled frames: frames by number, times by the
    frame whose timestamp is nearest."""
    if any(s.kind == "image" for s in specs):
        raise UsageProblem(f"{source}: --image labels photos of a folder; a video takes "
                           "--frame, --time or --keyframes")
    video = open_video(source)
    wanted = {int(s.where) for s in specs if s.kind == "frame"}
    times = [s for s in specs if s.kind == "time"]
    last_wanted = max(wanted, default=-1)
    kept: dict[int, np.ndarray] = {}
    nearest: dict[int, tuple[float, int]] = {}  # spec index → (|Δt|, frame)
    frame = -1
    last_time = -math.inf
    bar = progress(total=video.frame_count, desc=source.name, quiet=quiet)
    for batch, stamps in video.batches(16):
        for image, t in zip(batch, stamps, strict=True):
            frame += 1
            last_time = float(t)
            for i, spec in enumerate(times):
                gap = abs(float(t) - float(spec.where))
                if i not in nearest or gap < nearest[i][0]:
                    nearest[i] = (gap, frame)
            needed = wanted | {nearest[i][1] for i in range(len(times))}
            if frame in needed:
                kept[frame] = image.copy()
            kept = {k: v for k, v in kept.items() if k in needed}
        bar.update(len(batch))
        if frame >= last_wanted and all(last_time > float(s.where) for s in times):
            break
    bar.close()
    n = frame + 1
    frames: list[LabeledFrame] = []
    for spec in specs:
        if spec.kind == "frame":
            index = int(spec.where)
            if index >= n:
                ended = video.shortfall()
                why = (f"the video has {n} frames, 0–{n - 1}" if ended is None else
                       str(ended).removeprefix(f"{source}: "))
                raise FacetrackError(f"{source}: {spec.origin}: frame {index} is past the end "
                                     f"({why})")
        else:
            index = nearest[times.index(spec)][1]
            if float(spec.where) > last_time + 0.5 / video.fps:
                raise FacetrackError(f"{source}: {spec.origin}: time {spec.where:g} s is past the "
                                     f"end (the last frame is at {last_time:.3f} s)")
        frames.append(LabeledFrame(spec, index, kept[index]))
    return frames


def _load_images(source: Path, specs: Sequence[LabelSpec]) -> list[LabeledFrame]:
    """The photos named by ``--image`` in the folder ``source``, all of one size."""
    if any(s.kind != "image" for s in specs):
        raise UsageProblem(f"{source}: a folder of photos is labeled with --image NAME=EXPRESSION")
    frames: list[LabeledFrame] = []
    for spec in specs:
        path = source / str(spec.where)
        if path.suffix.lower() not in IMAGE_SUFFIXES or not path.is_file():
            raise FacetrackError(f"{source}: {spec.origin}: no image '{spec.where}' in the folder")
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise FacetrackError(f"{path}: not an image OpenCV can read")
        if frames and image.shape != frames[0].image.shape:
            first = frames[0]
            raise FacetrackError(
                f"{path}: {image.shape[1]}x{image.shape[0]}, but {first.key} is "
                f"{first.image.shape[1]}x{first.image.shape[0]} (train needs one size)")
        frames.append(LabeledFrame(spec, str(spec.where), image))
    return frames


def _check_labels(source: Path, frames: Sequence[LabeledFrame],
                  rois: Sequence[RoiOverride]) -> None:
    seen: dict[int | str, LabeledFrame] = {}
    for f in frames:
        if f.key in seen:
            raise FacetrackError(f"{source}: {f.place} is labeled twice ({seen[f.key].spec.origin} "
                                 f"and {f.spec.origin})")
        seen[f.key] = f
    if not any(f.spec.expression == "neutral" for f in frames):
        raise UsageProblem(f"{source}: no neutral frame (label one, e.g. --frame N=neutral: "
                           "train takes it as the canonical face)")
    given: set[tuple[str, int | str]] = set()
    for roi in rois:
        if roi.key not in seen:
            raise UsageProblem(f"{roi.origin}: {roi.key} is not a labeled frame")
        if (roi.region, roi.key) in given:
            raise UsageProblem(f"{roi.origin}: {roi.region} of {roi.key} is given twice")
        given.add((roi.region, roi.key))
        h, w = seen[roi.key].image.shape[:2]
        x, y, bw, bh = roi.box
        if x + bw > w or y + bh > h:
            raise UsageProblem(f"{roi.origin}: the box runs outside the {w}x{h} image")


def _centre(box: Box) -> np.ndarray:
    x, y, w, h = box
    return np.array([x + w / 2, y + h / 2])


def _find_boxes(source: Path, frames: list[LabeledFrame], rois: Sequence[RoiOverride],
                quiet: bool, face: int | None = None) -> None:
    """Fill each frame's boxes: from the eyes (cascade, or the neutral frame's eye band),
    then the ``--roi`` overrides. ``face``: the frames show several people, and the labels
    are for the ``face``-th from the left (1-based, :meth:`~facetrack_cli.match.detect.
    FaceFinder.people`); without it a frame with several is refused."""
    finder = FaceFinder()
    order = sorted(range(len(frames)), key=lambda i: frames[i].spec.expression != "neutral")
    reference: tuple[np.ndarray, Eyes] | None = None
    for i in progress(order, desc="detect", quiet=quiet):
        f = frames[i]
        given = {r.region: r.box for r in rois if r.key == f.key}
        grey = cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY)
        hint = f"(give its boxes with --roi REGION=x,y,w,h@{f.key})"
        if "eye_l" in given and "eye_r" in given:
            eyes, f.found = Eyes(_centre(given["eye_l"]), _centre(given["eye_r"])), "eyes by --roi"
        else:
            if "face" in given:
                faces = [given["face"]]
                cascade = finder.eyes_in(grey, faces[0])
            else:
                faces, hit = finder.find(grey)
                cascade = None if hit is None else hit[1]
                people = finder.people(grey, faces) if faces else []
                if face is not None:
                    if face > len(people):
                        raise FacetrackError(
                            f"{source}: {f.place}: --face {face}: {len(people)} face(s) with "
                            f"both eyes found {hint}")
                    chosen, cascade = people[face - 1]
                    faces = [chosen]
                elif len(people) > 1:
                    raise FacetrackError(
                        f"{source}: {f.place}: {len(people)} faces found; choose whose "
                        f"label it is with --face N (1 = leftmost) or --roi "
                        f"face=x,y,w,h@{f.key}")
            if not faces:
                raise FacetrackError(f"{source}: {f.place} ({f.spec.expression}): no face found "
                                     f"{hint}")
            # the cascade's pair or the neutral band's match, whichever agrees better with
            # the neutral look: the cascade alone paired an open eye with a closed one's
            # brow on the fixture take (blink_r), the band alone cannot follow scale
            choices = []
            if cascade is not None:
                score = -1.0 if reference is None else band_score(grey, cascade, *reference)
                choices.append((score, cascade, "eye cascade"))
            matched = None if reference is None else match_eyes(grey, faces, *reference)
            if matched is not None:
                choices.append((matched[1], matched[0], "neutral eye band"))
            if not choices:
                raise FacetrackError(f"{source}: {f.place} ({f.spec.expression}): a face but "
                                     f"no eyes found {hint}")
            score, eyes, how = max(choices, key=lambda c: c[0])
            f.found = how if reference is None else f"{how} (NCC {score:.2f} with neutral)"
        if reference is None:
            reference = (grey, eyes)
        f.eyes = eyes
        f.boxes = _inside(source, f, {**region_boxes(eyes), **given})


def _inside(source: Path, f: LabeledFrame, boxes: dict[str, Box]) -> dict[str, Box]:
    """Boxes cut to the image (``labels.csv`` boxes must lie inside it)."""
    h, w = f.image.shape[:2]
    out = {}
    for region, (x, y, bw, bh) in boxes.items():
        x0, y0 = max(0.0, x), max(0.0, y)
        x1, y1 = min(float(w), x + bw), min(float(h), y + bh)
        if x1 - x0 < 2 or y1 - y0 < 2:
            raise FacetrackError(f"{source}: {f.place}: the {region} box lies outside the image "
                                 f"(give it with --roi {region}=x,y,w,h@{f.key})")
        out[region] = (x0, y0, x1 - x0, y1 - y0)
    return out


def image_name(i: int, f: LabeledFrame) -> str:
    """``<order>_<expression>.png``: unique, and sorted as given."""
    return f"{i:02d}_{f.spec.expression}.png"


def labels_csv(frames: Sequence[LabeledFrame]) -> str:
    """``labels.csv``: image, expression, every ``a.*`` (library values × intensity), then the
    ``roi.<region>.x|y|w|h`` boxes (pixels, two decimals)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["image", "expression", *(f"a.{m}" for m in MUSCLE_NAMES),
                     *(f"roi.{r}.{c}" for r in REGIONS for c in ROI_FIELDS)])
    for i, f in enumerate(frames):
        if f.measured is not None:
            values = [f"{v:.6f}" for v in f.measured]
        else:
            action = LIBRARY[f.spec.expression]
            values = [f"{f.spec.intensity * action.get(m, 0.0):.6f}" for m in MUSCLE_NAMES]
        writer.writerow([
            image_name(i, f), "" if f.measured is not None else f.spec.expression, *values,
            *(f"{v:.2f}" for r in REGIONS for v in f.boxes[r]),
        ])
    return out.getvalue()


def _measure(source: Path, frames: Sequence[LabeledFrame]) -> None:
    """Each label that names no expression gets the activations the analysis of ``facetrack
    analyze`` measures against the neutral frame (:class:`~facetrack_cli.flow.direct.DirectFlow`,
    from the neutral frame and from the eyes found in the frame, the better fit kept)."""
    from facetrack_cli.pipeline.analyze import MIN_SCORE, Analysis

    neutral = next(f for f in frames if f.spec.expression == "neutral")
    grey = cv2.cvtColor(neutral.image, cv2.COLOR_BGR2GRAY)
    if neutral.eyes is None:
        raise FacetrackError(f"{source}: {neutral.place} (neutral): no face with both eyes "
                             "found, which the frames labeled without an expression are "
                             "measured against")
    analysis = Analysis(grey, neutral.eyes, f"{source}: {neutral.place}")
    for f in frames:
        if f.spec.expression != MEASURED:
            continue
        image = cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY)  # the neutral's size (checked)
        fit = analysis.flow.fit(image)
        if f.eyes is not None:  # the eyes its boxes were placed from
            retry = analysis.flow.fit(image, analysis.from_eyes(f.eyes))
            fit = retry if retry.score > fit.score else fit
        if fit.score < MIN_SCORE:
            raise FacetrackError(f"{source}: {f.place} ({f.spec.origin}): the analysis does "
                                 f"not explain it from the neutral frame (correlation "
                                 f"{fit.score:.2f}, under {MIN_SCORE}); name its expression")
        f.measured = fit.params.a.copy()
        f.found += f"; measured (correlation {fit.score:.3f})"


def contact_sheet(frames: Sequence[LabeledFrame]) -> np.ndarray:
    """(H, W, 3) uint8 BGR: every labeled frame with its boxes and caption, in a grid."""
    tiles = []
    for i, f in enumerate(frames):
        s = SHEET_TILE_WIDTH / f.image.shape[1]
        tile = cv2.resize(f.image, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        for region, (x, y, w, h) in f.boxes.items():
            corners = (round(x * s), round(y * s)), (round((x + w) * s), round((y + h) * s))
            cv2.rectangle(tile, *corners, SHEET_COLOURS[region], 1, cv2.LINE_AA)
        caption = f"{image_name(i, f)}  {f.place}"
        for colour, thickness in (((0, 0, 0), 3), ((255, 255, 255), 1)):  # outlined text
            cv2.putText(tile, caption, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, thickness,
                        cv2.LINE_AA)
        tiles.append(tile)
    height = max(t.shape[0] for t in tiles)
    columns = min(SHEET_COLUMNS, len(tiles))
    rows = math.ceil(len(tiles) / columns)
    sheet = np.full((rows * height, columns * SHEET_TILE_WIDTH, 3), 255, np.uint8)
    for i, tile in enumerate(tiles):
        r, c = divmod(i, columns)
        x = c * SHEET_TILE_WIDTH
        sheet[r * height:r * height + tile.shape[0], x:x + SHEET_TILE_WIDTH] = tile
    return sheet


def label(
    source: Path,
    output: Path,
    specs: Sequence[LabelSpec],
    rois: Sequence[RoiOverride] = (),
    sheet: Path | None = None,
    force: bool = False,
    quiet: bool = False,
    face: int | None = None,
) -> LabelResult:
    """Write the labels folder ``output`` (and the contact sheet ``sheet``) for ``specs``.

    Nothing is written unless every frame is found, labeled once and boxed. ``face``: the
    labels are for the ``face``-th person from the left of frames that show several
    (1-based); without it, a frame with several faces is refused.

    Raises
    ------
    UsageProblem
        No labels, no neutral frame, a non-empty ``output`` without ``force``, bad ``--roi``.
    FacetrackError
        A frame or time past the end, a frame labeled twice, no face or eyes found,
        several faces and no ``face`` (or fewer than ``face``).
    """
    if not specs:
        raise UsageProblem(f"{source}: nothing to label (give --frame, --time, --image or "
                           "--keyframes)")
    if output.exists() and (not output.is_dir() or any(output.iterdir())) and not force:
        raise UsageProblem(f"-o: {output} is not empty (use --force to replace it)")
    if sheet is not None and sheet.suffix.lower() != ".png":
        raise UsageProblem(f"--sheet: {sheet}: expected a .png file name")
    frames = _load_images(source, specs) if source.is_dir() else _load_video_frames(
        source, specs, quiet)
    _check_labels(source, frames, rois)
    if face is not None and face < 1:
        raise UsageProblem(f"--face: {face}: faces are counted from 1 (the leftmost)")
    _find_boxes(source, frames, rois, quiet, face)
    if any(f.spec.expression == MEASURED for f in frames):
        _measure(source, frames)
    # folders above the outputs (``-o me/labels --sheet me/labels.png``) are made only now
    # that every frame is boxed, so a refusal leaves nothing behind
    for target in (output, sheet):
        if target is not None:
            try:
                target.parent.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise FacetrackError(f"{target}: cannot create its folder ({e.strerror})") from None
    with atomic_dir(output, replace=force) as tmp:
        for i, f in enumerate(frames):
            if not cv2.imwrite(str(tmp / image_name(i, f)), f.image):
                raise FacetrackError(f"{output}: cannot write {image_name(i, f)}")
        (tmp / LABELS_FILE).write_text(labels_csv(frames), encoding="utf-8")
        if sheet is not None:
            with atomic_path(sheet) as sheet_tmp:
                if not cv2.imwrite(str(sheet_tmp), contact_sheet(frames)):
                    raise FacetrackError(f"{sheet}: cannot write")
    lines = [f"{image_name(i, f)}  {f.place}: {f.found}" for i, f in enumerate(frames)]
    return LabelResult(frames, "\n".join(lines))
