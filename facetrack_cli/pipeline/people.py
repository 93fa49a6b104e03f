"""Several people in one video: one model each, one pass over the frames.

Each person is a model bundle (a trained face) with its own tracker, which acquires,
follows and reacquires its face as a single person's does (:mod:`~facetrack_cli.pipeline.
measure`). The frames are decoded once for all of them. After each group the trackers are
reconciled:

- **No face is held twice.** Where two people's face boxes overlap (:data:`SAME_FACE`) in a
  frame, the one whose own full-face templates score higher there keeps it (the identity
  check that already tells a trained face from another one, :data:`~facetrack_cli.match.
  tracker.FACE_LOST`); the other's frame fails. A tracker that ended its group on a face it
  lost this way forgets it (:meth:`~facetrack_cli.match.views.ViewTracker.forget`) and
  searches again.
- **A search looks elsewhere.** Every tracker's searches leave out the faces the others
  hold at the end of the group (:meth:`~facetrack_cli.match.views.ViewTracker.hold_out`).
- **Each face goes to its person.** Two people's faces can be alike enough that each
  model passes the other's face (two procedural faces of one shape do), so a tracker would
  stay on its side of the frame when a cut swaps the people. Where a person's full-face
  score falls abruptly (:data:`IDENTITY_DROP`), and every :data:`CHECK_EVERY` groups, each
  person's model is measured on every face found in that frame, and the faces go to the
  people by the assignment with the highest summed score (scipy's
  ``linear_sum_assignment``) when it beats the one held by :data:`IDENTITY_MARGIN`; the
  group is then tracked again from that frame with the faces so assigned.

Each person's rows are those of today's single-person table, so each state file reads as one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from facetrack_cli.errors import FacetrackError
from facetrack_cli.fem.muscles import activation_bounds
from facetrack_cli.io.video import TruncatedVideo, open_video
from facetrack_cli.match import align
from facetrack_cli.match.tracker import FACE_LOST, GROUP, Measurement, one_thread
from facetrack_cli.match.views import Readings, ViewTracker
from facetrack_cli.pipeline.measure import (
    Rows,
    TrackOptions,
    group_rows,
    prefetch,
    regroup,
    rows_table,
)
from facetrack_cli.pipeline.scaling import FrameScale
from facetrack_cli.pipeline.trackmodel import TrackModel
from facetrack_cli.progress import progress

#: Two people's face boxes in a frame are the same face from this intersection over union
#: on. Two faces side by side, even touching, overlap far less; one face held by two
#: trackers, whose similarity fits differ by a few pixels, far more.
SAME_FACE = 0.3
#: A fall of a person's full-face score from one frame to the next that calls for an
#: identity check: a cut, or the people changing places. Expressions change the score
#: smoothly (the full-face templates include each action's apex).
IDENTITY_DROP = 0.05
#: Groups between identity checks where nothing called for one.
CHECK_EVERY = 4
#: The gain in summed full-face scores that a new assignment of faces to people must
#: bring: an assignment that only changes measurement noise is not taken.
IDENTITY_MARGIN = 0.03


@dataclass(frozen=True)
class Person:
    """One person to track: the name of their state files, their model, and how the
    video's frames are resized for it (:func:`~facetrack_cli.pipeline.trackmodel.
    video_scale`)."""

    name: str
    model: TrackModel
    scale: FrameScale


def person_names(paths: Sequence[Path]) -> list[str]:
    """Each model's person name, its file's stem (``host.ftm`` → ``host``).

    Raises
    ------
    FacetrackError (usage, 2)
        A model given twice, or two models whose names collide (``a/face.ftm`` and
        ``b/face.ftm``): their state files would have one name.
    """
    seen: dict[str, Path] = {}
    resolved: dict[Path, Path] = {}
    for path in paths:
        real = Path(path).resolve()
        if real in resolved:
            raise FacetrackError(f"{path}: model given twice (-m); each person once", 2)
        resolved[real] = Path(path)
        name = Path(path).stem
        if name in seen:
            raise FacetrackError(
                f"{seen[name]} and {path}: two people named '{name}' (the state files are "
                "named after each model's file name; rename one)", 2)
        seen[name] = Path(path)
    return list(seen)


def person_path(target: Path, name: str) -> Path:
    """``states.csv`` → ``states.host.csv``: a person's state file for the one asked."""
    return target.with_name(f"{target.stem}.{name}{target.suffix}")


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection over union of boxes (..., 4) as x, y, w, h; 0 where either is empty."""
    x0 = np.maximum(a[..., 0], b[..., 0])
    y0 = np.maximum(a[..., 1], b[..., 1])
    x1 = np.minimum(a[..., 0] + a[..., 2], b[..., 0] + b[..., 2])
    y1 = np.minimum(a[..., 1] + a[..., 3], b[..., 1] + b[..., 3])
    inter = np.clip(x1 - x0, 0.0, None) * np.clip(y1 - y0, 0.0, None)
    union = a[..., 2] * a[..., 3] + b[..., 2] * b[..., 3] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def arbitrate(success: np.ndarray, boxes: np.ndarray, identity: np.ndarray,
              same: float = SAME_FACE) -> np.ndarray:
    """Which people lose which frames: (P, B) bool.

    success : (P, B) bool, each person's tracker found their face in the frame.
    boxes : (P, B, 4) their face boxes, video pixels (x, y, w, h).
    identity : (P, B) each person's full-face score (their own model's templates).

    In each frame the successful people claim their faces from the highest identity score
    down (ties: the person listed first); a face overlapping one already claimed by
    ``same`` IoU or more is lost.
    """
    P, B = success.shape
    lost = np.zeros((P, B), bool)
    for b in range(B):
        claimed: list[int] = []
        for k in sorted(np.flatnonzero(success[:, b]), key=lambda k: (-identity[k, b], k)):
            if any(iou(boxes[k, b], boxes[j, b]) >= same for j in claimed):
                lost[k, b] = True
            else:
                claimed.append(int(k))
    return lost


class _Follower:
    """One person's tracker over the shared frames, and their rows so far."""

    def __init__(self, person: Person, options: TrackOptions, decoded: float) -> None:
        self.person = person
        model = person.model
        self.tracker: ViewTracker = model.tracker(person.scale.face_scale, options.engine)
        self.bounds = activation_bounds(model.muscles)
        self.faces = np.array([i for i, r in enumerate(model.manifest["template_regions"])
                               if r == "face"], dtype=np.int64)
        #: frames arrive resized by ``decoded``; this person's tracker wants ``factor``
        self.resize = person.scale.factor / decoded
        self.chunks: list[Rows] = []
        #: the full-face score of the last frame of the previous group (NaN: not found)
        self.last_identity = np.nan

    def frames(self, frames: np.ndarray) -> np.ndarray:
        if self.resize == 1.0:
            return frames
        return np.stack([cv2.resize(f, None, fx=self.resize, fy=self.resize,
                                    interpolation=cv2.INTER_AREA) for f in frames])

    def faces_of(self, m: Measurement, readings: Readings) -> np.ndarray:
        """(B, 4) face boxes in video pixels."""
        return self.tracker.rois(m.S, readings.view)["face"] / self.person.scale.factor

    def identity(self, m: Measurement) -> np.ndarray:
        """(B,) the best full-face score (the confidence for a model without them)."""
        return m.scores[:, self.faces].max(axis=1) if self.faces.size else m.confidence

    def face_at(self, m: Measurement, readings: Readings, b: int) -> tuple[np.ndarray, float,
                                                                         float]:
        """Frame ``b``'s face: its centre (video pixels), its width (video pixels) and roll
        (degrees), from the similarity and the canonical face box of the view it was
        tracked with."""
        x, y, w, h = self._canonical_face(int(readings.view[b]))
        centre = align.apply(m.S[b], np.array([[x + w / 2, y + h / 2]]))[0]
        scale, angle = (float(v) for v in align.decompose(m.S[b])[:2])
        return centre / self.person.scale.factor, scale * w / self.person.scale.factor, angle

    def _canonical_face(self, view: int) -> tuple[float, float, float, float]:
        return self.tracker.trackers[view].layout.boxes["face"]

    def probe(self, frame: np.ndarray, centre: np.ndarray, width: float, angle: float
              ) -> tuple[float, np.ndarray]:
        """This person's full-face score on the face at ``centre`` (video pixels) of
        ``width`` and roll ``angle`` in ``frame`` (this person's resizing of one frame),
        and the similarity measured there (the current view's two-pass measurement)."""
        tracker = self.tracker.trackers[self.tracker.current]
        x, y, w, h = self._canonical_face(self.tracker.current)
        f = self.person.scale.factor
        S = align.similarity(width * f / w, angle, 0.0, 0.0)
        S[:, 2] = centre * f - S[:, :2] @ np.array([x + w / 2, y + h / 2])
        m = tracker.measure(frame[None], S[None])
        return (float(self.identity(m)[0]) if m.success[0] else 0.0), m.S[0]


def measure_people(
    video_path: Path, people: Sequence[Person], options: TrackOptions,
) -> tuple[dict[str, pd.DataFrame], float, TruncatedVideo | None]:
    """Each person's measured table (:func:`~facetrack_cli.pipeline.measure.measure_video`'s
    columns), by their name; the fps; the decoding shortfall of a truncated file."""
    video = open_video(video_path)
    factors = {p.scale.factor for p in people}
    decoded = factors.pop() if len(factors) == 1 else 1.0
    followers = [_Follower(p, options, decoded) for p in people]
    bar = progress(total=video.frame_count, desc=Path(video_path).name, quiet=options.quiet)
    try:
        with one_thread():
            grey = prefetch(video.batches(options.batch, grey=True, scale=decoded),
                            lambda frames: frames.astype(np.float32))
            for group, (frames, stamps) in enumerate(regroup(grey, GROUP)):
                _follow(followers, frames, stamps, group)
                bar.update(len(frames))
    finally:
        bar.close()
    if not followers[0].chunks:
        raise FacetrackError(f"{video_path}: no frames decoded")
    tables = {}
    for f in followers:
        model = f.person.model
        tables[f.person.name] = rows_table(f.chunks, model.muscles, model.manifest["templates"],
                                           model.pose is not None)
    return tables, float(video.fps), video.shortfall()


def _follow(followers: list[_Follower], frames: np.ndarray, stamps: np.ndarray,
            group: int) -> None:
    """Track group number ``group`` for every person, reconcile them, and keep each one's
    rows."""
    own = [f.frames(frames) for f in followers]
    tracked = [f.tracker.track(x) for f, x in zip(followers, own, strict=True)]
    _one_face_each(followers, tracked)
    c = _check_frame(followers, tracked, group)
    if c is not None:
        _assign(followers, tracked, own, c)
    ms = [m for m, _, _ in tracked]
    boxes = [f.faces_of(m, r) for f, (m, r, _) in zip(followers, tracked, strict=True)]
    for k, f in enumerate(followers):
        held = [boxes[j][np.flatnonzero(ms[j].success)[-1]] for j in range(len(followers))
                if j != k and ms[j].success.any()]
        f.tracker.hold_out(np.array(held).reshape(-1, 4) * f.person.scale.factor)
        identity = f.identity(ms[k])
        f.last_identity = float(identity[-1]) if ms[k].success[-1] else np.nan
        f.chunks.append(group_rows(f.tracker, f.person.model, tracked[k], stamps,
                                   f.person.scale.factor, f.bounds))


Tracked = tuple[Measurement, Readings, np.ndarray]


def _fail(tracked: Tracked, lost: np.ndarray) -> None:
    """Mark the ``lost`` frames (B,) bool of a group failed, in place."""
    m, _, pose = tracked
    m.success = m.success & ~lost
    m.confidence = np.where(m.success, m.confidence, 0.0)
    pose[lost] = np.nan


def _one_face_each(followers: list[_Follower], tracked: list[Tracked]) -> None:
    """Where two people hold one face, the lower full-face score loses it (:func:`arbitrate`);
    a tracker that ended the group on a face it lost forgets it."""
    ms = [m for m, _, _ in tracked]
    before = np.stack([m.success.copy() for m in ms])
    boxes = np.stack([f.faces_of(m, r) for f, (m, r, _) in zip(followers, tracked, strict=True)])
    identity = np.stack([f.identity(m) for f, m in zip(followers, ms, strict=True)])
    lost = arbitrate(before, boxes, identity)
    for k, f in enumerate(followers):
        if lost[k].any():
            _fail(tracked[k], lost[k])
            if lost[k, np.flatnonzero(before[k])[-1]]:  # it ended the group on another's face
                f.tracker.forget()


def _check_frame(followers: list[_Follower], tracked: list[Tracked], group: int) -> int | None:
    """The frame of the group to check identities in: the first where a person's
    full-face score fell by :data:`IDENTITY_DROP` or more from the frame before; else the
    last, every :data:`CHECK_EVERY` groups; else None (no check)."""
    first = None
    for f, (m, _, _) in zip(followers, tracked, strict=True):
        series = np.concatenate([[f.last_identity], np.where(m.success, f.identity(m), np.nan)])
        fell = np.flatnonzero(series[:-1] - series[1:] >= IDENTITY_DROP)  # NaN compares False
        if fell.size:
            first = int(fell[0]) if first is None else min(first, int(fell[0]))
    if first is not None:
        return first
    return len(tracked[0][0].success) - 1 if group % CHECK_EVERY == CHECK_EVERY - 1 else None


def _assign(followers: list[_Follower], tracked: list[Tracked], own: list[np.ndarray],
            c: int) -> None:
    """Give the faces found in frame ``c`` to the people whose models score highest on them
    (summed), if that beats the faces as held by :data:`IDENTITY_MARGIN`; the people it
    moves are tracked again from frame ``c``, those it leaves without a face fail from
    there and search again."""
    holders = [k for k, (m, _, _) in enumerate(tracked) if m.success[c]]
    if not holders or (len(holders) == len(followers) == 1):
        return
    faces = [followers[k].face_at(tracked[k][0], tracked[k][1], c) for k in holders]
    score = np.zeros((len(followers), len(holders)))
    measured: dict[tuple[int, int], np.ndarray] = {}
    for j, f in enumerate(followers):
        for i, (centre, width, angle) in enumerate(faces):
            score[j, i], measured[j, i] = f.probe(own[j][c], centre, width, angle)
    held = sum(score[k, i] for i, k in enumerate(holders))
    rows, cols = linear_sum_assignment(score, maximize=True)
    pairs = [(int(j), int(i)) for j, i in zip(rows, cols, strict=True) if score[j, i] >= FACE_LOST]
    if sum(score[j, i] for j, i in pairs) < held + IDENTITY_MARGIN:
        return
    new = dict(pairs)  # person → face
    for i, k in enumerate(holders):
        if new.get(k) == i:
            continue
        if k not in new:  # its face went to its owner, and none is left for it
            _fail(tracked[k], np.arange(len(tracked[k][0].success)) >= c)
            followers[k].tracker.forget()
    for j, i in new.items():
        if holders[i] == j:
            continue
        again = followers[j].tracker.track_from(measured[j, i], own[j][c:])
        tracked[j] = _spliced(tracked[j], c, again)


def _spliced(head: Tracked, c: int, tail: Tracked) -> Tracked:
    """A group's measurement: ``head``'s first ``c`` frames, then ``tail``'s."""
    (a, ra, pa), (b, rb, pb) = head, tail
    m = Measurement(*(np.concatenate([getattr(a, n)[:c], getattr(b, n)])
                      for n in ("scores", "peaks", "S", "success", "confidence")))
    B = len(m.success)
    scores = {}
    for v in set(ra.scores) | set(rb.scores):
        width = (ra.scores[v] if v in ra.scores else rb.scores[v]).shape[1]
        s = np.full((B, width), np.nan)
        if v in ra.scores:
            s[:c] = ra.scores[v][:c]
        if v in rb.scores:
            s[c:] = rb.scores[v]
        scores[v] = s
    readings = Readings(np.concatenate([ra.view[:c], rb.view]),
                        np.concatenate([ra.weights[:c], rb.weights]), scores)
    return m, readings, np.concatenate([pa[:c], pb])
