"""The assembled face model: symmetry, definiteness, frequencies, damping, basis."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh, spsolve

from facetrack_cli.fem.model import (
    DAMPING_MODE,
    DAMPING_RATIO,
    LOWEST_FREQUENCY_RANGE,
    FaceModel,
    build_face_model,
    natural_frequencies,
    static_response,
)
from facetrack_cli.fem.muscles import LOAD_MUSCLES, MUSCLE_NAMES, muscle_fields


@pytest.fixture(scope="module")
def model() -> FaceModel:
    return build_face_model(0.5)


def _asymmetry(A: sp.spmatrix) -> float:
    return float(abs(A - A.T).max() / abs(A).max())


def test_shapes_and_names(model: FaceModel) -> None:
    n = model.mesh.n_nodes
    nf = len(model.free_dofs)
    assert model.K.shape == model.M.shape == (6 * n, 6 * n)
    assert nf == 6 * (n - len(model.mesh.fixed))
    assert model.K_ff.shape == model.M_ff.shape == model.D_ff.shape == (nf, nf)
    assert model.F_f.shape == model.basis.shape == (nf, 16)
    assert model.names == list(LOAD_MUSCLES)
    assert model.reduced.names == list(MUSCLE_NAMES)


def test_symmetric(model: FaceModel) -> None:
    for A in (model.K_ff, model.M_ff, model.D_ff):
        assert _asymmetry(A) < 1e-12


def test_mass_positive_definite(model: FaceModel) -> None:
    # Lumped: diagonal, positive translational masses and rotary inertias.
    assert abs(model.M - sp.diags(model.M.diagonal())).max() == 0
    assert np.all(model.M.diagonal() > 0)
    np.linalg.cholesky(model.M_ff.toarray())


def test_stiffness_positive_definite_after_boundary_conditions(model: FaceModel) -> None:
    smallest = eigsh(model.K_ff, k=1, sigma=0.0, which="LM", return_eigenvectors=False)[0]
    assert smallest > 0
    np.linalg.cholesky(model.K_ff.toarray())  # raises if not positive definite


def test_foundation_on_the_translations(model: FaceModel) -> None:
    from facetrack_cli.fem.assembly import assemble

    mesh = model.mesh
    K_shell, _ = assemble(mesh.nodes, mesh.triangles, thickness=mesh.thickness)
    extra = (model.K - K_shell).diagonal().reshape(-1, 6)
    assert np.allclose(extra[:, :3], mesh.foundation[:, None], rtol=1e-9, atol=1e-12)
    assert np.allclose(extra[:, 3:], 0.0, atol=1e-9)


def test_lowest_natural_frequency(model: FaceModel) -> None:
    f = natural_frequencies(model, k=6)
    assert np.all(np.diff(f) >= 0)
    lo, hi = LOWEST_FREQUENCY_RANGE
    assert lo <= f[0] <= hi
    # Rayleigh's minimum principle: no vector has a quotient below ω1² (seeded trial vectors).
    rng = np.random.default_rng(7)
    trial = np.column_stack([model.basis, rng.standard_normal((len(model.free_dofs), 4))])
    quotient = np.einsum("ij,ij->j", trial, model.K_ff @ trial) / np.einsum(
        "ij,ij->j", trial, model.M_ff @ trial)
    assert np.all(quotient >= (2 * np.pi * f[0]) ** 2 * (1 - 1e-9))


def test_rayleigh_damping_ratio(model: FaceModel) -> None:
    alpha, beta = model.rayleigh
    assert abs(model.D_ff - (alpha * model.M_ff + beta * model.K_ff)).max() < 1e-9
    omega = 2 * np.pi * natural_frequencies(model, k=DAMPING_MODE)
    zeta = alpha / (2 * omega) + beta * omega / 2
    assert zeta[0] == pytest.approx(DAMPING_RATIO, rel=1e-6)
    assert zeta[-1] == pytest.approx(DAMPING_RATIO, rel=1e-6)
    assert np.all((zeta > 0.5) & (zeta < 0.7))


def test_basis_is_the_static_response(model: FaceModel) -> None:
    j = LOAD_MUSCLES.index("zygomatic_major_l")
    direct = spsolve(model.K_ff, model.F_f[:, j])
    translation = model.free_dofs % 6 < 3
    assert np.allclose(model.basis[translation, j], direct[translation], rtol=0, atol=1e-12)
    # Drilling rotations are weakly stiff (ill-conditioned): compare them by the residual.
    residual = model.K_ff @ model.basis[:, j] - model.F_f[:, j]
    assert np.abs(residual).max() < 1e-12 * np.abs(model.F_f[:, j]).max()
    assert np.allclose(model.reduced.static_gain(), np.eye(len(MUSCLE_NAMES)), atol=1e-8)


def test_static_response_reproduces_the_muscle_fields(model: FaceModel) -> None:
    fields = muscle_fields(model.mesh)
    a = np.zeros(len(MUSCLE_NAMES))
    a[MUSCLE_NAMES.index("jaw_open")] = 0.5
    a[MUSCLE_NAMES.index("zygomatic_major_r")] = 1.0
    a[MUSCLE_NAMES.index("gaze_x")] = -1.0  # an eyeball rotation: no skin motion
    u = static_response(model, a)
    expected = 0.5 * fields["jaw_open"] + fields["zygomatic_major_r"]
    assert np.allclose(u, expected, atol=1e-10)
    assert np.allclose(static_response(model, a[:-1]), u)


def test_static_response_rejects_bad_activations(model: FaceModel) -> None:
    with pytest.raises(ValueError, match="shape"):
        static_response(model, np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        static_response(model, np.full(16, np.nan))
