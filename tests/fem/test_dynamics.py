"""Newmark integration, muscle basis, reduced model and full simulation (fem/dynamics.py)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from facetrack_cli.fem.assembly import assemble, rayleigh
from facetrack_cli.fem.dynamics import (
    GAZE_NAME,
    GAZE_OMEGA,
    GAZE_ZETA,
    NewmarkIntegrator,
    ReducedModel,
    discretize_foh,
    muscle_basis,
    newmark,
    simulate,
    simulate_iter,
)

# ---------------------------------------------------------------- small test problems


def spring_chain(masses=(1.0, 2.0, 1.0, 1.5), springs=(400.0, 300.0, 500.0, 200.0)):
    """A chain of point masses, wall — k1 — m1 — k2 — m2 …, as sparse (M, K)."""
    n = len(masses)
    K = np.zeros((n, n))
    for i, k in enumerate(springs):
        K[i, i] += k
        if i > 0:
            K[i - 1, i - 1] += k
            K[i - 1, i] -= k
            K[i, i - 1] -= k
    return sp.csr_matrix(np.diag(masses)), sp.csr_matrix(K)


def modal_step_response(M, D, K, f, t):
    """Exact response (len(t), n) from rest to a step load f at t = 0 (modal superposition)."""
    w2, V = scipy.linalg.eigh(K.toarray(), M.toarray())  # VᵀMV = I
    omega = np.sqrt(w2)
    zeta = np.diag(V.T @ D.toarray() @ V) / (2 * omega)  # Rayleigh D is diagonal in modes
    assert np.allclose(V.T @ D.toarray() @ V, np.diag(2 * zeta * omega), atol=1e-9)
    p = V.T @ f
    wd = omega * np.sqrt(1 - zeta**2)
    T = t[:, None]
    decay = np.exp(-zeta * omega * T) * (np.cos(wd * T) + zeta * omega / wd * np.sin(wd * T))
    return (p / w2 * (1 - decay)) @ V.T


def plate(n=5, size=0.05, foundation=0.0):
    """A flat square skin plate clamped along x = 0: nodes, full K, M and the free DOFs."""
    x, y = np.meshgrid(np.linspace(0, size, n), np.linspace(0, size, n))
    nodes = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    triangles = np.vstack(
        [np.column_stack([a.ravel(), b.ravel(), d.ravel()]),
         np.column_stack([a.ravel(), d.ravel(), c.ravel()])]
    )
    K, M = assemble(nodes, triangles)
    if foundation:
        K = K + foundation * sp.diags(np.tile([1.0, 1.0, 1.0, 0, 0, 0], n * n))
    fixed = np.flatnonzero(nodes[:, 0] == 0)
    free = np.setdiff1d(np.arange(6 * n * n), (6 * fixed[:, None] + np.arange(6)).ravel())
    return nodes, K, M, free


def plate_loads(nodes, free, rng, k=3):
    """k load patterns on the free DOFs: random nodal forces and moments on patches."""
    F = np.zeros((6 * len(nodes), k))
    scale = np.array([1e-3, 1e-3, 1e-3, 1e-6, 1e-6, 1e-6])  # N and N·m
    for j in range(k):
        patch = rng.choice(np.flatnonzero(nodes[:, 0] > 0), size=4, replace=False)
        for node in patch:
            F[6 * node : 6 * node + 6, j] = rng.normal(size=6) * scale
    return F[free]


def plate_model(rng, names=("push", "pull"), foundation=2e3):
    """A duck-typed FaceModel on the plate (what simulate() reads)."""
    nodes, K, M, free = plate(foundation=foundation)
    K_ff, M_ff = K[free][:, free], M[free][:, free]
    w2 = scipy.linalg.eigh(K_ff.toarray(), M_ff.toarray(), eigvals_only=True)
    w1 = np.sqrt(w2[0])
    D_ff, _, _ = rayleigh(M_ff, K_ff, 0.7, w1, 10 * w1)
    F_f = plate_loads(nodes, free, rng, k=len(names))
    Phi = muscle_basis(K_ff, F_f)
    reduced = ReducedModel.from_full(M_ff, D_ff, K_ff, F_f, Phi, list(names))
    return SimpleNamespace(
        mesh=SimpleNamespace(nodes=nodes), K_ff=K_ff, M_ff=M_ff, D_ff=D_ff, F_f=F_f,
        free_dofs=free, basis=Phi, reduced=reduced, omega1=w1,
    )


def textbook_newmark(M, D, K, R, dt, u0):
    """Average-acceleration Newmark written from the effective-load form, dense solves."""
    M, D, K = (A.toarray() for A in (M, D, K))
    u, v = u0.copy(), np.zeros_like(u0)
    a = np.linalg.solve(M, R[0] - K @ u)
    out = [u]
    for k in range(1, len(R)):
        # Predict with the trapezoidal rule, then satisfy eq. (1) at t_{k}.
        u_pred = u + dt * v + dt**2 / 4 * a
        v_pred = v + dt / 2 * a
        a = np.linalg.solve(M + dt / 2 * D + dt**2 / 4 * K, R[k] - D @ v_pred - K @ u_pred)
        u, v = u_pred + dt**2 / 4 * a, v_pred + dt / 2 * a
        out.append(u)
    return np.array(out)


# ---------------------------------------------------------------- Newmark


def test_step_load_converges_at_second_order_to_the_modal_solution():
    M, K = spring_chain()
    D, _, _ = rayleigh(M, K, 0.05, 10.0, 40.0)
    f = np.array([0.0, 0.0, 0.0, 5.0])
    T = 1.0
    errors, steps = [], [0.02, 0.01, 0.005, 0.0025]
    t_common = np.linspace(0, T, 51)
    exact = modal_step_response(M, D, K, f, t_common)
    for dt in steps:
        N = round(T / dt) + 1
        h = newmark(M, D, K, np.tile(f, (N, 1)), dt)
        stride = round(0.02 / dt)
        errors.append(np.abs(h.u[::stride] - exact).max())
    slope = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert 1.9 < slope < 2.1, (slope, errors)
    assert errors[-1] < 1e-3 * np.abs(exact).max()


def test_undamped_free_vibration_does_not_gain_energy():
    M, K = spring_chain()
    D = sp.csr_matrix(K.shape)
    u0 = np.random.default_rng(0).normal(size=4) * 0.01
    dt = 0.05  # far above the shortest period / π: unconditional stability
    h = newmark(M, D, K, np.zeros((2000, 4)), dt, u0=u0)
    energy = 0.5 * np.einsum("ki,ij,kj->k", h.v, M.toarray(), h.v) + 0.5 * np.einsum(
        "ki,ij,kj->k", h.u, K.toarray(), h.u
    )
    assert np.max(energy) <= energy[0] * (1 + 1e-10)
    assert np.min(energy) >= energy[0] * (1 - 1e-10)  # average acceleration: no numerical damping


def test_streaming_integrator_equals_one_shot_and_textbook():
    M, K = spring_chain()
    D, _, _ = rayleigh(M, K, 0.1, 10.0, 40.0)
    rng = np.random.default_rng(1)
    R = rng.normal(size=(200, 4))
    u0 = rng.normal(size=4) * 0.01
    dt = 0.01
    one_shot = newmark(M, D, K, R, dt, u0=u0)
    nm = NewmarkIntegrator(M, D, K, dt, u0=u0, R0=R[0])
    streamed = [nm.u] + [nm.step(R_k) for R_k in R[1:]]
    np.testing.assert_allclose(np.array(streamed), one_shot.u, rtol=0, atol=1e-14)
    np.testing.assert_allclose(nm.t, dt * 199)
    as_function = newmark(M, D, K, lambda t: R[round(t / dt)], dt, n_steps=200, u0=u0)
    np.testing.assert_array_equal(as_function.u, one_shot.u)
    np.testing.assert_allclose(
        textbook_newmark(M, D, K, R, dt, u0), one_shot.u, rtol=1e-10, atol=1e-14
    )
    dense = newmark(M.toarray(), D.toarray(), K.toarray(), R, dt, u0=u0)
    np.testing.assert_allclose(dense.u, one_shot.u, rtol=1e-10, atol=1e-14)


def test_massless_dofs_start_consistently_and_settle():
    # A shell's lumped mass can leave DOFs without inertia: ü₀ is solved on the others.
    M = sp.diags([2.0, 0.0], format="csr")
    K = sp.csr_matrix(np.array([[300.0, -100.0], [-100.0, 100.0]]))
    D = 0.05 * K + 1.0 * M
    f = np.array([4.0, 0.0])
    nm = NewmarkIntegrator(M, D, K, 0.01, R0=f)
    np.testing.assert_array_equal(nm.a, [2.0, 0.0])
    for _ in range(500):
        nm.step(f)
    np.testing.assert_allclose(nm.u, np.linalg.solve(K.toarray(), f), rtol=1e-6)


def test_nonsymmetric_sparse_systems_are_solved_with_pivoting():
    rng = np.random.default_rng(9)
    A = rng.normal(size=(6, 6)) + 6 * np.eye(6)
    F = rng.normal(size=(6, 2))
    np.testing.assert_allclose(muscle_basis(sp.csr_matrix(A), F), np.linalg.solve(A, F))


def test_newmark_refuses_bad_parameters():
    M, K = spring_chain()
    with pytest.raises(ValueError, match="dt"):
        NewmarkIntegrator(M, K, K, dt=0.0)
    with pytest.raises(ValueError, match="shape"):
        NewmarkIntegrator(M, K, sp.eye(3), dt=0.1)
    with pytest.raises(ValueError, match="n_steps"):
        newmark(M, K, K, lambda t: np.zeros(4), 0.1)
    with pytest.raises(ValueError, match="R_next"):
        NewmarkIntegrator(M, K, K, dt=0.1).step(np.zeros(3))


# ---------------------------------------------------------------- muscle basis, reduced model


def test_static_gain_of_the_reduced_plate_model_is_identity():
    rng = np.random.default_rng(2)
    nodes, K, M, free = plate()
    K_ff, M_ff = K[free][:, free], M[free][:, free]
    D_ff, _, _ = rayleigh(M_ff, K_ff, 0.3, 20.0, 200.0)
    F_f = plate_loads(nodes, free, rng, k=4)
    Phi = muscle_basis(K_ff, F_f)
    reference = spsolve(K_ff.tocsc(), F_f)
    np.testing.assert_allclose(Phi, reference, rtol=0, atol=1e-9 * np.abs(reference).max())
    red = ReducedModel.from_full(M_ff, D_ff, K_ff, F_f, Phi, ["a", "b", "c", "d"])
    assert red.names == ["a", "b", "c", "d", GAZE_NAME]
    assert np.abs(red.static_gain() - np.eye(5)).max() <= 1e-8
    np.testing.assert_allclose(red.K_r, red.B_r, rtol=1e-8, atol=1e-12 * np.abs(red.K_r).max())
    for A in (red.M_r, red.D_r, red.K_r):
        np.testing.assert_array_equal(A, A.T)
        assert np.linalg.eigvalsh(A).min() > 0


def test_muscle_basis_refuses_a_singular_stiffness():
    K = sp.diags([1.0, 0.0, 2.0], format="csr")  # a DOF with no stiffness
    with pytest.raises(ValueError, match="singular"):
        muscle_basis(K, np.ones((3, 1)))
    with pytest.raises(ValueError, match="singular"):
        muscle_basis(K.toarray(), np.ones((3, 1)))


def test_state_space_matches_the_formula():
    rng = np.random.default_rng(3)
    k = 3
    X = rng.normal(size=(4, k, k))
    M_r, D_r, K_r = (x @ x.T + k * np.eye(k) for x in X[:3])
    red = ReducedModel(names=["p", "q", "r"], M_r=M_r, D_r=D_r, K_r=K_r, B_r=X[3])
    A, B = red.state_space()
    np.testing.assert_array_equal(A[:k, :k], 0)
    np.testing.assert_array_equal(A[:k, k:], np.eye(k))
    np.testing.assert_allclose(M_r @ A[k:, :k], -K_r, atol=1e-12)
    np.testing.assert_allclose(M_r @ A[k:, k:], -D_r, atol=1e-12)
    np.testing.assert_array_equal(B[:k], 0)
    np.testing.assert_allclose(M_r @ B[k:], X[3], atol=1e-12)
    # Independent check: eigenvalues of A are the roots of det(M s² + D s + K) = 0.
    for s in np.linalg.eigvals(A):
        sv = np.linalg.svd(M_r * s**2 + D_r * s + K_r, compute_uv=False)
        assert sv[-1] < 1e-9 * sv[0]


def test_reduced_model_round_trips_through_arrays():
    rng = np.random.default_rng(4)
    model = plate_model(rng)
    arrays = model.reduced.to_arrays()
    assert set(arrays) == {"M_r", "D_r", "K_r", "B_r"}
    assert all(a.dtype == np.float64 for a in arrays.values())
    back = ReducedModel.from_arrays(model.reduced.names, arrays)
    assert back.names == model.reduced.names
    for key, a in arrays.items():
        np.testing.assert_array_equal(getattr(back, key), a)
    with pytest.raises(ValueError, match="missing: B_r"):
        ReducedModel.from_arrays(back.names, {k: v for k, v in arrays.items() if k != "B_r"})
    with pytest.raises(ValueError, match="shape"):
        ReducedModel.from_arrays(back.names[:2], arrays)


# ---------------------------------------------------------------- simulation


def test_held_activation_reaches_q_equal_to_activation():
    rng = np.random.default_rng(5)
    model = plate_model(rng)
    a = np.array([0.6, 0.3, 0.5])
    dt = 1 / 30
    N = round(3.0 / dt)
    sim = simulate(model, np.tile(a, (N, 1)), dt, substeps=4)
    assert sim.q.shape == (N, 3) and sim.displacement.shape == (N, 25, 3) and sim.gaze.shape == (N,)
    np.testing.assert_array_equal(sim.q[0], 0)  # from rest
    np.testing.assert_allclose(sim.q[-1], a, atol=1e-6)
    np.testing.assert_array_equal(sim.gaze, sim.q[:, 2])
    # The displacement is the static solution K⁻¹ F a mapped to nodes; the clamped edge stays put.
    u_static = np.zeros(6 * 25)
    u_static[model.free_dofs] = spsolve(model.K_ff.tocsc(), model.F_f @ a[:2])
    np.testing.assert_allclose(
        sim.displacement[-1], u_static.reshape(25, 6)[:, :3], atol=1e-6 * np.abs(u_static).max()
    )
    assert not sim.displacement[:, model.mesh.nodes[:, 0] == 0].any()


def test_simulate_iter_streams_the_same_frames():
    rng = np.random.default_rng(6)
    model = plate_model(rng)
    a = np.clip(np.cumsum(rng.normal(scale=0.1, size=(20, 3)), axis=0), 0, 1)
    whole = simulate(model, a, 1 / 30)
    for f in simulate_iter(model, a, 1 / 30):
        np.testing.assert_array_equal(f.q, whole.q[f.index])
        np.testing.assert_array_equal(f.displacement, whole.displacement[f.index])


def test_gaze_plant_step_settles_like_a_saccade():
    rng = np.random.default_rng(7)
    model = plate_model(rng)
    dt = 1 / 1000
    a = np.zeros((200, 3))
    a[:, 2] = 1.0  # step at t = 0
    sim = simulate(model, a, dt, substeps=1)
    t = np.arange(200) * dt
    w = GAZE_OMEGA
    assert GAZE_ZETA == 1.0
    np.testing.assert_allclose(sim.gaze, 1 - (1 + w * t) * np.exp(-w * t), atol=1e-12)
    outside = np.flatnonzero(np.abs(sim.gaze - 1) > 0.02)
    settle = t[outside[-1] + 1]
    assert 0.050 <= settle <= 0.080
    assert sim.gaze.max() <= 1.0


def test_foh_discretization_is_exact_for_a_ramp():
    # ẋ = −x + a with a = t: x(t) = t − 1 + e^{−t} from x(0) = 0.
    Phi, G0, G1 = discretize_foh(np.array([[-1.0]]), np.array([1.0]), 0.5)
    x = 0.0
    for k in range(4):
        x = Phi[0, 0] * x + G0[0, 0] * (0.5 * k) + G1[0, 0] * 0.5
    assert abs(x - (2.0 - 1 + np.exp(-2.0))) < 1e-14


def test_simulate_refuses_bad_activations():
    model = plate_model(np.random.default_rng(8))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        simulate(model, np.zeros((4, 2)), 0.1)
    with pytest.raises(ValueError, match="finite"):
        simulate(model, np.full((4, 3), np.nan), 0.1)
    with pytest.raises(ValueError, match="substeps"):
        simulate(model, np.zeros((4, 3)), 0.1, substeps=0)


# ---------------------------------------------------------------- the face model


@pytest.fixture(scope="module")
def face():
    from facetrack_cli.fem.model import build_face_model

    return build_face_model(resolution=0.5)


def test_face_model_static_gain_is_identity(face):
    from facetrack_cli.fem.muscles import MUSCLE_NAMES

    assert face.reduced.names == list(MUSCLE_NAMES)
    assert np.abs(face.reduced.static_gain() - np.eye(17)).max() <= 1e-8


def test_face_held_smile_reaches_its_activation(face):
    from facetrack_cli.fem.expressions import LIBRARY, activation_vector

    smile = activation_vector(LIBRARY["smile"])
    dt = 1 / 30
    sim = simulate(face, np.tile(smile, (16, 1)), dt)  # 0.5 s
    zyg = face.reduced.names.index("zygomatic_major_l")
    assert sim.q[0, zyg] == 0
    # A step excites the stiff, heavily damped shell modes that the trapezoidal rule does not
    # damp; with 4 substeps a frame the residue left after 0.5 s is below 1e-3.
    assert abs(sim.q[-1, zyg] - 1.0) < 2e-3
    np.testing.assert_allclose(sim.q[-1], smile, atol=2e-3)
    n = face.mesh.nodes.shape[0]
    assert sim.displacement.shape == (16, n, 3)
    assert not sim.displacement[-1, face.mesh.fixed].any()
