"""Bounded least squares on the normal equations: a primal active-set method.

The analysis solves, per Gauss–Newton step, ``min ½ xᵀH x + gᵀx`` subject to ``lo ≤ x ≤ hi``
for a few dozen unknowns (muscle activations in [0, 1], head motion and lighting unbounded),
with H = JᵀWJ already formed from thousands of pixels. Working on the small system H, not on
J, keeps the cost independent of the pixel count; the active-set method (Nocedal & Wright,
*Numerical Optimization*, §16.5) is exact after finitely many steps for a positive definite H
and needs only a few here, since the previous step's bounds are a good first guess.
``scipy.optimize.lsq_linear`` solves the same problem from J and b (its test oracle).
"""

from __future__ import annotations

import numpy as np


def box_qp(
    H: np.ndarray,
    g: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    x0: np.ndarray | None = None,
    max_steps: int | None = None,
) -> np.ndarray:
    """The minimizer of ½ xᵀH x + gᵀx with lo ≤ x ≤ hi.

    Parameters
    ----------
    H : (n, n) array
        Symmetric positive definite.
    g : (n,) array
    lo, hi : (n,) arrays
        Bounds, ``lo ≤ hi``; ``-inf`` / ``inf`` for unbounded coordinates.
    x0 : (n,) array, optional
        A first guess (clipped into the box); coordinates on a bound start held there.
    max_steps : int, optional
        Limit on active-set changes (default ``4 n + 10``, far more than needed).

    Returns
    -------
    (n,) array
        The solution (within the box to rounding).

    Examples
    --------
    >>> H, g = np.eye(2), np.array([-2.0, 0.5])
    >>> box_qp(H, g, np.zeros(2), np.ones(2)).tolist()
    [1.0, 0.0]
    """
    H = np.asarray(H, dtype=np.float64)
    g = np.asarray(g, dtype=np.float64)
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    n = g.shape[0]
    if H.shape != (n, n) or lo.shape != (n,) or hi.shape != (n,):
        raise ValueError(f"box_qp: H {H.shape}, g {g.shape}, lo {lo.shape}, hi {hi.shape}")
    if np.any(lo > hi):
        raise ValueError("box_qp: a lower bound exceeds its upper bound")
    x = np.zeros(n) if x0 is None else np.asarray(x0, dtype=np.float64).copy()
    x = np.clip(x, lo, hi)
    # held: -1 at the lower bound, +1 at the upper, 0 free
    held = np.where(x <= lo, -1, np.where(x >= hi, 1, 0))
    held[lo == hi] = -1
    for _ in range(max_steps if max_steps is not None else 4 * n + 10):
        free = held == 0
        x_new = x.copy()
        if free.any():
            rhs = -(g[free] + H[np.ix_(free, ~free)] @ x[~free])
            x_new[free] = np.linalg.solve(H[np.ix_(free, free)], rhs)
        outside = free & ((x_new < lo) | (x_new > hi))
        if outside.any():
            # step from x toward x_new until the first free coordinate meets its bound
            d = x_new - x
            with np.errstate(divide="ignore", invalid="ignore"):
                limit = np.where(d < 0, (lo - x) / d, np.where(d > 0, (hi - x) / d, np.inf))
            limit = np.where(outside, limit, np.inf)
            j = int(np.argmin(limit))
            x = x + max(0.0, min(1.0, float(limit[j]))) * d
            x[j] = lo[j] if d[j] < 0 else hi[j]
            held[j] = -1 if d[j] < 0 else 1
            continue
        x = x_new
        # KKT: a coordinate held at its lower bound needs a gradient ≥ 0, at the upper ≤ 0
        grad = H @ x + g
        wrong = np.where(held < 0, -grad, np.where(held > 0, grad, 0.0))
        wrong[lo == hi] = 0.0
        j = int(np.argmax(wrong))
        if wrong[j] <= 1e-12 * (1.0 + np.abs(g).max()):
            return np.clip(x, lo, hi)
        held[j] = 0
    raise RuntimeError("box_qp: the active set did not settle (is H positive definite?)")


def bounded_lstsq(A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """argmin |A x − b|² with lo ≤ x ≤ hi, through the normal equations (:func:`box_qp`).

    ``A`` (m, n) needs full column rank; the result is ``lsq_linear(A, b, (lo, hi))``'s.
    """
    A = np.asarray(A, dtype=np.float64)
    return box_qp(A.T @ A, -(A.T @ np.asarray(b, dtype=np.float64)), lo, hi)
