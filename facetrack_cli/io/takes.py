"""Frames of a synthetic take as training examples: its video beside its ``truth.csv``.

A take that ``facetrack synth`` rendered knows, for every frame, what the face shows: the
deformation state in the muscle basis (``q.*``, the activations whose static face the
frame displays, lagging the controls ``a.*`` by the face's dynamics), the region boxes
(``roi.*``) and the head turn (``pose.yaw``, ``pose.pitch``). Every k-th frame then trains
the networks as a labeled frame would, with no template of its own: the in-between
intensities and blends of a moving face, which apex and mixture labels sample sparsely.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.fem.muscles import activation_bounds
from facetrack_cli.io.truth import read_analysis, read_truth
from facetrack_cli.io.video import open_video

#: The video names ``facetrack synth`` writes, in the order they are looked for.
VIDEO_NAMES = ("video.mkv", "video.mp4")
#: The per-frame states of a take: the truth ``synth`` renders, or the states
#: ``facetrack analyze`` measured (whose rows with ``success`` 0 are left out).
STATE_FILES = ("truth.csv", "analysis.csv")


@dataclass(frozen=True)
class TakeFrames:
    """Every k-th frame of a take, with what its truth says the frame shows.

    Attributes
    ----------
    folder : Path
        The take folder.
    frames : (N,) int64
        Frame numbers taken.
    images : (N, H, W) float32
        Grey frames, 0–255 (the video's luma, as ``track`` reads it).
    activations : (N, k) float64
        ``q.*`` in the order of the muscles asked for, clipped to the controls' range.
    rois : dict of str to (N, 4) float64
        Region → boxes ``x, y, w, h`` in pixels.
    poses : (N, 2) float64
        Head yaw and pitch in degrees (NaN where the truth has no such columns).
    """

    folder: Path
    frames: np.ndarray
    images: np.ndarray
    activations: np.ndarray
    rois: dict[str, np.ndarray]
    poses: np.ndarray


def take_video(folder: Path) -> Path:
    """The take's video: ``video.mkv`` or ``video.mp4``, else any ``video.*`` file or a
    ``video`` image folder (what ``analyze`` links)."""
    for name in VIDEO_NAMES:
        if (folder / name).is_file():
            return folder / name
    others = sorted(p for p in folder.glob("video*")
                    if p.stem == "video" and (p.is_file() or p.is_dir()))
    if others:
        return others[0]
    states = next((n for n in STATE_FILES if (folder / n).is_file()), "its states")
    raise UsageProblem(f"{folder}: no take video ({' or '.join(VIDEO_NAMES)}) beside {states}")


def take_states(folder: Path) -> Path:
    """The take's state file: ``truth.csv``, else ``analysis.csv``."""
    for name in STATE_FILES:
        if (folder / name).is_file():
            return folder / name
    raise UsageProblem(f"{folder}: not a take (no {' or '.join(STATE_FILES)})")


def read_take_frames(folder: str | Path, muscles: Sequence[str], regions: Sequence[str],
                     every: int, size: tuple[int, int]) -> TakeFrames:
    """Read every ``every``-th frame of the take in ``folder`` with its truth.

    Parameters
    ----------
    folder : path
        A ``facetrack synth`` output (``truth.csv`` and its video) or a ``facetrack
        analyze`` output (``analysis.csv`` and a link to its video): frames whose
        ``analysis.csv`` row has ``success`` 0 are not taken.
    muscles : sequence of str
        The k muscles, in the order of the activation columns wanted.
    regions : sequence of str
        The regions whose ``roi.<region>.x|y|w|h`` columns are needed.
    every : int
        Take frames 0, every, 2·every, … (of those the state file has rows for).
    size : (int, int)
        (width, height) the frames must have (the labeled images').

    Raises
    ------
    UsageProblem
        No state file or no video.
    FacetrackError
        A column missing or not finite, another frame size, or fewer frames in the video
        than rows in its truth.
    """
    take = Path(folder)
    if every < 1:
        raise UsageProblem(f"--take-every: expected a whole number >= 1, got {every}")
    truth_path = take_states(take)
    truth = read_truth(truth_path) if truth_path.name == "truth.csv" else \
        read_analysis(truth_path)
    video = take_video(take)
    need = [f"q.{m}" for m in muscles] + [
        f"roi.{r}.{c}" for r in regions for c in ("x", "y", "w", "h")]
    missing = [c for c in need if c not in truth.columns]
    if missing:
        raise FacetrackError(f"{truth_path}: a training take needs column(s) "
                             f"{', '.join(missing[:4])}{' …' if len(missing) > 4 else ''}")
    turns = [c for c in ("pose.yaw", "pose.pitch") if c in truth.columns]
    values = truth[need + turns].to_numpy(dtype=np.float64)
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise FacetrackError(f"{truth_path}: column '{(need + turns)[col]}' needs finite "
                             f"numbers; data row {row + 1} has '{values[row, col]}'")
    numbers = truth["frame"].to_numpy(dtype=np.int64)
    if len(numbers) and (np.any(np.diff(numbers) <= 0) or numbers[0] < 0):
        raise FacetrackError(f"{truth_path}: column 'frame' must increase from 0 or more")
    keep = numbers % every == 0
    if "success" in truth.columns:
        keep &= truth["success"].to_numpy() == 1
    picked = np.flatnonzero(keep)
    wanted = numbers[picked]
    last = int(numbers[-1]) + 1 if len(numbers) else 0
    source = open_video(video)
    if source.size != tuple(size):
        raise FacetrackError(f"{video}: frames are {source.size[0]}x{source.size[1]}, the "
                             f"labeled images {size[0]}x{size[1]}")
    images = np.empty((len(wanted), size[1], size[0]), dtype=np.float32)
    got, first = 0, 0
    for batch, _ in source.batches(64, grey=True):
        pick = wanted[(wanted >= first) & (wanted < first + len(batch))]
        images[got:got + len(pick)] = batch[pick - first]
        got += len(pick)
        first += len(batch)
        if first >= last:
            break
    if first < last:
        raise FacetrackError(f"{video}: {first} frames, but {truth_path.name} has "
                             f"{len(truth)} rows (to frame {last - 1})")
    low, high = activation_bounds(list(muscles))
    rows = values[picked]
    k = len(muscles)
    rois = {r: rows[:, k + 4 * i:k + 4 * i + 4] for i, r in enumerate(regions)}
    poses = rows[:, len(need):len(need) + 2] if len(turns) == 2 \
        else np.full((len(wanted), 2), np.nan)
    return TakeFrames(folder=take, frames=wanted.astype(np.int64), images=images,
                      activations=np.clip(rows[:, :k], low, high), rois=rois, poses=poses)
