"""``facetrack train`` and ``inspect`` on the fixture clip's labels: the bundle read back; refusals.

The model trained with the defaults is shared by the session (``clip_model`` in conftest.py).
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import pytest
from scipy.interpolate import RBFInterpolator

from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.interp.regions import DEFAULT_REGION_MAP
from facetrack_cli.io.bundle import load_bundle
from facetrack_cli.match.tracker import ANCHOR_WEIGHTS
from facetrack_cli.pipeline.train import BROW_PARTS, CORNER_WIDTH

Facetrack = Callable[..., Any]  # the `facetrack` fixture of conftest.py
FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"
LABELS = FIXTURES / "clip" / "labels"
BAD = FIXTURES / "bad"
LOCAL = ("brows", "eye_l", "eye_r", "mouth")
CORNERS = ("corner_l", "corner_r")  # the lip corners, read by the mouth network
PARTS = tuple(BROW_PARTS)  # the brow parts, read by the brows network


@pytest.fixture(scope="module")
def bundle(clip_model: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    return load_bundle(clip_model)


def test_bundle_holds_muscles_templates_size_and_loo_error(
    bundle: tuple[dict[str, Any], dict[str, np.ndarray]],
) -> None:
    manifest, arrays = bundle
    assert manifest["muscles"] == list(MUSCLE_NAMES)
    assert manifest["training_size"] == [320, 240]
    templates, regions = manifest["templates"], manifest["template_regions"]
    assert len(templates) == len(regions) == len(set(templates)) > 0
    for name, region in zip(templates, regions, strict=True):
        assert name.split(".", 1)[0] == region
    for region in LOCAL:  # every region has its neutral view to compare the others with
        assert f"{region}.neutral" in templates
    assert set(manifest["loo_error"]) == set(MUSCLE_NAMES)
    loo = np.array([manifest["loo_error"][m] for m in MUSCLE_NAMES])
    assert np.isfinite(loo).all() and (loo >= 0).all()
    np.testing.assert_allclose(arrays["loo_error"], loo)


def parent_and_parts(
    bundle: tuple[dict[str, Any], dict[str, np.ndarray]], parent: str, parts: tuple[str, ...]
) -> tuple[list[str], dict[str, np.ndarray], np.ndarray, list[str], list[str]]:
    """Template names, each local template's pixels (unpacked from the bundle's flat array
    here), the centres, and the names of the ``parent`` region's templates and of its
    ``parts``' templates."""
    manifest, arrays = bundle
    names, regions = manifest["templates"], manifest["template_regions"]
    shapes = arrays["bank.local.template_shapes"]
    ends = np.cumsum(shapes[:, 0] * shapes[:, 1])
    flat = arrays["bank.local.template_pixels"]
    pixels = {name: flat[e - h * w:e].reshape(h, w)
              for name, (h, w), e in zip(names[:len(shapes)], shapes, ends, strict=True)}
    whole = [n for n, r in zip(names, regions, strict=True) if r == parent]
    cut = [n for n, r in zip(names, regions, strict=True) if r in parts]
    return names, pixels, arrays["layout.centres"], whole, cut


def test_lip_corner_templates_are_the_ends_of_each_mouth_template(
    bundle: tuple[dict[str, Any], dict[str, np.ndarray]],
) -> None:
    """Oracle: column slices of each whole-mouth template's own pixels (read from the bundle
    here), and the centres of those slices; the mouth network reads the corners too."""
    manifest, arrays = bundle
    names, pixels, centres, whole, corners = parent_and_parts(bundle, "mouth", CORNERS)
    assert whole and len(corners) == 2 * len(whole)
    for name in whole:
        action = name.split(".", 1)[1]
        mouth = pixels[name]
        h, w = mouth.shape
        width = max(1, round(w * CORNER_WIDTH))
        left, right = pixels[f"corner_r.{action}"], pixels[f"corner_l.{action}"]
        np.testing.assert_array_equal(left, mouth[:, :width])  # the face's right: image left
        np.testing.assert_array_equal(right, mouth[:, w - width:])
        centre = centres[names.index(name)]
        shift = np.array([(w - width) / 2.0, 0.0])
        np.testing.assert_allclose(centres[names.index(f"corner_r.{action}")], centre - shift)
        np.testing.assert_allclose(centres[names.index(f"corner_l.{action}")], centre + shift)
    assert set(corners) <= set(manifest["feature_templates"])
    features = manifest["feature_templates"]  # the networks' inputs index into these
    columns = [i for i, n in enumerate(features) if n in whole or n in corners]
    np.testing.assert_array_equal(arrays["rbf.mouth.inputs"], columns)


def test_brow_part_templates_are_column_slices_of_each_brows_template(
    bundle: tuple[dict[str, Any], dict[str, np.ndarray]],
) -> None:
    """Oracle: column slices of each whole-brows template's own pixels (read from the bundle
    here), from round(w * left) to round(w * right), and the centres of those slices; the
    brows network reads the parts too, and the tracker anchors on none of them (they are
    regions of their own)."""
    manifest, arrays = bundle
    names, pixels, centres, whole, parts = parent_and_parts(bundle, "brows", PARTS)
    assert PARTS and {"brows.brow_raise", "brows.frown"} <= set(whole)
    assert len(parts) == len(PARTS) * len(whole)
    for name in whole:
        action = name.split(".", 1)[1]
        brows = pixels[name]
        h, w = brows.shape
        centre = centres[names.index(name)]
        for part, (left, right) in BROW_PARTS.items():
            a, b = round(w * left), round(w * right)
            np.testing.assert_array_equal(pixels[f"{part}.{action}"], brows[:, a:b])
            shift = np.array([(a + b - 1) / 2.0 - (w - 1) / 2.0, 0.0])
            np.testing.assert_allclose(centres[names.index(f"{part}.{action}")], centre + shift)
    features = manifest["feature_templates"]
    columns = [i for i, n in enumerate(features) if n in whole or n in parts]
    np.testing.assert_array_equal(arrays["rbf.brows.inputs"], columns)
    assert not set(PARTS) & set(ANCHOR_WEIGHTS)


def test_loo_error_is_the_leave_one_out_rms_of_each_regions_network(
    bundle: tuple[dict[str, Any], dict[str, np.ndarray]],
) -> None:
    """Oracle: scipy's linear RBF with a degree-1 tail and the network's own smoothing,
    refitted on every variant without each labeled frame and its degraded copies, and
    evaluated on the frame as it is."""
    manifest, arrays = bundle
    labels = pd.read_csv(LABELS / "labels.csv")
    n = len(labels)
    scores = arrays["train.scores"]  # one row per labeled frame, one column per template
    assert scores.shape == (n, len(manifest["templates"]))
    residuals: dict[str, list[np.ndarray]] = {}
    for region, muscles in DEFAULT_REGION_MAP.items():
        V, Y = arrays[f"rbf.{region}.V"], arrays[f"rbf.{region}.Y"]  # variants, frame order
        assert len(V) % n == 0 and len(V) > n
        # the mouth network also reads the lip corners, the brows one the brow parts
        # (regions of their own)
        reads = {"mouth": (region, *CORNERS), "brows": (region, *PARTS)}.get(region, (region,))
        columns = [i for i, r in enumerate(manifest["template_regions"]) if r in reads]
        np.testing.assert_array_equal(V[:n], scores[:, columns])  # the first variant: as is
        smoothing = manifest["rbf"]["smoothing"][region]
        frame = np.arange(len(V)) % n
        left_out = np.empty((n, Y.shape[1]))
        for i in range(n):
            keep = frame != i
            net = RBFInterpolator(V[keep], Y[keep], kernel="linear", degree=1,
                                  smoothing=smoothing)
            left_out[i] = Y[i] - net(V[i : i + 1])[0]
        for j, m in enumerate(muscles):
            residuals.setdefault(m, []).append(left_out[:, j])
    for m, parts in residuals.items():
        # a muscle driven by several regions (gaze_x: both eyes) gets their mean
        expected = np.sqrt(np.mean(np.mean(parts, axis=0) ** 2))
        assert manifest["loo_error"][m] == pytest.approx(expected, rel=1e-6), m


def test_summary_lists_templates_and_loo_errors(
    facetrack: Facetrack, tmp_path: Path, bundle: tuple[dict[str, Any], dict[str, np.ndarray]]
) -> None:
    manifest, _ = bundle
    model = tmp_path / "face.ftm"
    outcome = facetrack("train", LABELS, "-o", model, "--quiet")
    assert outcome.code == 0, outcome.stderr
    assert outcome.stderr == ""
    lines = outcome.stdout.splitlines()
    assert lines[-1] == f"wrote {model}"
    listed = {}
    for line in lines:
        region, _, rest = line.strip().partition(" ")
        if region in (*LOCAL, *CORNERS, *PARTS, "face") and ":" in rest:
            listed[region] = [a.strip() for a in rest.split(":", 1)[1].split(",")]
    for name, region in zip(manifest["templates"], manifest["template_regions"], strict=True):
        assert name.split(".", 1)[1] in listed[region], name
    loo = {}
    for line in lines:
        parts = line.split()
        if len(parts) == 2 and parts[0] in MUSCLE_NAMES:
            loo[parts[0]] = float(parts[1])
    assert set(loo) == set(MUSCLE_NAMES)
    for m, value in loo.items():
        assert value == pytest.approx(manifest["loo_error"][m], abs=6e-5)
    # training is deterministic: the same labels give the same bundle contents
    again, arrays = load_bundle(model)
    assert again["templates"] == manifest["templates"]
    np.testing.assert_array_equal(arrays["loo_error"], bundle[1]["loo_error"])


def test_inspect_prints_the_manifest_and_draws_a_sheet(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path,
    bundle: tuple[dict[str, Any], dict[str, np.ndarray]],
) -> None:  # fmt: skip
    sheet = tmp_path / "x.png"
    outcome = facetrack("inspect", clip_model, "--sheet", sheet)
    assert outcome.code == 0, outcome.stderr
    text, _, tail = outcome.stdout.partition("\narrays: ")
    printed = json.loads(text)
    manifest = {k: v for k, v in bundle[0].items() if k != "arrays"}
    assert printed == manifest
    assert hashlib.sha256(clip_model.read_bytes()).hexdigest() in tail
    assert f"wrote {sheet}" in tail
    image = cv2.imread(str(sheet))
    assert image is not None
    largest = max(np.prod(s) for s in bundle[1]["bank.local.template_shapes"])
    assert image.shape[0] * image.shape[1] >= largest
    assert image.std() > 0


@pytest.mark.parametrize(
    ("bundle", "words"),
    [
        (BAD / "corrupt_bundle.ftm", ["not a zip"]),
        (BAD / "tampered_bundle.ftm", ["SHA-256"]),
        (BAD / "bundle_forged_size.ftm", ["arrays/weights.npy", "24 bytes", "3,000,000,128"]),
        (BAD / "bundle_deep_manifest.ftm", ["manifest.json", "nested 2000 levels"]),
        (BAD / "bundle_big_directory.ftm", ["directory", "67,108,864"]),
    ],
)
def test_inspect_refuses_corrupt_bundles(
    facetrack: Facetrack, tmp_path: Path, bundle: Path, words: list[str]
) -> None:
    outcome = facetrack("inspect", bundle, "--sheet", tmp_path / "x.png")
    outcome.assert_refused(str(bundle), *words)
    assert outcome.stdout == "" and list(tmp_path.iterdir()) == []


def test_inspect_refuses_a_bomb_naming_the_entry_and_both_sizes(
    facetrack: Facetrack, tmp_path: Path, bomb: Path
) -> None:
    outcome = facetrack("inspect", bomb, "--sheet", tmp_path / "x.png")
    outcome.assert_refused(str(bomb), "arrays/bomb.npy", "3,000,000,128", "1,073,741,824")
    assert outcome.code == 1 and outcome.stdout == "" and list(tmp_path.iterdir()) == []


def test_inspect_refuses_a_sheet_in_a_missing_folder(
    facetrack: Facetrack, tmp_path: Path, clip_model: Path
) -> None:
    sheet = tmp_path / "missing" / "x.png"
    outcome = facetrack("inspect", clip_model, "--sheet", sheet)
    outcome.assert_refused(str(sheet), "does not exist")
    assert list(tmp_path.iterdir()) == []


def test_local_templates_feed_no_full_face_network(
    bundle: tuple[dict[str, Any], dict[str, np.ndarray]],
) -> None:
    manifest, arrays = bundle
    assert manifest["template_mode"] == "local"  # the default
    features = manifest["feature_templates"]
    assert features and not [f for f in features if f.startswith("face.")]
    assert {f.split(".", 1)[0] for f in features} == {*LOCAL, *CORNERS, *PARTS}
    assert not [k for k in arrays if k.startswith("rbf.face.")]


def test_both_adds_full_face_templates_to_the_features(
    facetrack: Facetrack, tmp_path: Path
) -> None:
    model = tmp_path / "both.ftm"
    outcome = facetrack("train", LABELS, "-o", model, "--templates", "both", "--quiet")
    assert outcome.code == 0, outcome.stderr
    manifest, _ = load_bundle(model)
    regions = {f.split(".", 1)[0] for f in manifest["feature_templates"]}
    assert regions == {*LOCAL, *CORNERS, *PARTS, "face"}


def test_full_uses_full_face_templates_only(facetrack: Facetrack, tmp_path: Path) -> None:
    model = tmp_path / "full.ftm"
    outcome = facetrack("train", LABELS, "-o", model, "--templates", "full", "--quiet")
    assert outcome.code == 0, outcome.stderr
    manifest, _ = load_bundle(model)
    assert {f.split(".", 1)[0] for f in manifest["feature_templates"]} == {"face"}


# --- refusals ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("folder", "words"),
    [
        ("labels_missing_image", ["line 3", "missing.png"]),
        ("labels_nan", ["line 2", "a.jaw_open", "nan"]),
        ("labels_unknown_expression", ["line 2", "grimace"]),
        ("labels_duplicate", ["line 3", "twice"]),
        ("labels_outside", ["line 3", "outside"]),
        ("labels_absolute", ["line 2", "absolute"]),
        ("labels_empty", ["empty"]),
        ("labels_no_rows", ["no label rows"]),
        ("labels_no_csv", ["not found"]),
        ("labels_non_numeric", ["line 2", "wide"]),
        ("labels_unknown_muscle", ["nose_wrinkle"]),
        ("labels_unreadable_image", ["line 3", "broken.png"]),
        ("labels_no_rois", ["ROI"]),
        ("labels_roi_outside", ["line 2", "roi.mouth"]),
        ("labels_roi_nonpositive", ["line 2", "roi.eye_l"]),
    ],
)
def test_bad_labels_are_refused_naming_the_file(
    facetrack: Facetrack, tmp_path: Path, folder: str, words: list[str]
) -> None:
    model = tmp_path / "face.ftm"
    outcome = facetrack("train", BAD / folder, "-o", model, "--quiet")
    outcome.assert_refused(str(BAD / folder / "labels.csv"), *words)
    assert list(tmp_path.iterdir()) == []


def test_labels_without_a_neutral_frame_are_refused(facetrack: Facetrack, tmp_path: Path) -> None:
    folder = tmp_path / "labels"
    folder.mkdir()
    labels = pd.read_csv(LABELS / "labels.csv")
    labels = labels[labels["expression"] != "neutral"]
    for image in labels["image"]:
        shutil.copy(LABELS / image, folder / image)
    labels.to_csv(folder / "labels.csv", index=False)
    outcome = facetrack("train", folder, "-o", tmp_path / "face.ftm", "--quiet")
    outcome.assert_refused(str(folder / "labels.csv"), "neutral")
    assert not (tmp_path / "face.ftm").exists()


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ('{"brows": ["frontalis_inner_l"', ["JSON"]),
        ('{"brows": ["nose_wrinkle"]}', ["nose_wrinkle"]),
    ],
)
def test_bad_region_maps_are_refused(
    facetrack: Facetrack, tmp_path: Path, text: str, words: list[str]
) -> None:
    region_map = tmp_path / "regions.json"
    region_map.write_text(text)
    outcome = facetrack("train", LABELS, "-o", tmp_path / "face.ftm", "--region-map", region_map,
                        "--quiet")  # fmt: skip
    outcome.assert_refused(str(region_map), *words)
    assert not (tmp_path / "face.ftm").exists()


@pytest.mark.parametrize("value", ["nan", "inf"])
def test_non_finite_smoothing_is_a_usage_error(
    facetrack: Facetrack, tmp_path: Path, value: str
) -> None:
    outcome = facetrack("train", LABELS, "-o", tmp_path / "face.ftm", "--smoothing", value,
                        "--quiet")  # fmt: skip
    assert outcome.code == 2 and "Traceback" not in outcome.stderr, outcome.stderr
    assert "--smoothing" in outcome.stderr.strip().splitlines()[-1]
    assert list(tmp_path.iterdir()) == []


def test_missing_labels_folder_is_a_usage_error(facetrack: Facetrack, tmp_path: Path) -> None:
    outcome = facetrack("train", tmp_path / "nowhere", "-o", tmp_path / "face.ftm")
    assert outcome.code == 2 and "Traceback" not in outcome.stderr
    assert "nowhere" in outcome.stderr.splitlines()[-1]
    assert list(tmp_path.iterdir()) == []


def test_unwritable_output_is_refused_and_nothing_is_written(
    facetrack: Facetrack, tmp_path: Path
) -> None:
    model = tmp_path / "missing" / "face.ftm"
    outcome = facetrack("train", LABELS, "-o", model, "--quiet")
    outcome.assert_refused(str(model))
    assert list(tmp_path.iterdir()) == []
