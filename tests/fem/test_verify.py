"""The verification suite passes, and its expectations are REFERENCE §2's closed-form numbers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from facetrack_cli.fem import verify
from facetrack_cli.fem.shell import local_frames

# REFERENCE §2, typed in here rather than imported, so a wrong constant in verify.py shows.
ORACLES = {
    "CST patch test": 0.0,
    "DKT patch test": 0.0,
    "free element zero eigenvalues (with drilling)": 6,
    "free element zero eigenvalues (no drilling)": 9,
    "simply supported plate, uniform load, n=16": 0.00406235,
    "clamped plate, uniform load, n=16": 0.00126532,
    "simply supported plate, centre point load": 0.01160,
    "clamped plate, centre point load": 0.00561,
    "clamped plate moved into 3-D, n=16": 0.00126532,
    "clamped plate moved into 3-D / flat": 1.0,
    "simply supported plate, n=16: lambda": 2 * np.pi**2,
    "cantilever strip, 8 cells": 1.0,
    "cantilever strip moved into 3-D": 1.0,
}
# Accepted deviation from the oracle: the brief's tolerances (relative; absolute for zeros).
TOLERANCES = {
    "simply supported plate, uniform load, n=16": 0.01,
    "clamped plate, uniform load, n=16": 0.015,
    "simply supported plate, centre point load": 0.01,
    "clamped plate, centre point load": 0.015,
    "clamped plate moved into 3-D, n=16": 0.015,
    "clamped plate moved into 3-D / flat": 1e-9,
    "simply supported plate, n=16: lambda": 0.01,
    "cantilever strip, 8 cells": 0.005,
    "cantilever strip moved into 3-D": 0.005,
}


@pytest.fixture(scope="module", params=[False, True], ids=["full", "quick"])
def cases(request: pytest.FixtureRequest) -> dict[str, verify.VerificationCase]:
    return {c.name: c for c in verify.run_verification(quick=request.param)}


def find(cases: dict[str, verify.VerificationCase], key: str) -> verify.VerificationCase:
    (name,) = [name for name in cases if name.startswith(key)]
    return cases[name]


def test_every_case_passes(cases: dict[str, verify.VerificationCase]) -> None:
    failed = [c for c in cases.values() if not c.passed]
    assert not failed
    assert len(cases) == len(ORACLES) + 2  # + the two convergence rates


@pytest.mark.parametrize("key", ORACLES)
def test_expected_values_are_the_reference_oracles(
        cases: dict[str, verify.VerificationCase], key: str) -> None:
    case = find(cases, key)
    assert case.expected == pytest.approx(ORACLES[key], rel=1e-12, abs=0)
    if ORACLES[key] == 0:
        assert abs(case.value) < 1e-12
    elif isinstance(ORACLES[key], int):
        assert case.value == ORACLES[key]
    else:
        assert abs(case.value / ORACLES[key] - 1) <= TOLERANCES[key]


@pytest.mark.parametrize("kind", ["simply supported", "clamped"])
def test_convergence_rate_is_second_order(cases: dict[str, verify.VerificationCase],
                                          kind: str) -> None:
    assert 1.8 <= find(cases, f"{kind} plate convergence rate").value <= 2.3


@pytest.mark.parametrize(
    ("n", "kind", "measured"),
    [(8, "simply_supported", 0.0040197), (16, "simply_supported", 0.0040522),
     (32, "simply_supported", 0.0040599), (8, "clamped", 0.0013029),
     (16, "clamped", 0.0012751), (32, "clamped", 0.0012678)],
)
def test_plates_match_the_measured_table(n: int, kind: str, measured: float) -> None:
    # REFERENCE §2's table (5 significant digits), measured independently with this element
    # pair and mesh layout.
    assert verify.plate_centre_coefficient(n, kind) == pytest.approx(measured, abs=5e-8)


def test_frequency_matches_the_condensed_measurement() -> None:
    # REFERENCE §2: 19.705 at n = 16, lumped mass, rotations condensed.
    assert verify.plate_frequency(16) == pytest.approx(19.705, rel=1e-3)


def test_plate_mesh_geometry() -> None:
    n = 5
    mesh = verify.plate_mesh(n, 3, lx=2.0, ly=0.6)
    assert mesh.nodes.shape == ((n + 1) * 4, 3)
    assert mesh.triangles.shape == (2 * n * 3, 3)
    R, _, area = local_frames(mesh.nodes[mesh.triangles])
    assert area.sum() == pytest.approx(2.0 * 0.6)
    np.testing.assert_allclose(R[:, 2], np.tile([0.0, 0.0, 1.0], (len(R), 1)), atol=1e-15)
    assert len(mesh.nodes_where(x=2.0)) == 4
    assert len(mesh.nodes_where(x=0.0, y=0.0)) == 4 + n


def test_moved_plate_mesh_is_a_rigid_motion() -> None:
    Q = Rotation.from_rotvec([1.0, 2.0, -0.5]).as_matrix()
    flat = verify.plate_mesh(4)
    moved = verify.plate_mesh(4, rotation=Q, offset=np.array([1.0, 0.0, -2.0]))
    def edges(m: verify.PlateMesh) -> np.ndarray:
        P = m.nodes[m.triangles]
        return np.linalg.norm(P - np.roll(P, 1, axis=1), axis=2)
    np.testing.assert_allclose(edges(moved), edges(flat), atol=1e-14)
    np.testing.assert_allclose(moved.axes @ moved.axes.T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(moved.nodes[0], [1.0, 0.0, -2.0])


def test_case_error_is_relative_or_absolute_for_zero() -> None:
    case = verify._case("x", 1.02, 1.0, 0.01)
    assert case.error == pytest.approx(0.02)
    assert not case.passed
    assert verify._case("zero", 3e-13, 0.0, 1e-12).passed


def test_bad_arguments_raise() -> None:
    with pytest.raises(ValueError, match="clamped"):
        verify.plate_centre_coefficient(4, "simply_supported", moved=True)
    with pytest.raises(ValueError, match="load"):
        verify.plate_centre_coefficient(4, "clamped", load="edge")
    with pytest.raises(ValueError, match="field"):
        verify.patch_test_residual("torsion")
