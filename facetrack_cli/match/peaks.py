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


def _vertex(s_minus: Tensor, s0: Tensor, s_plus: Tensor, inside: Tensor) -> tuple[Tensor, Tensor]:
    """Offset d in [−½, ½] and value gain of the parabola through three samples (see module)."""
    curvature = s_minus - 2.0 * s0 + s_plus
    ok = inside & (curvature < 0)
    d = torch.where(ok, (s_minus - s_plus) / torch.where(ok, 2.0 * curvature, -1.0), 0.0)
    d = d.clamp(-0.5, 0.5)
    return d, 0.5 * (s_plus - s_minus) * d + 0.5 * curvature * d * d


def subpixel_peak(scores: Tensor) -> tuple[Tensor, Tensor]:
    """Maximum of each score map, refined to sub-pixel precision by parabolic interpolation.

    Parameters
    ----------
    scores : Tensor (B, T, h, w) float
        Score maps (e.g. NCC); must be free of NaN.

    Returns
    -------
    values : Tensor (B, T) float32
        Interpolated peak value, at most 1 (the NCC bound) and at least the sampled maximum.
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
    s = scores.to(torch.float32)
    B, T, h, w = s.shape
    flat = s.reshape(B, T, h * w)
    s0, index = flat.max(dim=-1)
    iy, ix = index // w, index % w
    # Neighbour indices clamped into the map; offsets at the border are zeroed below.
    neighbours = torch.stack((iy * w + (ix - 1).clamp(min=0), iy * w + (ix + 1).clamp(max=w - 1),
                              (iy - 1).clamp(min=0) * w + ix, (iy + 1).clamp(max=h - 1) * w + ix),
                             dim=-1)
    left, right, up, down = flat.gather(-1, neighbours).unbind(-1)
    dx, gain_x = _vertex(left, s0, right, (ix > 0) & (ix < w - 1))
    dy, gain_y = _vertex(up, s0, down, (iy > 0) & (iy < h - 1))
    values = torch.minimum(s0 + gain_x + gain_y, torch.ones_like(s0)).maximum(s0)
    xy = torch.stack((ix.to(torch.float32) + dx, iy.to(torch.float32) + dy), dim=-1)
    return values, xy
