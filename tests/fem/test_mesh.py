"""The procedural face mesh: topology, quality, openings, tags (invariants, not snapshots)."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from facetrack_cli.fem.mesh import REGION_NAMES, UV_LANDMARKS, FaceMesh, _edges, build_face_mesh


@pytest.fixture(scope="module")
def mesh() -> FaceMesh:
    return build_face_mesh(1.0)


@pytest.fixture(scope="module")
def coarse() -> FaceMesh:
    return build_face_mesh(0.5)


def _angles_deg(nodes: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    a = nodes[triangles]
    out = []
    for i in range(3):
        u = a[:, (i + 1) % 3] - a[:, i]
        v = a[:, (i + 2) % 3] - a[:, i]
        c = np.einsum("ij,ij->i", u, v) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1)
        out.append(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
    return np.column_stack(out)


def _boundary_loops(triangles: np.ndarray) -> list[list[int]]:
    directed = np.vstack([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    present = set(map(tuple, directed.tolist()))
    successor: dict[int, int] = {}
    for a, b in directed.tolist():
        if (b, a) not in present:
            assert a not in successor, f"node {a} starts two boundary edges (non-manifold)"
            successor[a] = b
    loops, seen = [], set()
    for start in successor:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = successor[v]
        assert v == start
        loops.append(loop)
    return loops


def test_size_and_resolution(mesh: FaceMesh, coarse: FaceMesh) -> None:
    assert 1500 <= mesh.n_nodes <= 3000
    assert 400 <= coarse.n_nodes <= 800
    extent = mesh.nodes.max(axis=0) - mesh.nodes.min(axis=0)
    assert extent[0] == pytest.approx(0.14, abs=0.005)
    assert extent[1] == pytest.approx(0.19, abs=0.005)


@pytest.mark.parametrize("name", ["mesh", "coarse"])
def test_manifold_and_consistently_oriented(name: str, request: pytest.FixtureRequest) -> None:
    m: FaceMesh = request.getfixturevalue(name)
    T = m.triangles
    assert np.array_equal(np.unique(T), np.arange(m.n_nodes)), "every node is used"
    directed = np.vstack([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
    # Each directed edge once: neighbours traverse a shared edge in opposite directions.
    assert len(set(map(tuple, directed.tolist()))) == len(directed)
    counts = Counter(map(tuple, np.sort(directed, axis=1).tolist()))
    assert max(counts.values()) == 2
    # Counter-clockwise from +z: every normal points toward the camera.
    a = m.nodes[T]
    normal = np.cross(a[:, 1] - a[:, 0], a[:, 2] - a[:, 0])
    assert np.all(normal[:, 2] > 0)
    # The only borders: the outline, two eye openings and the mouth slit.
    loops = sorted(_boundary_loops(T), key=len)
    assert len(loops) == 4
    upper, lower = m.slit[:, 0], m.slit[:, 1]
    slit_loop = set(upper) | set(lower)
    for eye in ("eye_l", "eye_r"):
        u, lo = m.lid_margins[eye]
        assert any(set(loop) == set(u) | set(lo) for loop in loops)
    assert any(slit_loop < set(loop) and len(loop) == len(slit_loop) + 2 for loop in loops)


def test_mirror_symmetric(mesh: FaceMesh) -> None:
    m = mesh.mirror
    assert np.array_equal(m[m], np.arange(mesh.n_nodes))
    assert np.array_equal(mesh.nodes[m], mesh.nodes * [-1.0, 1.0, 1.0])
    tris = {tuple(sorted(t)) for t in mesh.triangles.tolist()}
    assert {tuple(sorted(t)) for t in m[mesh.triangles].tolist()} == tris
    for left, right in (("eye_l", "eye_r"), ("brow_l", "brow_r"), ("cheek_l", "cheek_r")):
        assert set(m[mesh.regions[left]]) == set(mesh.regions[right])
    assert set(m[mesh.lid_nodes["eye_l"]]) == set(mesh.lid_nodes["eye_r"])
    assert set(m[mesh.fixed]) == set(mesh.fixed)
    assert np.array_equal(mesh.foundation[m], mesh.foundation)


def test_min_angle(mesh: FaceMesh, coarse: FaceMesh) -> None:
    for m in (mesh, coarse):
        assert _angles_deg(m.nodes, m.triangles).min() >= 10.0


def test_refined_around_eyes_and_mouth(mesh: FaceMesh) -> None:
    a = mesh.nodes[mesh.triangles]
    edge = np.linalg.norm(a[:, 1] - a[:, 0], axis=1)
    fine = np.concatenate([mesh.region_triangles(r) for r in ("eye_l", "eye_r", "mouth")])
    coarse = mesh.region_triangles("forehead")
    assert np.median(edge[fine]) < 0.7 * np.median(edge[coarse])


def test_regions_non_empty_and_sided(mesh: FaceMesh) -> None:
    assert set(mesh.regions) == set(REGION_NAMES)
    for name, idx in mesh.regions.items():
        assert len(idx) > 0, name
        x = mesh.nodes[idx, 0]
        if name.endswith("_l"):
            assert np.all(x > 0), name
        if name.endswith("_r"):
            assert np.all(x < 0), name
    y = {name: mesh.nodes[idx, 1].mean() for name, idx in mesh.regions.items()}
    assert y["forehead"] > y["brow_l"] > y["eye_l"] > y["nose"] > y["mouth"] > y["chin"]


def test_nose_is_a_real_bump(mesh: FaceMesh) -> None:
    nose = mesh.nodes[mesh.regions["nose"]]
    cheeks = mesh.nodes[np.concatenate([mesh.regions["cheek_l"], mesh.regions["cheek_r"]])]
    assert nose[:, 2].max() - np.median(cheeks[:, 2]) > 0.015


def test_uv(mesh: FaceMesh) -> None:
    assert mesh.uv.shape == (mesh.n_nodes, 2)
    assert mesh.uv.min() >= 0.0 and mesh.uv.max() <= 1.0
    # Frontal projection: u grows with x, v falls with y, one scale for both (affine fit).
    A = np.column_stack([mesh.nodes[:, :2], np.ones(mesh.n_nodes)])
    coef, *_ = np.linalg.lstsq(A, mesh.uv, rcond=None)
    assert np.allclose(A @ coef, mesh.uv, atol=1e-12)
    assert coef[0, 0] > 0 and coef[1, 1] < 0 and coef[0, 0] == pytest.approx(-coef[1, 1])


def test_uv_landmarks_match_eyes_and_mouth(mesh: FaceMesh) -> None:
    A = np.column_stack([mesh.nodes[:, :2], np.ones(mesh.n_nodes)])
    coef, *_ = np.linalg.lstsq(A, mesh.uv, rcond=None)
    centres = {
        "eye_l": mesh.eyes["eye_l"].centre,
        "eye_r": mesh.eyes["eye_r"].centre,
        "mouth": mesh.mouth_centre,
    }
    for name, c in centres.items():
        uv = np.array([c[0], c[1], 1.0]) @ coef
        assert uv == pytest.approx(UV_LANDMARKS[name], abs=1e-9), name
    assert UV_LANDMARKS["eye_r"][0] < 0.5 < UV_LANDMARKS["eye_l"][0]  # eye_r on the image left
    assert UV_LANDMARKS["mouth"][1] > UV_LANDMARKS["eye_l"][1]


def test_lips_meet_but_are_not_joined(mesh: FaceMesh) -> None:
    upper, lower = mesh.slit[:, 0], mesh.slit[:, 1]
    assert len(upper) >= 10
    assert np.array_equal(mesh.nodes[upper], mesh.nodes[lower])  # touching at rest
    T = mesh.triangles
    on_upper = T[np.isin(T, upper).any(axis=1)]
    on_lower = T[np.isin(T, lower).any(axis=1)]
    assert not np.isin(on_upper, lower).any() and not np.isin(on_lower, upper).any()
    # Upper-lip triangles lie above the lip line, lower-lip ones below.
    assert np.all(mesh.nodes[on_upper, 1].mean(axis=1) > mesh.nodes[upper, 1].min() - 1e-3)
    assert np.all(mesh.nodes[on_lower].mean(axis=1)[:, 1] < mesh.nodes[lower, 1].max())
    # Only the two mouth corners are shared by both lips.
    shared = set(on_upper.ravel()) & set(on_lower.ravel())
    assert len(shared) == 2
    assert sorted(np.sign(mesh.nodes[list(shared), 0])) == [-1.0, 1.0]
    assert np.abs(mesh.mouth_centre[:2] - [0.0, mesh.nodes[upper, 1].max()]).max() < 1e-3


def _chord_closing_field(mesh: FaceMesh, eye: str) -> np.ndarray:
    """Independent oracle: each lid node moves w·(L(x) − U(x)) along the straight chord."""
    upper, lower = mesh.lid_margins[eye]
    U, L = mesh.nodes[upper], mesh.nodes[lower]
    x = mesh.nodes[:, 0]
    chord = np.column_stack([np.interp(x, U[:, 0], L[:, k] - U[:, k]) for k in range(3)])
    return mesh.lid_weight[eye][:, None] * chord


@pytest.mark.parametrize("eye", ["eye_l", "eye_r"])
def test_eyeball_behind_the_lid_along_the_closing_path(mesh: FaceMesh, eye: str) -> None:
    ball = mesh.eyes[eye]
    assert ball.radius == pytest.approx(0.012, abs=0.002)
    assert np.sign(ball.centre[0]) == (1.0 if eye == "eye_l" else -1.0)
    upper, lower = mesh.lid_margins[eye]
    assert np.allclose(mesh.nodes[upper, 0], mesh.nodes[lower, 0])
    d = _chord_closing_field(mesh, eye)
    assert np.array_equal(np.flatnonzero(np.abs(d).sum(axis=1) > 0), mesh.lid_nodes[eye])
    # Fully closed, the upper margin lies on the lower margin.
    assert np.allclose(mesh.nodes[upper] + d[upper], mesh.nodes[lower], atol=1e-12)
    assert np.linalg.norm(d[upper], axis=1).max() > 0.008
    # Every point of every triangle near the eye stays outside the globe along the path.
    near = np.linalg.norm(mesh.nodes[mesh.triangles].mean(axis=1) - ball.centre, axis=1) < 0.03
    tris = mesh.triangles[near]
    bary = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1], [1, 1, 0], [0, 1, 1], [1, 0, 1]])
    bary = bary / bary.sum(axis=1, keepdims=True)
    for t in np.linspace(0.0, 1.0, 21):
        q = np.einsum("bk,tkc->tbc", bary, (mesh.nodes + t * d)[tris]).reshape(-1, 3)
        assert np.linalg.norm(q - ball.centre, axis=1).min() > ball.radius + 5e-4, t
    # The globe shows through the opening: its front lies behind the margins but not far.
    front = ball.centre[2] + ball.radius
    margin_z = mesh.nodes[np.concatenate([upper, lower]), 2]
    assert front < margin_z.min() + 0.005 and front < margin_z.max()


def test_lid_and_jaw_tags(mesh: FaceMesh) -> None:
    for eye, sign in (("eye_l", 1.0), ("eye_r", -1.0)):
        lid = mesh.nodes[mesh.lid_nodes[eye]]
        assert np.all(np.sign(lid[:, 0]) == sign)
        assert np.all(lid[:, 1] >= mesh.eyes[eye].centre[1])
        assert np.all((mesh.lid_weight[eye] >= 0) & (mesh.lid_weight[eye] <= 1))
    jaw = mesh.nodes[mesh.jaw_nodes]
    assert np.all(jaw[:, 1] <= mesh.mouth_centre[1] + 1e-9)
    assert set(mesh.slit[:, 1]) <= set(mesh.jaw_nodes)
    assert not set(mesh.slit[:, 0]) & set(mesh.jaw_nodes)
    assert set(mesh.regions["chin"]) & set(mesh.jaw_nodes)


def test_thickness_foundation_and_attachment(mesh: FaceMesh) -> None:
    t = mesh.thickness
    assert t.shape == (mesh.n_triangles,)
    assert t.min() >= 0.001 and t.max() <= 0.006
    lid_tris = np.isin(mesh.triangles, mesh.lid_nodes["eye_l"]).all(axis=1)
    assert t[lid_tris].max() < np.median(t[mesh.region_triangles("cheek_l")])
    assert mesh.foundation.shape == (mesh.n_nodes,) and np.all(mesh.foundation >= 0)
    free = np.concatenate([*mesh.lid_nodes.values(), mesh.slit.ravel()])
    assert np.all(mesh.foundation[free] == 0)
    assert np.median(mesh.foundation[mesh.regions["forehead"]]) > np.median(
        mesh.foundation[mesh.regions["cheek_l"]]
    )
    # Fixed nodes lie on the outline (outermost ring) and are not carried by the jaw.
    rim = set(sorted(_boundary_loops(mesh.triangles), key=len)[-1])
    assert len(mesh.fixed) > 20 and set(mesh.fixed) <= rim
    assert not set(mesh.fixed) & set(mesh.jaw_nodes)


def test_deterministic_and_read_only(coarse: FaceMesh) -> None:
    again = build_face_mesh.__wrapped__(0.5)
    assert np.array_equal(again.nodes, coarse.nodes)
    assert np.array_equal(again.triangles, coarse.triangles)
    with pytest.raises(ValueError):
        coarse.nodes[0, 0] = 1.0


@pytest.mark.parametrize("resolution", [0.0, -1.0, float("nan"), 10.0])
def test_bad_resolution(resolution: float) -> None:
    with pytest.raises(ValueError, match="resolution"):
        build_face_mesh(resolution)


def test_edges_are_the_distinct_sorted_pairs_in_order() -> None:
    rng = np.random.default_rng(3)
    tri = rng.integers(0, 40, (200, 3)).astype(np.int32)
    sides = ((0, 1), (1, 2), (2, 0))
    pairs = {tuple(sorted((int(t[a]), int(t[b])))) for t in tri for a, b in sides}
    edges = _edges(tri)
    assert edges.dtype == tri.dtype
    assert [tuple(e) for e in edges.tolist()] == sorted(pairs)
