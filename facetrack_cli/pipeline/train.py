"""``facetrack train``: templates, scores V and RBF networks from labeled frames (paper §3.1).

1. The neutral frame fixes the canonical face frame: its size and its region boxes.
2. Every labeled frame is mapped into that frame by the similarity between its face
   box and the neutral one, and refined by the tracker's own two-pass measurement —
   so training scores are computed exactly as tracking scores will be.
3. Templates: for each region (brows, eye_l, eye_r, mouth, and the full face), a crop
   of the canonical view of every facial action that moves the region's muscles,
   plus neutral; near-duplicates are dropped.
4. Radial-basis networks with a linear basis map each region's scores to its muscles
   (local networks), plus a full-face network; leave-one-out errors per muscle become
   the Kalman filter's measurement noise.
5. Everything track needs goes into one bundle: templates, layout, networks, the
   reduced FEM dynamics.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from facetrack_cli import __version__
from facetrack_cli.errors import FacetrackError
from facetrack_cli.fem.expressions import LIBRARY
from facetrack_cli.fem.model import build_face_model
from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.interp.rbf import LocalNetworks, RBFNetwork, select_smoothing
from facetrack_cli.interp.regions import DEFAULT_REGION_MAP, load_region_map
from facetrack_cli.io.bundle import save_bundle
from facetrack_cli.io.labels import REGIONS, LabelSet, read_labels
from facetrack_cli.io.takes import STATE_FILES, TakeFrames, read_take_frames
from facetrack_cli.match import align
from facetrack_cli.match.bank import TemplateBank, extract_template
from facetrack_cli.match.regions import COMMAND_ENGINES
from facetrack_cli.match.tracker import ROI_REGIONS, FaceLayout, FaceTracker, one_thread
from facetrack_cli.match.views import POSE_REGION
from facetrack_cli.progress import progress

LOCAL = ("brows", "eye_l", "eye_r", "mouth")
#: Sensor degradations the networks also learn from, as (noise sigma in grey levels,
#: blur sigma in pixels): scores fall under noise and blur, and the networks should
#: not read that fall as a change of expression.
AUGMENTATIONS = ((0.0, 0.0), (3.0, 0.0), (1.5, 0.8))
AUGMENT_SEED = 0
#: Which template regions feed the networks in each ``--templates`` mode.
FEATURES = {
    "local": lambda region: region not in ("face", POSE_REGION),
    "full": lambda region: region == "face",
    "both": lambda region: region != POSE_REGION,
}
#: Smoothings each network chooses from by its leave-one-out error (``smoothing=None``):
#: the scores of mixtures, turns and degraded copies are not exact samples of one function.
SMOOTHING_CANDIDATES = (0.0, 0.003, 0.01, 0.03, 0.1, 0.3)
#: Of a training take (``--take``), every k-th frame trains the networks.
TAKE_EVERY = 3

#: Frames degraded per noise draw in :func:`degrade_grey` (memory, not results: any size
#: gives the same images).
DEGRADE_CHUNK = 64

#: Templates whose pixels correlate above this with a kept one add nothing.
DUPLICATE_NCC = 0.995
#: The same for a part of a region (the glabella, the lip corners): a part's few pixels
#: change less with an action than a whole region's do, so a part template is dropped only
#: when it nearly repeats one. Calibrated on the portrait panel
#: (``benchmarks/bench_generalize.py --panel``, ``results/generalize_panel_part_ncc.md``): at
#: 0.995 the frown's glabella of a long face fell just above it and its corrugators went
#: unseen.
PART_DUPLICATE_NCC = 0.999
#: Margin added around each region box (fraction of its size) so that the moving
#: parts (a dropping jaw, a rising brow) stay inside the template.
BOX_MARGIN = {"brows": 0.15, "eye_l": 0.15, "eye_r": 0.15, "mouth": 0.15, "face": 0.0}
#: Lip-corner templates: of every mouth action, the left and the right end of the mouth box,
#: this fraction of its width wide and as tall, searched at their own place. A lip corner
#: pulled down (depressor anguli) while the jaw opens hardly changes the whole-mouth
#: templates' scores, whose pixels are mostly lips and chin; a corner's template sees its
#: shape. 0 builds none.
CORNER_WIDTH = 0.35
#: The corners' regions, and the network that reads them (:data:`NETWORK_REGION`). They are
#: regions of their own so that the tracker does not anchor the face on them (a corner moves
#: with every smile) nor count them in its quality.
CORNERS = ("corner_l", "corner_r")
#: Brow sub-templates: of every brows action, these parts of the brows box (region → its
#: left and right edge as fractions of the box's width; the box's full height), searched at
#: their own place and read by the brows network; regions of their own, as the corners. The
#: glabella part holds both inner brows and the skin between them: a frown moves only the
#: inner brows, a small change in the whole-brows templates, whose outer ends do not move.
BROW_PARTS: dict[str, tuple[float, float]] = {"glabella": (0.2, 0.8)}
#: The region network that reads a template region's scores, where it is not the region's own.
NETWORK_REGION = {**{c: "mouth" for c in CORNERS}, **{p: "brows" for p in BROW_PARTS}}


@dataclass(frozen=True)
class TrainResult:
    manifest: dict[str, Any]
    arrays: dict[str, np.ndarray]
    summary: str


def _canonical_row(labels: LabelSet, view: str | None = None) -> int:
    """The neutral frame (of ``view``, or of any view): expression 'neutral' first, else the
    first all-zero activation row."""
    ok = labels.templates & np.array([view is None or v == view for v in labels.views])
    for i, e in enumerate(labels.expressions):
        if e == "neutral" and ok[i]:
            return i
    rest = np.flatnonzero((np.abs(labels.activations).max(axis=1) == 0) & ok)
    if rest.size == 0:
        where = f" of view '{view}'" if view is not None and len(labels.view_names) > 1 else ""
        raise FacetrackError(
            f"{labels.folder / 'labels.csv'}: no neutral frame{where} "
            "(expression 'neutral' or all activations 0) to define the face frame"
        )
    return int(rest[0])


def training_sources(folder: Path, takes: Sequence[Path]) -> tuple[Path, list[Path]]:
    """The labels folder and the takes to train from: ``folder`` is a labels folder, or a
    take ``synth`` or ``analyze`` wrote (``labels/`` beside ``truth.csv`` or
    ``analysis.csv``), which then also lends its frames."""
    if not (folder / "labels.csv").is_file() and (folder / "labels" / "labels.csv").is_file() \
            and any((folder / name).is_file() for name in STATE_FILES):
        return folder / "labels", [folder, *takes]
    return folder, list(takes)


def with_takes(labels: LabelSet, images: list[np.ndarray],
               takes: Sequence[TakeFrames]) -> tuple[LabelSet, list[np.ndarray], list[int]]:
    """The labels and their images followed by the frames of ``takes``, as frames that
    train the networks but give no template; and how many frames of each take joined.

    Each take frame joins the view nearest to its head turn (the mean turn of each view's
    labeled frames); with a single view, all of them join it. A frame identical to one
    already in (a take holds still, or shows the neutral labeled frame) adds nothing and
    is left out: the networks would only merge the duplicates.
    """
    if not takes:
        return labels, images, []
    names = labels.view_names
    views = np.asarray(labels.views)
    centres = np.array([np.nanmean(labels.poses[views == v], axis=0) if len(names) > 1
                        else np.zeros(2) for v in names])
    # digests, not the pixels: a set of the images' bytes would copy every one of them
    seen = {_digest(im) for im in images}
    parts: list[tuple[TakeFrames, np.ndarray, list[str]]] = []
    for take in takes:
        if len(names) > 1 and np.isnan(take.poses).any():
            raise FacetrackError(f"{take.folder}: the labels have "
                                 f"{len(names)} views, which need the take's head turn "
                                 "(pose.yaw, pose.pitch columns)")
        keep = []
        for i, image in enumerate(take.images):
            key = _digest(image)
            if key not in seen:
                seen.add(key)
                keep.append(i)
        idx = np.array(keep, dtype=np.int64)
        d = ((take.poses[idx, None, :] - centres[None]) ** 2).sum(axis=2)
        nearest = np.argmin(np.nan_to_num(d, nan=0.0), axis=1)
        parts.append((take, idx, [names[v] for v in nearest]))
    added = sum(len(idx) for _, idx, _ in parts)
    merged = LabelSet(
        folder=labels.folder,
        images=[*labels.images,
                *(t.folder / f"frame {t.frames[i]}" for t, idx, _ in parts for i in idx)],
        activations=np.concatenate([labels.activations,
                                    *(t.activations[idx] for t, idx, _ in parts)]),
        rois={r: np.concatenate([b, *(t.rois[r][idx] for t, idx, _ in parts)])
              for r, b in labels.rois.items()},
        expressions=[*labels.expressions, *([None] * added)],
        muscles=labels.muscles,
        sizes=[*labels.sizes, *([labels.sizes[0]] * added)],
        templates=np.concatenate([labels.templates, np.zeros(added, dtype=bool)]),
        views=[*labels.views, *(v for _, _, vs in parts for v in vs)],
        poses=np.concatenate([labels.poses, *(t.poses[idx] for t, idx, _ in parts)]),
    )
    extra = [t.images[i] for t, idx, _ in parts for i in idx]
    return merged, [*images, *extra], [len(idx) for _, idx, _ in parts]


def _digest(image: np.ndarray) -> bytes:
    """The grey levels' digest, the same for equal images held as uint8 or float32."""
    return hashlib.blake2b(np.ascontiguousarray(image, dtype=np.float32).data,
                           digest_size=16).digest()


def degrade_grey(
    images: np.ndarray, noise: float, blur: float, rng: np.random.Generator,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """(N, H, W) float32 grey images with Gaussian blur (sigma px) and noise (sigma grey levels),
    clipped to 0–255, written into ``out`` (an (N, H, W) float32 buffer) if given.

    The noise is drawn from ``rng`` in the images' order, a few frames at a time: the same
    values as one draw of the whole (N, H, W), without its float64 temporaries (several
    times the stack's size in memory).
    """
    if out is None:
        out = np.empty_like(images, dtype=np.float32)
    for start in range(0, len(out), DEGRADE_CHUNK):
        chunk = out[start:start + DEGRADE_CHUNK]
        if blur > 0:
            for i, image in enumerate(images[start:start + DEGRADE_CHUNK]):
                chunk[i] = cv2.GaussianBlur(image, (0, 0), blur)
        else:
            chunk[...] = images[start:start + DEGRADE_CHUNK]
        if noise > 0:
            chunk += rng.normal(0.0, noise, size=chunk.shape).astype(np.float32)
        np.clip(chunk, 0.0, 255.0, out=chunk)
    return out


def label_similarities(face_boxes: np.ndarray, canonical_box: np.ndarray) -> np.ndarray:
    """(N, 2, 3) canonical → image similarities from face boxes (x, y, w, h): scale and shift."""
    scale = np.sqrt((face_boxes[:, 2] * face_boxes[:, 3]) / (canonical_box[2] * canonical_box[3]))
    centre = face_boxes[:, :2] + face_boxes[:, 2:] / 2.0
    c0 = canonical_box[:2] + canonical_box[2:] / 2.0
    S = np.zeros((len(face_boxes), 2, 3))
    S[:, 0, 0] = S[:, 1, 1] = scale
    S[:, :, 2] = centre - scale[:, None] * c0
    return S


def _region_boxes(
    labels: LabelSet,
    S: np.ndarray,
    groups: dict[str, list[int]],
    canonical: int,
    region_map: dict[str, list[str]],
    size: tuple[int, int],
) -> dict[str, tuple[float, float, float, float]]:
    """Canonical box per region: the union, over the region's facial actions, of their boxes."""
    boxes = {}
    w_img, h_img = size
    for region in ROI_REGIONS:
        rows = [canonical]
        for members in groups.values():
            if region == "face" or _moves(labels, members[0], region_map.get(region, [])):
                rows.append(members[0])
        corners = []
        for r in rows:
            x, y, w, h = labels.rois[region][r]
            pts = np.array([[x, y], [x + w, y], [x, y + h], [x + w, y + h]], dtype=np.float64)
            inv = _invert(S[r])
            corners.append(align.apply(inv, pts))
        pts = np.concatenate(corners)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = BOX_MARGIN[region] * (hi - lo) / 2.0
        lo = np.maximum(lo - pad, 0.0)
        hi = np.minimum(hi + pad, [w_img - 1.0, h_img - 1.0])
        boxes[region] = (
            float(np.floor(lo[0])),
            float(np.floor(lo[1])),
            float(np.ceil(hi[0] - lo[0])),
            float(np.ceil(hi[1] - lo[1])),
        )
    return boxes


def _invert(S: np.ndarray) -> np.ndarray:
    linear = np.linalg.inv(S[:, :2])
    return np.concatenate([linear, -(linear @ S[:, 2:3])], axis=1)


def _moves(labels: LabelSet, row: int, muscles: Sequence[str]) -> bool:
    index = [MUSCLE_NAMES.index(m) for m in muscles]
    return bool(np.abs(labels.activations[row, index]).max(initial=0.0) > 0)


def _groups(labels: LabelSet, view: str) -> dict[str, list[int]]:
    """Template rows of ``view`` per facial action: by expression name, else by activation
    vector.

    Rows marked ``template = 0`` (mixtures, frames of a take) are in no group: they train
    the networks only.
    """
    groups: dict[str, list[int]] = {}
    rows = labels.templates & (np.asarray(labels.views) == view)
    for i in np.flatnonzero(rows).tolist():
        name = labels.expressions[i]
        if name is None:
            name = "a" + "_".join(f"{v:.3g}" for v in labels.activations[i])
        groups.setdefault(name, []).append(i)
    return groups


def corner_boxes(box: tuple[float, float, float, float],
                 fraction: float) -> dict[str, tuple[float, float, float, float]]:
    """The lip-corner boxes (x, y, w, h) at the two ends of a mouth ``box``: ``corner_l`` at
    the right of the image (the face's left, as the ``_l`` muscles), ``corner_r`` at its
    left; ``fraction`` of the box's width wide (whole pixels, at least 1), as tall.

    >>> corner_boxes((10.0, 20.0, 40.0, 12.0), 0.25)
    {'corner_l': (40.0, 20.0, 10.0, 12.0), 'corner_r': (10.0, 20.0, 10.0, 12.0)}
    """
    x, y, w, h = box
    width = float(max(1, round(w * fraction)))
    return {"corner_l": (x + w - width, y, width, h), "corner_r": (x, y, width, h)}


def brow_boxes(box: tuple[float, float, float, float],
               parts: dict[str, tuple[float, float]]
               ) -> dict[str, tuple[float, float, float, float]]:
    """The brow sub-template boxes (x, y, w, h) of a brows ``box``: each of ``parts`` from
    its left to its right edge (fractions of the box's width, rounded to whole pixels; at
    least 1 wide), as tall as the box.

    >>> brow_boxes((10.0, 20.0, 40.0, 12.0), {"in": (0.25, 0.75), "r": (0.0, 0.5)})
    {'in': (20.0, 20.0, 20.0, 12.0), 'r': (10.0, 20.0, 20.0, 12.0)}
    """
    x, y, w, h = box
    out = {}
    for name, (lo, hi) in parts.items():
        left = round(w * lo)
        out[name] = (x + left, y, float(max(1, round(w * hi) - left)), h)
    return out


def part_boxes(region: str, boxes: dict[str, tuple[float, float, float, float]]
               ) -> dict[str, tuple[float, float, float, float]]:
    """The sub-template boxes cut from ``region``'s box: the lip corners of the mouth
    (:func:`corner_boxes`), the brow parts of the brows (:func:`brow_boxes`); none else."""
    if region == "mouth" and CORNER_WIDTH > 0:
        return corner_boxes(boxes["mouth"], CORNER_WIDTH)
    if region == "brows":
        return brow_boxes(boxes["brows"], BROW_PARTS)
    return {}


def template_box(region: str,
                 boxes: dict[str, tuple[float, float, float, float]]
                 ) -> tuple[float, float, float, float]:
    """The canonical box a template of ``region`` was cut from: the region's, or for a
    sub-template (a lip corner, a brow part: :data:`NETWORK_REGION`) its part of its parent's
    box (:func:`part_boxes`)."""
    if region in NETWORK_REGION:
        return part_boxes(NETWORK_REGION[region], boxes)[region]
    return boxes[region]


def _ncc_same_size(a: np.ndarray, b: np.ndarray) -> float:
    a = a - a.mean()
    b = b - b.mean()
    denom = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / denom) if denom > 0 else 1.0


def build_templates(
    canon_images: dict[str, np.ndarray],
    labels: LabelSet,
    groups: dict[str, list[int]],
    neutral: int,
    boxes: dict[str, tuple[float, float, float, float]],
    region_map: dict[str, list[str]],
    only: Sequence[str] | None = None,
) -> tuple[list[str], list[str], list[np.ndarray]]:
    """Template names ('<region>.<action>'), regions and pixels from the canonical views.

    The mouth's templates are followed by its lip corners ('corner_l.<action>',
    'corner_r.<action>', :data:`CORNER_WIDTH`), the brows' by its brow parts
    (:data:`BROW_PARTS`). A region has a template of the neutral face and of each action
    that moves one of its muscles, less those nearly the same as one it already has
    (:data:`DUPLICATE_NCC`); a part is held to such a test on its own pixels, with the
    higher :data:`PART_DUPLICATE_NCC`, since it can change where its whole region hardly
    does (a frown's inner brows on a face whose brows are faint).
    ``only``: exactly these names, none dropped as a near-duplicate (another view's
    templates, which must match the reference view's one for one).
    """
    names, regions, pixels = [], [], []
    # Every ``--templates`` mode builds every template: the local ones also align the
    # face (the tracker's anchors) and the neutral face one acquires it; the mode only
    # picks which scores feed the networks (FEATURES).
    ordered = sorted(groups.items(), key=lambda item: neutral not in item[1])  # neutral first
    for region in (*LOCAL, "face"):
        # the actions with a template of the region or of its parts, the neutral one first
        moving = [action for action, members in ordered if region == "face"
                  or neutral in members or _moves(labels, members[0], region_map.get(region, []))]
        half = region == "face"  # matched at half resolution (see match.tracker)
        for part, box in {region: boxes[region], **part_boxes(region, boxes)}.items():
            limit = DUPLICATE_NCC if part == region else PART_DUPLICATE_NCC
            kept: list[np.ndarray] = []
            for action in moving:
                name = f"{part}.{action}"
                if only is not None and name not in only:
                    continue
                crop = extract_template(cv2.pyrDown(canon_images[action]),
                                        [v / 2 for v in box]) if half \
                    else extract_template(canon_images[action], box)
                # the neutral one comes first, and nothing is kept yet to repeat
                if only is None and any(_ncc_same_size(crop, k) > limit for k in kept):
                    continue
                kept.append(crop)
                names.append(name)
                regions.append(part)
                pixels.append(crop)
    return names, regions, pixels


@dataclass(frozen=True)
class _View:
    """One head view's part of training: its rows, neutral frame, boxes and action images.

    Attributes
    ----------
    name : the view's name in ``labels.csv`` (``front`` where there is one view).
    rows : label rows of the view (its templates' frames, mixtures, frames of takes).
    neutral : the label row of its neutral frame (:func:`_canonical_row`).
    groups : its template rows per facial action (:func:`_groups`).
    boxes : region → canonical (x, y, w, h) box (:func:`_region_boxes`).
    canon_images : action → its first frame warped into the canonical face frame.
    """

    name: str
    rows: np.ndarray
    neutral: int
    groups: dict[str, list[int]]
    boxes: dict[str, tuple[float, float, float, float]]
    canon_images: dict[str, np.ndarray]

    @property
    def neutral_action(self) -> str:
        """The facial action whose group holds the neutral frame."""
        return _action_of(self.groups, self.neutral)


class _Canonical:
    """The label frames warped into the canonical face frame, each on first use: templates
    are cut from a few frames of each view, so the others are never warped."""

    def __init__(self, frames: np.ndarray, S: np.ndarray, size: tuple[int, int]) -> None:
        self._frames, self._S, self._size = frames, S, size
        self._warped: dict[int, np.ndarray] = {}

    def __getitem__(self, i: int) -> np.ndarray:
        if i not in self._warped:
            self._warped[i] = align.warp_to_canonical(self._frames[i:i + 1],
                                                      self._S[i:i + 1], self._size)[0]
        return self._warped[i]


def _views(labels: LabelSet, S: np.ndarray, canon: _Canonical,
           region_map: dict[str, list[str]], size: tuple[int, int]) -> list[_View]:
    """Every view of ``labels`` (:func:`_view`), in ``labels.view_names`` order.

    Raises FacetrackError when there are several views and a frame has no head turn.
    """
    if len(labels.view_names) > 1 and np.isnan(labels.poses).any():
        raise FacetrackError(f"{labels.folder / 'labels.csv'}: {len(labels.view_names)} views "
                             "need the head turn of every frame (pose.yaw, pose.pitch columns)")
    return [_view(labels, name, S, canon, region_map, size) for name in labels.view_names]


def _view(labels: LabelSet, name: str, S: np.ndarray, canon: _Canonical,
          region_map: dict[str, list[str]], size: tuple[int, int]) -> _View:
    """View ``name`` of ``labels``: ``S`` (N, 2, 3) are the label frames' canonical → image
    similarities and ``canon`` the frames by row, warped into the canonical face frame of
    ``size`` (width, height)."""
    neutral = _canonical_row(labels, name)
    groups = _groups(labels, name)
    boxes = _region_boxes(labels, S, groups, neutral, region_map, size)
    # the canonical view of each action: its first frame (synth renders it unposed)
    canon_images = {action: canon[members[0]] for action, members in groups.items()}
    canon_images[_action_of(groups, neutral)] = canon[neutral]
    rows = np.flatnonzero(np.asarray(labels.views) == name)
    return _View(name, rows, neutral, groups, boxes, canon_images)


@dataclass(frozen=True)
class _Templates:
    """The templates of every view, in bank order: the views' own, as the reference view
    chose them (:func:`build_templates`), then the pose templates (the same in every view).

    Attributes
    ----------
    reference : the name of the view that chose them (the first).
    names, regions : the views' own templates ('<region>.<action>') and their regions, the
        local regions first and the full face after them.
    face_template : index of the neutral full-face template.
    pose_names : the pose templates ('pose.<view>'), none with a single view.
    pose_pixels : their half-resolution pixels.
    pose_centres : (P, 2) their canonical centres (x, y).
    """

    reference: str
    names: list[str]
    regions: list[str]
    face_template: int
    pose_names: list[str]
    pose_pixels: list[np.ndarray]
    pose_centres: np.ndarray

    @property
    def all_names(self) -> list[str]:
        return [*self.names, *self.pose_names]

    @property
    def all_regions(self) -> list[str]:
        return [*self.regions, *[POSE_REGION] * len(self.pose_names)]

    @property
    def n_local(self) -> int:
        """How many templates are local (the tracker's anchors), before the full face."""
        return self.regions.index("face")


def _view_tracker(view: _View, templates: _Templates, labels: LabelSet,
                  region_map: dict[str, list[str]], size: tuple[int, int],
                  engine: str) -> FaceTracker:
    """The tracker that measures ``view``'s frames and whose banks the bundle keeps.

    Its own templates are ``templates.names`` cut from the view's action images, in that
    order, followed by the pose templates; the local ones (the tracker's anchors) form one
    bank and the full-face and pose ones the other, each centred in its canonical box of a
    face frame ``size`` (width, height) big. ``engine`` is a name of
    :data:`~facetrack_cli.match.regions.COMMAND_ENGINES`.

    Raises FacetrackError when the view lacks the action of one of the reference view's
    templates.
    """
    got, _, cut = build_templates(view.canon_images, labels, view.groups, view.neutral,
                                  view.boxes, region_map, only=templates.names)
    missing = sorted(set(templates.names) - set(got))
    if missing:
        raise FacetrackError(
            f"{labels.folder / 'labels.csv'}: view '{view.name}' lacks the action(s) of "
            f"template(s) {', '.join(missing)} that view '{templates.reference}' has")
    pixels = [*(cut[got.index(n)] for n in templates.names), *templates.pose_pixels]
    n, names, regions = templates.n_local, templates.all_names, templates.all_regions
    local = TemplateBank(names[:n], regions[:n], pixels[:n])
    face = TemplateBank(names[n:], regions[n:], pixels[n:])
    boxes = [template_box(r, view.boxes) for r in templates.regions]
    centres = np.concatenate([np.array(
        [[x + (bw - 1) / 2.0, y + (bh - 1) / 2.0] for x, y, bw, bh in boxes]
    ).reshape(-1, 2), templates.pose_centres])
    layout = FaceLayout(size=size, centres=centres, boxes=view.boxes,
                        face_template=templates.face_template)
    return FaceTracker(local, face, layout, method=COMMAND_ENGINES[engine])


def _view_arrays(prefix: str, tracker: FaceTracker,
                 network: LocalNetworks) -> dict[str, np.ndarray]:
    """A view's bundle arrays, named ``<prefix>bank.local.*``, ``<prefix>bank.face.*``,
    ``<prefix>rbf.*`` and ``<prefix>layout.centres``."""
    arrays: dict[str, np.ndarray] = {}
    for key, bank in (("local", tracker.local), ("face", tracker.face)):
        bank_arrays, _, _ = bank.to_arrays()
        arrays.update({f"{prefix}bank.{key}.{a}": v for a, v in bank_arrays.items()})
    arrays.update({f"{prefix}rbf.{a}": v for a, v in network.to_arrays().items()})
    arrays[f"{prefix}layout.centres"] = tracker.layout.centres
    return arrays


def _pose_templates(views: list[_View]) -> tuple[list[str], list[np.ndarray], np.ndarray]:
    """Names, half-resolution pixels and canonical centres of every view's neutral full face
    (:mod:`facetrack_cli.match.views`); none with a single view."""
    if len(views) < 2:
        return [], [], np.zeros((0, 2))
    names, pixels, centres = [], [], []
    for view in views:
        x, y, w, h = view.boxes["face"]
        neutral = view.canon_images[view.neutral_action]
        pixels.append(extract_template(cv2.pyrDown(neutral), (x / 2, y / 2, w / 2, h / 2)))
        names.append(f"{POSE_REGION}.{view.name}")
        centres.append([x + (w - 1) / 2.0, y + (h - 1) / 2.0])
    return names, pixels, np.array(centres)


def train(
    labels_dir: Path,
    templates: str = "local",
    smoothing: float | None = None,
    region_map_path: Path | None = None,
    quiet: bool = False,
    takes: Sequence[Path] = (),
    take_every: int = TAKE_EVERY,
    engine: str = "auto",
) -> TrainResult:
    """Learn a model bundle's contents from ``labels_dir`` (see the module docstring), and
    every ``take_every``-th frame of each of ``takes`` (:func:`with_takes`); ``engine``
    correlates the templates with the frames that train the networks (a name of
    :data:`~facetrack_cli.match.regions.COMMAND_ENGINES`, recorded in the manifest)."""
    if templates not in FEATURES:
        raise FacetrackError(f"--templates: unknown mode '{templates}' (local, full or both)", 2)
    if engine not in COMMAND_ENGINES:
        raise FacetrackError(f"--engine: unknown engine '{engine}' "
                             f"({', '.join(COMMAND_ENGINES)})", 2)
    region_map = (
        load_region_map(region_map_path, MUSCLE_NAMES) if region_map_path else DEFAULT_REGION_MAP
    )
    labels = read_labels(labels_dir, list(MUSCLE_NAMES), LIBRARY)
    # held as uint8 (read_labels decoded them) until they fill the float32 stack
    images = [labels.grey_image(i) for i in range(len(labels.images))]
    sizes = {im.shape for im in images}
    if len(sizes) != 1:
        raise FacetrackError(f"{labels_dir}: labeled images differ in size ({sorted(sizes)})")
    h, w = images[0].shape
    read = [read_take_frames(t, labels.muscles, REGIONS, take_every, (w, h)) for t in takes]
    labeled = len(images)
    labels, images, joined = with_takes(labels, images, read)
    # every view shares the reference view's canonical face frame (its neutral face box)
    canonical = _canonical_row(labels, labels.view_names[0])
    S_labels = label_similarities(labels.rois["face"], labels.rois["face"][canonical])
    n = len(images)
    stack = np.empty((n, h, w), dtype=np.float32)
    for i, image in enumerate(images):
        stack[i] = image
    del images  # the stack holds them
    canon = _Canonical(stack, S_labels, (w, h))
    views = _views(labels, S_labels, canon, region_map, (w, h))
    ref = views[0]

    # the reference view chooses the templates; every view then has them, cut from its own
    names, regions, _ = build_templates(
        ref.canon_images, labels, ref.groups, ref.neutral, ref.boxes, region_map
    )
    shared = _Templates(ref.name, names, regions, names.index(f"face.{ref.neutral_action}"),
                        *_pose_templates(views))
    trackers = [_view_tracker(view, shared, labels, region_map, (w, h), engine)
                for view in views]
    all_names, all_regions = shared.all_names, shared.all_regions

    rng = np.random.default_rng(AUGMENT_SEED)
    bar = progress(total=n * len(AUGMENTATIONS), desc="scores", unit="image", quiet=quiet)
    per_variant = []
    variant = np.empty_like(stack)  # one buffer for every degraded copy in turn
    with one_thread():
        for noise, blur in AUGMENTATIONS:
            degrade_grey(stack, noise, blur, rng, out=variant)
            scores = np.empty((n, len(all_names)))
            for view, tracker in zip(views, trackers, strict=True):
                for start in range(0, len(view.rows), 16):
                    rows = view.rows[start:start + 16]
                    scores[rows] = tracker.measure(variant[rows], S_labels[rows]).scores
                    bar.update(len(rows))
            per_variant.append(scores)
    bar.close()

    use = [i for i, r in enumerate(all_regions) if FEATURES[templates](r)]
    # The networks learn from every variant. A labeled frame and its degraded copies are
    # left out together, both to choose each network's smoothing and for the
    # leave-one-out error (the filter's measurement noise), taken on the frames as they are.
    all_scores = np.concatenate(per_variant)
    frame_of = np.tile(np.arange(n), len(AUGMENTATIONS))
    view_of = np.tile(np.array([labels.view_names.index(v) for v in labels.views]),
                      len(AUGMENTATIONS))
    networks, squared = [], np.zeros(len(MUSCLE_NAMES))
    for k, view in enumerate(views):
        rows = np.flatnonzero(view_of == k)
        net = LocalNetworks.fit(
            all_scores[rows][:, use],
            np.tile(labels.activations, (len(AUGMENTATIONS), 1))[rows],
            template_regions=[NETWORK_REGION.get(all_regions[i], all_regions[i]) for i in use],
            muscle_names=list(MUSCLE_NAMES),
            region_map=region_map,
            smoothing=SMOOTHING_CANDIDATES if smoothing is None else smoothing,
            groups=frame_of[rows],
        )
        networks.append(net)
        clean = np.flatnonzero(rows < n)  # the first variant is the frames as they are
        squared += len(view.rows) * net.loo_error(frame_of[rows], rows=clean) ** 2
    loo = np.sqrt(squared / n)
    pose_net, pose_error = _pose_network(labels, all_scores, all_regions, n)
    reduced = build_face_model().reduced

    arrays: dict[str, np.ndarray] = {}
    for k, (tracker, net) in enumerate(zip(trackers, networks, strict=True)):
        arrays.update(_view_arrays("" if k == 0 else f"view{k}.", tracker, net))
    if pose_net is not None:
        arrays.update({f"pose.rbf.{a}": v for a, v in pose_net.to_arrays().items()})
    arrays.update({f"dynamics.{k}": v for k, v in reduced.to_arrays().items()})
    arrays["train.scores"] = per_variant[0]
    arrays["loo_error"] = loo
    manifest: dict[str, Any] = {
        "kind": "facetrack-model",
        "muscles": list(MUSCLE_NAMES),
        "templates": all_names,
        "template_regions": all_regions,
        "feature_templates": [all_names[i] for i in use],
        "regions": list(ROI_REGIONS),
        "region_map": region_map,
        "template_mode": templates,
        "training_size": [w, h],
        "boxes": {r: list(b) for r, b in ref.boxes.items()},
        "face_template": shared.face_template,
        "rbf": {"kernel": "linear", "degree": 1,
                "smoothing": {region: net.smoothing
                              for region, (net, _, _) in networks[0].networks.items()}},
        "loo_error": {m: float(v) for m, v in zip(MUSCLE_NAMES, loo, strict=True)},
        "labels": {"folder": Path(labels_dir).name, "frames": labeled,
                   "actions": len(ref.groups)},
        "takes": [{"folder": t.folder.name, "frames": k, "every": take_every}
                  for t, k in zip(read, joined, strict=True)],
        "trained_with": __version__,
        "engine": engine,
    }
    if len(views) > 1:
        manifest["views"] = [
            {"name": view.name, "frames": len(view.rows),
             "yaw": float(np.mean(labels.poses[view.neutral, 0])),
             "pitch": float(np.mean(labels.poses[view.neutral, 1])),
             "boxes": {r: list(b) for r, b in view.boxes.items()}}
            for view in views
        ]
        manifest["pose_error"] = {"yaw": float(pose_error[0]), "pitch": float(pose_error[1])}
    summary = training_summary(manifest)
    return TrainResult(manifest=manifest, arrays=arrays, summary=summary)


def _pose_network(labels: LabelSet, scores: np.ndarray, regions: list[str],
                  n: int) -> tuple[RBFNetwork | None, np.ndarray]:
    """The head-turn estimate: an RBF network from the pose templates' scores to (yaw,
    pitch), and its leave-one-out RMS error in degrees (None and NaN with one view).

    It learns from the frames as they are (the first n rows), not their degraded copies:
    the pose templates are whole faces, whose peak scores noise and blur hardly move, and
    three times the points would cost 27 times the factorization.
    """
    inputs = [i for i, r in enumerate(regions) if r == POSE_REGION]
    if not inputs:
        return None, np.full(2, np.nan)
    net = select_smoothing(scores[:n, inputs], labels.poses, SMOOTHING_CANDIDATES)
    residuals = net.loo_residuals()
    return net, np.sqrt(np.mean(residuals**2, axis=0))


def _action_of(groups: dict[str, list[int]], row: int) -> str:
    return next(a for a, members in groups.items() if row in members)


def training_summary(manifest: dict[str, Any]) -> str:
    """What ``facetrack train`` prints: labeled frames, templates per region, leave-one-out
    error per muscle (from a model's manifest)."""
    lines = [
        f"labeled frames {manifest['labels']['frames']} ({manifest['labels']['actions']} actions), "
        f"training size {manifest['training_size'][0]}x{manifest['training_size'][1]}"
    ]
    for take in manifest.get("takes", []):
        lines.append(f"take frames {take['frames']} of {take['folder']} (every "
                     f"{take['every']}), training the networks only")
    per_region: dict[str, list[str]] = {}
    for name, region in zip(manifest["templates"], manifest["template_regions"], strict=True):
        per_region.setdefault(region, []).append(name.split(".", 1)[1])
    lines.append(f"templates {len(manifest['templates'])} ({manifest['template_mode']}):")
    lines += [f"  {r:<6} {len(v):>2}: {', '.join(v)}" for r, v in per_region.items()]
    chosen = manifest.get("rbf", {}).get("smoothing", 0.0)
    if isinstance(chosen, dict):
        lines.append("smoothing per network: "
                     + ", ".join(f"{r} {v:g}" for r, v in chosen.items()))
    else:  # a bundle from before the networks chose their own
        lines.append(f"smoothing {chosen:g}")
    if "views" in manifest:
        lines.append("views " + ", ".join(f"{v['name']} ({v['frames']} frames)"
                                          for v in manifest["views"]))
        error = manifest["pose_error"]
        lines.append(f"head-turn estimate: leave-one-out error yaw {error['yaw']:.2f}°, "
                     f"pitch {error['pitch']:.2f}°")
    lines.append("leave-one-out error per muscle (activation units):")
    lines += [f"  {m:<22} {e:.4f}" for m, e in manifest["loo_error"].items()]
    return "\n".join(lines)


def save(result: TrainResult, path: Path) -> None:
    """Write the bundle atomically."""
    save_bundle(path, result.manifest, result.arrays)
