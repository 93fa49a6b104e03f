"""View-based tracking: one face tracker per head view, chosen by the estimated head turn.

Templates of a frontal face stop matching once the head turns out of the image plane: at
a yaw of 15–20° the brows' best score falls from about 0.65 to 0.25 (the eyes' stays near
0.8), and a network trained on frontal scores reads the turn as a frown. The paper's
references [3, 4] recognize objects from a few example views and interpolate between them;
here every labeled head view (front, yaw ±10°, ±20°, pitch ±10°, …) has its own templates
and networks (``facetrack train``), and each frame is measured with the view nearest to
its head turn.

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

import numpy as np

from facetrack_cli.match.tracker import FaceTracker, Measurement

#: Region of the pose templates (the neutral full face of each view) in a view's face bank.
POSE_REGION = "pose"
#: What a :class:`FaceTracker` remembers of the video (pose history, the last good pose,
#: the searches made while lost): handed to the view that measures the next group.
_TRACKING_STATE = ("_history", "_gap", "_last_good", "_frames", "_searched",
                   "_searched_full", "_searched_S")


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

    Each group of frames is measured with the view chosen for the previous group; a frame
    whose estimated turn lies nearer another view is measured again with that one (from the
    similarity already found; kept where it succeeds), and the next group starts from the
    view of the last good frame.
    """

    def __init__(self, trackers: Sequence[FaceTracker], views: np.ndarray,
                 estimate_pose: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        self.trackers = list(trackers)
        self.views = np.asarray(views, dtype=np.float64).reshape(len(self.trackers), 2)
        if len(self.trackers) > 1 and estimate_pose is None:
            raise ValueError("ViewTracker: several views need a pose estimate")
        self.estimate_pose = estimate_pose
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

    def track(self, frames: np.ndarray) -> tuple[Measurement, np.ndarray, np.ndarray]:
        """Measure a group of consecutive frames (as :meth:`FaceTracker.track`).

        Returns
        -------
        m : Measurement
        view : (B,) int, the view each frame was measured with
        pose : (B, 2) estimated (yaw, pitch) degrees, NaN with one view or where failed
        """
        first = self.trackers[self.current]
        m = first.track(frames)
        view = np.full(len(frames), self.current)
        pose = self._pose(m.scores)
        if len(self.trackers) > 1:
            # a frame the current view failed is tried with the view of its estimated turn
            # too: the face may be there but turned (the first frames of a video, say)
            want = self._nearest(pose)
            for v in np.unique(want[want != view]):
                idx = np.flatnonzero((want == v) & (view != v))
                again = self.trackers[v].measure(frames[idx], m.S[idx])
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
        pose[~m.success] = np.nan
        return m, view, pose

    def rois(self, S: np.ndarray, view: np.ndarray) -> dict[str, np.ndarray]:
        """Region boxes (B, 4) in frame pixels, each frame's from its own view's layout."""
        out: dict[str, np.ndarray] = {}
        for v in np.unique(view):
            idx = np.flatnonzero(view == v)
            for region, boxes in self.trackers[v].rois(S[idx]).items():
                out.setdefault(region, np.empty((len(view), 4)))[idx] = boxes
        return out
