"""The rendered face against geometry: photo placement, gaze, lids, jaw, ROIs, light, pose."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from skimage import data

from facetrack_cli.fem.mesh import UV_LANDMARKS, FaceMesh, build_face_mesh
from facetrack_cli.render import textures
from facetrack_cli.render.camera import Camera, Pose
from facetrack_cli.render.degrade import degrade
from facetrack_cli.render.scene import GAZE_DEG, FaceScene, Light, project_rois, render

CAM = Camera(320, 240)
# Astronaut (skimage.data.astronaut()): pupils of the eye on the image's left and right, and
# the middle of the mouth, read off the photo at 7× zoom.
ASTRONAUT_LANDMARKS = np.array([[203.0, 101.0], [245.0, 103.0], [224.0, 145.0]])


@pytest.fixture(scope="module")
def mesh() -> FaceMesh:
    return build_face_mesh(1.0)


@pytest.fixture(scope="module")
def scene(mesh: FaceMesh) -> FaceScene:
    return FaceScene.from_mesh(mesh, textures.procedural_texture(
        mesh, np.random.default_rng(0), size=512))


def still(mesh: FaceMesh) -> np.ndarray:
    return np.zeros((mesh.n_nodes, 3))


def lid_closed(mesh: FaceMesh, eye: str, amount: float = 1.0) -> np.ndarray:
    """Upper lid moved down onto the lower margin (share ``lid_weight``)."""
    upper, lower = mesh.lid_margins[eye]
    U, L = mesh.nodes[upper], mesh.nodes[lower]
    chord = np.column_stack([np.interp(mesh.nodes[:, 0], U[:, 0], L[:, k] - U[:, k])
                             for k in range(3)])
    return amount * mesh.lid_weight[eye][:, None] * chord


def jaw_opened(mesh: FaceMesh, degrees: float = 15.0) -> np.ndarray:
    """Jaw turned about its x-parallel axis; each node follows its ``jaw_weight`` share."""
    a = math.radians(degrees)
    r = mesh.nodes - mesh.jaw_pivot
    turned = np.column_stack([r[:, 0], math.cos(a) * r[:, 1] - math.sin(a) * r[:, 2],
                              math.sin(a) * r[:, 1] + math.cos(a) * r[:, 2]])
    return mesh.jaw_weight[:, None] * (turned - r)


def grey(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(float)


def pupil_pixel(scene: FaceScene, eye: str, gaze: float, pose: Pose) -> np.ndarray:
    """Projection of the front pole of the eyeball turned by ``gaze``."""
    e = scene.mesh.eyes[eye]
    a = math.radians(GAZE_DEG * gaze)
    pole = np.asarray(e.centre) + e.radius * np.array([math.sin(a), 0.0, math.cos(a)])
    return CAM.project(pose.transform(pole[None], CAM, scene.head))[0]


def test_deterministic(mesh: FaceMesh, scene: FaceScene) -> None:
    D = 0.3 * jaw_opened(mesh)
    args = (D, 0.4, Pose(yaw=12, scale=1.05), Light(gain=1.1, azimuth_deg=20), CAM)
    first = render(scene, *args)
    assert first.shape == (240, 320, 3) and first.dtype == np.uint8
    np.testing.assert_array_equal(first, render(scene, *args))
    twin = FaceScene.from_mesh(mesh, textures.procedural_texture(
        mesh, np.random.default_rng(0), size=512))
    np.testing.assert_array_equal(first, render(twin, *args))


def test_photo_texture_lands_where_the_landmarks_put_it(mesh: FaceMesh) -> None:
    photo = cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2BGR)
    scene = FaceScene.from_mesh(mesh, textures.photo_texture(photo, ASTRONAUT_LANDMARKS, 512))
    img = grey(render(scene, still(mesh), 0.0, Pose(), Light(ambient=1.0), CAM))
    # Oracle: the photo warped by the affine map taking its landmarks to their projections.
    targets = [np.r_[mesh.eyes["eye_r"].centre[:2], 0], np.r_[mesh.eyes["eye_l"].centre[:2], 0],
               np.asarray(mesh.mouth_centre)]
    surface = []
    for t in targets:  # the surface point in front of each landmark
        k = np.argmin(np.linalg.norm(mesh.nodes[:, :2] - t[:2], axis=1))
        surface.append([t[0], t[1], mesh.nodes[k, 2]])
    screen = CAM.project(Pose().transform(np.array(surface), CAM, scene.head))
    A = cv2.getAffineTransform(ASTRONAUT_LANDMARKS.astype(np.float32),
                               screen.astype(np.float32))
    expected = grey(cv2.warpAffine(photo, A, (320, 240)))
    rois = project_rois(scene, still(mesh), 0.0, Pose(), CAM)
    x, y, w, h = (int(v) for v in rois["face"])
    mask = np.zeros((240, 320), bool)
    mask[y + h // 5:y + 4 * h // 5, x + w // 5:x + 4 * w // 5] = True
    for name in ("eye_l", "eye_r"):  # our own eyeballs replace the photo's there
        ex, ey, ew, eh = (int(v) for v in rois[name])
        mask[ey:ey + eh, ex:ex + ew] = False

    def ncc(a: np.ndarray, b: np.ndarray) -> float:
        a, b = a[mask] - a[mask].mean(), b[mask] - b[mask].mean()
        return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))

    assert ncc(img, expected) > 0.85
    # A 4-pixel error in the placement would be obvious.
    assert ncc(img, np.roll(expected, 4, axis=1)) < ncc(img, expected) - 0.1


@pytest.mark.parametrize("gaze", [-1.0, 0.0, 1.0])
def test_gaze_moves_the_iris(mesh: FaceMesh, scene: FaceScene, gaze: float) -> None:
    img = cv2.GaussianBlur(grey(render(scene, still(mesh), gaze, Pose(), Light(), CAM)),
                           (0, 0), 1.0)
    for eye in ("eye_l", "eye_r"):
        # Search the eye opening (±7 px, ±2 px around the eyeball's axis) for the pupil.
        cx, cy = np.rint(pupil_pixel(scene, eye, 0.0, Pose())).astype(int)
        win = img[cy - 2:cy + 3, cx - 7:cx + 8]
        r, c = np.unravel_index(np.argmin(win), win.shape)
        np.testing.assert_allclose([cx - 7 + c, cy - 2 + r],
                                   pupil_pixel(scene, eye, gaze, Pose()), atol=1.5)


@pytest.fixture(scope="module")
def blue_eyed(mesh: FaceMesh) -> FaceScene:
    """The face with blue irises: the eyeballs take their iris colour from the texture's eyes."""
    tex = textures.procedural_texture(mesh, np.random.default_rng(0), size=512).copy()
    for name in ("eye_l", "eye_r"):
        u, v = np.array(UV_LANDMARKS[name]) * 512 - 0.5
        cv2.circle(tex, (round(u), round(v)), 9, (230, 90, 40), -1)
    return FaceScene.from_mesh(mesh, tex)


def test_closed_lid_hides_the_iris(mesh: FaceMesh, blue_eyed: FaceScene) -> None:
    def blue_pixels(D: np.ndarray, eye: str) -> int:
        img = render(blue_eyed, D, 0.0, Pose(), Light(), CAM).astype(int)
        x, y = np.rint(pupil_pixel(blue_eyed, eye, 0.0, Pose())).astype(int)
        win = img[y - 8:y + 9, x - 12:x + 13]
        return int((win[..., 0] > win[..., 2] + 40).sum())

    closed = lid_closed(mesh, "eye_l")
    assert blue_pixels(still(mesh), "eye_l") > 15
    assert blue_pixels(closed, "eye_r") > 15  # the other eye stays open
    assert blue_pixels(closed, "eye_l") == 0


def test_jaw_open_darkens_the_mouth(mesh: FaceMesh, scene: FaceScene) -> None:
    rest = grey(render(scene, still(mesh), 0.0, Pose(), Light(), CAM))
    D = jaw_opened(mesh)
    opened = grey(render(scene, D, 0.0, Pose(), Light(), CAM))
    x, y, w, h = (int(v) for v in project_rois(scene, D, 0.0, Pose(), CAM)["mouth"])
    centre = (slice(y + h // 3, y + 2 * h // 3), slice(x + w // 3, x + 2 * w // 3))
    assert opened[centre].mean() < 0.8 * rest[centre].mean()
    # The change stays in the lower face: little outside the mouth box.
    diff = np.abs(opened - rest)
    inside = np.zeros_like(diff, bool)
    fx, fy, fw, fh = (int(v) for v in project_rois(scene, D, 0.0, Pose(), CAM)["face"])
    inside[y:fy + fh, fx:fx + fw] = True
    assert diff[inside].sum() > 0.9 * diff.sum()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rois_contain_projected_region_nodes(mesh: FaceMesh, scene: FaceScene,
                                             seed: int) -> None:
    rng = np.random.default_rng(seed)
    pose = Pose(scale=rng.uniform(0.8, 1.2), roll=rng.uniform(-15, 15),
                yaw=rng.uniform(-25, 25), pitch=rng.uniform(-15, 15),
                tx=rng.uniform(-0.05, 0.05), ty=rng.uniform(-0.05, 0.05))
    D = rng.uniform(0, 1) * jaw_opened(mesh) + lid_closed(mesh, "eye_r", rng.uniform(0, 1))
    rois = project_rois(scene, D, 0.0, pose, CAM)
    xy = CAM.project(pose.transform(mesh.nodes + D, CAM, scene.head))
    sets = {"brows": np.r_[mesh.regions["brow_l"], mesh.regions["brow_r"]],
            "eye_l": np.r_[mesh.regions["eye_l"], mesh.lid_nodes["eye_l"]],
            "eye_r": np.r_[mesh.regions["eye_r"], mesh.lid_nodes["eye_r"]],
            "mouth": mesh.regions["mouth"], "face": np.arange(mesh.n_nodes)}
    for name, nodes in sets.items():
        x, y, w, h = rois[name]
        assert all(float(v).is_integer() for v in rois[name])
        p = xy[nodes]
        assert (p[:, 0] >= x).all() and (p[:, 0] <= x + w).all()
        assert (p[:, 1] >= y).all() and (p[:, 1] <= y + h).all()
        assert w < 1.5 * np.ptp(p[:, 0]) + 4 and h < 1.5 * np.ptp(p[:, 1]) + 4


def find_pupil(img: np.ndarray, scene: FaceScene, eye: str, pose: Pose) -> np.ndarray:
    """Darkest pixel of the blurred image near where the eyeball's axis projects."""
    g = cv2.GaussianBlur(grey(img), (0, 0), 1.0)
    cx, cy = np.rint(pupil_pixel(scene, eye, 0.0, pose)).astype(int)
    win = g[cy - 3:cy + 4, cx - 6:cx + 7]
    r, c = np.unravel_index(np.argmin(win), win.shape)
    return np.array([cx - 6 + c, cy - 3 + r], float)


def test_scale_enlarges_the_face(mesh: FaceMesh, scene: FaceScene) -> None:
    base = project_rois(scene, still(mesh), 0.0, Pose(), CAM)["face"]
    big = project_rois(scene, still(mesh), 0.0, Pose(scale=1.2), CAM)["face"]
    assert big[2] / base[2] == pytest.approx(1.2, rel=0.04)
    assert big[3] / base[3] == pytest.approx(1.2, rel=0.04)
    # In the images: the pupils found 1.2× farther apart.
    spans = []
    for scale in (1.0, 1.2):
        img = render(scene, still(mesh), 0.0, Pose(scale=scale), Light(), CAM)
        spans.append(np.linalg.norm(find_pupil(img, scene, "eye_l", Pose(scale=scale))
                                    - find_pupil(img, scene, "eye_r", Pose(scale=scale))))
    assert spans[1] / spans[0] == pytest.approx(1.2, abs=0.05)


def test_light_gain_bias_and_direction(mesh: FaceMesh, scene: FaceScene) -> None:
    D = still(mesh)
    ref = render(scene, D, 0.0, Pose(), Light(), CAM).astype(float)
    dim = render(scene, D, 0.0, Pose(), Light(gain=0.5, bias=20), CAM).astype(float)
    np.testing.assert_allclose(dim, 0.5 * ref + 20, atol=1.5)
    x, y, w, h = (int(v) for v in project_rois(scene, D, 0.0, Pose(), CAM)["face"])
    side = render(scene, D, 0.0, Pose(), Light(azimuth_deg=60, ambient=0.2), CAM)
    g = grey(side)
    left = g[y + h // 3:y + 2 * h // 3, x + w // 8:x + w // 3].mean()
    right = g[y + h // 3:y + 2 * h // 3, x + 2 * w // 3:x + 7 * w // 8].mean()
    assert right > left + 20  # light from the image right


def test_background_static_and_face_moves(mesh: FaceMesh, scene: FaceScene) -> None:
    a = render(scene, still(mesh), 0.0, Pose(), Light(), CAM)
    b = render(scene, still(mesh), 0.0, Pose(tx=0.1, yaw=10), Light(), CAM)
    np.testing.assert_array_equal(a[:, :40], b[:, :40])
    assert np.abs(a.astype(int) - b).mean() > 5
    bg = scene.background(320, 240)
    assert 90 < bg.mean() < 150 and grey(bg).std() > 4


def test_supersampling_smooths_edges(mesh: FaceMesh, scene: FaceScene) -> None:
    one = render(scene, still(mesh), 0.0, Pose(), Light(), CAM, supersample=1)
    three = render(scene, still(mesh), 0.0, Pose(), Light(), CAM, supersample=3)
    assert np.abs(one.astype(int) - three).mean() < 6
    with pytest.raises(ValueError, match="supersample"):
        render(scene, still(mesh), 0.0, Pose(), Light(), CAM, supersample=0)


def test_bad_inputs(mesh: FaceMesh, scene: FaceScene) -> None:
    with pytest.raises(ValueError, match="displacement"):
        render(scene, np.zeros((3, 3)), 0.0, Pose(), Light(), CAM)
    with pytest.raises(ValueError, match="texture"):
        FaceScene.from_mesh(mesh, np.zeros((8, 8), np.uint8))
    with pytest.raises(ValueError, match="ambient"):
        Light(ambient=1.5)


def test_degrade_blur_and_noise() -> None:
    img = cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2BGR)[::2, ::2]
    blurred = degrade(img, 0.0, 1.5, np.random.default_rng(0))
    np.testing.assert_array_equal(blurred, cv2.GaussianBlur(img, (0, 0), 1.5,
                                                            borderType=cv2.BORDER_REFLECT))
    flat = np.full((200, 200, 3), 128, np.uint8)
    noisy = degrade(flat, 5.0, 0.0, np.random.default_rng(1))
    assert noisy.astype(float).std() == pytest.approx(5.0, rel=0.05)
    np.testing.assert_array_equal(noisy, degrade(flat, 5.0, 0.0, np.random.default_rng(1)))
    assert degrade(np.full((4, 4), 254, np.uint8), 50.0, 0, np.random.default_rng(0)).max() <= 255
    with pytest.raises(ValueError):
        degrade(flat, -1.0, 0.0, np.random.default_rng(0))


def test_shoulders_stay_when_the_head_turns(mesh: FaceMesh, scene: FaceScene) -> None:
    # Zoomed out so the torso shows: rolling the head changes the face, not the shoulders.
    pose, rolled = Pose(scale=0.55), Pose(scale=0.55, roll=25.0, yaw=15.0)
    a = grey(render(scene, still(mesh), 0.0, pose, Light(), CAM))
    b = grey(render(scene, still(mesh), 0.0, rolled, Light(), CAM))
    x, y, w, h = (int(v) for v in project_rois(scene, still(mesh), 0.0, pose, CAM)["face"])
    head = np.abs(a - b)[y:y + h, x:x + w].mean()
    shoulders = np.abs(a - b)[200:, :].mean()
    assert head > 10 and shoulders < 0.1 * head
    torso = scene.surface("torso")
    Vc = scene.posed(scene.vertices, rolled, CAM)
    np.testing.assert_allclose(Vc[torso], scene.posed(scene.vertices, pose, CAM)[torso],
                               atol=1e-12)
