"""Peak of each score map with sub-pixel (parabolic) refinement.

Along each axis a parabola through the peak sample s₀ and its neighbours s₋, s₊ has its vertex
at the offset

    d = (s₋ − s₊) / (2 (s₋ − 2 s₀ + s₊)),  |d| ≤ ½,

and value s₀ + (s₊ − s₋) d / 2 + (s₋ − 2 s₀ + s₊) d² / 2.  The two axes are refined
independently; on a map border (or where the samples are not a strict peak) the offset is 0.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor


def subpixel_peak(scores: Tensor) -> tuple[Tensor, Tensor]:
    """Maximum of each score map, refined to sub-pixel precision by parabolic interpolation.

    Parameters
    ----------
    scores : Tensor (B, T, h, w) float
        Score maps (e.g. NCC); must be free of NaN.

    Returns
    -------
    values : Tensor (B, T) float32
        Interpolated peak value: never below the sampled maximum, and clipped to 1 (the NCC
        bound) unless the sampled maximum itself exceeds it.
    xy : Tensor (B, T, 2) float32
        Peak position (x right, y down) in score-map pixel coordinates, sample centres at
        integers, within [0, w − 1] × [0, h − 1].

    Examples
    --------
    >>> x = torch.arange(7.0)
    >>> blob = torch.exp(-((x[None, :] - 3.3) ** 2 + (x[:, None] - 2.0) ** 2) / 4)
    >>> values, xy = subpixel_peak(blob[None, None])
    >>> [round(v, 1) for v in xy[0, 0].tolist()], round(float(values[0, 0]), 2)
    ([3.3, 2.0], 0.99)
    """
    if scores.ndim != 4 or 0 in scores.shape:
        raise ValueError(f"scores: expected a non-empty (B, T, h, w) tensor, "
                         f"got shape {tuple(scores.shape)}")
    # numpy on the tensor's memory: these maps are small, and numpy's per-call overhead is a
    # fraction of torch's, which dominates here (benchmarks/bench_ncc.py, batch 1).
    s = scores.detach().to(torch.float32).numpy()
    B, T, h, w = s.shape
    flat = s.reshape(B * T, h * w)
    index = flat.argmax(axis=-1)[:, None]
    iy, ix = np.divmod(index, w)
    index += np.arange(0, B * T * h * w, h * w)[:, None]  # into the flat maps
    at = np.concatenate((ix, iy), axis=1)  # (B·T, 2) sampled peak (x, y)
    # A neighbour off the map is replaced by the peak itself: zero curvature, so no offset.
    step = ((at > 0) & (at < (w - 1, h - 1))) * np.array([1, w])
    # the peak, then its neighbours before (x, y), then after: one gather
    taken = flat.ravel()[np.concatenate((index, index - step, index + step), axis=1)]
    s0, minus, plus = taken[:, :1], taken[:, 1:3], taken[:, 3:]
    curvature = minus - 2 * s0 + plus
    strict = curvature < 0
    d = np.where(strict, (minus - plus) / np.where(strict, 2 * curvature, -1), 0).clip(-0.5, 0.5)
    gain = (0.5 * (plus - minus) + 0.5 * curvature * d) * d
    peak = s0[:, 0]
    values = np.maximum(np.minimum(peak + (gain[:, 0] + gain[:, 1]), 1), peak).reshape(B, T)
    position = (at + d).reshape(B, T, 2)
    return (torch.from_numpy(values.astype(np.float32)),
            torch.from_numpy(position.astype(np.float32)))
