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
from facetrack_cli.interp.rbf import LocalNetworks
from facetrack_cli.interp.regions import DEFAULT_REGION_MAP, load_region_map
from facetrack_cli.io.bundle import save_bundle
from facetrack_cli.io.labels import LabelSet, read_labels
from facetrack_cli.match import align
from facetrack_cli.match.bank import TemplateBank, extract_template
from facetrack_cli.match.tracker import ROI_REGIONS, FaceLayout, FaceTracker, one_torch_thread
from facetrack_cli.progress import progress

LOCAL = ("brows", "eye_l", "eye_r", "mouth")
#: Sensor degradations the networks also learn from, as (noise sigma in grey levels,
#: blur sigma in pixels): scores fall under noise and blur, and the networks should
#: not read that fall as a change of expression.
AUGMENTATIONS = ((0.0, 0.0), (3.0, 0.0), (1.5, 0.8))
AUGMENT_SEED = 0
#: Which template regions feed the networks in each ``--templates`` mode.
FEATURES = {
    "local": lambda region: region != "face",
    "full": lambda region: region == "face",
    "both": lambda region: True,
}
#: Smoothings each network chooses from by its leave-one-out error (``smoothing=None``):
#: the scores of mixtures, turns and degraded copies are not exact samples of one function.
SMOOTHING_CANDIDATES = (0.0, 0.003, 0.01, 0.03, 0.1, 0.3)
#: Templates whose pixels correlate above this with a kept one add nothing.
DUPLICATE_NCC = 0.995
#: Margin added around each region box (fraction of its size) so that the moving
#: parts (a dropping jaw, a rising brow) stay inside the template.
BOX_MARGIN = {"brows": 0.15, "eye_l": 0.15, "eye_r": 0.15, "mouth": 0.15, "face": 0.0}


@dataclass(frozen=True)
class TrainResult:
    manifest: dict[str, Any]
    arrays: dict[str, np.ndarray]
    summary: str


def _canonical_row(labels: LabelSet) -> int:
    """The neutral frame: expression 'neutral' first, else the first all-zero activation row."""
    for i, e in enumerate(labels.expressions):
        if e == "neutral" and labels.templates[i]:
            return i
    rest = np.flatnonzero((np.abs(labels.activations).max(axis=1) == 0) & labels.templates)
    if rest.size == 0:
        raise FacetrackError(
            f"{labels.folder / 'labels.csv'}: no neutral frame "
            "(expression 'neutral' or all activations 0) to define the face frame"
        )
    return int(rest[0])


def degrade_grey(
    images: np.ndarray, noise: float, blur: float, rng: np.random.Generator
) -> np.ndarray:
    """(N, H, W) float32 grey images with Gaussian blur (sigma px) and noise (sigma grey levels)."""
    out = images.copy()
    if blur > 0:
        for i in range(len(out)):
            out[i] = cv2.GaussianBlur(out[i], (0, 0), blur)
    if noise > 0:
        out += rng.normal(0.0, noise, size=out.shape).astype(np.float32)
    return np.clip(out, 0.0, 255.0)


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


def _groups(labels: LabelSet) -> dict[str, list[int]]:
    """Template rows per facial action: by expression name, else by activation vector.

    Rows marked ``template = 0`` (mixtures, frames of a take) are in no group: they train
    the networks only.
    """
    groups: dict[str, list[int]] = {}
    for i in np.flatnonzero(labels.templates).tolist():
        name = labels.expressions[i]
        if name is None:
            name = "a" + "_".join(f"{v:.3g}" for v in labels.activations[i])
        groups.setdefault(name, []).append(i)
    return groups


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
) -> tuple[list[str], list[str], list[np.ndarray]]:
    """Template names ('<region>.<action>'), regions and pixels from the canonical views."""
    names, regions, pixels = [], [], []
    # Every ``--templates`` mode builds every template: the local ones also align the
    # face (the tracker's anchors) and the neutral face one acquires it; the mode only
    # picks which scores feed the networks (FEATURES).
    ordered = sorted(groups.items(), key=lambda item: neutral not in item[1])  # neutral first
    for region in (*LOCAL, "face"):
        kept: list[np.ndarray] = []
        for action, members in ordered:
            is_neutral = neutral in members
            if region != "face" and not (
                is_neutral or _moves(labels, members[0], region_map.get(region, []))
            ):
                continue
            if region == "face":  # matched at half resolution (see match.tracker)
                x, y, w, h = boxes[region]
                crop = extract_template(
                    cv2.pyrDown(canon_images[action]), (x / 2, y / 2, w / 2, h / 2)
                )
            else:
                crop = extract_template(canon_images[action], boxes[region])
            if not is_neutral and any(_ncc_same_size(crop, k) > DUPLICATE_NCC for k in kept):
                continue
            kept.append(crop)
            names.append(f"{region}.{action}")
            regions.append(region)
            pixels.append(crop)
    return names, regions, pixels


def train(
    labels_dir: Path,
    templates: str = "local",
    smoothing: float | None = None,
    region_map_path: Path | None = None,
    quiet: bool = False,
) -> TrainResult:
    """Learn a model bundle's contents from ``labels_dir`` (see the module docstring)."""
    if templates not in FEATURES:
        raise FacetrackError(f"--templates: unknown mode '{templates}' (local, full or both)", 2)
    region_map = (
        load_region_map(region_map_path, MUSCLE_NAMES) if region_map_path else DEFAULT_REGION_MAP
    )
    labels = read_labels(labels_dir, list(MUSCLE_NAMES), LIBRARY)
    images = [labels.load_image(i) for i in range(len(labels.images))]
    sizes = {im.shape for im in images}
    if len(sizes) != 1:
        raise FacetrackError(f"{labels_dir}: labeled images differ in size ({sorted(sizes)})")
    h, w = images[0].shape
    canonical = _canonical_row(labels)
    S_labels = label_similarities(labels.rois["face"], labels.rois["face"][canonical])
    groups = _groups(labels)
    boxes = _region_boxes(labels, S_labels, groups, canonical, region_map, (w, h))

    stack = np.stack(images).astype(np.float32)
    canon = align.warp_to_canonical(stack, S_labels, (w, h))
    # the canonical view of each action: its first frame (synth renders it unposed)
    canon_images = {action: canon[members[0]] for action, members in groups.items()}
    canon_images[_action_of(groups, canonical)] = canon[canonical]
    names, regions, pixels = build_templates(
        canon_images, labels, groups, canonical, boxes, region_map
    )
    n_local = regions.index("face")
    local = TemplateBank(names[:n_local], regions[:n_local], pixels[:n_local])
    face = TemplateBank(names[n_local:], regions[n_local:], pixels[n_local:])
    centres = np.array(
        [
            [boxes[r][0] + (boxes[r][2] - 1) / 2.0, boxes[r][1] + (boxes[r][3] - 1) / 2.0]
            for r in regions
        ]
    )
    face_template = names.index(f"face.{_action_of(groups, canonical)}")
    layout = FaceLayout(size=(w, h), centres=centres, boxes=boxes, face_template=face_template)
    tracker = FaceTracker(local, face, layout)

    rng = np.random.default_rng(AUGMENT_SEED)
    bar = progress(total=len(images) * len(AUGMENTATIONS), desc="scores", unit="image", quiet=quiet)
    per_variant = []
    with one_torch_thread():
        for noise, blur in AUGMENTATIONS:
            variant = degrade_grey(stack, noise, blur, rng)
            scores = np.empty((len(images), len(names)))
            for start in range(0, len(images), 16):
                stop = min(start + 16, len(images))
                m = tracker.measure(variant[start:stop], S_labels[start:stop])
                scores[start:stop] = m.scores
                bar.update(stop - start)
            per_variant.append(scores)
    bar.close()

    use = [i for i, r in enumerate(regions) if FEATURES[templates](r)]
    # The networks learn from every variant. A labeled frame and its degraded copies are
    # left out together, both to choose each network's smoothing and for the
    # leave-one-out error (the filter's measurement noise), taken on the frames as they are.
    n = len(images)
    frame_of = np.tile(np.arange(n), len(AUGMENTATIONS))
    networks = LocalNetworks.fit(
        np.concatenate(per_variant)[:, use],
        np.tile(labels.activations, (len(AUGMENTATIONS), 1)),
        template_regions=[regions[i] for i in use],
        muscle_names=list(MUSCLE_NAMES),
        region_map=region_map,
        smoothing=SMOOTHING_CANDIDATES if smoothing is None else smoothing,
        groups=frame_of,
    )
    clean = per_variant[0]
    loo = networks.loo_error(frame_of, rows=np.arange(n))
    reduced = build_face_model().reduced

    arrays: dict[str, np.ndarray] = {}
    for key, bank in (("local", local), ("face", face)):
        bank_arrays, _, _ = bank.to_arrays()
        arrays.update({f"bank.{key}.{k}": v for k, v in bank_arrays.items()})
    arrays.update({f"rbf.{k}": v for k, v in networks.to_arrays().items()})
    arrays.update({f"dynamics.{k}": v for k, v in reduced.to_arrays().items()})
    arrays["layout.centres"] = centres
    arrays["train.scores"] = clean
    arrays["loo_error"] = loo
    manifest: dict[str, Any] = {
        "kind": "facetrack-model",
        "muscles": list(MUSCLE_NAMES),
        "templates": names,
        "template_regions": regions,
        "feature_templates": [names[i] for i in use],
        "regions": list(ROI_REGIONS),
        "region_map": region_map,
        "template_mode": templates,
        "training_size": [w, h],
        "boxes": {r: list(b) for r, b in boxes.items()},
        "face_template": face_template,
        "rbf": {"kernel": "linear", "degree": 1,
                "smoothing": {region: net.smoothing
                              for region, (net, _, _) in networks.networks.items()}},
        "loo_error": {m: float(v) for m, v in zip(MUSCLE_NAMES, loo, strict=True)},
        "labels": {"folder": Path(labels_dir).name, "frames": len(images), "actions": len(groups)},
        "trained_with": __version__,
    }
    summary = training_summary(manifest)
    return TrainResult(manifest=manifest, arrays=arrays, summary=summary)


def _action_of(groups: dict[str, list[int]], row: int) -> str:
    return next(a for a, members in groups.items() if row in members)


def training_summary(manifest: dict[str, Any]) -> str:
    """What ``facetrack train`` prints: labeled frames, templates per region, leave-one-out
    error per muscle (from a model's manifest)."""
    lines = [
        f"labeled frames {manifest['labels']['frames']} ({manifest['labels']['actions']} actions), "
        f"training size {manifest['training_size'][0]}x{manifest['training_size'][1]}"
    ]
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
    lines.append("leave-one-out error per muscle (activation units):")
    lines += [f"  {m:<22} {e:.4f}" for m, e in manifest["loo_error"].items()]
    return "\n".join(lines)


def save(result: TrainResult, path: Path) -> None:
    """Write the bundle atomically."""
    save_bundle(path, result.manifest, result.arrays)
