"""The box-constrained QP of each Gauss–Newton step, against scipy's bounded least squares."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from facetrack_cli.flow.bounded import bounded_lstsq, box_qp


def _problem(rng: np.random.Generator, m: int, n: int) -> tuple[np.ndarray, ...]:
    A = rng.normal(size=(m, n)) * rng.uniform(0.1, 10.0, size=n)  # unequal column scales
    b = rng.normal(size=m) * 3.0
    lo = np.where(rng.random(n) < 0.7, rng.uniform(-1.0, 0.0, size=n), -np.inf)
    hi = np.where(rng.random(n) < 0.7, rng.uniform(0.0, 1.0, size=n), np.inf)
    return A, b, lo, hi


@pytest.mark.parametrize("seed", range(200))
def test_box_qp_is_the_bounded_least_squares_minimizer(seed: int) -> None:
    rng = np.random.default_rng(seed)
    A, b, lo, hi = _problem(rng, int(rng.integers(12, 40)), int(rng.integers(1, 12)))
    ours = box_qp(A.T @ A, -A.T @ b, lo, hi, np.zeros(A.shape[1]))
    theirs = lsq_linear(A, b, bounds=(lo, hi), method="bvls", tol=1e-12).x
    assert np.all(ours >= lo - 1e-12) and np.all(ours <= hi + 1e-12)
    cost = lambda x: float(np.sum((A @ x - b) ** 2))  # noqa: E731
    assert cost(ours) <= cost(theirs) * (1 + 1e-9) + 1e-12
    np.testing.assert_allclose(ours, theirs, atol=1e-7 * (1 + np.abs(theirs).max()))


def test_bounded_lstsq_matches_lsq_linear_with_active_bounds() -> None:
    rng = np.random.default_rng(7)
    A = rng.normal(size=(30, 6))
    x_true = np.array([1.5, -0.5, 0.2, 0.8, -2.0, 0.0])
    b = A @ x_true
    lo, hi = np.zeros(6), np.ones(6)
    ours = bounded_lstsq(A, b, lo, hi)
    theirs = lsq_linear(A, b, bounds=(lo, hi), method="bvls", tol=1e-12).x
    np.testing.assert_allclose(ours, theirs, atol=1e-9)
    assert np.isclose(ours, lo).any() and np.isclose(ours, hi).any()  # bounds are active


def test_unconstrained_problem_is_the_normal_equations_solution() -> None:
    rng = np.random.default_rng(3)
    A, b = rng.normal(size=(20, 5)), rng.normal(size=20)
    inf = np.full(5, np.inf)
    np.testing.assert_allclose(box_qp(A.T @ A, -A.T @ b, -inf, inf, np.zeros(5)),
                               np.linalg.lstsq(A, b, rcond=None)[0], atol=1e-10)


def test_inconsistent_bounds_are_refused() -> None:
    with pytest.raises(ValueError, match="lo"):
        box_qp(np.eye(2), np.zeros(2), np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.zeros(2))
