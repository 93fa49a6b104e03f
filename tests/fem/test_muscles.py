"""Muscles: Waters' factors, and what each muscle moves in a static solve K_ff u = F_f."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from facetrack_cli.fem.assembly import assemble
from facetrack_cli.fem.mesh import FaceMesh, build_face_mesh
from facetrack_cli.fem.muscles import (
    LOAD_MUSCLES,
    MUSCLE_NAMES,
    LinearMuscle,
    Sphincter,
    angular_factor,
    free_dofs,
    muscle_loads,
    radial_factor,
)

CONTRACT_NAMES = [
    "frontalis_inner_l", "frontalis_inner_r", "frontalis_outer_l", "frontalis_outer_r",
    "corrugator_l", "corrugator_r", "orbicularis_oculi_l", "orbicularis_oculi_r",
    "levator_labii_l", "levator_labii_r", "zygomatic_major_l", "zygomatic_major_r",
    "depressor_anguli_l", "depressor_anguli_r", "orbicularis_oris", "jaw_open", "gaze_x",
]  # fmt: skip


@pytest.fixture(scope="module")
def mesh() -> FaceMesh:
    return build_face_mesh(0.5)


@pytest.fixture(scope="module")
def K(mesh: FaceMesh) -> sp.csr_matrix:
    K_shell, _ = assemble(mesh.nodes, mesh.triangles, thickness=mesh.thickness)
    return sp.csr_matrix(K_shell + sp.diags(np.repeat(mesh.foundation, 6) * np.tile(
        [1, 1, 1, 0, 0, 0], mesh.n_nodes)))


@pytest.fixture(scope="module")
def loads(mesh: FaceMesh, K: sp.csr_matrix) -> tuple[np.ndarray, list[str]]:
    return muscle_loads(mesh, K)


@pytest.fixture(scope="module")
def response(mesh: FaceMesh, K: sp.csr_matrix,
             loads: tuple[np.ndarray, list[str]]) -> dict[str, np.ndarray]:
    """Static node translations (n, 3) of each muscle at full activation."""
    F, names = loads
    free = free_dofs(mesh)
    u = np.zeros((6 * mesh.n_nodes, len(names)))
    u[free] = splu(sp.csc_matrix(K[free][:, free])).solve(F[free])
    return {name: u[:, j].reshape(-1, 6)[:, :3] for j, name in enumerate(names)}


def _nearest(mesh: FaceMesh, x: float, y: float) -> int:
    return int(np.argmin(np.hypot(mesh.nodes[:, 0] - x, mesh.nodes[:, 1] - y)))


def _corner(mesh: FaceMesh, side: float) -> int:
    """The mouth corner node: shared by both lips, at the end of the slit."""
    T = mesh.triangles
    up = set(T[np.isin(T, mesh.slit[:, 0]).any(axis=1)].ravel())
    lo = set(T[np.isin(T, mesh.slit[:, 1]).any(axis=1)].ravel())
    (corner,) = [i for i in up & lo if np.sign(mesh.nodes[i, 0]) == side]
    return int(corner)


def test_names() -> None:
    assert list(MUSCLE_NAMES) == CONTRACT_NAMES
    assert list(LOAD_MUSCLES) == CONTRACT_NAMES[:-1]


def test_waters_factors() -> None:
    omega = math.radians(20.0)
    mu = np.array([0.0, omega / 2, omega, 1.1 * omega])
    assert angular_factor(mu, omega) == pytest.approx([1.0, math.cos(math.pi / 4), 0.0, 0.0])
    D = np.array([0.0, 0.02, 0.04, 0.05, 0.06, 0.07])
    assert radial_factor(D, 0.04, 0.06) == pytest.approx(
        [0.0, math.cos(math.pi / 4), 1.0, math.cos(math.pi / 4), 0.0, 0.0], abs=1e-12)


def test_linear_muscle_pulls_toward_its_attachment() -> None:
    V1, V2 = np.array([0.0, 0.0, 0.0]), np.array([0.05, 0.0, 0.0])
    m = LinearMuscle("test", V1, V2, math.radians(30.0), (0.05, 0.07), 0.01)
    p = np.array([[0.05, 0.0, 0.0], [0.06, 0.0, 0.0], [0.0, 0.05, 0.0], [-0.05, 0.0, 0.0]])
    u = m.displacement(p)
    assert u[0] == pytest.approx([-0.01, 0.0, 0.0])  # peak k at the insertion, toward V1
    assert u[1] == pytest.approx([-0.01 * math.cos(math.pi / 4), 0.0, 0.0])
    assert np.all(u[2:] == 0.0)  # outside the zone angle


def test_sphincter_contracts_toward_its_centre() -> None:
    s = Sphincter("test", np.zeros(3), (0.04, 0.02), 0.5)
    p = np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0], [0.0, 0.01, 0.0], [0.05, 0.0, 0.0]])
    u = s.displacement(p)
    assert u[0] == pytest.approx([0.0, 0.0, 0.0])
    assert u[1] == pytest.approx([-0.5 * 0.5 * 0.02, 0.0, 0.0])
    assert u[2] == pytest.approx([0.0, -0.5 * 0.5 * 0.01, 0.0])
    assert np.all(u[3] == 0.0)


def test_loads_are_nodal_forces(mesh: FaceMesh, loads: tuple[np.ndarray, list[str]]) -> None:
    F, names = loads
    assert F.shape == (6 * mesh.n_nodes, 16) and names == list(LOAD_MUSCLES)
    free = free_dofs(mesh)
    rot = free[free % 6 >= 3]
    assert np.abs(F[rot]).max() < 1e-9 * np.abs(F).max()
    assert np.all(np.abs(F[free]).max(axis=0) > 0)


def test_bad_stiffness_shape(mesh: FaceMesh) -> None:
    with pytest.raises(ValueError, match="K has shape"):
        muscle_loads(mesh, sp.eye(12, format="csr"))


def test_zygomatic_lifts_the_left_corner_up_and_out(mesh: FaceMesh,
                                                    response: dict[str, np.ndarray]) -> None:
    u = response["zygomatic_major_l"][_corner(mesh, 1.0)]
    assert u[0] > 0.002 and u[1] > 0.005
    assert 0.008 <= np.linalg.norm(u) <= 0.012
    assert np.linalg.norm(response["zygomatic_major_l"][_corner(mesh, -1.0)]) < 1e-4
    ur = response["zygomatic_major_r"][_corner(mesh, -1.0)]
    assert ur[0] < -0.002 and ur[1] > 0.005


def test_depressor_pulls_the_corner_down(mesh: FaceMesh, response: dict[str, np.ndarray]) -> None:
    u = response["depressor_anguli_l"][_corner(mesh, 1.0)]
    assert u[1] < -0.004


def test_jaw_lowers_the_lower_lip(mesh: FaceMesh, response: dict[str, np.ndarray]) -> None:
    u = response["jaw_open"]
    mid = np.argmin(np.abs(mesh.nodes[mesh.slit[:, 0], 0]))
    upper, lower = mesh.slit[mid]
    assert -0.020 < u[lower, 1] < -0.010
    assert np.linalg.norm(u[upper]) < 1e-4
    chin = mesh.regions["chin"]
    assert u[chin, 1].mean() < -0.010
    # The rotation about the jaw axis: the chin swings down and back.
    assert u[chin, 2].mean() < 0


def test_frontalis_raises_the_brows(mesh: FaceMesh, response: dict[str, np.ndarray]) -> None:
    for stem in ("frontalis_inner", "frontalis_outer"):
        u = response[stem + "_l"]
        brow = u[mesh.regions["brow_l"]]
        assert brow[:, 1].max() > 0.006 and brow[:, 1].min() > -1e-4
        assert np.abs(u[mesh.regions["brow_r"]]).max() < 1e-4
    both = response["frontalis_inner_l"] + response["frontalis_outer_l"]
    assert np.abs(both[mesh.regions["brow_l"], 1]).max() == pytest.approx(0.008, abs=0.002)


def test_corrugator_pulls_brows_down_and_in(mesh: FaceMesh,
                                            response: dict[str, np.ndarray]) -> None:
    for side, name in ((1.0, "corrugator_l"), (-1.0, "corrugator_r")):
        region = mesh.regions["brow_l" if side > 0 else "brow_r"]
        u = response[name][region]
        moving = np.linalg.norm(u, axis=1) > 0.001
        assert moving.sum() >= 3
        assert np.all(u[moving, 1] < 0) and np.all(side * u[moving, 0] < 0)
        assert np.linalg.norm(u, axis=1).max() == pytest.approx(0.005, abs=0.0015)


@pytest.mark.parametrize("eye", ["eye_l", "eye_r"])
def test_orbicularis_oculi_closes_the_lid(mesh: FaceMesh, response: dict[str, np.ndarray],
                                          eye: str) -> None:
    u = response["orbicularis_oculi" + eye[-2:]]
    upper, lower = mesh.lid_margins[eye]
    closed = mesh.nodes[upper] + u[upper]
    assert np.abs(closed - mesh.nodes[lower]).max() < 5e-4
    other = "eye_r" if eye == "eye_l" else "eye_l"
    assert np.abs(u[mesh.regions[other]]).max() < 1e-4


def test_orbicularis_oris_draws_the_lips_in(mesh: FaceMesh,
                                            response: dict[str, np.ndarray]) -> None:
    u = response["orbicularis_oris"]
    lips = mesh.regions["mouth"]
    c = mesh.mouth_centre
    before = np.linalg.norm(mesh.nodes[lips, :2] - c[:2], axis=1)
    after = np.linalg.norm(mesh.nodes[lips, :2] + u[lips, :2] - c[:2], axis=1)
    moving = np.linalg.norm(u[lips], axis=1) > 5e-4
    assert moving.sum() > 10 and np.all(after[moving] < before[moving])
    assert np.linalg.norm(u, axis=1).max() == pytest.approx(0.006, abs=0.0015)
    corner = u[_corner(mesh, 1.0)]
    assert corner[0] < -0.003  # the corners come in


def test_levator_labii_raises_the_upper_lip_only(mesh: FaceMesh,
                                                 response: dict[str, np.ndarray]) -> None:
    u = response["levator_labii_l"]
    upper, lower = mesh.slit[:, 0], mesh.slit[:, 1]
    assert u[upper, 1].max() > 0.003
    assert np.abs(u[lower]).max() < 1e-4


@pytest.mark.parametrize("name", [n for n in LOAD_MUSCLES if n[-2:] in ("_l", "_r")])
def test_one_side_barely_moves_the_other(mesh: FaceMesh, response: dict[str, np.ndarray],
                                         name: str) -> None:
    amplitude = np.linalg.norm(response[name], axis=1)
    x = mesh.nodes[:, 0]
    other = x < -0.005 if name.endswith("_l") else x > 0.005
    assert amplitude[other].max() < 0.1 * amplitude.max()


@pytest.mark.parametrize("stem", sorted({n[:-2] for n in LOAD_MUSCLES if n.endswith("_l")}))
def test_left_and_right_muscles_are_mirror_images(mesh: FaceMesh,
                                                  response: dict[str, np.ndarray],
                                                  stem: str) -> None:
    left, right = response[stem + "_l"], response[stem + "_r"]
    assert np.allclose(right[mesh.mirror], left * [-1.0, 1.0, 1.0], atol=1e-9)


def test_fixed_nodes_do_not_move(mesh: FaceMesh, response: dict[str, np.ndarray]) -> None:
    for u in response.values():
        assert np.all(u[mesh.fixed] == 0.0)
