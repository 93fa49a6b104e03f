"""Zero-mean normalized cross-correlation of frames with templates (paper §3.1).

The image measurement of Essa, Darrell & Pentland is the peak normalized correlation of each
trained template with the frame.  The score at the template offset (u, v) is, with t' the
zero-mean template and f̄ the mean of the frame window under it (Lewis 1995, eq. 2; OpenCV's
``TM_CCOEFF_NORMED``),

    γ(u, v) = Σ t'(i, j) f(u + i, v + j) / ( ‖t'‖ · sqrt(Σ (f(u + i, v + j) − f̄)²) ).

Because Σ t' = 0 the numerator is a plain cross-correlation of the frame with t', done here by
FFT (float32) for all templates at once; the window norms in the denominator come from float64
integral images (Lewis 1995, eq. 10; ``cv2.integral2``), shared by every template of one size.
Windows whose standard deviation is below ``FLAT_RTOL`` times their frame's score exactly 0.

Two real correlations share one complex inverse FFT: with T_a, T_b the spectra of two templates
and F the frame's, IFFT(F · (conj T_a + i conj T_b)) = c_a + i c_b, since both correlations c
are real: one complex inverse transform where two real ones would be needed
(``benchmarks/bench_ncc.py`` times the full-frame NCC built on it).

:func:`ncc` is the one-call form; :class:`NCCMatcher` keeps the normalized templates and their
spectra for repeated calls.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

import cv2
import numpy as np
import torch
from torch import Tensor, nn

#: A window whose standard deviation is below this fraction of its frame's (or a template whose
#: standard deviation is below this fraction of its largest magnitude) is flat and scores 0.
FLAT_RTOL = 1e-4

#: Window norms of whole frames are computed this many output rows at a time, so that a
#: band's sums stay in cache (``benchmarks/bench_ncc.py``, full-frame rows, measures it).
ENERGY_BAND = 128

#: Frames and template pairs are processed in chunks whose complex spectra take about this many
#: bytes: bigger chunks fall out of cache and run slower per frame (``benchmarks/bench_ncc.py``,
#: full-frame rows, measures it).
CHUNK_BYTES = 4 << 20


def as_float_tensor(x: Any, ndim: int, name: str) -> Tensor:
    """``x`` (tensor or array) as a float32 CPU tensor with ``ndim`` dimensions, else ValueError."""
    t = torch.as_tensor(x)
    if t.ndim != ndim:
        raise ValueError(f"{name}: expected {ndim} dimensions, got shape {tuple(t.shape)}")
    if t.is_complex() or t.dtype == torch.bool:
        raise ValueError(f"{name}: expected real numbers, got {t.dtype}")
    return t.to(torch.float32).contiguous()


def next_fast_len(n: int) -> int:
    """Smallest integer ≥ ``n`` whose prime factors are all 2, 3, 5 or 7 (a fast FFT size).

    >>> next_fast_len(240), next_fast_len(241), next_fast_len(97)
    (240, 243, 98)
    """
    m = max(int(n), 1)
    while True:
        k = m
        for p in (2, 3, 5, 7):
            while k % p == 0:
                k //= p
        if k == 1:
            return m
        m += 1


def normalize_templates(templates: Tensor) -> Tensor:
    """Zero-mean, unit-norm templates t' / ‖t'‖ (float64 arithmetic); flat ones become zeros.

    Parameters
    ----------
    templates : Tensor (T, 1, h, w) float
        Template intensities.

    Returns
    -------
    Tensor (T, 1, h, w) float32
        Each template minus its mean, divided by its L2 norm; all zeros where the template's
        standard deviation is below ``FLAT_RTOL`` times its largest magnitude.
    """
    t = templates.to(torch.float64)
    n = t.shape[-2] * t.shape[-1]
    t = t - t.mean(dim=(-2, -1), keepdim=True)
    norm = t.square().sum(dim=(-2, -1), keepdim=True).sqrt()
    scale = templates.to(torch.float64).abs().amax(dim=(-2, -1), keepdim=True)
    flat = norm <= FLAT_RTOL * n**0.5 * scale
    return torch.where(flat, 0.0, t / torch.where(flat, 1.0, norm)).to(torch.float32)


def pair_spectrum(normalized: Tensor, fft_size: tuple[int, int]) -> Tensor:
    """Packed conjugate spectra conj(T₂ₖ) + i conj(T₂ₖ₊₁) of templates zero-padded to ``fft_size``.

    Parameters
    ----------
    normalized : Tensor (T, 1, h, w) float32
        Output of :func:`normalize_templates`.
    fft_size : (int, int)
        FFT size (P, Q), at least the frame size (H, W).

    Returns
    -------
    Tensor (⌈T/2⌉, P, Q) complex64
        One packed spectrum per template pair (an odd last template is paired with zeros).
    """
    t = normalized[:, 0]
    if t.shape[0] % 2:
        t = torch.cat((t, torch.zeros_like(t[:1])))
    spectra = torch.fft.fft2(t, s=fft_size).conj()
    return torch.complex(spectra[0::2].real - spectra[1::2].imag,
                         spectra[0::2].imag + spectra[1::2].real)


def inverse_window_norms(images: Tensor, template_size: tuple[int, int],
                         reference_var: Tensor) -> Tensor:
    """Reciprocal norms 1 / sqrt(Σ (f − f̄)²) of every h×w window, exactly 0 where flat.

    Integral images of f and f² in float64 (Lewis 1995, eq. 10) give each window's sum S₁ and
    sum of squares S₂, and Σ (f − f̄)² = S₂ − S₁² / n with n = h·w.  The images are stacked
    into one tall image for a single ``cv2.integral2`` call, several times faster here than
    torch's ``cumsum`` (the stacking only adds the sums of the images above, which cancel in
    each window's four-corner difference). kornia's ``integral_image`` (float64 ``cumsum``)
    and float64 box sums by ``filter2d_separable`` are as accurate but slower
    (``docs/design.md``, "Window norms").

    Parameters
    ----------
    images : Tensor (N, H, W) float32, contiguous
        Frames, or windows cut from frames, best centred on their frame's mean (keeps the
        float64 sums well conditioned).
    template_size : (int, int)
        (h, w) window height and width, pixels.
    reference_var : Tensor (N,) float64
        Intensity variance that defines "flat" for each image (its frame's variance).

    Returns
    -------
    Tensor (N, H − h + 1, W − w + 1) float32
        1 / sqrt(S₂ − S₁²/n), or 0 where S₂ − S₁²/n ≤ n · FLAT_RTOL² · reference_var: rsqrt(inf)
        is 0, so flat windows never give NaN or inf.
    """
    N, H, W = images.shape
    h, w = template_size
    n = h * w
    Ho, Wo = H - h + 1, W - w + 1
    sums, squares = cv2.integral2(images.numpy().reshape(N * H, W), sdepth=cv2.CV_64F,
                                  sqdepth=cv2.CV_64F)

    def box(integral: np.ndarray) -> np.ndarray:
        rows = integral[:, w:] - integral[:, :-w]  # (N·H + 1, Wo)
        return rows[1:].reshape(N, H, Wo)[:, h - 1:] - rows[:-1].reshape(N, H, Wo)[:, :Ho]

    # numpy: these small float64 steps cost less in numpy than in torch dispatch.
    s1, energy = box(sums), box(squares)
    s1 *= s1
    energy -= s1 / n
    flat = energy <= (n * FLAT_RTOL**2) * reference_var.numpy()[:, None, None]
    np.putmask(energy, flat, np.inf)
    inverse = energy.astype(np.float32)
    np.sqrt(inverse, out=inverse)
    return torch.from_numpy(np.reciprocal(inverse, out=inverse))


def image_moments(images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (B,) float32 and variance (B,) float64 of each image (B, H, W) float32.

    The variance defines "flat" (``FLAT_RTOL``); ``cv2.meanStdDev`` is exact (double sums) and
    several times faster here than ``torch.var`` or numpy's float64 reductions.  An image
    holding NaN or inf (whose moments are not finite) is refused with ValueError.
    """
    moments = np.array([cv2.meanStdDev(image) for image in images]).reshape(-1, 2)
    if not np.isfinite(moments).all():
        bad = int(np.flatnonzero(~np.isfinite(moments).all(axis=1))[0])
        raise ValueError(f"frames: frame {bad} contains NaN or infinite values")
    return moments[:, 0].astype(np.float32), np.square(moments[:, 1])


def frame_moments(frames: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`image_moments` of frames (B, 1, H, W) float32, as tensors."""
    mean, variance = image_moments(frames[:, 0].numpy())
    return torch.from_numpy(mean), torch.from_numpy(variance)


#: Windows of at most this many placements that overlap share one integral image in
#: :class:`WindowNorms` (the full-face templates of a views model, several sizes searched ±1
#: px at one place); windows of more placements keep band products, since reading every
#: placement's four corners then costs more than the products. Chosen by timing both on the
#: tracker's windows (``docs/design.md``, "Window norms"; ``benchmarks/bench_ncc.py
#: --windows-only`` times the windows with it).
SHARED_INTEGRAL_PLACEMENTS = 9


class WindowNorms:
    """:func:`inverse_window_norms` of several windows of every image of a batch, in one pass.

    Window k (``windows[k]``, (H, W) pixels at ``origins[k]`` of the images) is searched with
    templates of ``templates[k]`` (h, w): its norms are those of its (H − h + 1)·(W − w + 1)
    placements, row by row.  The sums S₁ = Σ f and S₂ = Σ f² of every placement are float64
    products with two band matrices of ones, B_y (H − h + 1, H) and B_x (W, W − w + 1):
    S = B_y · F · B_x, where F is f (or f²) in float64.  For windows whose placements are few
    (the tracker's ±1–6 px) this reads each pixel once, as an integral image would, but
    without its running totals (which only cancel in the four-corner differences), and
    without indexing every placement's corners.  Windows of few placements that overlap
    (:data:`SHARED_INTEGRAL_PLACEMENTS`) share instead one pair of float64 integral images
    over the box around them (Lewis 1995, eq. 10; one ``cv2.integral2`` call for every image
    of the batch, stacked), where a window's sums are four corners.  The energies S₂ − S₁²/n
    and the flat test of all windows are then one set of array operations, as in
    :func:`inverse_window_norms` (the same float32 norms but for the last bit).

    Parameters
    ----------
    origins : sequence of (int, int)
        (x, y) image pixel of each window's top-left corner.
    windows : sequence of (int, int)
        (H, W) of each window.
    templates : sequence of (int, int)
        (h, w) of the templates searched in it, h ≤ H and w ≤ W.
    """

    def __init__(self, origins: list[tuple[int, int]], windows: list[tuple[int, int]],
                 templates: list[tuple[int, int]]) -> None:
        self.windows = [(int(H), int(W)) for H, W in windows]
        boxes = [(int(x), int(y), int(x) + W, int(y) + H)
                 for (x, y), (H, W) in zip(origins, self.windows, strict=True)]
        shapes = [(H - h + 1, W - w + 1)
                  for (H, W), (h, w) in zip(self.windows, templates, strict=True)]
        first = np.cumsum([0, *(ny * nx for ny, nx in shapes)])
        #: Windows that share one integral image (lists of window indices; a window alone
        #: has band products).
        self.groups = _overlapping(boxes, [ny * nx <= SHARED_INTEGRAL_PLACEMENTS
                                           for ny, nx in shapes])
        # per group: its window or box, its columns of the norms, band matrices or corners
        self._bands: list[tuple[int, slice, np.ndarray, np.ndarray]] = []
        self._corners: list[tuple[tuple[slice, slice], np.ndarray, np.ndarray, int]] = []
        for members in self.groups:
            x0 = min(boxes[k][0] for k in members)
            y0 = min(boxes[k][1] for k in members)
            x1 = max(boxes[k][2] for k in members)
            y1 = max(boxes[k][3] for k in members)
            columns = np.concatenate([np.arange(first[k], first[k + 1]) for k in members])
            if len(members) == 1:
                (ny, nx), (h, w) = shapes[members[0]], templates[members[0]]
                rows, cols = np.zeros((ny, y1 - y0)), np.zeros((x1 - x0, nx))
                for dy in range(ny):
                    rows[dy, dy:dy + h] = 1.0
                for dx in range(nx):
                    cols[dx:dx + w, dx] = 1.0
                self._bands.append((members[0], slice(first[members[0]], first[members[0] + 1]),
                                    rows, cols))
                continue
            stride = x1 - x0 + 1  # a row of the integral images
            corners = []
            for k in members:
                (ny, nx), (h, w) = shapes[k], templates[k]
                y, x = np.mgrid[boxes[k][1] - y0:boxes[k][1] - y0 + ny,
                                boxes[k][0] - x0:boxes[k][0] - x0 + nx]
                top = (y * stride + x).ravel()
                corners.append(np.stack([top + h * stride + w, top + w, top + h * stride,
                                         top]))
            self._corners.append(((slice(y0, y1), slice(x0, x1)), columns,
                                  np.concatenate(corners, axis=1), (y1 - y0) * stride))
        #: Windows whose cuts :meth:`__call__` reads (those of band products); the others'
        #: sums come from the images.
        self.cut_windows = frozenset(k for k, *_ in self._bands)
        #: Pixels n = h·w of the placements of every window, concatenated: (P,) float64.
        self.pixels = np.concatenate([np.full(ny * nx, h * w, dtype=np.float64)
                                      for (ny, nx), (h, w) in zip(shapes, templates,
                                                                  strict=True)])
        self._flat = self.pixels * FLAT_RTOL**2

    def __call__(self, cuts: Sequence[np.ndarray | None], images: np.ndarray,
                 centre: np.ndarray, reference_var: np.ndarray) -> np.ndarray:
        """Reciprocal norms (B, P) float32 of every placement of every window, 0 where flat.

        ``images`` (B, H, W) float32 hold the windows, ``cuts[k]`` (B, H_k, W_k) float32 is
        window k of them minus ``centre`` (B,) float32 (their frame's mean keeps the float64
        sums well conditioned), needed for the windows of :attr:`cut_windows` only (None
        will do for the others); ``reference_var`` (B,) float64 defines "flat" per image (its
        frame's variance).
        """
        B = images.shape[0]
        s1 = np.empty((B, len(self.pixels)))
        energy = np.empty((B, len(self.pixels)))
        offset = centre.astype(np.float32)[:, None, None]
        for k, columns, rows, cols in self._bands:
            cut = cuts[k]
            if cut is None:
                raise ValueError(f"cuts: window {k} has band products and needs its cut")
            f = cut.astype(np.float64)
            s1[:, columns] = (rows @ (f @ cols)).reshape(B, -1)
            np.multiply(f, f, out=f)
            energy[:, columns] = (rows @ (f @ cols)).reshape(B, -1)
        for (y, x), placed, corners, step in self._corners:
            box = images[:, y, x] - offset
            sums, squares = cv2.integral2(box.reshape(-1, box.shape[2]), sdepth=cv2.CV_64F,
                                          sqdepth=cv2.CV_64F)
            # image b's box starts b box heights down the stacked integral images (the
            # totals of the images above it cancel in each four-corner difference)
            at = corners[:, None, :] + (step * np.arange(B))[None, :, None]
            for total, into in ((sums, s1), (squares, energy)):
                c = total.ravel()[at]
                into[:, placed] = c[0] - c[1] - c[2] + c[3]
        s1 *= s1
        energy -= s1 / self.pixels
        flat = energy <= self._flat * reference_var[:, None]
        np.putmask(energy, flat, np.inf)
        inverse = energy.astype(np.float32)
        np.sqrt(inverse, out=inverse)
        return np.reciprocal(inverse, out=inverse)


def _overlapping(boxes: list[tuple[int, int, int, int]], few: list[bool]) -> list[list[int]]:
    """Windows (x0, y0, x1, y1) grouped, in order, with every earlier window of few
    placements (``few``) whose box overlaps theirs; a window of many stays alone."""
    groups: list[list[int]] = []
    for k, box in enumerate(boxes):
        for group in groups if few[k] else []:
            if few[group[0]] and any(boxes[j][0] < box[2] and box[0] < boxes[j][2]
                                     and boxes[j][1] < box[3] and box[1] < boxes[j][3]
                                     for j in group):
                group.append(k)
                break
        else:
            groups.append([k])
    return groups


def ncc_into(frames: Tensor, spectrum: Tensor, template_size: tuple[int, int],
             out: Tensor) -> Tensor:
    """NCC of frames with templates given by :func:`pair_spectrum`, written into ``out``.

    Parameters
    ----------
    frames : Tensor (B, 1, H, W) float32
    spectrum : Tensor (⌈T/2⌉, P, Q) complex64
        :func:`pair_spectrum` at a size P ≥ H, Q ≥ W: the circular wrap then only touches
        offsets where the template leaves the frame, which are cropped off.
    template_size : (int, int)
        (h, w) of the templates.
    out : Tensor (B, T, H − h + 1, W − w + 1) float32
        Receives γ in [−1, 1] (module docstring).

    Returns
    -------
    Tensor
        ``out``.
    """
    B, _, H, W = frames.shape
    T = out.shape[1]
    T2, P, Q = spectrum.shape
    h, w = template_size
    Ho, Wo = H - h + 1, W - w + 1
    pairs = max(1, min(T2, CHUNK_BYTES // (P * Q * 8)))
    chunk = max(1, CHUNK_BYTES // (T2 * P * Q * 8))
    for b in range(0, B, chunk):
        mean, variance = frame_moments(frames[b:b + chunk])
        # The numerator ignores the frame mean (Σ t' = 0); removing it keeps float32 FFTs and
        # the float64 sums accurate for frames with a large offset.
        part = frames[b:b + chunk] - mean[:, None, None, None]
        c = part.shape[0]
        # In bands of rows: the float64 intermediates of a whole large frame fall out of cache.
        bands = [inverse_window_norms(part[:, 0, y:y + ENERGY_BAND + h - 1], (h, w), variance)
                 for y in range(0, Ho, ENERGY_BAND)]
        inv_norm = (bands[0] if len(bands) == 1 else torch.cat(bands, dim=1))[:, None, None]
        spec = torch.fft.fft2(part, s=(P, Q))
        for k in range(0, T2, pairs):
            z = torch.fft.ifft2(spec * spectrum[k:k + pairs])
            re_im = torch.view_as_real(z).permute(0, 1, 4, 2, 3)[..., :Ho, :Wo]
            maps = min(2 * pairs, T - 2 * k)
            full = maps // 2
            dest = out[b:b + c, 2 * k:2 * k + maps]
            if full:
                torch.mul(re_im[:, :full], inv_norm,
                          out=dest[:, :2 * full].view(c, full, 2, Ho, Wo))
            if maps % 2:
                torch.mul(re_im[:, full, 0], inv_norm[:, 0, 0], out=dest[:, -1])
    return out.clamp_(-1.0, 1.0)


def ncc(frames: Tensor, templates: Tensor) -> Tensor:
    """Zero-mean normalized cross-correlation (OpenCV ``TM_CCOEFF_NORMED``) over whole frames.

    Parameters
    ----------
    frames : Tensor (B, 1, H, W) float32
        Grey frames, any intensity scale (tensors or arrays).
    templates : Tensor (T, 1, h, w) float32
        Templates of one size, h ≤ H and w ≤ W.

    Returns
    -------
    Tensor (B, T, H − h + 1, W − w + 1) float32
        γ (module docstring) at each template offset (top-left corner, pixels), in [−1, 1];
        0 where the frame window or the template is flat.

    References
    ----------
    J. P. Lewis, "Fast normalized cross-correlation", Vision Interface 1995, eqs. 2 and 10.

    Examples
    --------
    >>> g = torch.Generator().manual_seed(0)
    >>> frame = torch.rand(1, 1, 6, 6, generator=g)
    >>> scores = ncc(frame, frame[:, :, 1:4, 2:5])
    >>> scores.shape, int(scores.flatten().argmax()), round(float(scores.max()), 4)
    (torch.Size([1, 1, 4, 4]), 6, 1.0)
    """
    return NCCMatcher(templates)(frames)


class NCCMatcher(nn.Module):
    """:func:`ncc` with the normalized templates and their spectra kept for repeated calls.

    Parameters
    ----------
    templates : Tensor (T, 1, h, w) float32
        Templates of one size.

    Examples
    --------
    >>> g = torch.Generator().manual_seed(1)
    >>> frames = torch.rand(2, 1, 8, 9, generator=g)
    >>> matcher = NCCMatcher(frames[:1, :, 2:5, 3:7])
    >>> matcher(frames).shape
    torch.Size([2, 1, 6, 6])
    """

    normalized: Tensor

    def __init__(self, templates: Tensor) -> None:
        super().__init__()
        t = as_float_tensor(templates, 4, "templates")
        if t.shape[1] != 1 or 0 in t.shape:
            raise ValueError(f"templates: expected shape (T, 1, h, w), got {tuple(t.shape)}")
        if not bool(torch.isfinite(t).all()):
            raise ValueError("templates: contain NaN or infinite values")
        self.register_buffer("normalized", normalize_templates(t))
        self._spectra: dict[tuple[int, int], Tensor] = {}

    @property
    def template_size(self) -> tuple[int, int]:
        """(h, w) of the templates, pixels."""
        return int(self.normalized.shape[2]), int(self.normalized.shape[3])

    def spectrum(self, frame_size: tuple[int, int]) -> Tensor:
        """:func:`pair_spectrum` for frames of ``frame_size`` (H, W), computed once per size."""
        fft_size = (next_fast_len(frame_size[0]), next_fast_len(frame_size[1]))
        if fft_size not in self._spectra:
            self._spectra[fft_size] = pair_spectrum(self.normalized, fft_size)
        return self._spectra[fft_size]

    def _check(self, frames: Tensor) -> Tensor:
        f = as_float_tensor(frames, 4, "frames")
        h, w = self.template_size
        if f.shape[1] != 1 or f.shape[0] == 0 or f.shape[2] < h or f.shape[3] < w:
            raise ValueError(f"frames: expected shape (B, 1, H ≥ {h}, W ≥ {w}), "
                             f"got {tuple(f.shape)}")
        return f

    def chunks(self, frames: Tensor, size: int) -> Iterator[tuple[int, Tensor]]:
        """NCC maps of ``frames`` (B, 1, H, W), ``size`` frames at a time.

        Yields ``(start, scores)`` with scores (b, T, H − h + 1, W − w + 1) for frames
        ``start : start + b``; the buffer is reused, so copy what must outlive the step.
        """
        f = self._check(frames)
        (h, w), T = self.template_size, self.normalized.shape[0]
        spectrum = self.spectrum((f.shape[2], f.shape[3]))
        size = max(1, min(int(size), f.shape[0]))
        buffer = torch.empty(size, T, f.shape[2] - h + 1, f.shape[3] - w + 1)
        for b in range(0, f.shape[0], size):
            part = f[b:b + size]
            yield b, ncc_into(part, spectrum, (h, w), buffer[:part.shape[0]])

    def forward(self, frames: Tensor) -> Tensor:
        """NCC maps (B, T, H − h + 1, W − w + 1) of ``frames`` (B, 1, H, W); see :func:`ncc`."""
        f = self._check(frames)
        (h, w), T = self.template_size, self.normalized.shape[0]
        spectrum = self.spectrum((f.shape[2], f.shape[3]))
        out = torch.empty(f.shape[0], T, f.shape[2] - h + 1, f.shape[3] - w + 1)
        return ncc_into(f, spectrum, (h, w), out)
