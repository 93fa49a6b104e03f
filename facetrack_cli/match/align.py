"""2-D similarity transforms between the canonical face frame and video frames.

A similarity ``S`` is a (2, 3) matrix mapping canonical pixel coordinates p (the
geometry of the neutral training image) to frame coordinates: p' = s·R(θ)·p + t.
Tracking warps each frame into the canonical frame with ``S`` so that every template
is matched at the scale and rotation it was trained at, which is what makes
normalized correlation tolerate distance and head-roll changes beyond the paper's
±15 % and ±15°.
"""

from __future__ import annotations

import cv2
import numpy as np


def similarity(scale: float, angle_deg: float, tx: float, ty: float) -> np.ndarray:
    """The (2, 3) matrix of p' = s·R(θ)·p + t (θ counter-clockwise on screen, y down).

    >>> similarity(2.0, 90.0, 1.0, -1.0).round(12) + 0.0
    array([[ 0.,  2.,  1.],
           [-2.,  0., -1.]])
    """
    theta = np.deg2rad(angle_deg)
    c, s = scale * np.cos(theta), scale * np.sin(theta)
    # y points down, so a counter-clockwise turn on screen is a negative angle in
    # the usual right-handed (x right, y up) sense.
    return np.array([[c, s, tx], [-s, c, ty]], dtype=np.float64)


def decompose(S: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Scale, angle (degrees, counter-clockwise on screen), tx, ty of (..., 2, 3) similarities.

    >>> [float(v) for v in decompose(similarity(1.5, 20.0, 3.0, 4.0))]
    [1.5, 20.0, 3.0, 4.0]
    """
    S = np.asarray(S, dtype=np.float64)
    a, b = S[..., 0, 0], S[..., 0, 1]
    return np.hypot(a, b), np.rad2deg(np.arctan2(b, a)), S[..., 0, 2], S[..., 1, 2]


def compose(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A ∘ B for (..., 2, 3) affine maps: p ↦ A(B(p))."""
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    linear = A[..., :, :2] @ B[..., :, :2]
    shift = (A[..., :, :2] @ B[..., :, 2:3])[..., 0] + A[..., :, 2]
    return np.concatenate([linear, shift[..., None]], axis=-1)


def apply(S: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map (..., N, 2) points by (..., 2, 3) transforms."""
    S = np.asarray(S, dtype=np.float64)
    return np.einsum("...ij,...nj->...ni", S[..., :, :2], points) + S[..., None, :, 2]


def fit_similarity(src: np.ndarray, dst: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted least-squares similarity mapping ``src`` onto ``dst`` (Umeyama 1991).

    Parameters
    ----------
    src, dst : (B, N, 2) point sets (a batch of B problems).
    weights : (B, N) non-negative weights; a problem whose weights sum to 0 gets the
        identity.

    Returns
    -------
    (B, 2, 3) similarities S with dst ≈ S(src).
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    w = np.clip(np.asarray(weights, dtype=np.float64), 0.0, None)
    total = w.sum(axis=1, keepdims=True)
    ok = total[:, 0] > 0
    w = np.where(ok[:, None], w / np.where(total > 0, total, 1.0), 1.0 / src.shape[1])
    mu_s = (w[..., None] * src).sum(axis=1)
    mu_d = (w[..., None] * dst).sum(axis=1)
    xs = src - mu_s[:, None]
    xd = dst - mu_d[:, None]
    # With complex numbers z = x + iy, the similarity is z' = c·z + t and the
    # weighted least-squares c is Σ w z̄_s z_d / Σ w |z_s|² (closed form, no SVD).
    zs = xs[..., 0] + 1j * xs[..., 1]
    zd = xd[..., 0] + 1j * xd[..., 1]
    denom = (w * np.abs(zs) ** 2).sum(axis=1)
    c = (w * np.conj(zs) * zd).sum(axis=1) / np.where(denom > 0, denom, 1.0)
    c = np.where((denom > 0) & ok, c, 1.0 + 0j)
    # y is down: z' = c z with c = a + ib means [[a, -b], [b, a]] in (x, y).
    a, b = c.real, c.imag
    out = np.zeros((src.shape[0], 2, 3))
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = a, -b, b, a
    out[:, :, 2] = mu_d - np.einsum("bij,bj->bi", out[:, :, :2], mu_s)
    out[~ok] = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    return out


def warp_to_canonical(frames: np.ndarray, S: np.ndarray, size: tuple[int, int],
                      out: np.ndarray | None = None) -> np.ndarray:
    """Sample frames at S(p) for every canonical pixel p: C(p) = F(S p).

    Parameters
    ----------
    frames : (B, H, W) float32 grey frames.
    S : (B, 2, 3) canonical → frame similarities.
    size : canonical (width, height).
    out : optional (B, h, w) float32 buffer to fill.

    Pixels that fall outside the frame take the border value (replicated), which
    gives flat windows there and so NCC scores near 0 rather than false matches.
    One OpenCV call per frame: kornia.geometry's batched ``warp_affine`` (``grid_sample``)
    is far slower on the tracker's groups of frames (``docs/design.md``, "Tracking in a
    canonical face frame").
    """
    w, h = size
    if out is None:
        out = np.empty((frames.shape[0], h, w), dtype=np.float32)
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    for b in range(frames.shape[0]):
        cv2.warpAffine(frames[b], S[b].astype(np.float64), (w, h), dst=out[b], flags=flags,
                       borderMode=cv2.BORDER_REPLICATE)
    return out
