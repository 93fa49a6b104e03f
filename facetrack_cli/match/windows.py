"""Windowed NCC: each template searched in its own window around where it was last seen.

The paper (§3.1) searches each template near its previous position.  For template t of size
h × w with expected centre c = (cx, cy) in frame b, and search half-widths (sx, sy), the window
holds every template placement whose top-left corner is within (sx, sy) pixels of
round(c − ((w − 1)/2, (h − 1)/2)): it is (h + 2 sy) × (w + 2 sx) pixels and yields a
(2 sy + 1) × (2 sx + 1) score map.

Near the image border a window is *shifted* (not shrunk, not padded) to lie inside the frame, so
every score is a true NCC of frame pixels and equals the full-frame :func:`~facetrack_cli.match.
ncc.ncc` at the same placement; windows larger than the frame are refused.

Templates whose windows coincide in every frame (the templates of one face region, searched
around one centre) share one window: it is cut, normalized and transformed once.  Two engines
compute the correlations, chosen by a cost model (:func:`direct_is_cheaper`):

- *direct*: ``conv2d`` of each window with the templates that share it (oneDNN's direct
  convolution), for the small searches of tracking (a ±3 px search is 49 placements);
- *fft*: batched complex FFT, two frames per transform, for large searches (where it beats
  grouped ``conv2d`` and real FFTs; ``benchmarks/bench_ncc.py``, windowed rows).

Window norms come from float64 integral images as in ``ncc``, once per distinct window.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional

from facetrack_cli.match.ncc import (
    as_float_tensor,
    frame_moments,
    inverse_window_norms,
    next_fast_len,
    normalize_templates,
)
from facetrack_cli.match.peaks import subpixel_peak

#: Frame pairs are correlated in chunks whose complex spectra take about this many bytes:
#: larger chunks fall out of cache. Chosen by timing chunk sizes on the windowed search
#: (``benchmarks/bench_ncc.py``, windowed rows, measures it).
WINDOW_CHUNK_BYTES = 1 << 20

#: Engines of :class:`WindowMatcher`.
METHODS = ("auto", "direct", "fft")

#: Multiply-adds of the direct engine that cost as much as one complex FFT point·log₂ of the
#: FFT engine: direct wins below this ratio. Set where the two engines took the same time on
#: one thread, on the tracker's template sizes and searches; ``benchmarks/bench_ncc.py``
#: (windowed rows) measures the engine it picks.
DIRECT_COST_RATIO = 4.0


def direct_is_cheaper(template_size: tuple[int, int], search: tuple[int, int],
                      fft_size: tuple[int, int]) -> bool:
    """Whether the direct engine beats the FFT engine for one (frame, template) window.

    Direct: (2 sx + 1)(2 sy + 1) placements × h·w multiply-adds. FFT: a forward and an inverse
    complex transform of P × Q points shared by two frames, ∝ P·Q·log₂(P·Q).

    >>> direct_is_cheaper((45, 75), (3, 3), (54, 81))
    True
    >>> direct_is_cheaper((32, 48), (16, 16), (64, 80))
    False
    """
    (h, w), (sx, sy), (P, Q) = template_size, search, fft_size
    direct = (2 * sx + 1) * (2 * sy + 1) * h * w
    fft = P * Q * np.log2(max(P * Q, 2))
    return bool(direct < DIRECT_COST_RATIO * fft)


class WindowMatch(NamedTuple):
    """Result of a windowed search of T templates in B frames.

    Attributes
    ----------
    scores : Tensor (B, T, 2 sy + 1, 2 sx + 1) float32
        NCC of each placement in the window.
    origins : Tensor (B, T, 2) int64
        Frame pixel (x, y) of the template's top-left corner at score-map entry [0, 0].
    values : Tensor (B, T) float32
        Sub-pixel peak score (:func:`~facetrack_cli.match.peaks.subpixel_peak`).
    peaks : Tensor (B, T, 2) float32
        Template centre (x, y) at the peak, frame pixels (pixel centres at integers).
    """

    scores: Tensor
    origins: Tensor
    values: Tensor
    peaks: Tensor


def window_origins(centres: Tensor | np.ndarray, template_size: tuple[int, int],
                   search: tuple[int, int], frame_size: tuple[int, int]) -> Tensor:
    """Top-left corners (x, y) of the search windows, shifted inside the frame.

    Parameters
    ----------
    centres : array or Tensor (B, T, 2) float
        Expected template centres (x, y), frame pixels.
    template_size : (int, int)
        (h, w).
    search : (int, int)
        (sx, sy) half-widths of the search, pixels.
    frame_size : (int, int)
        (H, W).

    Returns
    -------
    Tensor (B, T, 2) int64
        Window corners, in [0, W − w − 2 sx] × [0, H − h − 2 sy].

    Examples
    --------
    >>> window_origins(torch.tensor([[[10.0, 3.0]]]), (5, 4), (2, 2), (20, 30)).tolist()
    [[[6, 0]]]
    """
    (h, w), (sx, sy), (H, W) = template_size, search, frame_size
    # numpy (half to even, as torch.round): a handful of tiny steps, cheaper than torch calls.
    corner = np.rint(np.asarray(centres, dtype=np.float64)
                     - [(w - 1) / 2 + sx, (h - 1) / 2 + sy]).astype(np.int64)
    corner = np.clip(corner, 0, [W - w - 2 * sx, H - h - 2 * sy])
    return torch.from_numpy(np.ascontiguousarray(corner))


def gather_windows(frames: Tensor, origins: Tensor, window: tuple[int, int]) -> Tensor:
    """Cut one window per (frame, template) pair.

    Parameters
    ----------
    frames : Tensor (B, 1, H, W) float32
    origins : Tensor (B, T, 2) int64
        Top-left corners (x, y), windows lying inside the frame.
    window : (int, int)
        (wh, ww) window size.

    Returns
    -------
    Tensor (B, T, wh, ww) float32
        ``frames[b, 0, y:y + wh, x:x + ww]`` for each pair.
    """
    wh, ww = window
    B, T = origins.shape[:2]
    patches = frames[:, 0].unfold(1, wh, 1).unfold(2, ww, 1)  # view (B, H', W', wh, ww)
    b = torch.arange(B)[:, None].expand(B, T)
    # The result's layout follows the index tensors': make it C-ordered for the reshapes after.
    return patches[b, origins[..., 1], origins[..., 0]].contiguous()


class WindowMatcher(nn.Module):
    """Windowed NCC search of templates of one size, with their spectra kept between calls.

    Parameters
    ----------
    templates : Tensor (T, 1, h, w) float32
        Templates of one size.
    search : (int, int)
        (sx, sy): search half-widths in pixels (≥ 0).
    method : {"auto", "direct", "fft"}
        Correlation engine (module docstring); ``"auto"`` asks :func:`direct_is_cheaper`.
        Both give the same scores within float32 rounding.

    Examples
    --------
    >>> g = torch.Generator().manual_seed(0)
    >>> frames = torch.rand(1, 1, 40, 50, generator=g)
    >>> matcher = WindowMatcher(frames[:, :, 10:18, 20:26], search=(3, 2))
    >>> found = matcher(frames, torch.tensor([[[24.0, 15.0]]]))
    >>> found.scores.shape, [round(v, 1) for v in found.peaks[0, 0].tolist()]
    (torch.Size([1, 1, 5, 7]), [22.5, 13.5])
    """

    normalized: Tensor
    spectrum: Tensor

    def __init__(self, templates: Tensor, search: tuple[int, int], method: str = "auto") -> None:
        super().__init__()
        if method not in METHODS:
            raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
        t = as_float_tensor(templates, 4, "templates")
        if t.shape[1] != 1 or 0 in t.shape:
            raise ValueError(f"templates: expected shape (T, 1, h, w), got {tuple(t.shape)}")
        if not bool(torch.isfinite(t).all()):
            raise ValueError("templates: contain NaN or infinite values")
        sx, sy = (int(v) for v in search)
        if sx < 0 or sy < 0:
            raise ValueError(f"search: half-widths must be >= 0, got {tuple(search)}")
        self.search = (sx, sy)
        h, w = t.shape[2], t.shape[3]
        self.window = (h + 2 * sy, w + 2 * sx)
        # Valid correlations need an FFT no smaller than the window (see ncc.ncc_into).
        self.fft_size = (next_fast_len(self.window[0]), next_fast_len(self.window[1]))
        self.register_buffer("normalized", normalize_templates(t))
        if method == "auto":
            method = "direct" if direct_is_cheaper((h, w), self.search, self.fft_size) else "fft"
        #: The engine in use, ``"direct"`` or ``"fft"``.
        self.method = method
        spectrum = torch.fft.fft2(self.normalized[:, 0], s=self.fft_size).conj() \
            if method == "fft" else torch.empty(0, dtype=torch.complex64)
        self.register_buffer("spectrum", spectrum)

    @property
    def template_size(self) -> tuple[int, int]:
        """(h, w) of the templates, pixels."""
        return int(self.normalized.shape[2]), int(self.normalized.shape[3])

    def forward(self, frames: Tensor, centres: Tensor,
                moments: tuple[Tensor, Tensor] | None = None) -> WindowMatch:
        """Search every template around its centre in every frame.

        Parameters
        ----------
        frames : Tensor (B, 1, H, W) float32
        centres : array or Tensor (B, T, 2) or (T, 2) float
            Expected template centres (x, y) in frame pixels; (T, 2) applies to every frame.
        moments : (Tensor (B,), Tensor (B,)), optional
            :func:`~facetrack_cli.match.ncc.frame_moments` of ``frames``, when the caller
            already has them (several matchers on the same frames).

        Returns
        -------
        WindowMatch
        """
        f = as_float_tensor(frames, 4, "frames")
        B, _, H, W = f.shape
        T = self.normalized.shape[0]
        c = np.asarray(centres, dtype=np.float64)
        if c.ndim == 2:
            c = np.broadcast_to(c, (B, *c.shape))
        if c.shape != (B, T, 2):
            raise ValueError(f"centres: expected shape ({B}, {T}, 2) or ({T}, 2), "
                             f"got {np.shape(centres)}")
        if not np.isfinite(c).all():
            raise ValueError("centres: contain NaN or infinite values")
        (h, w), (wh, ww), (sx, sy) = self.template_size, self.window, self.search
        if f.shape[1] != 1 or B == 0 or wh > H or ww > W:
            raise ValueError(f"frames: expected shape (B, 1, H ≥ {wh}, W ≥ {ww}) for templates "
                             f"{h}×{w} searched ±({sx}, {sy}), got {tuple(f.shape)}")
        origins = window_origins(c, (h, w), (sx, sy), (H, W))
        mean, variance = frame_moments(f) if moments is None else moments
        if self.method == "direct":
            scores = self._direct(f, origins, mean, variance)
        else:
            scores = torch.empty(B + B % 2, T, 2 * sy + 1, 2 * sx + 1)
            P, Q = self.fft_size
            step = 2 * max(1, WINDOW_CHUNK_BYTES // (T * P * Q * 8))
            for b in range(0, B, step):
                part = slice(b, min(b + step, B))
                self._correlate(f[part], origins[part], mean[part], variance[part],
                                scores[b:b + step])
            scores = scores[:B]
        values, xy = subpixel_peak(scores)
        offset = torch.tensor([(w - 1) / 2, (h - 1) / 2])
        return WindowMatch(scores, origins, values, origins.to(torch.float32) + xy + offset)

    def _direct(self, frames: Tensor, origins: Tensor, mean: Tensor, variance: Tensor) -> Tensor:
        """Scores (B, T, 2 sy + 1, 2 sx + 1) by direct convolution, one window per distinct origin.

        Templates whose windows have the same origin in every frame share the window: its
        norms are computed once and one ``conv2d`` correlates it with all of them.  When no
        two templates share a window, one depthwise ``conv2d`` does every pair.
        """
        (h, w), (wh, ww), (sx, sy) = self.template_size, self.window, self.search
        B, T = origins.shape[:2]
        per_template = np.ascontiguousarray(origins.numpy().transpose(1, 0, 2))
        window_of: dict[bytes, int] = {}  # a template's origins in every frame → its window
        owner = np.empty(T, np.int64)
        starts: list[int] = []  # the first template of each window
        for t, row in enumerate(per_template):
            key = row.tobytes()
            if key not in window_of:
                window_of[key] = len(starts)
                starts.append(t)
            owner[t] = window_of[key]
        first = np.array(starts)
        U = len(first)
        windows = gather_windows(frames, origins[:, torch.from_numpy(first)], (wh, ww))
        windows.sub_(mean[:, None, None, None])
        gh, gw = 2 * sy + 1, 2 * sx + 1
        inv_norm = inverse_window_norms(windows.view(B * U, wh, ww), (h, w),
                                        variance.repeat_interleave(U)).view(B, U, gh, gw)
        scores = torch.empty(B, T, gh, gw)
        if U == T:  # every template has its own window
            order = torch.from_numpy(first)
            numerator = functional.conv2d(windows, self.normalized[order], groups=T)
            scores[:, order] = numerator.mul_(inv_norm)
        else:
            for u in range(U):
                members = torch.from_numpy(np.flatnonzero(owner == u))
                numerator = functional.conv2d(windows[:, u:u + 1], self.normalized[members])
                scores[:, members] = numerator.mul_(inv_norm[:, u:u + 1])
        return scores.clamp_(-1.0, 1.0)

    def _correlate(self, frames: Tensor, origins: Tensor, mean: Tensor, variance: Tensor,
                   out: Tensor) -> None:
        """Scores of a chunk of b frames into ``out`` (b + b % 2, T, 2 sy + 1, 2 sx + 1).

        Frames are correlated in pairs: window b₁ + i·window b₂ share one complex FFT, and
        IFFT(FFT(w₁ + i w₂) · conj T) = c₁ + i c₂ since both correlations are real (the same
        trick as ``ncc``, here across frames).  An odd frame is paired with a flat window.
        """
        (h, w), (wh, ww) = self.template_size, self.window
        T = origins.shape[1]
        windows = gather_windows(frames, origins, (wh, ww)).sub_(mean[:, None, None, None])
        b = len(windows)
        inv_norm = inverse_window_norms(windows.view(b * T, wh, ww), (h, w),
                                        variance.repeat_interleave(T))
        inv_norm = inv_norm.view(b, T, *inv_norm.shape[1:])
        if b % 2:
            windows = torch.cat((windows, windows.new_zeros(1, *windows.shape[1:])))
            inv_norm = torch.cat((inv_norm, inv_norm.new_zeros(1, *inv_norm.shape[1:])))
        n = len(windows)
        pairs = windows.view(n // 2, 2, T, wh, ww)
        spec = torch.fft.fft2(torch.complex(pairs[:, 0], pairs[:, 1]), s=self.fft_size)
        z = torch.fft.ifft2(spec.mul_(self.spectrum))
        gh, gw = inv_norm.shape[-2:]
        re_im = torch.view_as_real(z)[:, :, :gh, :gw].permute(0, 4, 1, 2, 3)
        scores = out.view(n // 2, 2, T, gh, gw)
        torch.mul(re_im, inv_norm.view(n // 2, 2, T, gh, gw), out=scores)
        scores.clamp_(-1.0, 1.0)


def windowed_ncc(frames: Tensor, templates: Tensor, centres: Tensor,
                 search: tuple[int, int], method: str = "auto") -> WindowMatch:
    """NCC of each template in a window around its expected centre, in every frame.

    One-call form of :class:`WindowMatcher`.

    Parameters
    ----------
    frames : Tensor (B, 1, H, W) float32
    templates : Tensor (T, 1, h, w) float32
        Templates of one size.
    centres : array or Tensor (B, T, 2) or (T, 2) float
        Expected template centres (x, y), frame pixels.
    search : (int, int)
        (sx, sy) search half-widths, pixels; the window must fit in the frame.
    method : {"auto", "direct", "fft"}
        Correlation engine (:class:`WindowMatcher`).

    Returns
    -------
    WindowMatch
        Score maps, window origins, sub-pixel peak values and template-centre positions.
    """
    return WindowMatcher(templates, search, method)(frames, centres)
