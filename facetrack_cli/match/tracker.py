"""Finding and following the face: acquisition, similarity tracking, windowed scores.

The face is acquired in a frame by a coarse-to-fine, multi-scale, multi-angle
full-frame correlation search with the neutral full-face template. From then on
each batch of frames is measured in two passes:

1. every frame is warped into the canonical face frame with the similarity
   extrapolated from the previous frames, and every template is searched in a
   window around its trained position (batched over frames and templates);
2. the per-region best peaks give each frame's residual similarity (weighted least
   squares); the frames are warped again with the corrected similarity and searched
   in a small window. Its peak scores are V(t) (paper §3.1).

Because templates are always matched in the canonical frame, distance (scale) and
head roll change the scores far less than they would with fixed templates.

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

#: Weight of each region's best peak in the similarity fit: the eyes are the most
#: rigid landmarks; brows and mouth move with expressions.
ANCHOR_WEIGHTS = {"eye_l": 1.0, "eye_r": 1.0, "face": 1.0, "brows": 0.4, "mouth": 0.3}
#: Regions whose boxes are exported (the ``roi.*`` columns of labels, truth and states).
ROI_REGIONS = ("brows", "eye_l", "eye_r", "mouth", "face")
#: Frames measured together: each group is predicted from the groups before it.
GROUP = 8
#: Full-face templates live on this pyramid level (1 = half resolution).
FACE_LEVEL = 1


@contextlib.contextmanager
def one_torch_thread() -> Iterator[None]:
    """Run the block on one torch thread, restoring the count afterwards.

    Matching works on many small tensors, where a second intra-op thread costs more in
    synchronization than it gains (measured 15–40× slower on a loaded 2-core machine);
    the other core is better spent decoding video.
    """
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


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
    """

    def __init__(
        self,
        local: TemplateBank,
        face: TemplateBank,
        layout: FaceLayout,
        search: int = 12,
        refine: int = 3,
        lost_score: float = 0.35,
    ) -> None:
        self.local = local
        self.face = face
        self.layout = layout
        self.search = search
        self.refine = refine
        self.lost_score = lost_score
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
        self._history: list[np.ndarray] = []  # the last two good similarities
        self._gap = 0  # frames since the last of them
        # the neutral full-face template, half resolution like the face bank
        self._face = face.templates[layout.face_template - self.n_local].astype(np.float32)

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
            scales = np.geomspace(0.6, 1.6, 11)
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

    # -- measurement ---------------------------------------------------------------------
    def _match(
        self, frames: np.ndarray, S: np.ndarray, radius: int, with_face: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        """Scores (B, T), canonical peaks (B, T, 2); the face entries NaN unless ``with_face``."""
        canon = align.warp_to_canonical(frames, S, self.layout.size)
        B, T = frames.shape[0], len(self.layout.centres)
        n = self.n_local
        scores = np.full((B, T), np.nan)
        peaks = np.full((B, T, 2), np.nan)
        centres = np.repeat(self.layout.centres[None], B, axis=0)
        s, p = self.local.match(canon, centres[:, :n], search=(radius, radius))
        scores[:, :n], peaks[:, :n] = s, p
        if with_face:
            half = np.stack([cv2.pyrDown(c) for c in canon])
            r = max(1, radius // 2)
            s, p = self.face.match(half, centres[:, n:] / 2.0, search=(r, r))
            scores[:, n:], peaks[:, n:] = s, 2.0 * np.asarray(p, dtype=np.float64)
        return scores, peaks

    def _anchor(self, idx: np.ndarray) -> int:
        names = [self.local.names[i] for i in idx]
        neutral = [i for i, n in zip(idx, names, strict=True) if n.endswith(".neutral")]
        return int(neutral[0] if neutral else idx[0])

    def _coarse_correction(self, frames: np.ndarray, S: np.ndarray) -> np.ndarray:
        """Pass 1: residual similarity from the anchors, searched ±search px at half resolution."""
        canon = align.warp_to_canonical(frames, S, self.layout.size)
        half = np.stack([cv2.pyrDown(c) for c in canon])
        B = frames.shape[0]
        centres = np.repeat(self.layout.centres[None, self._coarse_index] / 2.0, B, axis=0)
        r = max(1, self.search // 2)
        s, p = self._coarse.match(half, centres, search=(r, r))
        src = np.repeat(self.layout.centres[None, self._coarse_index], B, axis=0)
        dst = 2.0 * np.asarray(p, dtype=np.float64)
        region = [self._coarse.regions[k] for k in range(len(self._coarse))]
        w = np.array([ANCHOR_WEIGHTS[r] for r in region])[None] * np.clip(s, 0.0, 1.0) ** 2
        return align.fit_similarity(src, dst, np.where(s > 0.2, w, 0.0))

    def _correction(self, scores: np.ndarray, peaks: np.ndarray, with_face: bool) -> np.ndarray:
        """Residual similarity (canonical → canonical) from each region's best peak."""
        B = scores.shape[0]
        src, dst, weight = [], [], []
        regions = self._region_index if with_face else self._local_regions
        for region, idx in regions.items():
            best = idx[np.argmax(scores[:, idx], axis=1)]
            src.append(self.layout.centres[best])
            dst.append(peaks[np.arange(B), best])
            s = np.clip(scores[np.arange(B), best], 0.0, 1.0)
            weight.append(ANCHOR_WEIGHTS[region] * np.where(s > 0.2, s * s, 0.0))
        return align.fit_similarity(np.stack(src, 1), np.stack(dst, 1), np.stack(weight, 1))

    def measure(self, frames: np.ndarray, S0: np.ndarray) -> Measurement:
        """Two-pass measurement of (B, H, W) float32 frames from predicted S0 (B, 2, 3)."""
        S1 = align.compose(S0, self._coarse_correction(frames, S0))
        scores, peaks = self._match(frames, S1, self.refine, with_face=True)
        S2 = align.compose(S1, self._correction(scores, peaks, with_face=True))
        frame_peaks = align.apply(S1, peaks)
        quality = self._quality(scores)
        scale = align.decompose(S2)[0]
        success = (quality >= self.lost_score) & (scale > 0.3) & (scale < 3.0)
        confidence = np.clip((quality - self.lost_score) / (0.9 - self.lost_score), 0.0, 1.0)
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

        The prediction for a group depends only on the previous groups, so feeding
        the video in groups of a fixed size (:data:`GROUP`) gives the same result
        whatever chunks the frames were read in.
        """
        B = frames.shape[0]
        if not self._history:
            S, _ = self.acquire(frames[0])
            self._history = [S]
            self._gap = 1
            S0 = np.repeat(S[None], B, axis=0)
        else:
            S0 = self._predict(B)
        m = self.measure(frames, S0)
        if not m.success.all():
            m = self._recover(frames, m)
        good = np.flatnonzero(m.success)
        if good.size:
            last = good[-1]
            self._history = (
                [m.S[last - 1], m.S[last]] if last >= 1 and m.success[last - 1] else [m.S[last]]
            )
            self._gap = B - last
        else:
            self._history = []
        return m

    def _recover(self, frames: np.ndarray, m: Measurement) -> Measurement:
        """Re-acquire frame by frame after the first failure of a batch."""
        first = int(np.flatnonzero(~m.success)[0])
        for b in range(first, frames.shape[0]):
            S, _ = self.acquire(frames[b])
            one = self.measure(frames[b : b + 1], S[None])
            for name in ("scores", "peaks", "S", "success", "confidence"):
                getattr(m, name)[b] = getattr(one, name)[0]
        return m

    def rois(self, S: np.ndarray) -> dict[str, np.ndarray]:
        """Region boxes (B, 4) as x, y, w, h in frame pixels: canonical boxes mapped by S."""
        out = {}
        for region, (x, y, w, h) in self.layout.boxes.items():
            corners = np.array([[x, y], [x + w, y], [x, y + h], [x + w, y + h]], dtype=np.float64)
            mapped = align.apply(S, np.broadcast_to(corners, (S.shape[0], 4, 2)))
            lo, hi = mapped.min(axis=1), mapped.max(axis=1)
            out[region] = np.concatenate([lo, hi - lo], axis=1)
        return out
