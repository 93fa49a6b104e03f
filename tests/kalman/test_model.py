"""The continuous model: equations of motion, static gain, noise statistics, refusals."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
from support.models import spd

from facetrack_cli.kalman.model import (
    ACTIVATION_STD,
    RATE_STD,
    ContinuousModel,
    from_reduced,
)


def random_reduced(rng: np.random.Generator, k: int) -> dict[str, np.ndarray]:
    """Muscle-basis reduced model: M, K SPD, Rayleigh D, B = K (static gain I)."""
    M = spd(rng, 1e-3 * rng.uniform(1, 2, k))
    K = spd(rng, rng.uniform(1, 3, k))
    return {"M_r": M, "D_r": 0.03 * K + 2.0 * M, "K_r": K, "B_r": K.copy()}


def test_state_derivative_is_the_equations_of_motion() -> None:
    rng = np.random.default_rng(0)
    arrays = random_reduced(rng, 3)
    model = from_reduced(arrays, np.full(3, 0.05), tau=1.5, rate_tau=0.25)
    x = rng.standard_normal(model.n)
    q, qdot, a, r = (x[model.part(b)] for b in ("q", "qdot", "a", "rate"))
    xdot = model.A @ x
    M, D, K, B = (arrays[key] for key in ("M_r", "D_r", "K_r", "B_r"))
    np.testing.assert_allclose(xdot[model.part("q")], qdot)
    np.testing.assert_allclose(
        M @ xdot[model.part("qdot")], -K @ q - D @ qdot + B @ a, rtol=1e-10, atol=1e-12
    )
    np.testing.assert_allclose(xdot[model.part("a")], -a / 1.5 + r)
    np.testing.assert_allclose(xdot[model.part("rate")], -r / 0.25)
    np.testing.assert_array_equal(model.C @ x, q)


def test_first_order_prior_is_the_contract_form() -> None:
    rng = np.random.default_rng(1)
    model = from_reduced(random_reduced(rng, 2), np.full(2, 0.1), tau=0.8, rate_tau=None)
    assert model.blocks == ("q", "qdot", "a")
    x = rng.standard_normal(model.n)
    np.testing.assert_allclose((model.A @ x)[model.part("a")], -x[model.part("a")] / 0.8)
    a = model.part("a")
    np.testing.assert_array_equal(np.nonzero(np.diag(model.Q))[0], np.arange(a.start, a.stop))


def test_muscle_basis_static_gain_is_identity() -> None:
    # At rest under constant activations the deformation equals the activations.
    model = from_reduced(random_reduced(np.random.default_rng(2), 4), np.full(4, 0.05))
    mech = slice(0, 2 * model.k)
    gain = -model.C[:, mech] @ np.linalg.solve(model.A[mech, mech], model.A[mech, model.part("a")])
    np.testing.assert_allclose(gain, np.eye(model.k), atol=1e-10)


def test_two_mass_chain_eigenvalues() -> None:
    # Masses m1, m2; springs k1 (ground–1), k2 (1–2); stiffness-proportional damping D = cK.
    # Each mode ω² solves m1 m2 ω⁴ − (m1 k2 + m2 (k1 + k2)) ω² + k1 k2 = 0 and gives
    # s² + c ω² s + ω² = 0.
    m1, m2, k1, k2, c = 1e-3, 2e-3, 3.0, 1.0, 0.01
    M = np.diag([m1, m2])
    K = np.array([[k1 + k2, -k2], [-k2, k2]])
    model = from_reduced({"M_r": M, "D_r": c * K, "K_r": K, "B_r": K}, np.full(2, 0.05))
    mech = slice(0, 4)
    omega2 = np.roots([m1 * m2, -(m1 * k2 + m2 * (k1 + k2)), k1 * k2])
    expected = np.concatenate([np.roots([1.0, c * w2, w2]) for w2 in omega2])
    found = np.linalg.eigvals(model.A[mech, mech])
    np.testing.assert_allclose(np.sort_complex(found), np.sort_complex(expected), rtol=1e-9)


def test_stable_model_is_hurwitz() -> None:
    model = from_reduced(random_reduced(np.random.default_rng(3), 5), np.full(5, 0.05))
    assert np.max(np.linalg.eigvals(model.A).real) < 0


@pytest.mark.parametrize(
    ("rate_tau", "block", "std"), [(None, "a", ACTIVATION_STD), (0.3, "rate", RATE_STD)]
)
def test_default_noise_intensity_gives_the_documented_rms(
    rate_tau: float | None, block: str, std: float
) -> None:
    model = from_reduced(
        random_reduced(np.random.default_rng(4), 2), np.full(2, 0.05), rate_tau=rate_tau
    )
    # Stationary covariance: A P + P Aᵀ + Q = 0.
    P = sla.solve_continuous_lyapunov(model.A, -model.Q)
    part = model.part(block)
    np.testing.assert_allclose(np.sqrt(np.diag(P)[part]), std, rtol=1e-8)


def test_measurement_noise_and_names() -> None:
    arrays = random_reduced(np.random.default_rng(5), 3)
    R_diag = np.array([0.01, 0.02, 0.05])
    model = from_reduced(arrays, R_diag)
    np.testing.assert_allclose(model.R, np.diag(R_diag**2))
    assert model.names == ("m0", "m1", "m2")
    named = from_reduced({**arrays, "names": np.array(["x", "y", "z"])}, R_diag)
    assert named.names == ("x", "y", "z")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"M_r": None}, "missing M_r"),
        ({"D_r": np.eye(2)}, "must all be"),
        ({"K_r": np.full((3, 3), np.nan)}, "finite square"),
    ],
)
def test_bad_arrays_are_refused(change: dict, message: str) -> None:
    arrays = random_reduced(np.random.default_rng(6), 3)
    arrays.update(change)
    arrays = {key: value for key, value in arrays.items() if value is not None}
    with pytest.raises(ValueError, match=message):
        from_reduced(arrays, np.full(3, 0.05))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"R_diag": np.zeros(3)},
        {"R_diag": np.full(2, 0.05)},
        {"tau": 0.0},
        {"rate_tau": -1.0},
        {"q_intensity": -1.0},
        {"names": ["a"]},
    ],
)
def test_bad_parameters_are_refused(kwargs: dict) -> None:
    arrays = random_reduced(np.random.default_rng(7), 3)
    kwargs = {"R_diag": np.full(3, 0.05), **kwargs}
    with pytest.raises(ValueError):
        from_reduced(arrays, **kwargs)


def test_model_checks_shapes() -> None:
    with pytest.raises(ValueError, match="A: shape"):
        ContinuousModel(np.eye(2), np.eye(1, 3), np.eye(3), np.eye(1), ("m",), ("q", "qdot", "a"))
