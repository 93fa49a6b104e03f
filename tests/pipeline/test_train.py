"""pipeline.train: frames marked ``template = 0`` train the networks and give no templates;
which templates a region and its parts get."""

from __future__ import annotations

import shutil
from pathlib import Path
from types import SimpleNamespace
from typing import cast

import cv2
import numpy as np
import pandas as pd
import pytest

from facetrack_cli.fem.expressions import LIBRARY, activation_vector
from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.interp.regions import DEFAULT_REGION_MAP
from facetrack_cli.io.labels import LabelSet
from facetrack_cli.pipeline.train import (
    AUGMENTATIONS,
    BROW_PARTS,
    DEGRADE_CHUNK,
    DUPLICATE_NCC,
    PART_DUPLICATE_NCC,
    build_templates,
    degrade_grey,
    train,
    training_summary,
)

LABELS = Path(__file__).resolve().parents[2] / "fixtures" / "clip" / "labels"


@pytest.fixture(scope="module")
def with_mixtures(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The clip's labels plus three frames relabeled as mixtures (template = 0)."""
    folder = tmp_path_factory.mktemp("mixtures") / "labels"
    shutil.copytree(LABELS, folder)
    table = pd.read_csv(folder / "labels.csv")
    table.insert(2, "template", 1)
    extra = table[table["expression"].isin(["smile", "frown", "surprise"])].groupby(
        "expression").head(1).copy()
    mix = activation_vector(LIBRARY["smile"]) + activation_vector(LIBRARY["brow_raise"])
    for i, (index, row) in enumerate(extra.iterrows()):
        name = f"mixture_{i}.png"
        shutil.copy(folder / row["image"], folder / name)
        extra.loc[index, "image"] = name
    extra["expression"] = ""
    extra["template"] = 0
    extra[[f"a.{m}" for m in MUSCLE_NAMES]] = np.clip(mix, -1, 1)
    pd.concat([table, extra]).to_csv(folder / "labels.csv", index=False)
    return folder


def test_mixture_frames_feed_the_networks_and_not_the_templates(with_mixtures: Path) -> None:
    plain = train(LABELS, quiet=True)
    mixed = train(with_mixtures, quiet=True)
    assert mixed.manifest["templates"] == plain.manifest["templates"]
    n_plain, n_mixed = plain.manifest["labels"]["frames"], mixed.manifest["labels"]["frames"]
    assert n_mixed == n_plain + 3
    for region in ("brows", "eye_l", "eye_r", "mouth"):  # every variant of every frame
        assert mixed.arrays[f"rbf.{region}.V"].shape[0] == len(AUGMENTATIONS) * n_mixed
    targets = mixed.arrays["rbf.mouth.Y"][-3:]  # the mixtures' mouth muscles, last variant
    outputs = mixed.arrays["rbf.mouth.outputs"]
    mix = activation_vector(LIBRARY["smile"]) + activation_vector(LIBRARY["brow_raise"])
    np.testing.assert_allclose(targets, np.tile(np.clip(mix, -1, 1)[outputs], (3, 1)))


def test_each_network_chooses_its_smoothing_by_leave_one_out(with_mixtures: Path) -> None:
    result = train(with_mixtures, quiet=True)
    chosen = result.manifest["rbf"]["smoothing"]
    assert set(chosen) == {"brows", "eye_l", "eye_r", "mouth"}
    for region, value in chosen.items():
        assert float(result.arrays[f"rbf.{region}.smoothing"]) == value
    fixed = train(with_mixtures, smoothing=0.0, quiet=True)
    assert set(fixed.manifest["rbf"]["smoothing"].values()) == {0.0}
    assert np.isfinite(result.arrays["loo_error"]).all()


def test_the_summary_reads_bundles_from_before_the_smoothing_choice(with_mixtures: Path) -> None:
    result = train(with_mixtures, smoothing=0.0, quiet=True)
    assert "smoothing per network: brows 0, eye_l 0, eye_r 0, mouth 0" in result.summary
    older = {**result.manifest, "rbf": {"kernel": "linear", "degree": 1, "smoothing": 0.0}}
    lines = training_summary(older).splitlines()
    assert "smoothing 0" in lines and lines[0] == result.summary.splitlines()[0]


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a.ravel(), b.ravel())[0, 1])


def test_a_brow_part_is_kept_by_its_own_pixels_where_its_whole_region_hardly_changes() -> None:
    """Oracle: numpy's correlation of the crops. A frown that changes only the middle of the
    brows box, too little for a whole-brows template of its own (correlation with the
    neutral one above DUPLICATE_NCC), still gets its glabella template, cut from its own
    image; an action the glabella does not tell from one it has gets none, and an action
    that moves no brow muscle gets no brows template of either kind."""
    rng = np.random.default_rng(0)
    neutral = rng.uniform(40, 200, (240, 320)).astype(np.float32)
    box = (100.0, 60.0, 100.0, 20.0)  # the brows box; its glabella is columns 120–179
    x, y, w, h = (int(v) for v in box)
    frown = neutral.copy()
    frown[y:y + h, x + 45:x + 55] += rng.normal(0.0, 13.0, (h, 10)).astype(np.float32)
    raised = neutral.copy()
    raised[y:y + h, x:x + w] = np.roll(raised[y:y + h, x:x + w], -3, axis=0)
    smile = neutral.copy()  # a change of its own in the brows box, which it does not move
    smile[y:y + h, x:x + w] = np.roll(smile[y:y + h, x:x + w], 3, axis=0)
    images = {"neutral": neutral, "frown": frown, "brow_raise": raised,
              "surprise": raised.copy(), "smile": smile}
    actions = list(images)
    activations = np.zeros((len(actions), len(MUSCLE_NAMES)))
    for row, action in enumerate(actions):
        if action != "neutral":
            activations[row] = activation_vector(LIBRARY[action])
    labels = cast(LabelSet, SimpleNamespace(activations=activations))
    boxes = {"brows": box, "eye_l": (200.0, 90.0, 30.0, 20.0), "eye_r": (90.0, 90.0, 30.0, 20.0),
             "mouth": (120.0, 150.0, 80.0, 30.0), "face": (80.0, 40.0, 160.0, 180.0)}
    names, regions, pixels = build_templates(
        images, labels, {a: [i] for i, a in enumerate(actions)}, 0, boxes,
        {"brows": DEFAULT_REGION_MAP["brows"]}, only=None)
    brows = [n for n in names if n.startswith(("brows.", "glabella."))]
    gx0, gw = x + round(0.2 * w), round(0.8 * w) - round(0.2 * w)
    whole = {a: images[a][y:y + h, x:x + w] for a in actions}
    part = {a: images[a][y:y + h, gx0:gx0 + gw] for a in actions}
    assert BROW_PARTS == {"glabella": (0.2, 0.8)}
    assert _ncc(whole["frown"], whole["neutral"]) > DUPLICATE_NCC  # no whole-brows frown
    assert _ncc(part["frown"], part["neutral"]) < DUPLICATE_NCC  # but its glabella differs
    assert _ncc(part["surprise"], part["brow_raise"]) > DUPLICATE_NCC  # the same as the raise
    # smile moves no brow muscle: neither kind of brows template, though its pixels differ
    assert not set(LIBRARY["smile"]) & set(DEFAULT_REGION_MAP["brows"])
    for crops in (whole, part):
        assert all(_ncc(crops["smile"], crops[a]) < DUPLICATE_NCC for a in actions[:-1])
    assert brows == ["brows.neutral", "brows.brow_raise",
                     "glabella.neutral", "glabella.frown", "glabella.brow_raise"]
    for name in brows:
        kind, action = name.split(".")
        expected = (whole if kind == "brows" else part)[action]
        np.testing.assert_array_equal(pixels[names.index(name)], expected)
        assert regions[names.index(name)] == kind


def test_a_part_is_dropped_only_when_it_nearly_repeats_one_kept() -> None:
    """Oracle: numpy's correlation of the crops, and each kind's limit. A whole-brows
    template correlating with a kept one in (DUPLICATE_NCC, PART_DUPLICATE_NCC] is dropped;
    a glabella template in that band is kept (its few pixels change less)."""
    assert DUPLICATE_NCC < PART_DUPLICATE_NCC
    rng = np.random.default_rng(4)
    neutral = rng.uniform(40, 200, (240, 320)).astype(np.float32)
    box = (100.0, 60.0, 100.0, 20.0)
    x, y, w, h = (int(v) for v in box)
    frown = neutral.copy()  # a faint change in the middle of the brows
    frown[y:y + h, x + 45:x + 55] += rng.normal(0.0, 8.5, (h, 10)).astype(np.float32)
    raised = neutral.copy()  # a faint change over the whole brows
    raised[y:y + h, x:x + w] += rng.normal(0.0, 3.5, (h, w)).astype(np.float32)
    images = {"neutral": neutral, "frown": frown, "brow_raise": raised}
    actions = list(images)
    activations = np.zeros((len(actions), len(MUSCLE_NAMES)))
    for row, action in enumerate(actions[1:], start=1):
        activations[row] = activation_vector(LIBRARY[action])
    labels = cast(LabelSet, SimpleNamespace(activations=activations))
    boxes = {"brows": box, "eye_l": (200.0, 90.0, 30.0, 20.0), "eye_r": (90.0, 90.0, 30.0, 20.0),
             "mouth": (120.0, 150.0, 80.0, 30.0), "face": (80.0, 40.0, 160.0, 180.0)}
    names, _, _ = build_templates(images, labels, {a: [i] for i, a in enumerate(actions)}, 0,
                                  boxes, {"brows": DEFAULT_REGION_MAP["brows"]}, only=None)
    gx0, gw = x + round(0.2 * w), round(0.8 * w) - round(0.2 * w)
    crops = {"brows": {a: images[a][y:y + h, x:x + w] for a in actions},
             "glabella": {a: images[a][y:y + h, gx0:gx0 + gw] for a in actions}}
    band = (DUPLICATE_NCC, PART_DUPLICATE_NCC)
    # the cases are in the band the two limits disagree on
    assert band[0] < _ncc(crops["brows"]["brow_raise"], crops["brows"]["neutral"]) <= band[1]
    assert band[0] < _ncc(crops["glabella"]["frown"], crops["glabella"]["neutral"]) <= band[1]
    expected = []
    for kind, limit in (("brows", DUPLICATE_NCC), ("glabella", PART_DUPLICATE_NCC)):
        kept: list[np.ndarray] = []
        for action in actions:
            if all(_ncc(crops[kind][action], k) <= limit for k in kept):
                kept.append(crops[kind][action])
                expected.append(f"{kind}.{action}")
    assert [n for n in names if n.startswith(("brows.", "glabella."))] == expected
    assert expected == ["brows.neutral", "glabella.neutral", "glabella.frown",
                        "glabella.brow_raise"]


def test_templates_cut_again_by_name_are_the_ones_chosen() -> None:
    """Every view's templates are cut by the reference view's names (``only``), the
    reference view's own included: cut again from the same images they are the chosen
    templates, in their order, with the near-duplicates left out (surprise repeats the
    brow raise here, so it has no brows template) and none dropped for repeating another."""
    rng = np.random.default_rng(1)
    neutral = rng.uniform(40, 200, (240, 320)).astype(np.float32)
    images = {"neutral": neutral}
    for action in ("brow_raise", "smile", "mouth_open"):
        images[action] = neutral + rng.normal(0.0, 20.0, neutral.shape).astype(np.float32)
    images["surprise"] = images["brow_raise"].copy()
    actions = list(images)
    activations = np.zeros((len(actions), len(MUSCLE_NAMES)))
    for row, action in enumerate(actions[1:], start=1):
        activations[row] = activation_vector(LIBRARY[action])
    labels = cast(LabelSet, SimpleNamespace(activations=activations))
    boxes = {"brows": (100.0, 60.0, 100.0, 20.0), "eye_l": (200.0, 90.0, 30.0, 20.0),
             "eye_r": (90.0, 90.0, 30.0, 20.0), "mouth": (120.0, 150.0, 80.0, 30.0),
             "face": (80.0, 40.0, 160.0, 180.0)}
    groups = {a: [i] for i, a in enumerate(actions)}
    names, regions, pixels = build_templates(images, labels, groups, 0, boxes,
                                             DEFAULT_REGION_MAP)
    assert "brows.brow_raise" in names and "brows.surprise" not in names
    again, again_regions, again_pixels = build_templates(images, labels, groups, 0, boxes,
                                                         DEFAULT_REGION_MAP, only=names)
    assert again == names and again_regions == regions
    for chosen, cut in zip(pixels, again_pixels, strict=True):
        np.testing.assert_array_equal(cut, chosen)


@pytest.mark.parametrize(("noise", "blur"), [(0.0, 0.0), (3.0, 0.0), (1.5, 0.8)])
def test_degraded_copies_are_one_draw_of_noise_over_the_blurred_stack(
    noise: float, blur: float
) -> None:
    """Drawn a chunk at a time into a reused buffer, the copies equal the whole stack blurred
    by OpenCV, one ``rng.normal`` of its shape added, then clipped: the bundle's scores do
    not depend on the chunk size."""
    stack = np.random.default_rng(3).uniform(-5.0, 260.0, (2 * DEGRADE_CHUNK + 5, 12, 9))
    stack = stack.astype(np.float32)
    expected = stack.copy()
    if blur > 0:
        expected = np.stack([cv2.GaussianBlur(im, (0, 0), blur) for im in stack])
    if noise > 0:
        expected += np.random.default_rng(7).normal(0.0, noise, stack.shape).astype(np.float32)
    expected = np.clip(expected, 0.0, 255.0)
    buffer = np.full_like(stack, np.nan)
    got = degrade_grey(stack, noise, blur, np.random.default_rng(7), out=buffer)
    assert got is buffer
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(degrade_grey(stack, noise, blur, np.random.default_rng(7)),
                                  expected)
