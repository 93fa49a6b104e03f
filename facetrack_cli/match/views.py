"""View-based tracking: one face tracker per head view, chosen by the estimated head turn.

Templates of a frontal face stop matching once the head turns out of the image plane: at
a yaw of 15–20° the brows' best score falls from about 0.65 to 0.25 (the eyes' stays near
0.8), and a network trained on frontal scores reads the turn as a frown. The paper's
references [3, 4] recognize objects from a few example views and interpolate between them;
here every labeled head view (front, yaw ±10°, ±20°, pitch ±10°, …) has its own templates
and networks (``facetrack train``), and each frame is measured with the view nearest to
its head turn. A view's networks learn from renders within half the spacing of its
neighbours (synth jitters each view's turn by ±5° on a 10° grid), so a frame near the border
of two views' cells is read by either at the edge of its training: there the views around
the frame measure it, and their networks' outputs are blended (:func:`blend_weights`).

The turn itself is estimated from the scores of *pose templates*: the neutral full face of
every view, matched (at half resolution, like the other full-face templates) in every
view's tracker at the same place of the canonical face frame. A radial-basis network,
trained on the labeled frames' pose-template scores and their known yaw and pitch, maps
those scores to (yaw, pitch) degrees.

All views share one canonical face frame (each labeled frame is mapped into it by its face
box), so the similarity a view's tracker finds is the one every view's tracker would start
from, and a frame can be measured again with another view from it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from facetrack_cli.match.tracker import FaceTracker, Measurement

#: Region of the pose templates (the neutral full face of each view) in a view's face bank.
POSE_REGION = "pose"
#: What a :class:`FaceTracker` remembers of the video (pose history, the last good pose,
#: the searches made while lost): handed to the view that measures the next group.
_TRACKING_STATE = ("_history", "_gap", "_last_good", "_frames", "_searched",
                   "_searched_full", "_searched_S")
#: Width of the band (a fraction of the spacing of two neighbouring views) around the border
#: of their cells in which both measure a frame and their outputs are blended; 1 is
#: bilinear interpolation over the whole cell, 0 the nearest view alone. Wider bands measure
#: more turned frames twice; at 1 a frame still at a view's own turn is too, as its estimated
#: turn is never exactly the view's. Calibrated on the portrait panel
#: (``benchmarks/bench_generalize.py --panel``, the turning takes and the moving ones, which
#: turn by up to 8°): wider bands read turned frames better, and 0.75 leaves the first
#: eighth of the spacing, where a still head's estimated turn mostly lies, to the view alone.
BLEND_BAND = 0.75
#: Smallest weight of a view in a frame's blend: a view that would weigh less neither measures
#: the frame nor enters its reading (the others share its weight). A still head's estimated
#: turn wanders a degree or two into the band, where the neighbour would weigh a few percent
#: and cost a whole view's matching. Calibrated on the portrait panel
#: (``benchmarks/bench_generalize.py --panel``, every take; ``bench_targets.py --parts views``
#: for the cost): at 0.03 no take of any face moves by more than 0.0004 of mean r; at 0.05
#: Connery's turning take loses 0.0009 and falls under its goal (0.93), at 0.1 py-feat's
#: woman's still take loses 0.003.
MIN_BLEND_WEIGHT = 0.03


def grid_of(views: np.ndarray) -> np.ndarray | None:
    """(n_yaw, n_pitch) index of the view at each node of the yaw × pitch grid the views
    (V, 2) form, yaw and pitch ascending; None when they form no complete grid."""
    yaws, pitches = np.unique(views[:, 0]), np.unique(views[:, 1])
    grid = np.full((len(yaws), len(pitches)), -1)
    for k, (yaw, pitch) in enumerate(views):
        i, j = np.searchsorted(yaws, yaw), np.searchsorted(pitches, pitch)
        if grid[i, j] >= 0:
            return None  # two views at one turn
        grid[i, j] = k
    return None if (grid < 0).any() else grid


def _axis_weights(x: np.ndarray, nodes: np.ndarray, band: float) -> np.ndarray:
    """(B, n) weights of the ``nodes`` (n,) ascending along one axis for positions x (B,):
    the two nodes around x share it by a ramp ``band`` of their spacing wide, centred on
    their midpoint; past the ends, the end node alone."""
    w = np.zeros((len(x), len(nodes)))
    if len(nodes) == 1:
        w[:, 0] = 1.0
        return w
    x = np.clip(x, nodes[0], nodes[-1])
    i = np.clip(np.searchsorted(nodes, x, side="right") - 1, 0, len(nodes) - 2)
    t = (x - nodes[i]) / (nodes[i + 1] - nodes[i])
    upper = np.clip((t - 0.5) / band + 0.5, 0.0, 1.0) if band > 0 else (t > 0.5) * 1.0
    rows = np.arange(len(x))
    w[rows, i] = 1.0 - upper
    w[rows, i + 1] += upper
    return w


def blend_weights(pose: np.ndarray, views: np.ndarray, grid: np.ndarray,
                  band: float = BLEND_BAND, floor: float = MIN_BLEND_WEIGHT) -> np.ndarray:
    """(B, V) weight of each view in the reading of frames turned by ``pose`` (B, 2) degrees.

    The product of a ramp along yaw and one along pitch (:func:`_axis_weights`) over the
    grid (:func:`grid_of`) of the views (V, 2): the weights of a frame sum to 1; within a
    view's cell, away from its borders, that view has weight 1; near a border two views
    share the frame, near a corner four. Weights below ``floor`` (:data:`MIN_BLEND_WEIGHT`,
    at most 0.25, the least of a frame's largest weight) are dropped and the frame's others
    scaled back to a sum of 1. ``band = 1`` with ``floor = 0`` is bilinear interpolation.
    """
    if not 0.0 <= floor <= 0.25:
        raise ValueError(f"blend weight floor {floor} outside [0, 0.25]")
    yaws, pitches = np.unique(views[:, 0]), np.unique(views[:, 1])
    wy = _axis_weights(pose[:, 0], yaws, band)
    wp = _axis_weights(pose[:, 1], pitches, band)
    W = np.zeros((len(pose), len(views)))
    W[:, grid.ravel()] = (wy[:, :, None] * wp[:, None, :]).reshape(len(pose), -1)
    dropped = (W > 0.0) & (floor > W)
    if dropped.any():  # the other frames' weights stay as the ramps made them
        rows = dropped.any(axis=1)
        W[dropped] = 0.0
        W[rows] /= W[rows].sum(axis=1, keepdims=True)
    return W


@dataclass
class Readings:
    """How a group's frames are read: the view each was tracked with, and the views whose
    networks observe it.

    view : (B,) int, the view each frame was tracked with (its scores, peaks and pose).
    weights : (B, V), each frame's weight of every view (a row sums to 1).
    scores : view → (B, T) scores V(t) of that view's templates; a frame's row is valid
        where its weight of the view is positive.
    """

    view: np.ndarray
    weights: np.ndarray
    scores: dict[int, np.ndarray]


class _Seen:
    """A group's measurements by every view that measured each frame."""

    def __init__(self, B: int, V: int) -> None:
        self.scores: dict[int, np.ndarray] = {}
        self.confidence = np.zeros((B, V))
        self.tried = np.zeros((B, V), bool)
        self.ok = np.zeros((B, V), bool)

    def add(self, v: int, rows: np.ndarray, part: Measurement) -> None:
        """View ``v``'s measurement ``part`` of frames ``rows``: the latest of a frame by a
        view is the one its reading uses (the tracker's own after its recovery)."""
        into = self.scores.setdefault(v, np.full((len(self.ok), part.scores.shape[1]), np.nan))
        into[rows] = part.scores
        self.confidence[rows, v] = np.where(part.success, part.confidence, 0.0)
        self.tried[rows, v] = True
        self.ok[rows, v] = part.success


class ViewTracker:
    """Stateful tracking over a video with a :class:`FaceTracker` per head view.

    Parameters
    ----------
    trackers : sequence of FaceTracker (V,)
        One per view, the reference (front) view first. Their banks hold the same template
        names in the same order, so their scores are columns of one table.
    views : array (V, 2)
        Each view's (yaw, pitch), degrees.
    estimate_pose : callable, optional
        (B, T) scores → (B, 2) estimated (yaw, pitch), degrees; required with V > 1.
    band : float
        Width of the blending band (:data:`BLEND_BAND`); views that form no complete grid
        are not blended (each frame is read by its nearest view).
    floor : float
        Smallest weight of a view in a frame's blend (:data:`MIN_BLEND_WEIGHT`): a view
        below it does not measure the frame.

    Each group of frames is measured with the view chosen for the previous group; a frame
    whose estimated turn lies nearer another view is measured again with that one (from the
    similarity already found; kept where it succeeds), and the next group starts from the
    view of the last good frame. A frame near the border of its view's cell is measured by
    the neighbouring views too (from its similarity; views that fail it drop out of its
    blend), for :meth:`~facetrack_cli.pipeline.track.TrackModel.observe`.
    """

    def __init__(self, trackers: Sequence[FaceTracker], views: np.ndarray,
                 estimate_pose: Callable[[np.ndarray], np.ndarray] | None = None,
                 band: float = BLEND_BAND, floor: float = MIN_BLEND_WEIGHT) -> None:
        self.trackers = list(trackers)
        self.views = np.asarray(views, dtype=np.float64).reshape(len(self.trackers), 2)
        if len(self.trackers) > 1 and estimate_pose is None:
            raise ValueError("ViewTracker: several views need a pose estimate")
        self.estimate_pose = estimate_pose
        self.band = band
        self.floor = floor
        self.grid = grid_of(self.views) if len(self.trackers) > 1 else None
        self.current = 0

    def _nearest(self, pose: np.ndarray) -> np.ndarray:
        """(B,) index of the view nearest to each (yaw, pitch); NaN poses keep the current."""
        d = ((pose[:, None, :] - self.views[None]) ** 2).sum(axis=2)
        nearest = np.argmin(np.nan_to_num(d, nan=np.inf), axis=1)
        return np.where(np.isfinite(pose).all(axis=1), nearest, self.current)

    def _pose(self, scores: np.ndarray) -> np.ndarray:
        if self.estimate_pose is None or not len(scores):
            return np.full((len(scores), 2), np.nan)
        return np.asarray(self.estimate_pose(scores), dtype=np.float64).reshape(-1, 2)

    def track(self, frames: np.ndarray) -> tuple[Measurement, Readings, np.ndarray]:
        """Measure a group of consecutive frames (as :meth:`FaceTracker.track`).

        Returns
        -------
        m : Measurement, of the view each frame was tracked with; its confidence is the
            blend's (the views' confidences, weighted as their outputs are)
        readings : Readings
        pose : (B, 2) estimated (yaw, pitch) degrees, NaN with one view or where failed
        """
        first = self.trackers[self.current]
        m = first.track(frames)
        view = np.full(len(frames), self.current)
        pose = self._pose(m.scores)
        seen = _Seen(len(frames), len(self.trackers))
        seen.add(self.current, np.arange(len(frames)), m)
        if len(self.trackers) > 1:
            # a frame the current view failed is tried with the view of its estimated turn
            # too: the face may be there but turned (the first frames of a video, say)
            want = self._nearest(pose)
            for v in np.unique(want[want != view]):
                idx = np.flatnonzero((want == v) & (view != v))
                again = self.trackers[v].measure(frames[idx], m.S[idx])
                seen.add(int(v), idx, again)
                ok = again.success
                for name in ("scores", "peaks", "S", "success", "confidence"):
                    getattr(m, name)[idx[ok]] = getattr(again, name)[ok]
                view[idx[ok]] = v
                pose[idx[ok]] = self._pose(again.scores[ok])
            # the next group: its predicted similarity, and the view of the last good frame
            good = np.flatnonzero(m.success)
            if good.size:
                self.current = int(self._nearest(pose[good[-1:]])[0])
            nxt = self.trackers[self.current]
            for name in _TRACKING_STATE:  # one face, whichever view follows it
                setattr(nxt, name, getattr(first, name))
        weights = self._blend(frames, m, view, pose, seen)
        m.confidence = np.where(m.success, (weights * seen.confidence).sum(axis=1), 0.0)
        pose[~m.success] = np.nan
        return m, Readings(view, weights, seen.scores), pose

    def _blend(self, frames: np.ndarray, m: Measurement, view: np.ndarray, pose: np.ndarray,
               seen: _Seen) -> np.ndarray:
        """(B, V) blending weights of a group's frames; measures the frames near a border
        with the views around them that have not measured them yet (into ``seen``)."""
        B = len(view)
        tracked = np.zeros((B, len(self.trackers)))
        tracked[np.arange(B), view] = 1.0
        blend = m.success & np.isfinite(pose).all(axis=1)
        if self.grid is None or not blend.any():
            return tracked
        W = blend_weights(np.where(blend[:, None], pose, 0.0), self.views, self.grid,
                          self.band, self.floor)
        W[~blend] = tracked[~blend]
        for v in range(len(self.trackers)):
            idx = np.flatnonzero((W[:, v] > 0) & blend & ~seen.tried[:, v])
            if idx.size:
                seen.add(v, idx, self.trackers[v].measure(frames[idx], m.S[idx]))
        # a view that failed a frame drops out of its blend (the tracked view succeeded:
        # it keeps the frame if all that share it failed)
        W = np.where(seen.ok | ~blend[:, None], W, 0.0)
        W = np.where(W.sum(axis=1, keepdims=True) > 0, W, tracked)
        return W / W.sum(axis=1, keepdims=True)

    def hold_out(self, boxes: np.ndarray) -> None:
        """Faces that other trackers hold, (K, 4) frame boxes (x, y, w, h): no view's
        search places this face inside one (:attr:`FaceTracker.held`)."""
        for tracker in self.trackers:
            tracker.held = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)

    def forget(self) -> None:
        """Lose the face held now (:meth:`FaceTracker.forget`)."""
        self.trackers[self.current].forget()

    def track_from(self, S: np.ndarray, frames: np.ndarray
                   ) -> tuple[Measurement, Readings, np.ndarray]:
        """Track ``frames``, the last frames of the group just tracked, again from the face
        at similarity ``S`` (2, 3) in the first of them (:meth:`FaceTracker.start_at`)."""
        self.trackers[self.current].start_at(S, rewind=len(frames))
        return self.track(frames)

    def rois(self, S: np.ndarray, view: np.ndarray) -> dict[str, np.ndarray]:
        """Region boxes (B, 4) in frame pixels, each frame's from its own view's layout."""
        out: dict[str, np.ndarray] = {}
        for v in np.unique(view):
            idx = np.flatnonzero(view == v)
            for region, boxes in self.trackers[v].rois(S[idx]).items():
                out.setdefault(region, np.empty((len(view), 4)))[idx] = boxes
        return out
