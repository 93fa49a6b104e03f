"""Frames marked ``template = 0`` train the networks and give no templates (pipeline.train)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from facetrack_cli.fem.expressions import LIBRARY, activation_vector
from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.pipeline.train import AUGMENTATIONS, train, training_summary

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
