"""The rasterizer against geometry: coverage, depth order, texture placement, perspective."""

from __future__ import annotations

import numpy as np
import pytest

from facetrack_cli.render.camera import Camera
from facetrack_cli.render.rasterizer import rasterize

# Two triangles of a quad (corners TL, BL, BR, TR), counter-clockwise as seen on the screen.
QUAD = np.array([[0, 1, 2], [0, 2, 3]])


def quad_xy(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x0, y1], [x1, y1], [x1, y0]], dtype=float)


def brute_force(xy: np.ndarray, z: np.ndarray, tris: np.ndarray, W: int, H: int) -> np.ndarray:
    """Dense per-pixel oracle: solve every pixel's barycentrics, keep the nearest inside."""
    py, px = np.mgrid[0:H, 0:W]
    rhs = np.stack([px.ravel(), py.ravel(), np.ones(W * H)])
    best = np.full(W * H, np.inf)
    owner = np.full(W * H, -1)
    for t, corner in enumerate(tris):
        A = np.vstack([xy[corner].T, np.ones(3)])
        if abs(np.linalg.det(A)) < 1e-9:
            continue
        lam = np.linalg.solve(A, rhs)
        depth = 1.0 / (lam / z[corner][:, None]).sum(axis=0)
        hit = (lam >= -1e-9).all(axis=0) & (depth < best)
        best[hit], owner[hit] = depth[hit], t
    return owner.reshape(H, W)


def test_square_covers_expected_pixels() -> None:
    frag = rasterize(quad_xy(10.3, 12.7, 30.6, 25.2), np.ones(4), QUAD, 48, 40)
    covered = frag.triangle_image() >= 0
    expected = np.zeros_like(covered)
    expected[13:26, 11:31] = True  # pixel centres inside [10.3, 30.6] × [12.7, 25.2]
    np.testing.assert_array_equal(covered, expected)
    assert np.unique(frag.pixel).size == frag.pixel.size


def test_projected_square_within_one_pixel() -> None:
    cam = Camera(320, 240)
    half = 0.1
    corners = np.array([[-half, -half, 1.0], [-half, half, 1.0], [half, half, 1.0],
                        [half, -half, 1.0]])
    frag = rasterize(cam.project(corners), corners[:, 2], QUAD, 320, 240)
    rows, cols = np.nonzero(frag.triangle_image() >= 0)
    r = cam.focal * half
    for lo, hi, c in ((cols.min(), cols.max(), 159.5), (rows.min(), rows.max(), 119.5)):
        assert abs(lo - (c - r)) <= 1.0 and abs(hi - (c + r)) <= 1.0
    assert frag.pixel.size == pytest.approx((2 * r) ** 2, rel=0.03)


@pytest.mark.parametrize("order", [(0, 1), (1, 0)])
def test_overlap_resolved_by_depth(order: tuple[int, int]) -> None:
    near = np.array([[5.0, 5.0], [5.0, 35.0], [35.0, 20.0]])
    far = np.array([[15.0, 2.0], [15.0, 38.0], [45.0, 20.0]])
    xy = np.vstack([near, far])
    z = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0])
    tris = np.array([[0, 1, 2], [3, 4, 5]])[list(order)]
    img = rasterize(xy, z, tris, 50, 40).triangle_image()
    near_id = order.index(0)
    assert img[20, 20] == near_id  # inside both
    assert img[20, 40] == 1 - near_id  # far only
    assert img[20, 8] == near_id  # near only


def test_interpenetrating_triangles_match_dense_oracle() -> None:
    xy = np.array([[2.0, 2.0], [2.0, 30.0], [40.0, 16.0], [40.0, 2.0], [40.0, 30.0], [2.0, 16.0]])
    z = np.array([1.0, 1.0, 3.0, 1.3, 1.3, 2.9])  # two slanted triangles crossing mid-frame
    tris = np.array([[0, 1, 2], [3, 5, 4]])
    np.testing.assert_array_equal(rasterize(xy, z, tris, 44, 34).triangle_image(),
                                  brute_force(xy, z, tris, 44, 34))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_random_triangles_match_dense_oracle(seed: int) -> None:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-8, 48, (40, 2))
    z = rng.uniform(1, 3, 40)
    tris = np.array([rng.permutation(40)[:3] for _ in range(25)])
    frag = rasterize(xy, z, tris, 40, 30)
    owner = brute_force(xy, z, tris, 40, 30)
    got = frag.triangle_image()
    # Pixels on an edge may go to either neighbour; all else must agree exactly.
    assert (got != owner).sum() <= 2
    np.testing.assert_allclose(frag.bary.sum(axis=1), 1.0, atol=1e-5)


def test_checkerboard_texture_lands_where_uvs_say() -> None:
    x0, y0, size = 8.0, 6.0, 64.0
    xy = quad_xy(x0, y0, x0 + size, y0 + size)
    uv = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]])
    frag = rasterize(xy, np.ones(4), QUAD, 80, 76)
    tex_uv = frag.interpolate(uv, QUAD)
    cells = 8
    checker = lambda u, v: (np.floor(u * cells) + np.floor(v * cells)) % 2  # noqa: E731
    sampled = checker(tex_uv[:, 0], tex_uv[:, 1])
    rows, cols = np.divmod(frag.pixel, 80)
    u_true, v_true = (cols - x0) / size, (rows - y0) / size
    np.testing.assert_allclose(tex_uv, np.stack([u_true, v_true], axis=1), atol=1e-5)
    away = (np.abs(u_true * cells - np.round(u_true * cells)) > 0.05) & (
        np.abs(v_true * cells - np.round(v_true * cells)) > 0.05)
    np.testing.assert_array_equal(sampled[away], checker(u_true, v_true)[away])


def test_perspective_correct_on_slanted_quad() -> None:
    cam = Camera(160, 120, fov_deg=40)
    # A square of side 0.4 m turned 60° about the vertical axis, 1 m ahead.
    c, s = np.cos(np.radians(60)), np.sin(np.radians(60))
    e_u, e_v = np.array([c, 0.0, s]), np.array([0.0, 1.0, 0.0])
    origin = np.array([0.0, 0.0, 1.0]) - 0.2 * e_u - 0.2 * e_v
    uv = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]])
    corners = origin + 0.4 * (uv[:, :1] * e_u + uv[:, 1:] * e_v)
    xy = cam.project(corners)
    tris = QUAD
    frag = rasterize(xy, corners[:, 2], tris, 160, 120)
    assert frag.pixel.size > 1000
    rows, cols = np.divmod(frag.pixel, 160)
    rays = np.linalg.solve(cam.matrix, np.stack([cols, rows, np.ones_like(cols)]).astype(float)).T
    normal = np.cross(e_u, e_v)
    hit = rays * ((origin @ normal) / (rays @ normal))[:, None]  # ray–plane intersection
    u_true = (hit - origin) @ e_u / 0.4
    v_true = (hit - origin) @ e_v / 0.4
    got = frag.interpolate(uv, tris)
    np.testing.assert_allclose(got[:, 0], u_true, atol=2e-4)
    np.testing.assert_allclose(got[:, 1], v_true, atol=2e-4)
    np.testing.assert_allclose(frag.depth, hit[:, 2], rtol=1e-5)
    # Screen-space (affine) interpolation would be far off on this slant.
    affine_u = (cols - xy[:, 0].min()) / np.ptp(xy[:, 0])
    assert np.abs(affine_u - u_true).max() > 0.05


def test_back_faces_culled_on_request() -> None:
    xy = quad_xy(2, 2, 20, 20)
    ccw, cw = QUAD[:1], QUAD[:1, ::-1]
    assert rasterize(xy, np.ones(4), ccw, 24, 24, cull_back=True).pixel.size > 0
    assert rasterize(xy, np.ones(4), cw, 24, 24, cull_back=True).pixel.size == 0
    assert rasterize(xy, np.ones(4), cw, 24, 24).pixel.size > 0


def test_clipped_and_degenerate_triangles() -> None:
    xy = np.array([[-50.0, -50.0], [-50.0, 90.0], [90.0, 20.0], [5.0, 5.0], [6.0, 6.0]])
    z = np.array([1.0, 1.0, 1.0, 1.0, 1.0])
    tris = np.array([[0, 1, 2], [3, 4, 4]])
    frag = rasterize(xy, z, tris, 30, 20)
    assert frag.pixel.min() >= 0 and frag.pixel.max() < 600
    assert set(frag.triangle.tolist()) == {0}
    behind = rasterize(xy, np.array([1.0, -1.0, 1.0, 1.0, 1.0]), tris, 30, 20)
    assert behind.pixel.size == 0


def test_dense_images_agree_with_fragments() -> None:
    frag = rasterize(quad_xy(3.5, 2.5, 17.5, 12.5), np.array([1.0, 2.0, 2.0, 1.0]), QUAD, 20, 15)
    tri, depth, bary = frag.triangle_image(), frag.depth_image(), frag.bary_image()
    assert np.isinf(depth[tri < 0]).all() and np.isfinite(depth[tri >= 0]).all()
    np.testing.assert_allclose(bary[tri >= 0].sum(axis=1), 1.0, atol=1e-6)


def test_bad_shapes() -> None:
    with pytest.raises(ValueError, match="xy"):
        rasterize(np.zeros((3, 3)), np.ones(3), QUAD, 10, 10)
    with pytest.raises(ValueError, match="depth"):
        rasterize(np.zeros((4, 2)), np.ones(3), QUAD, 10, 10)
    with pytest.raises(ValueError, match="triangles"):
        rasterize(np.zeros((4, 2)), np.ones(4), np.zeros((2, 2), int), 10, 10)
