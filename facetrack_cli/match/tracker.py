"""Finding and following the face: acquisition, similarity tracking, windowed scores.

The face is acquired in a frame by a coarse-to-fine, multi-scale, multi-angle
full-frame correlation search with the neutral full-face template. From then on
each batch of frames is measured in two passes:

1. every frame is warped into the canonical face frame (a crop of it that holds
   every search window) with the similarity extrapolated from the previous
   frames, and one anchor template per region is searched around its trained
   position at half resolution;
2. the anchors' peaks give each frame's residual similarity (weighted least
   squares); the frames are warped again with the corrected similarity and every
   template is searched in a small window. Its peak scores are V(t) (paper §3.1),
   and each region's best peak corrects the similarity once more for the next batch.

Because templates are always matched in the canonical frame, distance (scale) and
head roll change the scores far less than they would with fixed templates; and
because the search windows are then fixed, the templates of a region share one
window (:class:`~facetrack_cli.match.regions.RegionSearch`).

Local templates (brows, eyes, mouth) are matched at full resolution; full-face
templates, which see global appearance and are large, at half resolution (a factor
of 4 fewer pixels, most of the cost otherwise).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from facetrack_cli.match import align
from facetrack_cli.match.bank import TemplateBank
from facetrack_cli.match.ncc import ncc
from facetrack_cli.match.peaks import subpixel_peak
from facetrack_cli.match.regions import RegionSearch

#: Weight of each region's best peak in the similarity fit: the eyes are the most
#: rigid landmarks; brows and mouth move with expressions.
ANCHOR_WEIGHTS = {"eye_l": 1.0, "eye_r": 1.0, "face": 1.0, "brows": 0.4, "mouth": 0.3}
#: Regions whose boxes are exported (the ``roi.*`` columns of labels, truth and states).
ROI_REGIONS = ("brows", "eye_l", "eye_r", "mouth", "face")
#: Frames measured together: each group is predicted from the groups before it.
GROUP = 8
#: Relative scales and angle offsets (degrees) of a re-acquisition near the last good pose.
NEAR_SCALES = np.array([0.9, 1.0, 1.1])
NEAR_ANGLES = (-10.0, 0.0, 10.0)
#: Canonical pixels around the search windows in the crop that frames are warped into.
CROP_MARGIN = 4
#: The trained face is in view where its best full-face template scores at least
#: ``FACE_LOST`` (success), and fully trusted from ``FACE_GOOD`` (confidence ramps between).
#: Local templates match any face's eyes and mouth well, the whole face only the trained
#: one: the bounds lie between the trained face's scores under turns, motion, light and
#: noise and other faces' (docs/design.md, "Is it the trained face?"; measured by
#: ``benchmarks/bench_generalize.py``'s success and ``bench_real.py``'s other people).
FACE_LOST = 0.65
FACE_GOOD = 0.85
#: While the face is lost (another face, a cut, a turn beyond the templates), a frame is
#: searched for it at most every ``SEARCH_EVERY`` frames, over the whole frame at the scales
#: and angles near the last good pose (a sixth of the cost of every scale and angle), and at
#: every scale and angle at most every ``FULL_SEARCH_EVERY`` frames; the frames between are
#: measured where the face was last: a lost face costs a fraction of a full search per
#: frame (docs/design.md, "Searching for a lost face"; ``benchmarks/bench_track.py``).
SEARCH_EVERY = 3
FULL_SEARCH_EVERY = 6
#: Frames below this confidence are doubted: the next group is predicted from the others
#: when a group has any (and the filters predict through them, pipeline.track).
TRUSTED_CONFIDENCE = 0.5


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """Run the block on one torch thread and one OpenCV thread, restoring both afterwards.

    Matching works on many small tensors, where a second intra-op thread costs more in
    synchronization than it gains; the other core is better spent decoding video. OpenCV's
    pool is the same trade for the warps and pyramids of small crops, whose idle worker
    spins between calls. The same pixels either way (docs/design.md, "Threads";
    ``benchmarks/bench_track.py``).
    """
    torch_threads, cv2_threads = torch.get_num_threads(), cv2.getNumThreads()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        torch.set_num_threads(torch_threads)
        cv2.setNumThreads(cv2_threads)


@dataclass(frozen=True)
class FaceLayout:
    """Where the templates sit in the canonical (training) face frame.

    Attributes
    ----------
    size : canonical (width, height) in pixels.
    centres : (T, 2) template centres, canonical full-resolution pixels, for the local
        templates followed by the full-face ones.
    boxes : region → (x, y, w, h) canonical ROI boxes (for the exported ``roi.*``).
    face_template : index (among all templates) of the neutral full-face template.
    """

    size: tuple[int, int]
    centres: np.ndarray
    boxes: dict[str, tuple[float, float, float, float]]
    face_template: int


@dataclass
class Measurement:
    """One batch of measurements.

    scores : (B, T) peak NCC score of every template, V(t).
    peaks : (B, T, 2) peak positions in frame pixels.
    S : (B, 2, 3) canonical → frame similarities.
    success : (B,) bool; confidence : (B,) in [0, 1].
    """

    scores: np.ndarray
    peaks: np.ndarray
    S: np.ndarray
    success: np.ndarray
    confidence: np.ndarray


class FaceTracker:
    """Stateful face tracker over a stream of grey frames (one instance per video).

    Parameters
    ----------
    local : the local templates (canonical scale, full resolution).
    face : the full-face templates (canonical scale, half resolution).
    layout : the canonical positions of all templates (local first).
    search : pass-1 search radius (canonical pixels) around the extrapolated position.
    refine : pass-2 search radius after the similarity correction.
    lost_score : a frame whose mean best regional score falls below this is a failure;
        the face is then re-acquired.
    method : the correlation engine of every pass's region search
        (:class:`~facetrack_cli.match.regions.RegionSearch`).
    face_scale : the face's expected size in the frames, frame pixels per canonical pixel
        (1: the size it had in the training frames). A search everywhere tries scales
        around it, and a measured face more than 3.3× smaller or 3× larger is a failure.
        Where frames cannot be resized to bring the face to its trained size
        (:mod:`facetrack_cli.pipeline.scaling`), it is the size they leave it at.
    """

    def __init__(
        self,
        local: TemplateBank,
        face: TemplateBank,
        layout: FaceLayout,
        search: int = 12,
        refine: int = 3,
        lost_score: float = 0.35,
        method: str = "auto",
        face_scale: float = 1.0,
    ) -> None:
        self.local = local
        self.face = face
        self.layout = layout
        self.search = search
        self.refine = refine
        self.lost_score = lost_score
        self.method = method
        self.face_scale = face_scale
        self.n_local = len(local)
        regions = np.asarray([*local.regions, *face.regions])
        self._region_index = {
            r: np.flatnonzero(regions == r) for r in ANCHOR_WEIGHTS if np.any(regions == r)
        }
        self._local_regions = {r: i for r, i in self._region_index.items() if r != "face"}
        # Pass 1 only has to find the face: one template per local region (its first,
        # the neutral one when there is one) at half resolution.
        anchors = [self._anchor(idx) for idx in self._local_regions.values()]
        self._coarse = type(local)(
            [local.names[i] for i in anchors],
            [local.regions[i] for i in anchors],
            [cv2.pyrDown(local.templates[i]) for i in anchors],
        )
        self._coarse_index = np.array(anchors)
        self._plan_searches()
        self._history: list[np.ndarray] = []  # the last two good similarities
        self._gap = 0  # frames since the last of them
        self._last_good: np.ndarray | None = None  # the last good similarity, kept when lost
        self._frames = 0  # frames tracked before the current group
        # frames of the last search and of the last full search, and the latter's S
        self._searched, self._searched_full = -SEARCH_EVERY, -FULL_SEARCH_EVERY
        self._searched_S = np.zeros((2, 3))
        # the neutral full-face template, half resolution like the face bank
        self._face = face.templates[layout.face_template - self.n_local].astype(np.float32)
        #: (K, 4) frame boxes (x, y, w, h) of faces other trackers hold: a search anywhere
        #: never places this face's centre inside one (several people, one per tracker)
        self.held = np.empty((0, 4))

    def _plan_searches(self) -> None:
        """The canonical crop every pass warps into, and each pass's fixed-window search.

        The crop covers every search window (both passes, both resolutions) with a margin
        for the pyramid filter; its corner is even so that half-resolution pixel j of the
        crop is canonical pixel 2j + corner.
        """
        c = self.layout.centres
        n = self.n_local
        r_coarse, r_face = max(1, self.search // 2), max(1, self.refine // 2)
        boxes = []  # full-resolution (x0, y0, x1, y1) of every window
        for bank, centres, r, level in (
            (self._coarse, c[self._coarse_index], r_coarse, 1),
            (self.local, c[:n], self.refine, 0),
            (self.face, c[n:], r_face, 1),
        ):
            for t, template in enumerate(bank.templates):
                h, w = template.shape
                half = np.array([(w - 1) / 2 + r + 1, (h - 1) / 2 + r + 1]) * 2**level
                boxes.append(np.concatenate([centres[t] - half, centres[t] + half]))
        lo = np.floor(np.min(boxes, axis=0)[:2]) - CROP_MARGIN
        hi = np.ceil(np.max(boxes, axis=0)[2:]) + CROP_MARGIN
        corner = 2 * np.floor(lo / 2)
        size = 2 * np.ceil((hi - corner) / 2)
        self._corner = corner
        self._crop = (int(size[0]), int(size[1]))
        half_canvas = (self._crop[0] // 2, self._crop[1] // 2)
        self._coarse_search = RegionSearch(
            self._coarse, (c[self._coarse_index] - corner) / 2, r_coarse, half_canvas, self.method)
        self._local_search = RegionSearch(self.local, c[:n] - corner, self.refine, self._crop,
                                          self.method)
        self._face_search = RegionSearch(self.face, (c[n:] - corner) / 2, r_face, half_canvas,
                                         self.method)

    def _warp(self, frames: np.ndarray, S: np.ndarray) -> np.ndarray:
        """Frames sampled on the canonical crop: canonical pixel corner + q at crop pixel q."""
        shift = np.array([[1.0, 0.0, self._corner[0]], [0.0, 1.0, self._corner[1]]])
        return align.warp_to_canonical(frames, align.compose(S, shift), self._crop)

    # -- acquisition ---------------------------------------------------------------------
    def acquire(
        self,
        frame: np.ndarray,
        scales: np.ndarray | None = None,
        angles: tuple[float, ...] = (-30.0, -15.0, 0.0, 15.0, 30.0),
    ) -> tuple[np.ndarray, float]:
        """Find the face anywhere in ``frame`` (H, W) float32: (S (2, 3), score).

        Coarse: at half resolution (the face template's own), the frame is rotated
        by each angle and the neutral face template resized by each scale; the best
        full-frame NCC peak wins. Fine: the tracker's own two-pass measurement
        refines it.
        """
        if scales is None:
            scales = self.face_scale * np.geomspace(0.6, 1.6, 11)
        small = cv2.pyrDown(frame)
        h, w = small.shape
        centre = np.array([w / 2.0, h / 2.0])
        fh, fw = self._face.shape
        face_centre = np.array([self.layout.centres[self.layout.face_template]])[0]
        best = (-2.0, 1.0, 0.0, np.zeros(2))
        rotated = []
        for angle in angles:
            R = cv2.getRotationMatrix2D((float(centre[0]), float(centre[1])), -angle, 1.0)
            rotated.append(cv2.warpAffine(small, R, (w, h), borderMode=cv2.BORDER_REPLICATE))
        frames_t = torch.from_numpy(np.stack(rotated)[:, None])
        for scale in scales:
            tw, th = int(round(fw * scale)), int(round(fh * scale))
            if tw < 8 or th < 8 or tw >= w or th >= h:
                continue
            template = cv2.resize(self._face, (tw, th), interpolation=cv2.INTER_AREA)
            scores = ncc(frames_t, torch.from_numpy(template)[None, None])
            if len(self.held):
                scores = self._held_out(scores, centre, angles, (tw, th))
            values, xy = subpixel_peak(scores)
            k = int(torch.argmax(values[:, 0]))
            if float(values[k, 0]) > best[0]:
                # template centre in the rotated half-resolution frame
                p = xy[k, 0].numpy().astype(np.float64) + np.array([(tw - 1) / 2.0, (th - 1) / 2.0])
                best = (float(values[k, 0]), float(scale), float(angles[k]), p)
        score, scale, angle, p_rot = best
        # back from the rotated half-resolution frame to full-resolution frame pixels
        R = cv2.getRotationMatrix2D((float(centre[0]), float(centre[1])), -angle, 1.0)
        R_inv = cv2.invertAffineTransform(R)
        p_small = R_inv[:, :2] @ p_rot + R_inv[:, 2]
        p_full = 2.0 * p_small  # pyrDown keeps every other pixel: x = 2 x_half
        S = align.similarity(scale, angle, 0.0, 0.0)
        S[:, 2] = p_full - S[:, :2] @ face_centre
        return S, score

    def _held_out(self, scores: torch.Tensor, centre: np.ndarray, angles: tuple[float, ...],
                  size: tuple[int, int]) -> torch.Tensor:
        """``scores`` (A, 1, h, w) of the ``size`` template at ``angles`` about ``centre``
        (half-resolution frame), with -1 where the template's centre would fall in a
        :attr:`held` box (full-resolution frame pixels)."""
        A, _, h, w = scores.shape
        xs = np.arange(w) + (size[0] - 1) / 2.0
        ys = np.arange(h) + (size[1] - 1) / 2.0
        boxes = self.held
        out = scores.clone()
        for a, angle in enumerate(angles):
            R = cv2.getRotationMatrix2D((float(centre[0]), float(centre[1])), -angle, 1.0)
            Ri = cv2.invertAffineTransform(R)
            fx = 2.0 * (Ri[0, 0] * xs[None, :] + Ri[0, 1] * ys[:, None] + Ri[0, 2])
            fy = 2.0 * (Ri[1, 0] * xs[None, :] + Ri[1, 1] * ys[:, None] + Ri[1, 2])
            inside = np.zeros((h, w), bool)
            for x, y, bw, bh in boxes:
                inside |= (fx >= x) & (fx <= x + bw) & (fy >= y) & (fy <= y + bh)
            out[a, 0][torch.from_numpy(inside)] = -1.0
        return out

    def forget(self) -> None:
        """Lose the face held now, with no last good pose to start from: the next group
        searches the frame for it (as at the start of a video) — for a tracker whose face
        proved to be another tracker's person's."""
        self._history = []
        self._last_good = None

    def start_at(self, S: np.ndarray, rewind: int = 0) -> None:
        """Hold the face at similarity ``S`` (2, 3) from now on, as if a good frame had just
        been measured there; ``rewind``: frames of the current group to measure again (the
        frame count behind the search rationing goes back by as many)."""
        self._history = [np.asarray(S, dtype=np.float64)]
        self._gap = 1
        self._last_good = self._history[0]
        self._frames -= rewind

    # -- measurement ---------------------------------------------------------------------
    def _match(self, frames: np.ndarray, S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pass 2: scores (B, T) and canonical peaks (B, T, 2) of every template (local first)."""
        crop = self._warp(frames, S)
        s_local, p_local = self._local_search(crop)
        s_face, p_face = self._face_search(np.stack([cv2.pyrDown(c) for c in crop]))
        scores = np.concatenate([s_local, s_face], axis=1).astype(np.float64)
        peaks = np.concatenate([p_local, 2.0 * p_face], axis=1) + self._corner
        return scores, peaks

    def _anchor(self, idx: np.ndarray) -> int:
        names = [self.local.names[i] for i in idx]
        neutral = [i for i, n in zip(idx, names, strict=True) if n.endswith(".neutral")]
        return int(neutral[0] if neutral else idx[0])

    def _coarse_correction(self, frames: np.ndarray, S: np.ndarray) -> np.ndarray:
        """Pass 1: residual similarity from the anchors, searched ±search px at half resolution."""
        half = np.stack([cv2.pyrDown(c) for c in self._warp(frames, S)])
        s, p = self._coarse_search(half)
        B = frames.shape[0]
        src = np.repeat(self.layout.centres[None, self._coarse_index], B, axis=0)
        dst = 2.0 * p + self._corner
        region = [self._coarse.regions[k] for k in range(len(self._coarse))]
        w = np.array([ANCHOR_WEIGHTS[r] for r in region])[None] * np.clip(s, 0.0, 1.0) ** 2
        return align.fit_similarity(src, dst, np.where(s > 0.2, w, 0.0))

    def _correction(self, scores: np.ndarray, peaks: np.ndarray) -> np.ndarray:
        """Residual similarity (canonical → canonical) from each region's best peak."""
        B = scores.shape[0]
        src, dst, weight = [], [], []
        for region, idx in self._region_index.items():
            best = idx[np.argmax(scores[:, idx], axis=1)]
            src.append(self.layout.centres[best])
            dst.append(peaks[np.arange(B), best])
            s = np.clip(scores[np.arange(B), best], 0.0, 1.0)
            weight.append(ANCHOR_WEIGHTS[region] * np.where(s > 0.2, s * s, 0.0))
        return align.fit_similarity(np.stack(src, 1), np.stack(dst, 1), np.stack(weight, 1))

    def measure(self, frames: np.ndarray, S0: np.ndarray) -> Measurement:
        """Two-pass measurement of (B, H, W) float32 frames from predicted S0 (B, 2, 3)."""
        S1 = align.compose(S0, self._coarse_correction(frames, S0))
        scores, peaks = self._match(frames, S1)
        S2 = align.compose(S1, self._correction(scores, peaks))
        frame_peaks = align.apply(S1, peaks)
        quality = self._quality(scores)
        scale = align.decompose(S2)[0]
        success = ((quality >= self.lost_score) & (scale > 0.3 * self.face_scale)
                   & (scale < 3.0 * self.face_scale))
        confidence = np.clip((quality - self.lost_score) / (0.9 - self.lost_score), 0.0, 1.0)
        if "face" in self._region_index:  # is it the trained face, and not another one?
            face = scores[:, self._region_index["face"]].max(axis=1)
            success &= face >= FACE_LOST
            confidence = np.minimum(
                confidence, np.clip((face - FACE_LOST) / (FACE_GOOD - FACE_LOST), 0.0, 1.0))
        return Measurement(
            scores=scores,
            peaks=frame_peaks,
            S=S2,
            success=success,
            confidence=np.where(success, confidence, 0.0),
        )

    def _quality(self, scores: np.ndarray) -> np.ndarray:
        """Mean over the local regions of the best template score in each region."""
        best = [scores[:, idx].max(axis=1) for idx in self._local_regions.values()]
        return np.mean(best, axis=0)

    def _predict(self, B: int) -> np.ndarray:
        """Constant-velocity extrapolation of (log scale, angle, tx, ty) over the next B frames."""
        last = np.array(align.decompose(self._history[-1]))
        if len(self._history) == 2 and self._gap == 1:
            prev = np.array(align.decompose(self._history[0]))
            velocity = np.array([np.log(last[0] / prev[0]), *(last[1:] - prev[1:])])
        else:
            velocity = np.zeros(4)
        steps = np.arange(1, B + 1)[:, None]
        params = np.array([np.log(last[0]), *last[1:]]) + steps * velocity
        return np.stack([align.similarity(np.exp(p[0]), p[1], p[2], p[3]) for p in params])

    def track(self, frames: np.ndarray) -> Measurement:
        """Measure a group of consecutive frames, acquiring or re-acquiring the face as needed.

        The prediction for a group depends only on the previous groups (their last two
        trusted frames, :data:`TRUSTED_CONFIDENCE`), so feeding the video in groups of a
        fixed size (:data:`GROUP`) gives the same result whatever chunks the frames were
        read in.
        """
        B = frames.shape[0]
        if not self._history:
            # lost: start where the face was last seen (the searches are _recover's, rationed
            # as in _reacquire), or find it anywhere in the first frame of the video
            if self._last_good is not None:
                S = self._last_good
            else:
                S, _ = self.acquire(frames[0])
            self._history = [S]
            self._gap = 1
            S0 = np.repeat(S[None], B, axis=0)
        else:
            S0 = self._predict(B)
        m = self.measure(frames, S0)
        if not m.success.all():
            m = self._recover(frames, m)
        # A doubted frame's pose is often off (a fast expression pulls the fit): taken as the
        # last of a group, its step would be extrapolated over the whole next group.
        trusted = m.success & (m.confidence >= TRUSTED_CONFIDENCE)
        if not trusted.any():
            trusted = m.success
        good = np.flatnonzero(trusted)
        self._frames += B
        if good.size:
            last = good[-1]
            self._last_good = m.S[last]
            self._history = (
                [m.S[last - 1], m.S[last]] if last >= 1 and trusted[last - 1] else [m.S[last]]
            )
            self._gap = B - last
        else:
            self._history = []
        return m

    def _recover(self, frames: np.ndarray, m: Measurement) -> Measurement:
        """Re-acquire the face at the first failure of a batch and measure on from there.

        The frames after a successful re-acquisition are measured together from its
        similarity (one acquisition per lost stretch, not per frame); a frame where the
        re-acquired face still fails is left failed and the next one is tried. Each
        re-acquisition looks near the pose of the last good frame before the batch first.
        """
        B = frames.shape[0]
        b = int(np.flatnonzero(~m.success)[0])
        last = self._last_good if self._last_good is not None else (
            self._history[-1] if self._history else None)
        while b < B:
            self._replace(m, b, self._reacquire(frames[b], last, self._frames + b))
            if not m.success[b]:
                b += 1
                continue
            if b + 1 < B:
                self._replace(m, b + 1, self.measure(frames[b + 1:],
                                                     np.repeat(m.S[b:b + 1], B - b - 1, axis=0)))
            failed = np.flatnonzero(~m.success[b + 1:])
            b = b + 1 + int(failed[0]) if failed.size else B
        return m

    def _reacquire(self, frame: np.ndarray, last: np.ndarray | None, index: int) -> Measurement:
        """Acquire and measure frame ``index``: first at scales and angles near the last good
        similarity (a sixth of the full search), then, if that fails and no full search ran
        in the last :data:`FULL_SEARCH_EVERY` frames, everywhere; within
        :data:`SEARCH_EVERY` frames of the last search, only where the face was last."""
        if index - self._searched < SEARCH_EVERY:
            S = self._last_good if self._last_good is not None else self._searched_S
            return self.measure(frame[None], S[None])
        self._searched = index
        recent = index - self._searched_full < FULL_SEARCH_EVERY
        if last is not None:
            scale, angle = (float(v) for v in align.decompose(last)[:2])
            S, _ = self.acquire(frame, scales=scale * NEAR_SCALES,
                                angles=tuple(angle + a for a in NEAR_ANGLES))
            near = self.measure(frame[None], S[None])
            if near.success[0] or recent:
                return near
        elif recent:  # lost from the start: the last full search's pose, measured again
            return self.measure(frame[None], self._searched_S[None])
        S, _ = self.acquire(frame)
        self._searched_full, self._searched_S = index, S
        return self.measure(frame[None], S[None])

    @staticmethod
    def _replace(m: Measurement, start: int, part: Measurement) -> None:
        """Overwrite frames ``start : start + len(part)`` of ``m`` with ``part``."""
        stop = start + len(part.success)
        for name in ("scores", "peaks", "S", "success", "confidence"):
            getattr(m, name)[start:stop] = getattr(part, name)

    def rois(self, S: np.ndarray) -> dict[str, np.ndarray]:
        """Region boxes (B, 4) as x, y, w, h in frame pixels: canonical boxes mapped by S."""
        out = {}
        for region, (x, y, w, h) in self.layout.boxes.items():
            corners = np.array([[x, y], [x + w, y], [x, y + h], [x + w, y + h]], dtype=np.float64)
            mapped = align.apply(S, np.broadcast_to(corners, (S.shape[0], 4, 2)))
            lo, hi = mapped.min(axis=1), mapped.max(axis=1)
            out[region] = np.concatenate([lo, hi - lo], axis=1)
        return out
