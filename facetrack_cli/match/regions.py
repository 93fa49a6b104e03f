"""Templates searched in fixed windows of the canonical face frame, one window per region.

The image measurement of the paper's §3.1: the peak normalized correlation of every trained
template near where it belongs. Once a frame is warped into the canonical face frame
(:mod:`~facetrack_cli.match.align`), every template is searched around its trained centre,
the same in every frame, and the templates of one face region (the brow templates of all
facial actions, say) share that centre. So the search windows are fixed slices of the
canonical image, and a region's templates share one: it is cut, centred and normalized once
per batch, and one correlation scores it against all of them.

The score is the NCC of :mod:`~facetrack_cli.match.ncc` (OpenCV's ``TM_CCOEFF_NORMED``):
numerators Σ t'f by one of the engines below, window norms from float64 sums by one
:class:`~facetrack_cli.match.ncc.WindowNorms` call for every window of a search, flat
windows scoring exactly 0.

Engines (:data:`ENGINES`; ``facetrack track|train --engine`` names them as
:data:`COMMAND_ENGINES` does):

- ``"gemm"``: the templates of a window laid out once as a Toeplitz matrix
  (:func:`toeplitz`); the h rows of the window from each row of placements on, flattened,
  times that matrix are every template's correlation along that row of placements. It does
  (w + 2s)/w of the direct multiply-adds, at BLAS speed. Windows of several template sizes
  at one place (a views model's full-face templates) share one product
  (:func:`merged_windows`): their templates zero-padded to the box around them all, which
  adds nothing to a numerator, while each window keeps its own norms.
- ``"fft"``: real FFTs, for wide searches.
- ``"direct"``: torch's ``conv2d``.
- ``"kornia"``: ``kornia.filters.filter2d`` (correlation, ``padding="valid"``). filter2d
  cannot share one window among several kernels (each sample's channels share the sample's
  kernel), so each (frame, template) pair is a sample of its own: the window repeated once
  per template, the templates once per frame.
- ``"auto"`` (the default): GEMMs or FFTs per window, by :func:`gemm_is_cheaper`.

Every engine gives the same scores within float32 rounding (``tests/match/test_regions.py``
holds each to the float64 oracle); where a map's two highest samples are that close, the
peak may be the other. On one thread (the tracker's), a frame's scores do not depend on the
frames searched with it, but for float32 rounding where the BLAS sums a product's terms in
an order that follows its number of rows; so the GEMMs never have fewer than 3 rows a frame
(a GEMV rounds otherwise) and the FFT engine transforms frame by frame.

Why GEMMs and FFTs per window, and why kornia is a choice and not the default:
``docs/design.md``, "The correlation engine", measured by ``benchmarks/bench_ncc.py``
(``--windows-only`` for the tracker's windows, ``--cost-model`` for the choice) and
``benchmarks/bench_track.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor
from torch.nn import functional

from facetrack_cli.match.bank import TemplateBank
from facetrack_cli.match.ncc import (
    WindowNorms,
    image_moments,
    next_fast_len,
    normalize_templates,
)
from facetrack_cli.match.peaks import subpixel_peak
from facetrack_cli.match.windows import METHODS

#: Engines of :class:`RegionSearch`: those of the windowed search, the Toeplitz GEMM and
#: kornia's filter2d.
ENGINES = (*METHODS, "gemm", "kornia")

#: The engines by the names ``facetrack track|train --engine`` gives them: ``conv`` is
#: ``conv2d``, the ``"direct"`` method.
COMMAND_ENGINES = {"auto": "auto", "gemm": "gemm", "fft": "fft", "conv": "direct",
                   "kornia": "kornia"}

#: Multiply-adds of the Toeplitz GEMMs that cost as much as one FFT point·log₂ of the FFT
#: engine: GEMMs win below this ratio (:func:`gemm_is_cheaper`). Calibrated by
#: ``benchmarks/bench_ncc.py --cost-model``, which times both engines on windows of the
#: tracker's sizes and prints, per candidate ratio, how much slower the engine it picks is
#: than the faster one.
GEMM_COST_RATIO = 32.0

#: The Toeplitz matrices' columns are padded with zeros to a multiple of this many: BLAS
#: products with a handful of columns (a window of 1–2 templates searched ±1 px has 3–6)
#: run far below its speed. ``benchmarks/bench_ncc.py --windows-only`` times the windows.
GEMM_COLUMNS = 16


#: GEMM windows share one product where their templates, zero-padded to the box around
#: all of their placements (0, 0), have at most this many times the pixels of each of them:
#: it admits the full-face templates of a views model (several sizes at one place, searched
#: ±1 px), whose padded box holds a few percent more than their pixels, and no windows of
#: distinct places. ``benchmarks/bench_ncc.py --windows-only --model VIEWS.ftm`` times the
#: products of a views model.
MERGED_AREA = 1.3


def merged_windows(boxes: list[tuple[int, int, int, int] | None]) -> list[list[int]]:
    """The windows that share a product, in order: each (x0, y0, x1, y1) box of a GEMM
    window's placement (0, 0) joins the first earlier group whose box around them all stays
    within :data:`MERGED_AREA` of every member's own; a None (not GEMMs) stays alone.

    >>> merged_windows([(0, 0, 10, 10), (1, 0, 11, 10), (50, 0, 60, 10), None, (0, 1, 10, 11)])
    [[0, 1, 4], [2], [3]]
    """
    groups: list[list[int]] = []
    for k, box in enumerate(boxes):
        into = None if box is None else next(
            (group for group in groups if _fit(box, [boxes[j] for j in group])), None)
        if into is None:
            groups.append([k])
        else:
            into.append(k)
    return groups


def _fit(box: tuple[int, int, int, int], group: list[tuple[int, int, int, int] | None]) -> bool:
    """Whether ``box`` may join the windows of ``group`` in one product (:func:`merged_windows`)."""
    members = [b for b in group if b is not None]
    if len(members) < len(group):
        return False
    members.append(box)
    x0, y0 = min(b[0] for b in members), min(b[1] for b in members)
    x1, y1 = max(b[2] for b in members), max(b[3] for b in members)
    return all((x1 - x0) * (y1 - y0) <= MERGED_AREA * (b[2] - b[0]) * (b[3] - b[1])
               for b in members)


def gemm_is_cheaper(template_size: tuple[int, int], search: int,
                    fft_size: tuple[int, int]) -> bool:
    """Whether the Toeplitz GEMMs beat the FFT engine on a window searched ± ``search`` px.

    GEMMs: (2s + 1)² placements × h·(w + 2s) multiply-adds (each template once per
    placement along a row of the window, :func:`toeplitz`). FFT: a transform of P × Q
    points, ∝ P·Q·log₂(P·Q). Both per template. The coarse pass's anchors (±6 px) go to
    GEMMs, a template searched ±16 px to FFTs:

    >>> gemm_is_cheaper((14, 20), 6, (27, 32)), gemm_is_cheaper((32, 48), 16, (64, 80))
    (True, False)
    """
    (h, w), (P, Q) = template_size, fft_size
    n = 2 * search + 1
    return bool(n * n * h * (w + 2 * search) < GEMM_COST_RATIO * P * Q * np.log2(max(P * Q, 2)))


def toeplitz(weights: Tensor, width: int) -> Tensor:
    """The templates as one matrix that correlates rows of a window: (h·W, G·n), n = W − w + 1.

    Column g·n + dx holds template g shifted right by dx within rows W wide: entry
    (i·W + j, g·n + dx) is t_g(i, j − dx) for dx ≤ j < dx + w, else 0. The h rows of a window
    from row dy on, flattened (h·W values), times this matrix are then the correlations of
    every template at every placement (dx, dy): one GEMM per row of placements.

    >>> t = torch.arange(1.0, 5.0).view(1, 1, 2, 2)
    >>> toeplitz(t, 3).T
    tensor([[1., 2., 0., 3., 4., 0.],
            [0., 1., 2., 0., 3., 4.]])
    """
    G, _, h, w = weights.shape
    n = width - w + 1
    matrix = weights.new_zeros(G, n, h, width)
    for dx in range(n):
        matrix[:, dx, :, dx:dx + w] = weights[:, 0]
    return matrix.reshape(G * n, h * width).T.contiguous()


@dataclass(frozen=True)
class SharedWindow:
    """One search window and the templates (all of one size) searched in it.

    Attributes
    ----------
    origin : (x, y) top-left canvas pixel of the window.
    template_size : (h, w) of its templates.
    start : position of its first template among :attr:`RegionSearch.order`.
    weights : Tensor (G, 1, h, w) float32, the zero-mean unit-norm templates.
    fft_size : (P, Q) of the FFT engine, or None where a direct correlation is cheaper
        (:func:`gemm_is_cheaper`) or asked for.
    spectra : Tensor (G, P, Q // 2 + 1) complex64, conj(rfft2) of the weights (FFT engine).
    kornia : whether the direct correlation is kornia's ``filter2d`` (else ``conv2d``).
    gemm : whether the direct correlation is GEMMs by :meth:`rows` (else ``conv2d``).
    """

    origin: tuple[int, int]
    template_size: tuple[int, int]
    start: int
    weights: Tensor
    fft_size: tuple[int, int] | None
    spectra: Tensor | None
    kornia: bool = False
    gemm: bool = False
    #: the Toeplitz matrix once built (a model's views that are never tracked build none)
    _rows: list[Tensor] = field(default_factory=list, repr=False, compare=False)
    #: batch size B → the (B·G, h, w) kernels of filter2d, the templates once per frame
    _kernels: dict[int, Tensor] = field(default_factory=dict, repr=False, compare=False)

    def numerator(self, cut: Tensor, search: int) -> Tensor:
        """Σ t' f of every template at every placement, by this window's engine.

        ``cut`` (B, h + 2s, w + 2s) float32 are the windows of B frames, centred on their
        frame's mean, and ``search`` is s; returns (B, G, 2s + 1, 2s + 1) float32, placement
        (dy, dx) at [..., dy, dx]."""
        n = 2 * search + 1
        if self.kornia:
            return self._filter2d(cut).view(cut.shape[0], len(self.weights), n, n)
        if self.gemm:
            return self._gemm(cut, n).view(cut.shape[0], n, len(self.weights), n).transpose(1, 2)
        if self.fft_size is None:
            return functional.conv2d(cut[:, None], self.weights)
        # frame by frame: MKL rounds a batch's transforms otherwise than one frame's, so a
        # frame's scores would follow its companions (module docstring)
        return torch.stack([
            torch.fft.irfft2(torch.fft.rfft2(frame, s=self.fft_size) * self.spectra,
                             s=self.fft_size)[..., :n, :n] for frame in cut])

    def rows(self, width: int) -> Tensor:
        """The templates as a :func:`toeplitz` matrix (h·width, G·(width − w + 1)) float32 for
        windows ``width`` pixels wide, then zero columns up to a multiple of
        :data:`GEMM_COLUMNS`; built on first use."""
        if not self._rows:
            matrix = toeplitz(self.weights, width)
            columns = -(-matrix.shape[1] // GEMM_COLUMNS) * GEMM_COLUMNS
            self._rows.append(functional.pad(matrix, (0, columns - matrix.shape[1])))
        return self._rows[0]

    def _gemm(self, cut: Tensor, n: int) -> Tensor:
        """(B, n, G·n): row dy of frame b the window's rows dy … dy + h − 1 times :meth:`rows`.

        One GEMM for the whole batch, its rows every (frame, row of placements) pair: the
        Toeplitz matrix is read once. A search of ± 1 px or more gives at least 3 rows a
        frame, never the 1-row product (a GEMV) that BLAS rounds otherwise, so a frame's
        scores depend on the frames measured with it by float32 rounding at most
        (``tests/match/test_regions.py``).
        """
        B, H, W = cut.shape
        band = self.template_size[0] * W
        bands = cut.as_strided((B, n, band), (H * W, W, 1)).reshape(B * n, band)
        return torch.mm(bands, self.rows(W)).view(B, n, -1)[..., :len(self.weights) * n]

    def _filter2d(self, cut: Tensor) -> Tensor:
        """kornia's filter2d correlation (B·G, 1, 2s + 1, 2s + 1), row b·G + g the pair of
        frame b and template g (module docstring)."""
        # imported here: the default engines never use it, and importing it slows every
        # ``track``'s start-up
        from kornia.filters import filter2d

        B, (H, W), G = cut.shape[0], cut.shape[1:], len(self.weights)
        if G == 1:  # one kernel shared by the batch: a plain convolution
            return filter2d(cut[:, None], self.weights[:, 0], padding="valid")
        if B not in self._kernels:
            self._kernels[B] = self.weights[:, 0].repeat(B, 1, 1)
        pairs = cut[:, None].expand(B, G, H, W).reshape(B * G, 1, H, W)
        return filter2d(pairs, self._kernels[B], padding="valid")


class RegionSearch:
    """Every template of a bank searched ± ``search`` px around a fixed centre of a canvas.

    Parameters
    ----------
    bank : TemplateBank
        The templates.
    centres : array (T, 2) float
        Expected template centres (x, y) on the canvas, in bank order; the window of a
        template holds every placement whose top-left corner is within ``search`` px of
        round(centre − ((w − 1)/2, (h − 1)/2)), as in
        :func:`~facetrack_cli.match.windows.window_origins`.
    search : int
        Search half-width (≥ 0), the same along x and y.
    canvas : (int, int)
        (width, height) of the images to be searched; every window must lie inside.
    method : {"auto", "direct", "fft", "gemm", "kornia"}
        Correlation engine of every window: ``conv2d``, real FFTs, Toeplitz GEMMs or kornia's
        ``filter2d`` (module docstring); ``"auto"`` picks GEMMs or FFTs per window by
        :func:`gemm_is_cheaper`. All give the same scores within float32 rounding.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> image = rng.random((40, 60), dtype=np.float32)
    >>> bank = TemplateBank(["a", "b"], ["eye", "eye"], [image[10:20, 20:32], image[11:21, 20:32]])
    >>> search = RegionSearch(bank, np.array([[26.5, 15.5], [26.5, 15.5]]), 3, (60, 40))
    >>> scores, peaks = search(image[None])
    >>> np.round(scores, 3).tolist(), np.round(peaks, 1).tolist()
    ([[1.0, 1.0]], [[[25.5, 14.5], [25.5, 15.5]]])
    """

    def __init__(self, bank: TemplateBank, centres: np.ndarray, search: int,
                 canvas: tuple[int, int], method: str = "auto") -> None:
        if method not in ENGINES:
            raise ValueError(f"method: expected one of {', '.join(ENGINES)}, got {method!r}")
        c = np.asarray(centres, dtype=np.float64)
        if c.shape != (len(bank), 2) or not np.isfinite(c).all():
            raise ValueError(f"centres: expected finite ({len(bank)}, 2), got {c.shape}")
        if int(search) < 0:
            raise ValueError(f"search: expected a half-width >= 0, got {search}")
        self.search = int(search)
        self.canvas = (int(canvas[0]), int(canvas[1]))
        W, H = self.canvas
        s = self.search
        groups: dict[tuple[int, int, int, int], list[int]] = {}
        for t, template in enumerate(bank.templates):
            h, w = template.shape
            x0 = int(np.rint(c[t, 0] - (w - 1) / 2)) - s
            y0 = int(np.rint(c[t, 1] - (h - 1) / 2)) - s
            if x0 < 0 or y0 < 0 or x0 + w + 2 * s > W or y0 + h + 2 * s > H:
                raise ValueError(f"template {bank.names[t]!r}: its ±{s} px window at "
                                 f"({x0}, {y0}) does not lie inside the {W}×{H} canvas")
            groups.setdefault((h, w, x0, y0), []).append(t)
        # each window's engine; GEMM windows near one another then share one product
        plans = []
        for (h, w, x0, y0), members in groups.items():
            size = (next_fast_len(h + 2 * s), next_fast_len(w + 2 * s))
            direct = gemm_is_cheaper((h, w), s, size) if method == "auto" \
                else method != "fft"
            plans.append(((h, w, x0, y0), members, size, direct,
                          direct and method in ("auto", "gemm")))
        shared = merged_windows([(x0, y0, x0 + w, y0 + h) if gemm else None
                                 for (h, w, x0, y0), *_, gemm in plans])
        windows: list[SharedWindow] = []
        order: list[int] = []
        for i in (i for product in shared for i in product):  # a product's windows in a row
            (h, w, x0, y0), members, size, direct, gemm = plans[i]
            stack = torch.from_numpy(np.stack([bank.templates[t] for t in members]))[:, None]
            weights = normalize_templates(stack)
            spectra = None if direct else torch.fft.rfft2(weights[:, 0], s=size).conj()
            windows.append(SharedWindow((x0, y0), (h, w), len(order), weights,
                                        None if direct else size, spectra,
                                        kornia=method == "kornia", gemm=gemm))
            order.extend(members)
        #: The distinct windows, each with its templates.
        self.windows = windows
        #: Bank index of each score map row: maps are filled window by window.
        self.order = np.array(order)
        self._inverse = np.argsort(self.order)
        # template centre of placement (0, 0) of each map row: window corner + half the template
        self._offset = np.array([[win.origin[0] + (win.template_size[1] - 1) / 2,
                                  win.origin[1] + (win.template_size[0] - 1) / 2]
                                 for win in windows for _ in range(len(win.weights))])
        n = 2 * s + 1
        self._norms = WindowNorms([win.origin for win in windows],
                                  [(h + n - 1, w + n - 1) for h, w in
                                   (win.template_size for win in windows)],
                                  [win.template_size for win in windows])
        # canvas slices of each window, and its rows of the maps
        self._cuts = [(slice(win.origin[1], win.origin[1] + win.template_size[0] + n - 1),
                       slice(win.origin[0], win.origin[0] + win.template_size[1] + n - 1),
                       slice(win.start, win.start + len(win.weights))) for win in windows]
        #: The correlations of a search, one per window or per windows sharing one product
        #: (:func:`merged_windows`): their templates zero-padded to the box around them.
        self.products: list[SharedWindow] = []
        # per product: where its cut comes from (its one window's index, or the canvas slices
        # of the box around its windows), its rows of the maps, and the windows' norms of
        # each of its rows (a slice of the one window, or an index)
        self._products: list[tuple[int | tuple[slice, slice], slice, slice | Tensor]] = []
        first = 0
        for product in shared:
            ks = range(first, first + len(product))
            first += len(product)
            rows = slice(windows[ks[0]].start, windows[ks[-1]].start + len(windows[ks[-1]].weights))
            if len(ks) == 1:
                self.products.append(windows[ks[0]])
                self._products.append((ks[0], rows, slice(ks[0], ks[0] + 1)))
                continue
            x0 = min(windows[k].origin[0] for k in ks)
            y0 = min(windows[k].origin[1] for k in ks)
            x1 = max(windows[k].origin[0] + windows[k].template_size[1] for k in ks)
            y1 = max(windows[k].origin[1] + windows[k].template_size[0] for k in ks)
            padded = torch.zeros(rows.stop - rows.start, 1, y1 - y0, x1 - x0)
            for k in ks:
                (x, y), (h, w), win = windows[k].origin, windows[k].template_size, windows[k]
                padded[win.start - rows.start:win.start - rows.start + len(win.weights), :,
                       y - y0:y - y0 + h, x - x0:x - x0 + w] = win.weights
            self.products.append(SharedWindow((x0, y0), (y1 - y0, x1 - x0), rows.start, padded,
                                              None, None, gemm=True))
            self._products.append(((slice(y0, y1 + n - 1), slice(x0, x1 + n - 1)), rows,
                                   torch.tensor([k for k in ks for _ in windows[k].weights])))
        # the windows cut out of the images: for their norms' band products, or their product
        self._cut = self._norms.cut_windows | {k for k, *_ in self._products
                                               if isinstance(k, int)}

    def __len__(self) -> int:
        return len(self.order)

    def maps(self, images: np.ndarray) -> Tensor:
        """NCC maps (B, T, 2s + 1, 2s + 1) float32 in [−1, 1] of (B, H, W) images (grey
        levels, any real dtype), rows in :attr:`order`; a flat window scores 0.

        Raises ValueError when ``images`` is not a non-empty batch of the canvas's size.
        """
        f = np.ascontiguousarray(images, dtype=np.float32)
        if f.ndim != 3 or f.shape[0] == 0 or (f.shape[2], f.shape[1]) != self.canvas:
            raise ValueError(f"images: expected (B, {self.canvas[1]}, {self.canvas[0]}), "
                             f"got {f.shape}")
        B, s = f.shape[0], self.search
        n = 2 * s + 1
        mean, variance = image_moments(f)
        # centred on the frame mean: exact for the NCC (Σ t' = 0), and keeps the float64
        # sums and the float32 convolution well conditioned
        centre = mean[:, None, None]
        cuts = [f[:, rows, cols] - centre if k in self._cut else None
                for k, (rows, cols, _) in enumerate(self._cuts)]
        inv_norm = torch.from_numpy(self._norms(cuts, f, mean, variance))
        inv_norm = inv_norm.view(B, len(cuts), n, n)
        out = torch.empty(B, len(self.order), n, n)
        for product, (source, maps, norms) in zip(self.products, self._products, strict=True):
            cut = cuts[source] if isinstance(source, int) \
                else f[:, source[0], source[1]] - centre
            assert cut is not None  # every window that is its own product has its cut
            torch.mul(product.numerator(torch.from_numpy(cut), s), inv_norm[:, norms],
                      out=out[:, maps])
        return out.clamp_(-1.0, 1.0)

    def __call__(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Peak scores (B, T) float32 and template centres at the peaks (B, T, 2) float64.

        Centres are canvas pixels (x, y), sub-pixel (:func:`~facetrack_cli.match.peaks.
        subpixel_peak`); both in bank order. Raises ValueError as :meth:`maps` does.
        """
        values, xy = subpixel_peak(self.maps(images))
        peaks = xy.numpy().astype(np.float64) + self._offset
        return values.numpy()[:, self._inverse], peaks[:, self._inverse]
