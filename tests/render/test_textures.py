"""Textures: features where the mesh puts them, photo alignment, eyes and mouth interior."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from facetrack_cli.fem.mesh import UV_LANDMARKS, FaceMesh, build_face_mesh
from facetrack_cli.render import textures

SIZE = 512


@pytest.fixture(scope="module")
def mesh() -> FaceMesh:
    return build_face_mesh(1.0)


@pytest.fixture(scope="module")
def face_texture(mesh: FaceMesh) -> np.ndarray:
    return textures.procedural_texture(mesh, np.random.default_rng(3), size=SIZE)


def grey(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(float)


def texel(uv: np.ndarray) -> np.ndarray:
    """Integer texel (col, row) of UVs (k, 2)."""
    return np.clip(np.rint(np.asarray(uv) * SIZE - 0.5).astype(int), 0, SIZE - 1)


def mean_at(img: np.ndarray, uv: np.ndarray, radius: int = 1) -> np.ndarray:
    """Mean colour (k, C) in small windows around UVs."""
    out = []
    for c, r in texel(uv):
        out.append(img[max(r - radius, 0):r + radius + 1, max(c - radius, 0):c + radius + 1]
                   .reshape(-1, img.shape[-1] if img.ndim == 3 else 1).mean(axis=0))
    return np.array(out)


def test_shape_and_determinism(mesh: FaceMesh, face_texture: np.ndarray) -> None:
    assert face_texture.shape == (SIZE, SIZE, 3) and face_texture.dtype == np.uint8
    again = textures.procedural_texture(mesh, np.random.default_rng(3), size=SIZE)
    np.testing.assert_array_equal(face_texture, again)
    other = textures.procedural_texture(mesh, np.random.default_rng(4), size=SIZE)
    assert np.abs(other.astype(int) - face_texture).mean() > 2


def test_fine_structure_everywhere_on_skin(mesh: FaceMesh, face_texture: np.ndarray) -> None:
    # Local contrast after removing the low frequencies, in every 16-texel window of skin.
    g = grey(face_texture)
    high = g - cv2.GaussianBlur(g, (0, 0), 3.0)
    local = np.sqrt(cv2.blur(high**2, (16, 16)))
    skin = np.concatenate([mesh.regions[r] for r in ("forehead", "cheek_l", "cheek_r", "chin")])
    c, r = texel(mesh.uv[skin]).T
    assert np.percentile(local[r, c], 5) > 1.0


def test_features_where_the_mesh_puts_them(mesh: FaceMesh, face_texture: np.ndarray) -> None:
    g = grey(face_texture)
    cheek = np.median(mean_at(g[..., None], mesh.uv[mesh.regions["cheek_l"]]))
    # Brows: the darkest part of the brow band is much darker than the cheeks.
    for side in ("brow_l", "brow_r"):
        band = mean_at(g[..., None], mesh.uv[mesh.regions[side]])
        assert np.percentile(band, 20) < cheek - 25
    # Lash line on the upper lid margin.
    for eye in ("eye_l", "eye_r"):
        upper, _ = mesh.lid_margins[eye]
        assert np.median(mean_at(g[..., None], mesh.uv[upper[2:-2]], radius=0)) < cheek - 40
    # Lips redder than the cheeks, just above and below the slit.
    bgr = face_texture.astype(float)
    redness = bgr[..., 2] / (bgr[..., 1] + 1)
    lips = np.concatenate([mesh.uv[mesh.slit[:, 0]] + [0, -0.012], mesh.uv[mesh.slit[:, 1]]
                           + [0, 0.015]])
    assert np.median(mean_at(redness[..., None], lips)) > np.median(
        mean_at(redness[..., None], mesh.uv[mesh.regions["cheek_r"]])) + 0.15
    # Nostrils: dark spots below the nose tip, either side of the midline.
    nose = mesh.regions["nose"]
    tip = mesh.uv[nose[np.argmax(mesh.nodes[nose, 2])]]
    spots = g[texel([tip])[0, 1] + 10:texel([tip])[0, 1] + 30,
              texel([tip])[0, 0] - 30:texel([tip])[0, 0] + 30]
    assert spots.min() < cheek - 50


def test_photo_texture_sends_landmarks_to_uv_landmarks() -> None:
    photo = np.full((300, 400, 3), 128, np.uint8)
    marks = np.array([[120.0, 110.0], [260.0, 118.0], [185.0, 220.0]])
    colours = [(255, 0, 0), (0, 255, 0), (0, 0, 255)]
    for (x, y), c in zip(marks, colours, strict=True):
        cv2.circle(photo, (int(x), int(y)), 4, c, -1)
    tex = textures.photo_texture(photo, marks, size=SIZE)
    for name, c in zip(("eye_r", "eye_l", "mouth"), colours, strict=True):
        mask = np.all(np.abs(tex.astype(int) - c) < 60, axis=2)
        rows, cols = np.nonzero(mask)
        expected = np.array(UV_LANDMARKS[name]) * SIZE - 0.5
        np.testing.assert_allclose([cols.mean(), rows.mean()], expected, atol=1.0)


def test_photo_texture_refusals() -> None:
    photo = np.zeros((100, 120, 3), np.uint8)
    with pytest.raises(ValueError, match="outside"):
        textures.photo_texture(photo, np.array([[10, 10], [50, 10], [30, 130]]))
    with pytest.raises(ValueError, match="outside"):
        textures.photo_texture(photo, np.array([[-3, 10], [50, 10], [30, 60]]))
    with pytest.raises(ValueError, match="left of"):
        textures.photo_texture(photo, np.array([[50, 10], [10, 10], [30, 60]]))
    with pytest.raises(ValueError, match="landmarks"):
        textures.photo_texture(photo, np.array([[10, 10], [50, 10]]))
    with pytest.raises(ValueError, match="image"):
        textures.photo_texture(photo[..., 0], np.array([[10, 10], [50, 10], [30, 60]]))


def test_eye_texture_layout() -> None:
    eye = textures.eye_texture(np.random.default_rng(0), textures.IRIS_COLOURS[2], size=256)
    g = grey(eye)
    rho = lambda deg: deg / (2 * textures.EYE_THETA_MAX)  # noqa: E731  polar angle → radius
    centre = 127.5

    def ring(deg: float) -> float:
        a = np.linspace(0, 2 * np.pi, 64, endpoint=False)
        r = rho(deg) * 256
        return float(g[np.rint(centre + r * np.sin(a)).astype(int),
                       np.rint(centre + r * np.cos(a)).astype(int)].mean())

    pupil, iris, sclera = ring(3.0), ring(0.6 * textures.IRIS_DEG), ring(45.0)
    assert pupil < 30 < iris < sclera - 60 and sclera > 170


def test_mouth_textures() -> None:
    rng = np.random.default_rng(0)
    cavity = grey(textures.cavity_texture(rng, size=128))
    assert cavity[56:72, 56:72].mean() < 45 and cavity.mean() < 90
    teeth = grey(textures.teeth_texture(rng, size=512))
    h, w = teeth.shape
    incisor = teeth[int(0.6 * h), int(w * (0.5 + 0.5 * textures.TOOTH_WIDTHS[0] / (
        2 * sum(textures.TOOTH_WIDTHS))))]
    gap = teeth[int(0.6 * h), w // 2]
    assert incisor > 170 and gap < incisor - 60
    assert teeth[2, w // 2 + 10] < incisor - 40  # gum at v = 0


def test_fractal_noise_scale() -> None:
    rng = np.random.default_rng(1)
    fine = textures.fractal_noise(rng, (128, 128), (2.0,), (1.0,))
    coarse = textures.fractal_noise(rng, (128, 128), (16.0,), (1.0,))
    assert fine.shape == (128, 128) and fine.std() == pytest.approx(1.0, rel=0.1)
    # Neighbouring values are far more alike in the coarse field.
    d = lambda f: np.abs(np.diff(f, axis=1)).mean()  # noqa: E731
    assert d(coarse) < 0.3 * d(fine)


def test_iris_colour_read_from_the_eyes(mesh: FaceMesh) -> None:
    photo = np.full((240, 320, 3), (150, 170, 200), np.uint8)  # skin
    marks = np.array([[110.0, 100.0], [210.0, 100.0], [160.0, 190.0]])
    brown = (40, 70, 110)
    for x, y in marks[:2]:
        cv2.circle(photo, (int(x), int(y)), 9, brown, -1)  # iris
        cv2.circle(photo, (int(x), int(y)), 3, (10, 10, 10), -1)  # pupil
    tex = textures.photo_texture(photo, marks, size=SIZE)
    np.testing.assert_allclose(textures.iris_colour(tex), brown, atol=6)
    painted = textures.procedural_texture(mesh, np.random.default_rng(5), size=SIZE)
    assert min(np.linalg.norm(np.subtract(textures.iris_colour(painted), c))
               for c in textures.IRIS_COLOURS) < 12


def test_large_photo_is_low_passed_not_aliased() -> None:
    # A 1-pixel checkerboard photo 8× larger than the texture: its average grey, not moiré.
    photo = ((np.indices((2048, 2048)).sum(axis=0) % 2) * 255).astype(np.uint8)
    photo = np.repeat(photo[..., None], 3, axis=2)
    marks = np.array([[700.0, 800.0], [1350.0, 800.0], [1024.0, 1500.0]])
    tex = textures.photo_texture(photo, marks, size=256)
    assert abs(tex.mean() - 127.5) < 3 and tex.std() < 8
