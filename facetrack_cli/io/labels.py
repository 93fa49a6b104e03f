"""The labeled training set: ``labels.csv`` beside its images (DESIGN.md "File contracts").

Columns of ``labels.csv`` (paper §3.1: example views for known muscle settings):

- ``image`` — path of the image relative to the folder (``/`` or ``\\`` separators); absolute
  paths and ``..`` escapes are refused, the same image may not be listed twice;
- ``expression`` (optional) — a facial-action library name, which supplies the row's
  activations;
- ``a.<muscle>`` — activations; a value overrides or adds to the expression's, an empty cell
  keeps it (without an expression an empty cell is an error); muscles with no column are 0
  unless the expression sets them;
- ``roi.<region>.x|y|w|h`` — boxes in pixels (top-left corner and size), inside the image;
- ``template`` (optional) — 1 (the default) where the frame's appearance also gives
  templates, 0 where the frame only trains the networks (``facetrack synth``'s mixtures of
  actions, or every k-th frame of a take);
- ``view`` (optional) — the name of the head view the frame shows (``front``, ``yaw+20``, …;
  empty or absent: the first view named in the file, else ``front``). Each view gets its own
  templates and networks (``facetrack train``); the first view named is the reference whose
  neutral frame defines the canonical face;
- ``pose.yaw``, ``pose.pitch`` (optional) — the head's turn in the frame, degrees (signs as
  ``truth.csv``); with several views they train the head-pose estimate and are required;
- any other column is ignored.

Every refusal is a :class:`FacetrackError` naming ``labels.csv`` and the CSV line (the header
is line 1, the first data row line 2), with exit status 1; a folder that does not exist is a
:class:`UsageProblem` (exit status 2). The file's size, its rows and columns and each image's
size (read from its header before it is decoded) are bounded by the ``MAX_*`` limits below.
"""

from __future__ import annotations

import csv
import io
import math
import os
import posixpath
import re
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath

import cv2
import numpy as np

from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.limits import read_text, shown

REGIONS = ("brows", "eye_l", "eye_r", "mouth", "face")
ROI_FIELDS = ("x", "y", "w", "h")
LABELS_FILE = "labels.csv"
POSE_COLUMNS = ("pose.yaw", "pose.pitch")
#: The view of rows that name none, when no row names one.
DEFAULT_VIEW = "front"
#: Largest head turn a label may state, degrees (beyond it a face shows only one side).
MAX_POSE_DEGREES = 90.0
#: Most bytes ``labels.csv`` may hold (8 MiB, some 20,000 rows of the columns synth writes:
#: 14 times a views take's). Its cells are held as Python strings while it is checked, at
#: up to 25 times their bytes.
MAX_LABELS_BYTES = 8 << 20
#: Most label rows (each an image decoded when the folder is read): 35 times the 1,428
#: labels ``synth`` renders by default.
MAX_LABEL_ROWS = 50_000
#: Most columns of ``labels.csv``: synth writes 43, and other columns are ignored.
MAX_LABEL_COLUMNS = 1_000
#: Longest side of a labeled image, in pixels (an 8K frame is 7,680 wide): read from the
#: file's header before the image is decoded, so that no image decodes to more than
#: 8192² pixels (200 MB in colour).
MAX_IMAGE_SIDE = 8192


@dataclass
class LabelSet:
    """Labeled example images with their activations and regions of interest.

    Attributes
    ----------
    folder : Path
        The labels folder.
    images : list of Path
        Image files, in ``labels.csv`` order (N of them).
    activations : np.ndarray
        (N, k) float64 activations, columns in the order of ``muscles``.
    rois : dict of str to np.ndarray
        Region → (N, 4) float64 boxes ``x, y, w, h`` in pixels. Regions without ROI columns
        are absent when ROIs are not required.
    expressions : list of str or None
        Each row's library expression, None where the row gives none.
    muscles : list of str
        The k muscle names of the activation columns.
    sizes : list of tuple of int
        Each image's ``(width, height)`` in pixels.
    templates : np.ndarray
        (N,) bool: whether each frame's appearance also gives templates (the ``template``
        column; all True without it).
    views : list of str
        Each row's view name (the ``view`` column; see the module docstring).
    poses : np.ndarray
        (N, 2) float64 head yaw and pitch in degrees (the ``pose.*`` columns), NaN without
        them.
    grey : list of np.ndarray
        Each image's (H, W) uint8 grey levels as :func:`read_labels` decoded them (it
        decodes every image to check it), so that :meth:`grey_image` does not decode it
        again; empty for a set built otherwise.
    """

    folder: Path
    images: list[Path]
    activations: np.ndarray
    rois: dict[str, np.ndarray]
    expressions: list[str | None]
    muscles: list[str]
    sizes: list[tuple[int, int]]
    templates: np.ndarray
    views: list[str] = field(default_factory=list)
    poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    grey: list[np.ndarray] = field(default_factory=list, repr=False)

    @property
    def view_names(self) -> list[str]:
        """The distinct views in order of first appearance (the first is the reference)."""
        return list(dict.fromkeys(self.views))

    def load_image(self, i: int, gray: bool = True) -> np.ndarray:
        """Image ``i`` as float32 in 0–255: (H, W) grey, or (H, W, 3) BGR if ``gray`` is False.

        Grey is ``cv2.cvtColor(BGR2GRAY)`` of the 8-bit image, the conversion the tracker
        applies to video frames, so templates and frames match.
        """
        if gray:
            return self.grey_image(i).astype(np.float32)
        return self._decode(i).astype(np.float32)

    def grey_image(self, i: int) -> np.ndarray:
        """Image ``i``'s (H, W) uint8 grey levels (:meth:`load_image`'s, before the cast):
        the one :func:`read_labels` kept, else the file decoded now."""
        if i < len(self.grey):
            return self.grey[i]
        return cv2.cvtColor(self._decode(i), cv2.COLOR_BGR2GRAY)

    def _decode(self, i: int) -> np.ndarray:
        path = self.images[i]
        problem = image_problem(path)
        if problem:
            raise FacetrackError(f"{path}: {problem}")
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise FacetrackError(f"{path}: not an image OpenCV can read")
        return image


def parse_box(text: str, origin: str) -> tuple[str, tuple[float, float, float, float]]:
    """A region's box ``REGION=x,y,w,h`` in pixels, as ``label --roi`` and ``analyze --roi``
    give it; ``origin`` (the option as typed) names it in a UsageProblem.

    >>> parse_box("mouth=120,140,60,30", "--roi")
    ('mouth', (120.0, 140.0, 60.0, 30.0))
    """
    match = re.fullmatch(r"([a-z_]+)=(.+)", text.strip())
    if match is None:
        raise UsageProblem(f"{origin}: expected REGION=x,y,w,h")
    region, numbers = match.groups()
    if region not in REGIONS:
        raise UsageProblem(f"{origin}: unknown region '{region}' (regions: {', '.join(REGIONS)})")
    try:
        x, y, w, h = (float(v) for v in numbers.split(","))
    except ValueError:
        raise UsageProblem(f"{origin}: expected four numbers x,y,w,h") from None
    if not all(math.isfinite(v) for v in (x, y, w, h)) or w <= 0 or h <= 0 or x < 0 or y < 0:
        raise UsageProblem(f"{origin}: the box needs x, y ≥ 0 and w, h > 0")
    return region, (x, y, w, h)


def image_size(path: Path) -> tuple[int, int] | None:
    """An image file's (width, height) in pixels from its header, without decoding it
    (Pillow reads the headers of PNG, JPEG, BMP, TIFF, WebP and others); None where the
    file is not an image Pillow knows.

    Raises
    ------
    PIL.Image.DecompressionBombError
        The header states more than twice Pillow's own bound on pixels.
    """
    from PIL import Image

    try:
        with warnings.catch_warnings():  # its warning of large images: refused by callers
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(path) as image:
                return image.size
    except (OSError, ValueError, SyntaxError, EOFError):  # Pillow: not an image it reads
        return None


def image_problem(path: Path) -> str | None:
    """Why the image at ``path`` must not be decoded (more than :data:`MAX_IMAGE_SIDE`
    pixels a side, or a size no header states), or None."""
    from PIL import Image

    try:
        size = image_size(path)
    except Image.DecompressionBombError:
        return (f"over {2 * (Image.MAX_IMAGE_PIXELS or 0):,} pixels (a labeled image has "
                f"at most {MAX_IMAGE_SIDE} a side)")
    if size is None:
        if cv2.haveImageReader(str(path)):
            return "an image whose size cannot be read before decoding it (use PNG or JPEG)"
        return "not an image OpenCV can read"
    if max(size) > MAX_IMAGE_SIDE:
        return (f"{size[0]}x{size[1]} pixels (a labeled image has at most {MAX_IMAGE_SIDE} "
                "a side)")
    return None


class _Table:
    """Where refusals point: labels.csv and a line number."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def error(self, line: int, problem: str) -> FacetrackError:
        return FacetrackError(f"{self.path} line {line}: {problem}")


def read_labels(
    folder: str | os.PathLike[str],
    muscle_names: Sequence[str],
    library: Mapping[str, Mapping[str, float]] | None = None,
    regions: Sequence[str] = REGIONS,
    require_rois: bool = True,
) -> LabelSet:
    """Read and check a labels folder.

    Parameters
    ----------
    folder : path-like
        Folder holding ``labels.csv`` and the images.
    muscle_names : sequence of str
        The k muscles, in activation-column order; ``a.*`` columns must name one of them.
    library : mapping, optional
        Expression name → {muscle: activation}; needed if any row names an expression.
    regions : sequence of str
        ROI regions to read (``roi.<region>.*`` columns of other regions are refused).
    require_rois : bool
        Refuse a ``labels.csv`` without the ROI columns of every region.

    Returns
    -------
    LabelSet

    Raises
    ------
    UsageProblem
        ``folder`` does not exist or is not a folder.
    FacetrackError
        Any defect of ``labels.csv`` or its images (see the module docstring).
    """
    root = Path(folder)
    if not root.is_dir():
        problem = "is not a folder" if root.exists() else "no such labels folder"
        raise UsageProblem(f"{root}: {problem}")
    muscles = list(muscle_names)
    if len(set(muscles)) != len(muscles):
        raise ValueError("muscle_names must be unique")
    table = _Table(root / LABELS_FILE)
    rows = _csv_rows(table)
    header, lines = rows[0], rows[1:]
    columns = _check_header(table, header[1], muscles, regions, require_rois)
    if not lines:
        raise FacetrackError(f"{table.path}: no label rows (only a header)")
    return _parse_rows(table, root, header[1], lines, columns, muscles, library)


def _csv_rows(table: _Table) -> list[tuple[int, list[str]]]:
    """(line number, stripped cells) of every non-blank CSV record; the header first."""
    path = table.path
    if not path.is_file():
        raise FacetrackError(f"{path}: not found (a labels folder holds {LABELS_FILE})")
    try:
        text = read_text(path, MAX_LABELS_BYTES, f"a {LABELS_FILE}")
    except UnicodeDecodeError as e:
        raise FacetrackError(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") from e
    except OSError as e:
        raise FacetrackError(f"{path}: cannot read ({e.strerror or e})") from e
    reader = csv.reader(io.StringIO(text, newline=""))
    rows = []
    try:
        for record in reader:
            if len(record) > MAX_LABEL_COLUMNS:
                raise table.error(reader.line_num, f"{len(record):,} fields, more than the "
                                                   f"{MAX_LABEL_COLUMNS:,} columns allowed")
            cells = [cell.strip() for cell in record]
            if any(cells):
                rows.append((reader.line_num, cells))
            if len(rows) > MAX_LABEL_ROWS + 1:
                raise table.error(reader.line_num, f"more than {MAX_LABEL_ROWS:,} label rows")
    except csv.Error as e:
        raise table.error(reader.line_num, f"malformed CSV ({e})") from e
    if not rows:
        raise FacetrackError(f"{path}: empty file (expected a header line and label rows)")
    return rows


@dataclass
class _Columns:
    """Indices of the meaningful columns of labels.csv."""

    image: int
    expression: int | None
    activations: dict[int, int]  # muscle index → column index
    rois: dict[str, list[int]]  # region → column indices of x, y, w, h
    template: int | None
    view: int | None = None
    pose: tuple[int, int] | None = None  # columns of pose.yaw, pose.pitch


def _check_header(
    table: _Table,
    header: list[str],
    muscles: list[str],
    regions: Sequence[str],
    require_rois: bool,
) -> _Columns:
    def error(problem: str) -> FacetrackError:
        return table.error(1, problem)

    seen: set[str] = set()
    for name in header:
        if name in seen:
            raise error(f"column '{name}' appears twice")
        seen.add(name)
    if "image" not in header:
        raise error("no 'image' column")
    activations = {}
    roi_found: dict[str, dict[str, int]] = {region: {} for region in regions}
    for j, name in enumerate(header):
        if name.startswith("a."):
            if name[2:] not in muscles:
                raise error(f"unknown muscle column '{name}' (muscles: {', '.join(muscles)})")
            activations[muscles.index(name[2:])] = j
        elif name.startswith("roi."):
            parts = name.split(".")
            if len(parts) != 3 or parts[1] not in roi_found or parts[2] not in ROI_FIELDS:
                raise error(
                    f"unknown ROI column '{name}' (expected roi.<region>.x|y|w|h with region "
                    f"one of {', '.join(regions)})"
                )
            roi_found[parts[1]][parts[2]] = j
    rois = {}
    absent = []
    for region, found in roi_found.items():
        if not found:
            absent.append(region)
            continue
        missing = [f"roi.{region}.{f}" for f in ROI_FIELDS if f not in found]
        if missing:
            raise error(f"missing ROI column(s) {', '.join(missing)}")
        rois[region] = [found[f] for f in ROI_FIELDS]
    if absent and require_rois:
        raise error(
            f"no ROI columns for {', '.join(absent)} (roi.<region>.x|y|w|h); the ROIs are "
            "needed unless the images come from `facetrack synth`, which writes them"
        )
    expression = header.index("expression") if "expression" in header else None
    template = header.index("template") if "template" in header else None
    view = header.index("view") if "view" in header else None
    pose_found = [name in header for name in POSE_COLUMNS]
    if any(pose_found) and not all(pose_found):
        raise error(f"{' and '.join(POSE_COLUMNS)} come together; only "
                    f"{POSE_COLUMNS[pose_found.index(True)]} is given")
    pose = (header.index(POSE_COLUMNS[0]), header.index(POSE_COLUMNS[1])) if all(pose_found) \
        else None
    return _Columns(header.index("image"), expression, activations, rois, template, view, pose)


def _image_path(table: _Table, line: int, cell: str) -> str:
    """The image's path relative to the folder, normalized; refuses escapes."""
    if not cell:
        raise table.error(line, "empty 'image' cell")
    if PurePosixPath(cell).is_absolute() or PureWindowsPath(cell).anchor:
        raise table.error(line, f"absolute image path '{cell}' (paths are relative to the folder)")
    relative = posixpath.normpath(cell.replace("\\", "/"))
    if relative == ".." or relative.startswith("../"):
        raise table.error(line, f"image path '{cell}' points outside the labels folder")
    return relative


def _number(table: _Table, line: int, column: str, cell: str) -> float:
    try:
        value = float(cell)
    except ValueError:
        raise table.error(line, f"{column} = '{cell}' is not a number") from None
    if not math.isfinite(value):
        raise table.error(line, f"{column} = '{cell}' is not a finite number")
    return value


def _row_activations(
    table: _Table,
    line: int,
    cells: list[str],
    header: list[str],
    columns: _Columns,
    muscles: list[str],
    library: Mapping[str, Mapping[str, float]] | None,
) -> tuple[str | None, np.ndarray]:
    """The row's expression (or None) and its (k,) activations: library values, then a.*."""
    expression = cells[columns.expression] if columns.expression is not None else ""
    a = np.zeros(len(muscles))
    if expression:
        if library is None or expression not in library:
            known = ", ".join(sorted(library)) if library else "none"
            raise table.error(line, f"unknown expression '{expression}' (known: {known})")
        for muscle, value in library[expression].items():
            if muscle not in muscles:
                raise ValueError(f"library expression {expression!r}: unknown muscle {muscle!r}")
            a[muscles.index(muscle)] = value
    for k, j in columns.activations.items():
        if cells[j]:
            a[k] = _number(table, line, header[j], cells[j])
        elif not expression:
            raise table.error(line, f"{header[j]} is empty (give a number or an expression)")
    return expression or None, a


def _row_box(
    table: _Table,
    line: int,
    cells: list[str],
    header: list[str],
    region: str,
    indices: list[int],
    size: tuple[int, int],
) -> list[float]:
    """The row's (x, y, w, h) box of ``region``, checked to lie inside the image."""
    x, y, w, h = (_number(table, line, header[j], cells[j]) for j in indices)
    if w <= 0 or h <= 0:
        raise table.error(line, f"roi.{region} has a non-positive size {w:g} x {h:g}")
    width, height = size
    if x < 0 or y < 0 or x + w > width or y + h > height:
        raise table.error(
            line,
            f"roi.{region} (x={x:g}, y={y:g}, w={w:g}, h={h:g}) lies outside the "
            f"{width}x{height} image",
        )
    return [x, y, w, h]


def _parse_rows(
    table: _Table,
    root: Path,
    header: list[str],
    lines: list[tuple[int, list[str]]],
    columns: _Columns,
    muscles: list[str],
    library: Mapping[str, Mapping[str, float]] | None,
) -> LabelSet:
    n = len(lines)
    images: list[Path] = []
    grey: list[np.ndarray] = []
    sizes: list[tuple[int, int]] = []
    expressions: list[str | None] = []
    activations = np.zeros((n, len(muscles)))
    rois = {region: np.zeros((n, 4)) for region in columns.rois}
    templates = np.ones(n, dtype=bool)
    views: list[str] = []
    poses = np.full((n, 2), np.nan)
    first_line: dict[str, int] = {}
    for i, (line, cells) in enumerate(lines):
        if len(cells) != len(header):
            raise table.error(line, f"{len(cells)} fields, but the header has {len(header)}")
        relative = _image_path(table, line, cells[columns.image])
        if relative in first_line:
            raise table.error(
                line, f"image '{relative}' is listed twice (also on line {first_line[relative]})"
            )
        first_line[relative] = line
        path = root / relative
        try:
            found = path.is_file()
        except OSError as e:  # e.g. a name longer than the file system allows
            raise table.error(line, f"image file {shown(relative)} cannot be looked up "
                                    f"({e.strerror or e})") from None
        if not found:
            raise table.error(line, f"image file '{relative}' not found in {root}")
        problem = image_problem(path)
        if problem:
            raise table.error(line, f"image '{relative}' is {problem}")
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise table.error(line, f"image '{relative}' is not an image OpenCV can read")
        images.append(path)
        sizes.append((image.shape[1], image.shape[0]))
        grey.append(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
        grey[-1].setflags(write=False)  # shared with whoever reads the set
        del image  # the colour is not kept: one image's worth at a time
        expression, activations[i] = _row_activations(
            table, line, cells, header, columns, muscles, library
        )
        expressions.append(expression)
        if columns.template is not None and cells[columns.template] not in ("", "1"):
            if cells[columns.template] != "0":
                raise table.error(
                    line, f"template = '{cells[columns.template]}' is not 0 or 1 (or empty)"
                )
            templates[i] = False
        views.append(cells[columns.view] if columns.view is not None else "")
        if columns.pose is not None:
            for k, j in enumerate(columns.pose):
                poses[i, k] = _number(table, line, header[j], cells[j])
                if abs(poses[i, k]) > MAX_POSE_DEGREES:
                    raise table.error(line, f"{header[j]} = {poses[i, k]:g} degrees lies "
                                            f"outside ±{MAX_POSE_DEGREES:g}")
        for region, indices in columns.rois.items():
            rois[region][i] = _row_box(table, line, cells, header, region, indices, sizes[-1])
    named = [v for v in views if v]
    default = named[0] if named else DEFAULT_VIEW
    views = [v or default for v in views]
    return LabelSet(root, images, activations, rois, expressions, muscles, sizes, templates,
                    views, poses, grey)
