"""Radial-basis networks from correlation scores V(t) to motor observations Y(t) (paper §3.1).

The paper interpolates "from vision scores to motor observations, using the Radial Basis
Function method [Poggio & Girosi] with linear basis functions". :class:`RBFNetwork` is that
interpolant,

    Y(v) = Σ_j c_j φ(‖v − v_j‖) + p(v),    φ(r) = r,

with a polynomial tail p of degree ≤ 1 and optional smoothing, fitted and evaluated by
``scipy.interpolate.RBFInterpolator(kernel="linear")``. :class:`LocalNetworks` keeps one
network per template region, so that "local changes in the face ... have local effect in
the interpolation", plus an optional full-face network.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from scipy.interpolate import RBFInterpolator
from scipy.spatial.distance import cdist

from facetrack_cli.interp.regions import FULL_FACE

KERNEL = "linear"
#: A group left out in closed form must leave the tail determined: Rippa's formula needs the
#: system without it to be non-singular, which for distinct points holds exactly when the
#: points left determine the tail. Groups whose removal leaves the tail this much worse
#: conditioned than on all points (1 − σ_max² of their rows of the tail's orthonormal
#: basis, :func:`_weak_tail`) are refitted instead, as a refit defines them.
WEAK_TAIL = 1e-8


def _matrix(a: object, name: str) -> np.ndarray:
    # C order always: the same values in another layout would round differently.
    array = np.ascontiguousarray(a, dtype=np.float64)
    if array.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array (N, d), got shape {array.shape}")
    return array


def _tail_degree(Z: np.ndarray, degree: int) -> tuple[int, str | None]:
    """The highest degree ≤ ``degree`` whose polynomial tail the points Z (n, d) determine.

    A degree-1 tail has d + 1 coefficients and needs d + 1 affinely independent points;
    the rank is checked on the domain scipy itself solves in (each coordinate shifted and
    scaled to [−1, 1]). A degree-0 tail (a constant) is always solvable for distinct
    points: the linear kernel is conditionally positive definite of order 1, so degree −1
    (no tail) is never needed — and scipy warns against it for this kernel.
    """
    if degree == 0:
        return 0, None
    n, d = Z.shape
    lo, hi = Z.min(axis=0), Z.max(axis=0)
    half = np.where(hi > lo, (hi - lo) / 2.0, 1.0)
    P = np.column_stack([np.ones(n), (Z - (hi + lo) / 2.0) / half])
    rank = int(np.linalg.matrix_rank(P))
    if rank == d + 1:
        return 1, None
    return 0, (
        f"a degree-1 tail over {d} scores needs {d + 1} affinely independent training "
        f"points, these span only {rank}; using a constant (degree-0) tail"
    )


def _weak_tail(tail: np.ndarray, groups: Sequence[np.ndarray]) -> list[bool]:
    """For each group of rows, whether the tail matrix ``tail`` (n, r) without them may no
    longer have full column rank (:data:`WEAK_TAIL`).

    With tail = Q R (Q orthonormal), the rows kept span what they span in Q, and
    Q_keptᵀ Q_kept = I − Q_Gᵀ Q_G: its smallest eigenvalue, 1 − σ_max(Q_G)², is how much
    worse conditioned the tail becomes without G (0: it loses rank).

    >>> tail = np.column_stack([np.ones(4), [0.0, 0.0, 0.0, 1.0]])  # x = 1 at one point
    >>> _weak_tail(tail, [np.array([3]), np.array([0])])
    [True, False]
    """
    Q = np.linalg.qr(tail)[0]
    # σ_max(Q_G)² is the largest eigenvalue of Q_G Q_Gᵀ, taken for all groups of a size at once
    weak = [False] * len(groups)
    sizes = np.array([len(idx) for idx in groups])
    for size in np.unique(sizes):
        which = np.flatnonzero(sizes == size).tolist()
        rows = Q[np.stack([groups[i] for i in which])]  # (g, size, r)
        largest = np.linalg.eigvalsh(rows @ rows.transpose(0, 2, 1))[:, -1]
        for i, top in zip(which, largest.tolist(), strict=True):
            weak[i] = 1.0 - top < WEAK_TAIL
    return weak


class RBFNetwork:
    """Linear-basis RBF interpolation Y = f(V) with a polynomial tail (paper §3.1).

    Parameters
    ----------
    V : array_like, shape (N, d)
        Training score vectors (peak normalized correlations, dimensionless).
    Y : array_like, shape (N, k)
        Motor observations for those frames (muscle activations).
    smoothing : float
        scipy's smoothing: 0 interpolates the training points exactly; larger values trade
        exactness for smoothness (a ridge on the kernel coefficients).
    degree : {1, 0}
        Requested tail degree. Degree 1 (affine tail) falls back to 0 (constant) when the
        training points cannot determine it (fewer than d + 1 affinely independent points);
        :attr:`degree` is the degree used and :attr:`notes` says why.
    standardize : bool
        Scale each score to zero mean and unit standard deviation (over the training
        points) before measuring distances; the shift and scale are kept in :attr:`mean`
        and :attr:`scale` and applied at prediction time. A constant score keeps scale 1.
    solution : mapping of str to ndarray, optional
        The solved system of a network with these points and settings (the
        :data:`SOLUTION` arrays of its :meth:`to_arrays`): restored, not solved again.

    Notes
    -----
    Training points with identical score vectors are merged into one centre whose target
    is their mean and whose smoothing is ``smoothing / m`` for m copies. That is exactly the
    penalized fit on the original points (m equal residuals weigh m times), and it keeps the
    interpolation system non-singular; with ``smoothing=0`` it is the least-squares limit.

    Examples
    --------
    An affine map is reproduced exactly by the degree-1 tail, even outside the examples:

    >>> net = RBFNetwork([[0.0], [1.0], [2.0]], [[1.0], [3.0], [5.0]])
    >>> net.predict([[0.5], [4.0]]).round(9).tolist()
    [[2.0], [9.0]]
    """

    #: The arrays of :meth:`to_arrays` that hold the solved system. Bundles written before
    #: them lack them, and their networks are solved again on load (the same predictions).
    SOLUTION = ("coeffs", "shift", "domain_scale", "tail_degree")

    def __init__(
        self,
        V: object,
        Y: object,
        *,
        smoothing: float = 0.0,
        degree: int = 1,
        standardize: bool = False,
        solution: Mapping[str, np.ndarray] | None = None,
    ) -> None:
        V = _matrix(V, "V")
        Y = _matrix(Y, "Y")
        if V.shape[0] != Y.shape[0]:
            raise ValueError(f"V has {V.shape[0]} rows but Y has {Y.shape[0]}")
        if V.shape[0] == 0:
            raise ValueError("an RBF network needs at least one training point")
        if not (np.isfinite(V).all() and np.isfinite(Y).all()):
            raise ValueError("training scores V and targets Y must be finite")
        if not (np.isfinite(smoothing) and smoothing >= 0):
            raise ValueError(f"smoothing must be finite and >= 0, got {smoothing}")
        if degree not in (0, 1):
            raise ValueError(f"degree must be 0 or 1 for the linear kernel, got {degree}")
        self.V = V
        self.Y = Y
        self.smoothing = float(smoothing)
        self.requested_degree = int(degree)
        self.standardize = bool(standardize)
        if self.standardize:
            self.mean = V.mean(axis=0)
            self.scale = np.where(np.ptp(V, axis=0) > 0, V.std(axis=0), 1.0)
        else:
            self.mean = np.zeros(V.shape[1])
            self.scale = np.ones(V.shape[1])
        centres, targets, counts = self._centres()
        if solution is not None and self._restore(centres, targets, counts, solution):
            return
        self.degree, why = _tail_degree(centres, self.requested_degree)
        self._set_notes(len(counts), why)
        # solved when first needed: of the candidates :func:`select_smoothing` weighs, only
        # the one chosen predicts (their leave-one-out residuals are in closed form)
        self._unsolved: tuple[np.ndarray, np.ndarray, np.ndarray] | None = \
            (centres, targets, counts)

    @property
    def _interpolator(self) -> RBFInterpolator:
        """scipy's interpolant of the distinct centres, solved on first use."""
        if self._unsolved is not None:
            centres, targets, counts = self._unsolved
            self._solved = RBFInterpolator(centres, targets, kernel=KERNEL, degree=self.degree,
                                           smoothing=self.smoothing / counts)
            self._unsolved = None
        return self._solved

    def _centres(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The distinct training points as the kernel sees them (P, d), their mean targets
        (P, k) and multiplicities (P,); sets ``_Z``, ``_merged`` (with duplicates: those
        three and each point's centre, for the leave-one-out residuals; else None) and the
        empty LOO cache."""
        Z = (self.V - self.mean) / self.scale
        centres, inverse, counts = np.unique(
            Z, axis=0, return_inverse=True, return_counts=True
        )
        inverse = inverse.reshape(-1)
        targets = np.zeros((centres.shape[0], self.Y.shape[1]))
        np.add.at(targets, inverse, self.Y)
        targets /= counts[:, None]
        self._Z = Z  # the training points as the kernel sees them, in training order
        self._merged = (centres, targets, counts, inverse) \
            if self.V.shape[0] > centres.shape[0] else None
        # leave-one-out residuals by grouping (None: each point alone), computed once each:
        # train asks for a network's grouped residuals to choose its smoothing and again for
        # the error it reports
        self._loo_residuals: dict[bytes | None, np.ndarray] = {}
        return centres, targets, counts

    def _set_notes(self, n_centres: int, why: str | None) -> None:
        """:attr:`notes`: the duplicates merged into ``n_centres`` centres, and ``why`` the
        tail degree fell back (None: it did not)."""
        notes = []
        merged = self.V.shape[0] - n_centres
        if merged:
            notes.append(
                f"merged {merged} duplicate training point(s) (targets averaged, "
                "smoothing divided by multiplicity)"
            )
        if why:
            notes.append(why)
        self.notes: tuple[str, ...] = tuple(notes)

    @property
    def n_inputs(self) -> int:
        """d, the length of a score vector."""
        return int(self.V.shape[1])

    @property
    def n_outputs(self) -> int:
        """k, the number of motor observations."""
        return int(self.Y.shape[1])

    def predict(self, V: object) -> np.ndarray:
        """Motor observations Y for score vectors V.

        Parameters
        ----------
        V : array_like, shape (n, d)
            Score vectors; a row containing NaN gives a NaN row.

        Returns
        -------
        ndarray, shape (n, k)
        """
        V = _matrix(V, "V")
        if V.shape[1] != self.n_inputs:
            raise ValueError(f"V must have {self.n_inputs} columns, got {V.shape[1]}")
        if V.shape[0] == 0:
            return np.empty((0, self.n_outputs))
        result: np.ndarray = self._interpolator((V - self.mean) / self.scale)
        return result

    def loo_residuals(self, groups: object = None) -> np.ndarray:
        """Leave-one-out residuals Y_i − f₋ᵢ(V_i), shape (N, k).

        f₋ᵢ is the network fitted with the same settings on all training points but i, so
        this is the exact leave-one-out error. With ``groups`` (an (N,) label per point),
        every point of a group is left out together: the error of a labeled frame whose
        degraded copies also train the network, which leaving out one copy would hide.

        It is computed in closed form (Rippa 1999): with M the interpolation system
        [[Φ + S, P], [Pᵀ, 0]] and α = M⁻¹[Y; 0] its solution, the residuals of the points
        G left out together are ((M⁻¹)_GG)⁻¹ α_G — one factorization instead of N refits.
        The standardization (:attr:`mean`, :attr:`scale`) and the tail degree are those of
        the whole training set. With duplicates merged, the system is the merged one (a
        centre's smoothing divided by its copies), and a group that holds every copy of its
        centres leaves those centres out in closed form; a group that leaves copies of one
        behind changes that centre's target and smoothing, and is refitted. So is a group
        whose points are the only ones to vary some direction of the scores
        (:data:`WEAK_TAIL`): without them the system is singular, and the refit has a
        constant tail. With a single training point there is nothing to predict from: all
        NaN.
        """
        label = None if groups is None else np.asarray(groups).reshape(-1)
        if label is not None and label.shape != (self.V.shape[0],):
            raise ValueError(f"groups must have one label per training point ({self.V.shape[0]})")
        key = None if label is None else label.dtype.str.encode() + label.tobytes()
        if key in self._loo_residuals:
            return self._loo_residuals[key]
        N = self.V.shape[0]
        residuals = np.full(self.Y.shape, np.nan)
        if label is None:
            label = np.arange(N)
        if np.unique(label).size > 1:
            residuals = self._closed_form_residuals(label)
        self._loo_residuals[key] = residuals
        return residuals

    def _system(self, Z: np.ndarray, smoothing: np.ndarray) -> np.ndarray:
        """The interpolation matrix M that scipy solves on the distinct points ``Z``, with
        ``smoothing`` per point."""
        n = Z.shape[0]
        lo, hi = Z.min(axis=0), Z.max(axis=0)
        half = np.where(hi > lo, (hi - lo) / 2.0, 1.0)
        P = np.ones((n, 1)) if self.degree == 0 else \
            np.column_stack([np.ones(n), (Z - (hi + lo) / 2.0) / half])
        r = P.shape[1]
        M = np.zeros((n + r, n + r))
        M[:n, :n] = -cdist(Z, Z)  # scipy's linear kernel, φ(r) = −r
        M[np.arange(n), np.arange(n)] += smoothing
        M[:n, n:] = P
        M[n:, :n] = P.T
        return M

    def _closed_form_residuals(self, label: np.ndarray) -> np.ndarray:
        """:meth:`loo_residuals` by Rippa's formula on the system of the distinct points
        (the merged centres where there are duplicates, else the training points in their
        order); a group that leaves copies of a centre behind, or whose removal leaves the
        tail undetermined, is refitted."""
        n = self.V.shape[0]
        distinct: tuple[np.ndarray, ...] = self._merged if self._merged is not None \
            else (self._Z, self.Y, np.ones(n), np.arange(n))
        centres, targets, counts, inverse = distinct
        P = len(centres)
        matrix = self._system(centres, self.smoothing / counts)
        system = np.linalg.inv(matrix)
        alpha = system[:, :P] @ targets
        residuals = np.empty_like(self.Y)
        names = np.unique(label)
        owners = [np.unique(inverse[label == g]) for g in names]
        weak = _weak_tail(matrix[:P, P:], owners)
        refit = []
        for g, own, undetermined in zip(names, owners, weak, strict=True):
            idx = np.flatnonzero(label == g)
            # copies of a centre stay behind, or the centres left do not determine the tail
            if undetermined or counts[own].sum() != idx.size:
                refit.append(g)
                continue
            # the centres' residuals (mean target − f₋G), then each copy's own target
            e = np.linalg.solve(system[np.ix_(own, own)], alpha[own])
            residuals[idx] = self.Y[idx] - targets[inverse[idx]] \
                + e[np.searchsorted(own, inverse[idx])]
        if refit:
            self._refit_into(residuals, label, refit)
        return residuals

    def _refit_into(self, residuals: np.ndarray, label: np.ndarray,
                    groups: Sequence[object]) -> None:
        """Leave-group-out residuals of ``groups`` into ``residuals`` by refitting without
        each (its own tail degree: a constant where the points left cannot determine more)."""
        for g in groups:
            keep = label != g
            refit = RBFNetwork(self.V[keep], self.Y[keep], smoothing=self.smoothing,
                               degree=self.requested_degree, standardize=self.standardize)
            residuals[~keep] = self.Y[~keep] - refit.predict(self.V[~keep])

    def loo_error(self) -> np.ndarray:
        """Leave-one-out RMS error per output, sqrt(mean_i (Y_i − f₋ᵢ(V_i))²), shape (k,).

        The filter uses its square as the measurement noise variance of each observation.
        """
        residuals = self.loo_residuals()
        if residuals.shape[0] < 2:
            return np.full(self.n_outputs, np.nan)
        error: np.ndarray = np.sqrt(np.mean(residuals**2, axis=0))
        return error

    def _restore(self, centres: np.ndarray, targets: np.ndarray, counts: np.ndarray,
                 solution: Mapping[str, np.ndarray]) -> bool:
        """The interpolant from its solved system (:data:`SOLUTION` arrays of
        :meth:`to_arrays`) rather than solving it again: scipy's own state (its pickle
        layout), so that predictions are bit for bit those of the network saved.

        Returns False, having set nothing, under a scipy whose RBFInterpolator does not
        define that state (older releases): the caller then solves the system again.
        """
        degree = int(solution["tail_degree"])
        # in the layout it was solved in (LAPACK's column-major): another would round the
        # products differently
        coeffs = np.asarray(solution["coeffs"], dtype=np.float64)
        shift = np.asarray(solution["shift"], dtype=np.float64)
        domain = np.asarray(solution["domain_scale"], dtype=np.float64)
        P, d = centres.shape
        if degree not in (0, 1) or degree > self.requested_degree:
            raise ValueError(f"RBF tail degree {degree} for a requested {self.requested_degree}")
        # the tail's monomials, in scipy's order: the constant, then each score (degree 1)
        powers = np.zeros((1, d), np.int64) if degree == 0 else \
            np.vstack([np.zeros((1, d), np.int64), np.eye(d, dtype=np.int64)])
        if coeffs.shape != (P + len(powers), targets.shape[1]) \
                or shift.shape != (d,) or domain.shape != (d,):
            raise ValueError("RBF solution arrays do not match the training points")
        if "__setstate__" not in vars(RBFInterpolator):
            return False
        self.degree = degree
        self._set_notes(P, None if degree == self.requested_degree else
                        "a degree-1 tail needs affinely independent training points; "
                        "using a constant (degree-0) tail")
        interpolator = RBFInterpolator.__new__(RBFInterpolator)
        interpolator.__setstate__((
            (centres, targets, targets.shape[1:], targets.dtype, None,
             self.smoothing / counts, KERNEL, 1.0, powers),
            (shift, domain, coeffs)))
        self._solved, self._unsolved = interpolator, None
        return True

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Training points, targets and settings as numeric arrays, and the solved system
        (:data:`SOLUTION`), which loading restores instead of solving it again (a views
        model has dozens of networks)."""
        _, (shift, domain, coeffs) = self._interpolator.__getstate__()
        return {
            "V": self.V.copy(),
            "Y": self.Y.copy(),
            "smoothing": np.array(self.smoothing),
            "degree": np.array(self.requested_degree, dtype=np.int64),
            "standardize": np.array(int(self.standardize), dtype=np.int64),
            "coeffs": np.array(coeffs, dtype=np.float64),
            "shift": np.array(shift, dtype=np.float64),
            "domain_scale": np.array(domain, dtype=np.float64),
            "tail_degree": np.array(self.degree, dtype=np.int64),
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> RBFNetwork:
        """Rebuild a network from :meth:`to_arrays` output (same predictions): its solved
        system restored where the arrays hold it, else solved again."""
        missing = [key for key in ("V", "Y", "smoothing", "degree", "standardize")
                   if key not in arrays]
        if missing:
            raise ValueError(f"RBF network arrays lack {', '.join(missing)}")
        solved = [key for key in cls.SOLUTION if key in arrays]
        if solved and len(solved) < len(cls.SOLUTION):
            raise ValueError(f"RBF network arrays hold {', '.join(solved)} of its solution only")
        return cls(
            arrays["V"],
            arrays["Y"],
            smoothing=float(arrays["smoothing"]),
            degree=int(arrays["degree"]),
            standardize=bool(int(arrays["standardize"])),
            solution={key: arrays[key] for key in solved} if solved else None,
        )


def select_smoothing(
    V: np.ndarray,
    Y: np.ndarray,
    smoothing: float | Sequence[float],
    groups: object = None,
    **settings: object,
) -> RBFNetwork:
    """The network of the candidate smoothing with the smallest leave-one-out error.

    The error is the mean squared (group) leave-one-out residual over every output
    (:meth:`RBFNetwork.loo_residuals`, closed form, so each candidate costs one
    factorization); ties go to the first candidate. A single value is simply used.

    Parameters
    ----------
    V, Y : arrays (N, d) and (N, k)
    smoothing : float or sequence of float
        Candidates, each ≥ 0.
    groups : array_like (N,), optional
        Points left out together.
    **settings
        ``degree`` and ``standardize`` of :class:`RBFNetwork`.

    Examples
    --------
    Noisy samples of a line are fitted better with smoothing than interpolated exactly:

    >>> rng = np.random.default_rng(0)
    >>> v = rng.uniform(size=(40, 1))
    >>> net = select_smoothing(v, 2 * v + rng.normal(0, 0.1, (40, 1)), [0.0, 0.1, 1.0])
    >>> net.smoothing > 0
    True
    """
    candidates = [float(v) for v in np.atleast_1d(np.asarray(smoothing, dtype=np.float64))]
    if not candidates:
        raise ValueError("smoothing: no candidate values")
    best: tuple[float, RBFNetwork] | None = None
    for value in candidates:
        net = RBFNetwork(V, Y, smoothing=value, **settings)  # type: ignore[arg-type]
        if len(candidates) == 1:
            return net
        score = float(np.nanmean(net.loo_residuals(groups) ** 2))
        if best is None or score < best[0]:
            best = (score, net)
    assert best is not None
    return best[1]


class LocalNetworks:
    """One RBF network per template region, plus an optional full-face network.

    Each region network maps that region's template scores to that region's muscles (the
    region map); the full-face network (templates of region ``"face"``) maps the full-face
    scores to every muscle.

    Combination rule, per muscle m (fixed weights, so the result is linear in the
    networks' outputs):

    * local(m) = mean of the region networks that output m (gaze_x: eye_l and eye_r);
    * Y_m = ½ local(m) + ½ full(m) where both exist, otherwise whichever exists.

    A change in the mouth scores therefore moves only mouth muscles (and nothing through
    the full-face network, whose inputs are the full-face scores). All networks are
    trained on the same N labeled frames, so the leave-one-out residual of the combination
    is the same weighted sum of the networks' leave-one-out residuals, exactly.

    Parameters
    ----------
    muscle_names : sequence of str
        The k outputs, in order.
    networks : mapping of str to (RBFNetwork, inputs, outputs)
        Per region: the network, the columns of the score vector it reads (int array) and
        the muscles it writes (int indices into ``muscle_names``).
    n_scores : int
        Length T of the full score vector V(t).
    notes : sequence of str
        Remarks from training, kept in :attr:`notes` with each network's own notes.
    """

    def __init__(
        self,
        muscle_names: Sequence[str],
        networks: Mapping[str, tuple[RBFNetwork, np.ndarray, np.ndarray]],
        n_scores: int,
        notes: Sequence[str] = (),
    ) -> None:
        self.muscle_names = list(muscle_names)
        self.n_scores = int(n_scores)
        # A canonical order (full face last) makes the sums below, and so the predictions,
        # independent of the order the networks were handed in.
        self.networks = {
            region: (net, np.asarray(inputs, dtype=np.int64), np.asarray(outputs, dtype=np.int64))
            for region, (net, inputs, outputs) in sorted(
                networks.items(), key=lambda item: (item[0] == FULL_FACE, item[0])
            )
        }
        k = len(self.muscle_names)
        local_count = np.zeros(k)
        has_full = np.zeros(k, dtype=bool)
        for region, (net, inputs, outputs) in self.networks.items():
            if net.n_inputs != inputs.size or net.n_outputs != outputs.size:
                raise ValueError(f"network {region!r} does not match its wiring")
            if inputs.size and (inputs.min() < 0 or inputs.max() >= self.n_scores):
                raise ValueError(f"network {region!r} reads scores outside 0..{n_scores - 1}")
            if outputs.size and (outputs.min() < 0 or outputs.max() >= k):
                raise ValueError(f"network {region!r} writes muscles outside 0..{k - 1}")
            if region == FULL_FACE:
                has_full[outputs] = True
            else:
                local_count[outputs] += 1
        uncovered = [m for m, n, f in zip(self.muscle_names, local_count, has_full, strict=True)
                     if n == 0 and not f]
        if uncovered:
            raise ValueError(f"no network drives muscle(s) {', '.join(uncovered)}")
        local_share = np.where(has_full, 0.5, 1.0)
        self._weights: dict[str, np.ndarray] = {}
        for region, (_, _, outputs) in self.networks.items():
            if region == FULL_FACE:
                weight = np.where(local_count[outputs] > 0, 0.5, 1.0)
            else:
                weight = local_share[outputs] / local_count[outputs]
            self._weights[region] = weight
        self.notes = tuple(notes) + tuple(
            f"{region}: {note}" for region, (net, _, _) in self.networks.items()
            for note in net.notes
        )

    @classmethod
    def fit(
        cls,
        V: object,
        Y: object,
        *,
        template_regions: Sequence[str],
        muscle_names: Sequence[str],
        region_map: Mapping[str, Sequence[str]],
        smoothing: float | Sequence[float] = 0.0,
        degree: int = 1,
        standardize: bool = False,
        groups: object = None,
    ) -> LocalNetworks:
        """Train the region networks (and the full-face one if there are face templates).

        Parameters
        ----------
        V : array_like, shape (N, T)
            Scores of every template on each labeled frame.
        Y : array_like, shape (N, k)
            Labeled activations, columns in ``muscle_names`` order.
        template_regions : sequence of str, length T
            Region of each template: a region-map key, or ``"face"`` for full-face ones.
        muscle_names : sequence of str, length k
        region_map : mapping of str to sequence of str
            Region → muscles (:data:`~facetrack_cli.interp.regions.DEFAULT_REGION_MAP`).
        smoothing : float or sequence of float
            As for :class:`RBFNetwork`; given several values, each network takes the one
            with the smallest leave-one-out error (:func:`select_smoothing`).
        degree, standardize
            As for :class:`RBFNetwork`, shared by every network.
        groups : array_like, shape (N,), optional
            Points left out together by the leave-one-out selection (a labeled frame and
            its degraded copies); each point alone by default.

        Templates of a region that the map does not list feed no network (noted in
        :attr:`notes`); a muscle that no network drives is a ValueError.
        """
        V = _matrix(V, "V")
        Y = _matrix(Y, "Y")
        regions = np.asarray(list(template_regions), dtype=object)
        if regions.size != V.shape[1]:
            raise ValueError(f"{regions.size} template regions for {V.shape[1]} score columns")
        if Y.shape[1] != len(muscle_names):
            raise ValueError(f"Y has {Y.shape[1]} columns for {len(muscle_names)} muscles")
        index = {name: i for i, name in enumerate(muscle_names)}
        wiring: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for region, muscles in region_map.items():
            unknown = [m for m in muscles if m not in index]
            if unknown:
                raise ValueError(f"region {region!r}: unknown muscle(s) {', '.join(unknown)}")
            inputs = np.flatnonzero(regions == region)
            if inputs.size:
                wiring[region] = (inputs, np.array([index[m] for m in muscles], dtype=np.int64))
        full_inputs = np.flatnonzero(regions == FULL_FACE)
        if full_inputs.size:
            wiring[FULL_FACE] = (full_inputs, np.arange(len(muscle_names)))
        unused = sorted(set(regions.tolist()) - set(wiring))
        notes = [f"templates of region {r!r} feed no network (not in the region map)"
                 for r in unused]
        networks = {}
        for region, (inputs, outputs) in wiring.items():
            net = select_smoothing(V[:, inputs], Y[:, outputs], smoothing, groups,
                                   degree=degree, standardize=standardize)
            networks[region] = (net, inputs, outputs)
        return cls(muscle_names, networks, V.shape[1], notes)

    @property
    def regions(self) -> list[str]:
        """Names of the networks (template regions), full-face last if present."""
        return list(self.networks)

    def _combine(self, parts: Mapping[str, np.ndarray], n: int) -> np.ndarray:
        out = np.zeros((n, len(self.muscle_names)))
        for region, (_, _, outputs) in self.networks.items():
            out[:, outputs] += self._weights[region] * parts[region]
        return out

    def predict(self, V: object) -> np.ndarray:
        """Motor observations Y(t) for full score vectors V(t).

        Parameters
        ----------
        V : array_like, shape (n, T)

        Returns
        -------
        ndarray, shape (n, k), columns in :attr:`muscle_names` order.
        """
        V = _matrix(V, "V")
        if V.shape[1] != self.n_scores:
            raise ValueError(f"V must have {self.n_scores} columns, got {V.shape[1]}")
        parts = {region: net.predict(V[:, inputs])
                 for region, (net, inputs, _) in self.networks.items()}
        return self._combine(parts, V.shape[0])

    def loo_error(self, groups: object = None, rows: object = None) -> np.ndarray:
        """Leave-one-out RMS error of the combined output per muscle, shape (k,).

        ``groups`` as for :meth:`RBFNetwork.loo_residuals`; ``rows`` (indices or a mask)
        picks the training points the error is averaged over (all by default).
        """
        parts = {region: net.loo_residuals(groups)
                 for region, (net, _, _) in self.networks.items()}
        n = next(iter(parts.values())).shape[0]
        residuals = self._combine(parts, n)
        if rows is not None:
            residuals = residuals[np.asarray(rows)]
        if residuals.shape[0] < 2 or np.isnan(residuals).all():
            return np.full(len(self.muscle_names), np.nan)
        error: np.ndarray = np.sqrt(np.mean(residuals**2, axis=0))
        return error

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Numeric arrays: ``<region>.<key>`` per network (its :meth:`RBFNetwork.to_arrays`
        plus ``inputs`` and ``outputs`` indices) and ``n_scores``."""
        arrays = {"n_scores": np.array(self.n_scores, dtype=np.int64)}
        for region, (net, inputs, outputs) in self.networks.items():
            for key, value in net.to_arrays().items():
                arrays[f"{region}.{key}"] = value
            arrays[f"{region}.inputs"] = inputs.copy()
            arrays[f"{region}.outputs"] = outputs.copy()
        return arrays

    @classmethod
    def from_arrays(
        cls, muscle_names: Sequence[str], arrays: Mapping[str, np.ndarray]
    ) -> LocalNetworks:
        """Rebuild from :meth:`to_arrays` output and the muscle names (same predictions)."""
        if "n_scores" not in arrays:
            raise ValueError("local network arrays lack n_scores")
        grouped: dict[str, dict[str, np.ndarray]] = {}
        for key, value in arrays.items():
            if "." in key:
                region, field = key.split(".", 1)
                grouped.setdefault(region, {})[field] = value
        networks = {}
        for region, fields in grouped.items():
            if "inputs" not in fields or "outputs" not in fields:
                raise ValueError(f"network {region!r} lacks its inputs/outputs arrays")
            networks[region] = (RBFNetwork.from_arrays(fields), fields["inputs"],
                                fields["outputs"])
        return cls(muscle_names, networks, int(arrays["n_scores"]))
