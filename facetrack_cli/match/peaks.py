"""Peak of each score map with sub-pixel (parabolic) refinement.

Along each axis a parabola through the peak sample s₀ and its neighbours s₋, s₊ has its vertex
at the offset

    d = (s₋ − s₊) / (2 (s₋ − 2 s₀ + s₊)),  |d| ≤ ½,

and value s₀ + (s₊ − s₋) d / 2 + (s₋ − 2 s₀ + s₊) d² / 2.  The two axes are refined
independently; on a map border (or where the samples are not a strict peak) the offset is 0.
"""

from __future__ import annotations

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
    B, T, h, w = scores.shape
    flat = scores.to(torch.float32).reshape(B, T, h * w)
    s0, index = flat.max(dim=-1)
    iy = index // w
    position = torch.stack((index - iy * w, iy), dim=-1)  # (B, T, 2): x, y
    # A neighbour off the map is replaced by the peak itself: zero curvature, so no offset.
    inside = (position > 0) & (position < torch.tensor([w - 1, h - 1]))
    step = torch.tensor([1, w]) * inside
    around = flat.gather(-1, torch.cat((index[..., None] - step, index[..., None] + step), -1))
    minus, plus = around[..., :2], around[..., 2:]
    peak = s0[..., None]
    curvature = minus - 2.0 * peak + plus
    strict = curvature < 0
    d = torch.where(strict, (minus - plus) / torch.where(strict, 2.0 * curvature, -1.0), 0.0)
    d = d.clamp_(-0.5, 0.5)
    gain = (0.5 * (plus - minus) + 0.5 * curvature * d) * d
    values = torch.maximum((s0 + gain.sum(-1)).clamp_(max=1.0), s0)
    return values, position.to(torch.float32) + d
