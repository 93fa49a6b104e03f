"""Vectorized z-buffered triangle rasterization with perspective-correct barycentrics.

No loop over triangles or pixels: every triangle is cut into pixel-row spans in closed form, all
spans' pixels are enumerated at once with ``np.repeat``, the screen-space barycentrics λ and the
inverse depth 1/Z — both affine in pixel coordinates for a pinhole camera — are evaluated as
per-triangle planes, and the nearest fragment of every pixel wins by ``np.maximum.at`` on 1/Z.

The perspective-correct barycentrics follow from 1/Z being affine on the screen:
b_i = (λ_i / Z_i) / Σ_j (λ_j / Z_j), and the depth is Z = 1 / Σ_j (λ_j / Z_j).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Inside-test slack on λ, so pixel centres exactly on a shared edge are never missed.
EDGE_EPS = 1e-6

#: Triangles with any vertex nearer than this (m) are dropped (no clipping).
NEAR = 1e-3


@dataclass(frozen=True)
class Fragments:
    """The visible surface of one rendering, one entry per covered pixel.

    Attributes
    ----------
    width, height : int
        Image size in pixels.
    pixel : (K,) int64
        Flat pixel index ``row * width + col``, each covered pixel once; fragments are ordered
        by triangle index (so those of a contiguous range of triangles are contiguous).
    triangle : (K,) int64
        Index of the nearest triangle at that pixel.
    bary : (K, 3) float32
        Perspective-correct barycentric weights of the triangle's three vertices (a view of a
        (3, K) array: ``bary.T`` is contiguous, one row per vertex).
    depth : (K,) float32
        Camera-frame Z of the surface at the pixel centre (m).
    """

    width: int
    height: int
    pixel: np.ndarray
    triangle: np.ndarray
    bary: np.ndarray
    depth: np.ndarray

    def interpolate(self, values: np.ndarray, triangles: np.ndarray) -> np.ndarray:
        """Interpolate per-vertex ``values`` (N, C) at every fragment → (K, C) float32."""
        corners = triangles[self.triangle]
        values = np.asarray(values, dtype=np.float32)
        out = values[corners[:, 0]] * self.bary[:, 0:1]
        out += values[corners[:, 1]] * self.bary[:, 1:2]
        out += values[corners[:, 2]] * self.bary[:, 2:3]
        return out

    def triangle_image(self) -> np.ndarray:
        """(H, W) int64 triangle index per pixel, −1 where nothing was drawn."""
        img = np.full(self.width * self.height, -1, dtype=np.int64)
        img[self.pixel] = self.triangle
        return img.reshape(self.height, self.width)

    def depth_image(self) -> np.ndarray:
        """(H, W) float32 depth per pixel, +inf where nothing was drawn."""
        img = np.full(self.width * self.height, np.inf, dtype=np.float32)
        img[self.pixel] = self.depth
        return img.reshape(self.height, self.width)

    def bary_image(self) -> np.ndarray:
        """(H, W, 3) float32 barycentrics per pixel, 0 where nothing was drawn."""
        img = np.zeros((self.width * self.height, 3), dtype=np.float32)
        img[self.pixel] = self.bary
        return img.reshape(self.height, self.width, 3)


def _barycentric_planes(x: np.ndarray, y: np.ndarray, area2: np.ndarray) -> np.ndarray:
    """Planes of the screen barycentrics, (3, 3, T): ``λ_k = P[k,0] px + P[k,1] py + P[k,2]``.

    x, y : (3, T) vertex pixel coordinates, one row per corner; area2 : (T,) twice the signed
    screen area. λ_k is the signed area of (p, v_i, v_j), (i, j) = (k+1, k+2) mod 3, over that of
    the triangle.
    """
    P = np.empty((3, 3, x.shape[1]))
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        P[k, 0] = (y[i] - y[j]) / area2
        P[k, 1] = (x[j] - x[i]) / area2
        P[k, 2] = (x[i] * y[j] - x[j] * y[i]) / area2
    return P


def _row_spans(P: np.ndarray, xlo: np.ndarray, xhi: np.ndarray, ylo: np.ndarray,
               yhi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cut every triangle into pixel-row spans where all λ_k ≥ −EDGE_EPS.

    On row y, λ_k ≥ −ε reads a_k x ≥ r_k with r_k = −(b_k y + c_k) − ε: a lower bound on x where
    a_k > 0, an upper bound where a_k < 0, and all-or-nothing where a_k = 0.

    Returns
    -------
    tri, x0, y, count : (S,) arrays
        Triangle (index into P's last axis), first pixel column, row, and pixel count of each
        non-empty span.
    """
    rows = (yhi - ylo + 1.0).astype(np.int64)
    tri = np.repeat(np.arange(rows.size), rows)
    y = np.repeat(ylo - (np.cumsum(rows) - rows), rows) + np.arange(tri.size)
    lower = xlo[tri]
    upper = xhi[tri]
    empty = np.zeros(tri.size, dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(3):
            a = P[k, 0][tri]
            r = -(P[k, 1][tri] * y + P[k, 2][tri]) - EDGE_EPS
            bound = r / a
            lower = np.maximum(lower, np.where(a > 0.0, np.ceil(bound), -np.inf))
            upper = np.minimum(upper, np.where(a < 0.0, np.floor(bound), np.inf))
            empty |= (a == 0.0) & (r > 0.0)
    count = np.where(empty, 0.0, np.maximum(upper - lower + 1.0, 0.0)).astype(np.int64)
    keep = count > 0
    return tri[keep], lower[keep], y[keep], count[keep]


def rasterize(xy: np.ndarray, depth: np.ndarray, triangles: np.ndarray, width: int, height: int,
              cull_back: bool = False) -> Fragments:
    """Rasterize projected triangles with a z-buffer.

    Parameters
    ----------
    xy : (N, 2) float
        Projected vertices in pixels (x right, y down; pixel centres at integers).
    depth : (N,) float
        Camera-frame Z of every vertex (m, > 0 in front of the camera).
    triangles : (M, 3) int
        Vertex indices.
    width, height : int
        Image size in pixels.
    cull_back : bool
        Drop triangles that are clockwise on the screen; front faces are counter-clockwise as the
        camera sees them (the face mesh's winding seen from +z).

    Returns
    -------
    Fragments
        Nearest triangle, perspective-correct barycentrics and depth of every pixel whose centre
        lies inside or on an edge of a triangle (barycentrics may leave [0, 1] by ~EDGE_EPS).

    Notes
    -----
    Every triangle is cut into pixel-row spans in closed form (`_row_spans`) and the spans'
    pixels are enumerated with ``np.repeat``, so no work goes to pixels outside the triangles.
    Along a span everything needed is affine in x: 1/Z, and the perspective numerators λ_k/Z_k,
    whose ratio gives the perspective-correct barycentric b_k = (λ_k/Z_k) / (1/Z).
    """
    xy = np.asarray(xy, dtype=np.float64)
    depth = np.asarray(depth, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"xy: expected shape (N, 2), got {xy.shape}")
    if depth.shape != (xy.shape[0],):
        raise ValueError(f"depth: expected shape ({xy.shape[0]},), got {depth.shape}")
    if triangles.ndim != 2 or triangles.shape[1] != 3:
        raise ValueError(f"triangles: expected shape (M, 3), got {triangles.shape}")
    if width < 1 or height < 1:
        raise ValueError(f"image size must be positive, got {width}x{height}")

    # Corner-major (3, M): one contiguous row per corner, so that the per-triangle minima and
    # maxima are elementwise over rows, not reductions over axes of length 3 (much slower).
    corners = triangles.T
    x, y, w = xy[:, 0][corners], xy[:, 1][corners], depth[corners]
    area2 = (x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0])
    keep = (np.abs(area2) > 1e-9) & (np.minimum(np.minimum(w[0], w[1]), w[2]) > NEAR)
    keep &= np.isfinite(area2)
    if cull_back:
        keep &= area2 < 0.0
    xlo = np.maximum(np.ceil(np.minimum(np.minimum(x[0], x[1]), x[2])), 0.0)
    xhi = np.minimum(np.floor(np.maximum(np.maximum(x[0], x[1]), x[2])), width - 1.0)
    ylo = np.maximum(np.ceil(np.minimum(np.minimum(y[0], y[1]), y[2])), 0.0)
    yhi = np.minimum(np.floor(np.maximum(np.maximum(y[0], y[1]), y[2])), height - 1.0)
    keep &= (xlo <= xhi) & (ylo <= yhi)
    ids = np.flatnonzero(keep)
    x, y, inv_w, area2 = x[:, ids], y[:, ids], 1.0 / w[:, ids], area2[ids]
    P = _barycentric_planes(x, y, area2)
    tri, x0, row, count = _row_spans(P, xlo[ids], xhi[ids], ylo[ids], yhi[ids])

    # Per span: value at its first pixel and slope along x of 1/Z, λ1/Z1, λ2/Z2 (float32).
    def along_span(plane: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a, b, c = (plane * scale).take(tri, axis=1)
        return (a * x0 + b * row + c).astype(np.float32), a.astype(np.float32)

    iz0, izx = along_span(np.einsum("kct,kt->ct", P, inv_w), np.ones(1))
    n1_0, n1x = along_span(P[1], inv_w[1])
    n2_0, n2x = along_span(P[2], inv_w[2])

    # Fragments: the pixels of every span.
    first = (np.cumsum(count) - count).astype(np.int32)
    span = np.repeat(np.arange(tri.size, dtype=np.int32), count)
    dx = np.arange(span.size, dtype=np.int32) - np.repeat(first, count)
    pixel = np.repeat((row * width + x0).astype(np.int32), count) + dx
    dxf = dx.astype(np.float32)
    inv_z = np.repeat(iz0, count) + np.repeat(izx, count) * dxf

    # Z-buffer on 1/Z (larger is nearer); of exact ties the last fragment is kept.
    zbuf = np.zeros(width * height, dtype=np.float32)
    np.maximum.at(zbuf, pixel, inv_z)
    win = np.flatnonzero(inv_z == zbuf[pixel]).astype(np.int32)
    owner = np.empty(width * height, dtype=np.int32)
    at = pixel[win]
    owner[at] = win
    unique = owner[at] == win
    win, at = win[unique], at[unique]

    s, d = span[win], dxf[win]
    z = 1.0 / inv_z[win]
    bary_t = np.empty((3, win.size), dtype=np.float32)  # channel-major: bary.T is contiguous
    np.multiply(n1_0[s] + n1x[s] * d, z, out=bary_t[1])
    np.multiply(n2_0[s] + n2x[s] * d, z, out=bary_t[2])
    np.subtract(1.0, bary_t[1], out=bary_t[0])
    bary_t[0] -= bary_t[2]
    return Fragments(width, height, at.astype(np.int64), ids[tri[s]], bary_t.T, z)
