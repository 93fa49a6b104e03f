"""RBF networks against scipy's RBFInterpolator and closed-form invariants."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from scipy.interpolate import RBFInterpolator

from facetrack_cli.interp.rbf import LocalNetworks, RBFNetwork
from facetrack_cli.interp.regions import DEFAULT_REGION_MAP

# The contract's muscle order (facetrack_cli.fem.muscles.MUSCLE_NAMES).
MUSCLES = [
    "frontalis_inner_l", "frontalis_inner_r", "frontalis_outer_l", "frontalis_outer_r",
    "corrugator_l", "corrugator_r", "orbicularis_oculi_l", "orbicularis_oculi_r",
    "levator_labii_l", "levator_labii_r", "zygomatic_major_l", "zygomatic_major_r",
    "depressor_anguli_l", "depressor_anguli_r", "orbicularis_oris", "jaw_open", "gaze_x",
]
LOCAL_TEMPLATES = ["brows", "brows", "eye_l", "eye_l", "eye_r", "eye_r", "mouth", "mouth", "mouth"]


def scores(rng: np.random.Generator, n: int, d: int) -> np.ndarray:
    return rng.uniform(-1.0, 1.0, size=(n, d))


@pytest.mark.parametrize("smoothing", [0.0, 0.05])
def test_same_predictions_as_scipy(smoothing: float) -> None:
    rng = np.random.default_rng(1)
    V, Y, V_new = scores(rng, 30, 4), rng.normal(size=(30, 3)), scores(rng, 50, 4)
    net = RBFNetwork(V, Y, smoothing=smoothing)
    oracle = RBFInterpolator(V, Y, kernel="linear", degree=1, smoothing=smoothing)
    np.testing.assert_allclose(net.predict(V_new), oracle(V_new), rtol=1e-9, atol=1e-10)
    assert net.degree == 1 and net.notes == ()


def test_standardized_network_is_scipy_on_standardized_scores() -> None:
    rng = np.random.default_rng(2)
    V = scores(rng, 25, 3) * np.array([1.0, 10.0, 0.01]) + np.array([0.0, 5.0, -1.0])
    Y, V_new = rng.normal(size=(25, 2)), scores(rng, 10, 3)
    net = RBFNetwork(V, Y, smoothing=0.01, standardize=True)
    mean, std = V.mean(axis=0), V.std(axis=0)
    oracle = RBFInterpolator((V - mean) / std, Y, kernel="linear", degree=1, smoothing=0.01)
    np.testing.assert_allclose(net.predict(V_new), oracle((V_new - mean) / std), atol=1e-10)
    np.testing.assert_allclose(net.mean, mean)
    np.testing.assert_allclose(net.scale, std)


def test_reproduces_training_points_without_smoothing() -> None:
    rng = np.random.default_rng(3)
    V, Y = scores(rng, 40, 5), rng.normal(size=(40, 4))
    np.testing.assert_allclose(RBFNetwork(V, Y).predict(V), Y, atol=1e-9)


@pytest.mark.parametrize("smoothing", [0.0, 1.0])
def test_affine_function_reproduced_by_the_degree_one_tail(smoothing: float) -> None:
    rng = np.random.default_rng(4)
    A, b = rng.normal(size=(3, 2)), rng.normal(size=2)
    V = scores(rng, 20, 3)
    far = scores(rng, 30, 3) * 5.0  # well outside the training points' hull
    net = RBFNetwork(V, V @ A + b, smoothing=smoothing)
    np.testing.assert_allclose(net.predict(far), far @ A + b, atol=1e-8)


@pytest.mark.parametrize("smoothing", [0.0, 0.1])
def test_leave_one_out_equals_brute_force_refits(smoothing: float) -> None:
    rng = np.random.default_rng(5)
    V, Y = scores(rng, 15, 3), rng.normal(size=(15, 2))
    residuals = np.empty_like(Y)
    for i in range(len(V)):
        rest = np.arange(len(V)) != i
        refit = RBFInterpolator(V[rest], Y[rest], kernel="linear", degree=1, smoothing=smoothing)
        residuals[i] = Y[i] - refit(V[i : i + 1])[0]
    net = RBFNetwork(V, Y, smoothing=smoothing)
    np.testing.assert_allclose(net.loo_residuals(), residuals, atol=1e-9)
    np.testing.assert_allclose(net.loo_error(), np.sqrt(np.mean(residuals**2, axis=0)), atol=1e-9)


@pytest.mark.parametrize("smoothing", [0.0, 0.1])
def test_leave_group_out_equals_brute_force_refits(smoothing: float) -> None:
    # frames and their degraded copies (3 per group) are left out together
    rng = np.random.default_rng(21)
    V, Y = scores(rng, 18, 3), rng.normal(size=(18, 2))
    groups = np.repeat(np.arange(6), 3)
    residuals = np.empty_like(Y)
    for g in range(6):
        out = groups == g
        refit = RBFInterpolator(V[~out], Y[~out], kernel="linear", degree=1, smoothing=smoothing)
        residuals[out] = Y[out] - refit(V[out])
    net = RBFNetwork(V, Y, smoothing=smoothing)
    np.testing.assert_allclose(net.loo_residuals(groups), residuals, atol=1e-9)
    # the single-point residuals are another quantity, still cached as such
    assert not np.allclose(net.loo_residuals(), residuals)
    with pytest.raises(ValueError, match="one label per training point"):
        net.loo_residuals(groups[:-1])


def test_duplicates_merged_as_the_penalized_fit_on_all_points() -> None:
    rng = np.random.default_rng(6)
    V, Y = scores(rng, 12, 2), rng.normal(size=(12, 1))
    V_dup = np.vstack([V, V[:3]])
    Y_dup = np.vstack([Y, Y[:3] + 1.0])
    V_new = scores(rng, 20, 2)
    # With smoothing scipy solves the duplicated system itself: the merged fit must agree.
    net = RBFNetwork(V_dup, Y_dup, smoothing=0.2)
    oracle = RBFInterpolator(V_dup, Y_dup, kernel="linear", degree=1, smoothing=0.2)
    np.testing.assert_allclose(net.predict(V_new), oracle(V_new), atol=1e-9)
    assert any("merged 3 duplicate" in note for note in net.notes)
    # Without smoothing a duplicated point is interpolated at the mean of its targets.
    exact = RBFNetwork(V_dup, Y_dup)
    np.testing.assert_allclose(exact.predict(V[:3]), Y[:3] + 0.5, atol=1e-9)


def _merged_oracle(V: np.ndarray, Y: np.ndarray, smoothing: float) -> RBFInterpolator:
    """scipy's fit on the points with duplicates: with smoothing, as they are; without, at
    each distinct point the mean of its targets."""
    if smoothing > 0:
        return RBFInterpolator(V, Y, kernel="linear", degree=1, smoothing=smoothing)
    centres, inverse = np.unique(V, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    means = np.array([Y[inverse == c].mean(axis=0) for c in range(len(centres))])
    return RBFInterpolator(centres, means, kernel="linear", degree=1)


@pytest.mark.parametrize("smoothing", [0.0, 0.2])
def test_leave_group_out_with_duplicates_equals_brute_force_refits(smoothing: float) -> None:
    """Groups that hold every copy of a duplicated point, groups that leave a copy behind,
    and groups of distinct points: each left out and scipy refitted on the rest."""
    rng = np.random.default_rng(16)
    V, Y = scores(rng, 30, 2), rng.normal(size=(30, 2))
    # point 0 twice more, in its own group; point 4 (group 1) once more, in group 7
    V_dup, Y_dup = np.vstack([V, V[[0, 0, 4]]]), np.vstack([Y, Y[[0, 0, 4]] + 0.5])
    groups = np.concatenate([np.arange(30) // 3, [0, 0, 7]])
    net = RBFNetwork(V_dup, Y_dup, smoothing=smoothing)
    assert net.notes and "merged 3 duplicate" in net.notes[0]
    residuals = np.empty_like(Y_dup)
    for g in np.unique(groups):
        out = groups == g
        refit = _merged_oracle(V_dup[~out], Y_dup[~out], smoothing)
        residuals[out] = Y_dup[out] - refit(V_dup[out])
    np.testing.assert_allclose(net.loo_residuals(groups), residuals, atol=1e-8)


@pytest.mark.parametrize("duplicate", [False, True])
def test_a_group_whose_removal_leaves_the_tail_undetermined_is_refitted(duplicate: bool) -> None:
    """Oracle: scipy refitted without each group, with a constant tail where numpy's rank
    says the points left cannot determine an affine one. Only group 0 varies the second
    score: without it the affine tail is undetermined and Rippa's formula has a singular
    block (numpy raised LinAlgError on it, or not, by the CPU's rounding)."""
    rng = np.random.default_rng(21)
    V, Y = scores(rng, 12, 2), rng.normal(size=(12, 2))
    V[3:, 1] = 0.0
    groups = np.arange(12) // 3
    if duplicate:  # the merged system's closed form, with a copy inside group 2
        V, Y, groups = np.vstack([V, V[6]]), np.vstack([Y, Y[6] + 0.3]), np.append(groups, 2)
    net = RBFNetwork(V, Y, smoothing=0.1)
    assert net.degree == 1
    expected = np.empty_like(Y)
    for g in np.unique(groups):
        out = groups == g
        kept = V[~out]
        affine = np.linalg.matrix_rank(np.column_stack([np.ones(len(kept)), kept])) == 3
        refit = RBFInterpolator(kept, Y[~out], kernel="linear", degree=1 if affine else 0,
                                smoothing=0.1)
        expected[out] = Y[out] - refit(V[out])
        assert affine == (g != 0)
    np.testing.assert_allclose(net.loo_residuals(groups), expected, atol=1e-8)


def test_too_few_points_for_an_affine_tail_fall_back_to_a_constant() -> None:
    rng = np.random.default_rng(7)
    V, Y, V_new = scores(rng, 3, 4), rng.normal(size=(3, 2)), scores(rng, 5, 4)
    net = RBFNetwork(V, Y)
    assert net.degree == 0 and "degree-0" in net.notes[0]
    oracle = RBFInterpolator(V, Y, kernel="linear", degree=0)
    np.testing.assert_allclose(net.predict(V_new), oracle(V_new), atol=1e-10)
    np.testing.assert_allclose(net.predict(V), Y, atol=1e-10)


def test_affinely_dependent_points_fall_back_to_a_constant() -> None:
    rng = np.random.default_rng(8)
    t = rng.uniform(size=10)
    V = np.column_stack([t, 2.0 * t + 1.0])  # all on one line in 2-D
    net = RBFNetwork(V, rng.normal(size=(10, 1)))
    assert net.degree == 0


def test_a_constant_score_with_standardization_keeps_scale_one() -> None:
    rng = np.random.default_rng(9)
    V = np.column_stack([scores(rng, 10, 1), np.full(10, 0.7)])
    net = RBFNetwork(V, rng.normal(size=(10, 1)), standardize=True)
    assert net.scale[1] == 1.0 and net.degree == 0
    assert np.isfinite(net.predict(V)).all()


def test_single_training_point() -> None:
    net = RBFNetwork([[0.2, 0.4]], [[1.0, -1.0]])
    np.testing.assert_allclose(net.predict([[0.0, 0.0], [5.0, 5.0]]), [[1.0, -1.0]] * 2)
    assert np.isnan(net.loo_error()).all()


def test_nan_scores_give_nan_rows_only() -> None:
    rng = np.random.default_rng(10)
    net = RBFNetwork(scores(rng, 10, 2), rng.normal(size=(10, 2)))
    Y = net.predict([[np.nan, 0.1], [0.1, 0.2]])
    assert np.isnan(Y[0]).all() and np.isfinite(Y[1]).all()


def test_to_arrays_round_trip() -> None:
    rng = np.random.default_rng(11)
    net = RBFNetwork(scores(rng, 20, 3), rng.normal(size=(20, 2)), smoothing=0.3,
                     standardize=True)
    arrays = net.to_arrays()
    assert all(isinstance(a, np.ndarray) and a.dtype.kind in "fiu" for a in arrays.values())
    again = RBFNetwork.from_arrays(arrays)
    V_new = scores(rng, 7, 3)
    np.testing.assert_array_equal(again.predict(V_new), net.predict(V_new))
    np.testing.assert_array_equal(again.loo_error(), net.loo_error())
    with pytest.raises(ValueError, match="smoothing"):
        RBFNetwork.from_arrays({k: v for k, v in arrays.items() if k != "smoothing"})


@pytest.mark.parametrize(("degree", "d"), [(1, 3), (0, 2), (1, 30)])
def test_restored_solution_predicts_as_a_fresh_solve(degree: int, d: int) -> None:
    # (1, 30): 20 points cannot hold an affine tail over 30 scores, the tail falls back to
    # a constant, and the restored network must too; duplicates are merged either way
    rng = np.random.default_rng(12)
    V = scores(rng, 20, d)
    V[5] = V[2]
    Y = rng.normal(size=(20, 2))
    net = RBFNetwork(V, Y, smoothing=0.2, degree=degree, standardize=True)
    arrays = net.to_arrays()
    assert set(RBFNetwork.SOLUTION) <= set(arrays)
    restored = RBFNetwork.from_arrays(arrays)
    solved = RBFNetwork.from_arrays({k: v for k, v in arrays.items()
                                     if k not in RBFNetwork.SOLUTION})  # an older bundle's
    oracle = RBFInterpolator((V - net.mean) / net.scale, Y, kernel="linear",
                             degree=net.degree, smoothing=0.2)
    V_new = scores(rng, 9, d)
    np.testing.assert_array_equal(restored.predict(V_new), solved.predict(V_new))
    np.testing.assert_array_equal(restored.predict(V_new), net.predict(V_new))
    np.testing.assert_allclose(restored.predict(V_new), oracle((V_new - net.mean) / net.scale),
                               rtol=1e-6, atol=1e-8)
    assert restored.degree == solved.degree == net.degree
    assert len(restored.notes) == len(net.notes)
    np.testing.assert_array_equal(restored.loo_error(), solved.loo_error())


def test_a_scipy_without_the_interpolator_state_solves_again(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # the restore sets scipy's pickled state; a release without that state must not get a
    # half-built interpolator but the system solved again, with the same predictions
    rng = np.random.default_rng(14)
    V = scores(rng, 15, 3)
    net = RBFNetwork(V, rng.normal(size=(15, 2)), smoothing=0.1, standardize=True)
    arrays = net.to_arrays()
    monkeypatch.delattr(RBFInterpolator, "__setstate__")
    again = RBFNetwork.from_arrays(arrays)
    V_new = scores(rng, 6, 3)
    np.testing.assert_array_equal(again.predict(V_new), net.predict(V_new))
    assert again.degree == net.degree


def test_solution_that_does_not_fit_the_points_is_refused() -> None:
    rng = np.random.default_rng(13)
    arrays = RBFNetwork(scores(rng, 12, 3), rng.normal(size=(12, 2))).to_arrays()
    with pytest.raises(ValueError, match="do not match"):
        RBFNetwork.from_arrays({**arrays, "coeffs": arrays["coeffs"][:-1]})
    with pytest.raises(ValueError, match="of its solution only"):
        RBFNetwork.from_arrays({k: v for k, v in arrays.items() if k != "shift"})
    with pytest.raises(ValueError, match="tail degree"):
        RBFNetwork.from_arrays({**arrays, "tail_degree": np.array(2)})


@pytest.mark.parametrize(
    ("V", "Y", "kwargs", "message"),
    [
        (np.zeros((3, 2)), np.zeros((4, 1)), {}, "rows"),
        (np.zeros(3), np.zeros((3, 1)), {}, "2-D"),
        (np.zeros((0, 2)), np.zeros((0, 1)), {}, "at least one"),
        (np.array([[np.nan, 0.0]]), np.zeros((1, 1)), {}, "finite"),
        (np.zeros((1, 2)), np.zeros((1, 1)), {"smoothing": -1.0}, "smoothing"),
        (np.zeros((1, 2)), np.zeros((1, 1)), {"degree": -1}, "degree"),
    ],
)
def test_bad_training_data_is_a_value_error(
    V: np.ndarray, Y: np.ndarray, kwargs: dict[str, Any], message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        RBFNetwork(V, Y, **kwargs)


def test_predict_checks_the_score_length() -> None:
    net = RBFNetwork(np.eye(3), np.eye(3))
    with pytest.raises(ValueError, match="3 columns"):
        net.predict(np.zeros((2, 4)))


# --- local networks -------------------------------------------------------------------

def local_data(seed: int, n: int = 20, full: int = 0) -> tuple[np.ndarray, np.ndarray, list[str]]:
    rng = np.random.default_rng(seed)
    regions = LOCAL_TEMPLATES + ["face"] * full
    return scores(rng, n, len(regions)), rng.uniform(0, 1, size=(n, len(MUSCLES))), regions


def fit_local(V: np.ndarray, Y: np.ndarray, regions: list[str], **kwargs: object) -> LocalNetworks:
    return LocalNetworks.fit(V, Y, template_regions=regions, muscle_names=MUSCLES,
                             region_map=DEFAULT_REGION_MAP, **kwargs)  # type: ignore[arg-type]


def test_a_change_in_the_mouth_scores_moves_only_mouth_muscles() -> None:
    V, Y, regions = local_data(12)
    nets = fit_local(V, Y, regions)
    probe = V[:5] * 0.9
    moved = probe.copy()
    moved[:, [i for i, r in enumerate(regions) if r == "mouth"]] += 0.3
    change = np.abs(nets.predict(moved) - nets.predict(probe)).max(axis=0)
    mouth = {MUSCLES.index(m) for m in DEFAULT_REGION_MAP["mouth"]}
    for i, name in enumerate(MUSCLES):
        if i in mouth:
            assert change[i] > 1e-3, name
        else:
            assert change[i] == 0.0, name


def test_combination_rule_against_networks_fitted_by_hand() -> None:
    V, Y, regions = local_data(13, full=3)
    nets = fit_local(V, Y, regions, smoothing=0.01)
    probe = V[:4] + 0.05
    cols = {r: [i for i, x in enumerate(regions) if x == r] for r in set(regions)}

    def by_hand(region: str, muscles: list[str]) -> np.ndarray:
        out = [MUSCLES.index(m) for m in muscles]
        oracle = RBFInterpolator(V[:, cols[region]], Y[:, out], kernel="linear", degree=1,
                                 smoothing=0.01)
        return oracle(probe[:, cols[region]])

    full = by_hand("face", MUSCLES)
    got = nets.predict(probe)
    gaze = MUSCLES.index("gaze_x")
    eye_l = by_hand("eye_l", ["gaze_x"])[:, 0]
    eye_r = by_hand("eye_r", ["gaze_x"])[:, 0]
    np.testing.assert_allclose(got[:, gaze], 0.5 * (eye_l + eye_r) / 2 + 0.5 * full[:, gaze],
                               atol=1e-9)
    jaw = MUSCLES.index("jaw_open")
    mouth = by_hand("mouth", ["jaw_open"])[:, 0]
    np.testing.assert_allclose(got[:, jaw], 0.5 * mouth + 0.5 * full[:, jaw], atol=1e-9)


def test_full_face_alone_drives_every_muscle() -> None:
    rng = np.random.default_rng(14)
    V, Y = scores(rng, 10, 3), rng.uniform(size=(10, len(MUSCLES)))
    nets = LocalNetworks.fit(V, Y, template_regions=["face"] * 3, muscle_names=MUSCLES,
                             region_map=DEFAULT_REGION_MAP)
    oracle = RBFInterpolator(V, Y, kernel="linear", degree=1)
    np.testing.assert_allclose(nets.predict(V * 0.5), oracle(V * 0.5), atol=1e-9)
    assert nets.regions == ["face"]


def test_combined_leave_one_out_equals_brute_force_refits() -> None:
    V, Y, regions = local_data(15, n=12, full=2)
    nets = fit_local(V, Y, regions, smoothing=0.02)
    residuals = np.empty_like(Y)
    for i in range(len(V)):
        rest = np.arange(len(V)) != i
        refit = fit_local(V[rest], Y[rest], regions, smoothing=0.02)
        residuals[i] = Y[i] - refit.predict(V[i : i + 1])[0]
    np.testing.assert_allclose(nets.loo_error(), np.sqrt(np.mean(residuals**2, axis=0)),
                               atol=1e-9)


def test_uncovered_muscles_are_refused() -> None:
    V, Y, regions = local_data(16)
    keep = [i for i, r in enumerate(regions) if r != "mouth"]
    with pytest.raises(ValueError, match="jaw_open"):
        fit_local(V[:, keep], Y, [regions[i] for i in keep])


def test_unused_templates_are_noted() -> None:
    V, Y, regions = local_data(17, full=1)
    region_map = {k: v for k, v in DEFAULT_REGION_MAP.items() if k != "brows"}
    nets = LocalNetworks.fit(V, Y, template_regions=regions, muscle_names=MUSCLES,
                             region_map=region_map)
    assert any("'brows'" in note for note in nets.notes)
    assert "brows" not in nets.regions and nets.regions[-1] == "face"


def test_local_networks_round_trip_in_any_key_order() -> None:
    V, Y, regions = local_data(18, full=2)
    nets = fit_local(V, Y, regions, smoothing=0.1, standardize=True)
    arrays = nets.to_arrays()
    assert all(a.dtype.kind in "fiu" for a in arrays.values())
    shuffled = dict(reversed(list(arrays.items())))
    again = LocalNetworks.from_arrays(MUSCLES, shuffled)
    probe = V[:6] * 0.8
    np.testing.assert_array_equal(again.predict(probe), nets.predict(probe))
    np.testing.assert_array_equal(again.loo_error(), nets.loo_error())
