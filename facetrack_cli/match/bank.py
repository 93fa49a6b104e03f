"""A bank of named templates of several sizes, matched against frames in size groups.

The paper (§3.1) trains full-face and local templates (brows, eyes, mouth) and measures each
frame by the peak normalized correlation of every template.  Templates of one size are matched
together (one FFT per frame and size, batched over frames); each template's peak is refined
to sub-pixel precision and reported as the template *centre* in frame pixels, x right, y down,
pixel centres at integers: a template whose top-left corner is at (x₀, y₀) is centred at
(x₀ + (w − 1)/2, y₀ + (h − 1)/2).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
import torch
from torch import Tensor

from facetrack_cli.match.ncc import NCCMatcher, as_float_tensor
from facetrack_cli.match.peaks import subpixel_peak
from facetrack_cli.match.windows import WindowMatcher

#: Frames per step of the full-frame search (score maps of one step are held in memory).
FULL_FRAME_STEP = 4


def extract_template(image: np.ndarray, box: Sequence[float]) -> np.ndarray:
    """Cut a template out of a grey image.

    Parameters
    ----------
    image : ndarray (H, W)
        Grey image.
    box : (x, y, w, h)
        Top-left corner and size in pixels (rounded to integers); must lie inside the image.

    Returns
    -------
    ndarray (h, w) float32
        A copy of ``image[y:y + h, x:x + w]``.

    Examples
    --------
    >>> extract_template(np.arange(20.0).reshape(4, 5), (1, 2, 3, 2))
    array([[11., 12., 13.],
           [16., 17., 18.]], dtype=float32)
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"image: expected shape (H, W), got {img.shape}")
    if len(box) != 4 or not all(np.isfinite(v) for v in box):
        raise ValueError(f"box: expected finite (x, y, w, h), got {tuple(box)}")
    x, y, w, h = (int(round(float(v))) for v in box)
    H, W = img.shape
    if w < 1 or h < 1 or x < 0 or y < 0 or x + w > W or y + h > H:
        raise ValueError(f"box: ({x}, {y}, {w}, {h}) does not lie inside the {W}×{H} image")
    return np.array(img[y:y + h, x:x + w], dtype=np.float32)


class TemplateBank:
    """Named templates, each with a region, matched in groups of equal size.

    Parameters
    ----------
    names : sequence of str (T,)
        Unique template names (e.g. ``"smile/mouth"``).
    regions : sequence of str (T,)
        Region of each template (e.g. ``"mouth"``, ``"eye_l"``, ``"face"``).
    templates : sequence of ndarray (h_i, w_i)
        Grey templates (converted to float32), sizes may differ.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> frame = rng.random((60, 80), dtype=np.float32)
    >>> bank = TemplateBank(["a", "b"], ["eye_l", "mouth"],
    ...                     [frame[10:20, 30:44], frame[40:52, 5:13]])
    >>> scores, peaks = bank.match_full(frame[None])
    >>> np.round(scores, 3).tolist(), np.round(peaks, 1).tolist()
    ([[1.0, 1.0]], [[[36.5, 14.5], [8.5, 45.5]]])
    """

    def __init__(self, names: Sequence[str], regions: Sequence[str],
                 templates: Sequence[np.ndarray]) -> None:
        if not (len(names) == len(regions) == len(templates)) or len(names) == 0:
            raise ValueError(f"TemplateBank: need as many names, regions and templates (≥ 1), "
                             f"got {len(names)}, {len(regions)}, {len(templates)}")
        self.names = [str(n) for n in names]
        self.regions = [str(r) for r in regions]
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"TemplateBank: template names are not unique: {self.names}")
        self.templates: list[np.ndarray] = []
        for name, t in zip(self.names, templates, strict=True):
            a = np.array(t, dtype=np.float32)
            if a.ndim != 2 or 0 in a.shape:
                raise ValueError(f"template {name!r}: expected a non-empty (h, w) array, "
                                 f"got shape {a.shape}")
            if not np.isfinite(a).all():
                raise ValueError(f"template {name!r}: contains NaN or infinite values")
            a.flags.writeable = False
            self.templates.append(a)
        groups: dict[tuple[int, int], list[int]] = {}
        for i, a in enumerate(self.templates):
            groups.setdefault((a.shape[0], a.shape[1]), []).append(i)
        #: Template indices of each size (h, w), in bank order.
        self.groups = {size: np.array(idx) for size, idx in groups.items()}
        self._full: dict[tuple[int, int], NCCMatcher] = {}
        self._windowed: dict[tuple[tuple[int, int], tuple[int, int]], WindowMatcher] = {}

    def __len__(self) -> int:
        return len(self.names)

    def _stack(self, size: tuple[int, int]) -> Tensor:
        return torch.from_numpy(np.stack([self.templates[i] for i in self.groups[size]]))[:, None]

    def _frames(self, frames: Any) -> Tensor:
        f = as_float_tensor(frames, 3, "frames")
        if 0 in f.shape:
            raise ValueError(f"frames: expected a non-empty (B, H, W) stack, got {tuple(f.shape)}")
        H, W = f.shape[1:]
        for size, idx in self.groups.items():
            if size[0] > H or size[1] > W:
                raise ValueError(f"template {self.names[idx[0]]!r}: {size[0]}×{size[1]} is "
                                 f"larger than the {W}×{H} frames")
        return f[:, None]

    def match(self, frames: Any, centres: Any, search: tuple[int, int]
              ) -> tuple[np.ndarray, np.ndarray]:
        """Peak NCC of each template searched around its expected centre.

        Parameters
        ----------
        frames : array or Tensor (B, H, W) float32
            Grey frames.
        centres : array (B, T, 2) or (T, 2) float
            Expected template centres (x, y), frame pixels, in bank order; (T, 2) applies to
            every frame.
        search : (int, int)
            (sx, sy) search half-widths, pixels.  A template whose window would not fit in the
            frame is searched as far as fits.

        Returns
        -------
        scores : ndarray (B, T) float32
            Sub-pixel peak NCC (:func:`~facetrack_cli.match.peaks.subpixel_peak`).
        peaks : ndarray (B, T, 2) float32
            Template centre (x, y) at the peak, frame pixels.
        """
        f = self._frames(frames)
        B, _, H, W = f.shape
        c = np.asarray(centres, dtype=np.float64)
        if c.ndim == 2:
            c = np.broadcast_to(c, (B, *c.shape))
        if tuple(c.shape) != (B, len(self), 2):
            raise ValueError(f"centres: expected shape ({B}, {len(self)}, 2) or "
                             f"({len(self)}, 2), got {tuple(np.shape(centres))}")
        sx, sy = (int(v) for v in search)
        if sx < 0 or sy < 0:
            raise ValueError(f"search: half-widths must be >= 0, got {tuple(search)}")
        scores = np.empty((B, len(self)), np.float32)
        peaks = np.empty((B, len(self), 2), np.float32)
        for size, idx in self.groups.items():
            fit = (min(sx, (W - size[1]) // 2), min(sy, (H - size[0]) // 2))
            key = (size, fit)
            if key not in self._windowed:
                self._windowed[key] = WindowMatcher(self._stack(size), fit)
            found = self._windowed[key](f, c[:, idx])
            scores[:, idx] = found.values.numpy()
            peaks[:, idx] = found.peaks.numpy()
        return scores, peaks

    def match_full(self, frames: Any) -> tuple[np.ndarray, np.ndarray]:
        """Peak NCC of each template over the whole frame.

        Parameters
        ----------
        frames : array or Tensor (B, H, W) float32
            Grey frames.

        Returns
        -------
        scores : ndarray (B, T) float32
            Sub-pixel peak NCC.
        peaks : ndarray (B, T, 2) float32
            Template centre (x, y) at the peak, frame pixels.
        """
        f = self._frames(frames)
        B = f.shape[0]
        scores = np.empty((B, len(self)), np.float32)
        peaks = np.empty((B, len(self), 2), np.float32)
        for size, idx in self.groups.items():
            if size not in self._full:
                self._full[size] = NCCMatcher(self._stack(size))
            centre = torch.tensor([(size[1] - 1) / 2, (size[0] - 1) / 2])
            for start, maps in self._full[size].chunks(f, FULL_FRAME_STEP):
                values, xy = subpixel_peak(maps)
                stop = start + maps.shape[0]
                scores[start:stop, idx] = values.numpy()
                peaks[start:stop, idx] = (xy + centre).numpy()
        return scores, peaks

    def scaled(self, factor: float) -> TemplateBank:
        """The bank with every template resized by ``factor`` (area averaging when shrinking).

        For models trained at another resolution, or a multi-scale search.  Sizes are rounded
        and at least 1 pixel; names and regions are kept.
        """
        if not (np.isfinite(factor) and factor > 0):
            raise ValueError(f"factor: expected a positive number, got {factor}")
        interpolation = cv2.INTER_AREA if factor < 1 else cv2.INTER_LINEAR
        resized = [cv2.resize(t, (max(1, round(t.shape[1] * factor)),
                                  max(1, round(t.shape[0] * factor))), interpolation=interpolation)
                   for t in self.templates]
        return TemplateBank(self.names, self.regions, [r.reshape(r.shape[:2]) for r in resized])

    def to_arrays(self) -> tuple[dict[str, np.ndarray], list[str], list[str]]:
        """Plain arrays for a model bundle, plus the names and regions for its manifest.

        Returns
        -------
        arrays : dict
            ``template_pixels`` (N,) float32, every template flattened in bank order, and
            ``template_shapes`` (T, 2) int64, the (h, w) of each.
        names, regions : list of str (T,)
        """
        arrays = {"template_pixels": np.concatenate([t.ravel() for t in self.templates]),
                  "template_shapes": np.array([t.shape for t in self.templates], np.int64)}
        return arrays, list(self.names), list(self.regions)

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], names: Sequence[str],
                    regions: Sequence[str]) -> TemplateBank:
        """Rebuild a bank from :meth:`to_arrays` output; ValueError if they do not agree."""
        try:
            pixels = np.asarray(arrays["template_pixels"])
            shapes = np.asarray(arrays["template_shapes"])
        except KeyError as missing:
            raise ValueError(f"template arrays: missing {missing}") from None
        if pixels.ndim != 1 or shapes.ndim != 2 or shapes.shape[1:] != (2,) \
                or not np.issubdtype(shapes.dtype, np.integer) or (shapes < 1).any():
            raise ValueError(f"template arrays: bad shapes {pixels.shape} / {shapes.shape}")
        ends = np.cumsum(shapes[:, 0] * shapes[:, 1])
        if len(shapes) != len(names) or ends[-1:].tolist() != [pixels.size]:
            raise ValueError(f"template arrays: {len(shapes)} shapes covering "
                             f"{int(ends[-1]) if len(ends) else 0} pixels do not match "
                             f"{len(names)} names and {pixels.size} pixels")
        starts = np.concatenate(([0], ends[:-1]))
        templates = [pixels[s:e].reshape(int(h), int(w))
                     for s, e, (h, w) in zip(starts, ends, shapes, strict=True)]
        return cls(names, regions, templates)
