"""Two people for the several-person tests: procedural faces 0 and 3, each with a model
trained on its own labels and a held-out take, made once per test run
(:func:`~support.cache.made_once`) and shared by tests/pipeline and tests/cli."""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facetrack_cli.io.video import VideoSink, open_video
from facetrack_cli.pipeline.synth import SynthOptions, synthesize
from facetrack_cli.pipeline.train import save, train

SIZE = (160, 120)
FRAMES = 96
#: person name → procedural face
FACES = {"f0": 0, "f3": 3}


@dataclass(frozen=True)
class Pair:
    root: Path

    @property
    def models(self) -> dict[str, Path]:
        return {name: self.root / f"{name}.ftm" for name in FACES}

    @property
    def takes(self) -> dict[str, Path]:
        """Each person's held-out take folder (video, truth.csv)."""
        return {name: self.root / f"{name}-test" for name in FACES}

    def video(self, name: str) -> Path:
        return next(self.takes[name].glob("video.*"))

    def compose(self, out: Path, layout: list[str]) -> Path:
        """A 2W × H video at ``out``: in each of ``len(layout)`` equal parts of the frames,
        the left and right halves show the people named by the part's two letters ('a' =
        f0, 'b' = f3, '-' = a grey background)."""
        people = {"a": decoded(self.video("f0")), "b": decoded(self.video("f3"))}
        background = np.full_like(people["a"][0], 90)
        w, h = SIZE
        with VideoSink(out, 30.0, (2 * w, h), codec="ffv1") as sink:
            for i in range(FRAMES):
                part = layout[i * len(layout) // FRAMES]
                sink.write(np.concatenate(
                    [people[c][i] if c in people else background for c in part], axis=1))
        return out


def decoded(path: Path) -> list[np.ndarray]:
    """Every frame of a video, BGR."""
    frames: list[np.ndarray] = []
    for batch, _ in open_video(path).batches(32):
        frames.extend(f.copy() for f in batch)
    return frames


def make_pair(root: Path) -> None:
    """Render, train and write the pair into ``root`` (all of it, or nothing)."""
    tmp = Path(tempfile.mkdtemp(dir=root.parent, prefix=".pair-"))
    for name, face in FACES.items():
        labels = synthesize(tmp / f"{name}-train", SynthOptions(
            face=face, duration=0.2, size=SIZE, labels_per_expression=1, label_mixtures=0,
            label_views=()), quiet=True)
        save(train(labels.labels, quiet=True), tmp / f"{name}.ftm")
        synthesize(tmp / f"{name}-test", SynthOptions(
            face=face, seed=2, duration=FRAMES / 30.0, size=SIZE, timeline="random",
            labels_per_expression=1, label_mixtures=0, label_views=()), quiet=True)
        shutil.rmtree(tmp / f"{name}-train")
    # f3 again, trained on frames twice the size: another layout and another resize
    labels = synthesize(tmp / "f3-big-train", SynthOptions(
        face=3, duration=0.2, size=(2 * SIZE[0], 2 * SIZE[1]), labels_per_expression=1,
        label_mixtures=0, label_views=()), quiet=True)
    save(train(labels.labels, quiet=True), tmp / "f3-big.ftm")
    shutil.rmtree(tmp / "f3-big-train")
    tmp.rename(root)
