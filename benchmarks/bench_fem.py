"""How fast is FEM assembly, and how does it grow with mesh size? What do the Newmark
factorization and one time step of the full face model cost?

Run from the repository root: ``python benchmarks/bench_fem.py``. Writes
``benchmarks/results/bench_fem.{json,md}``.

Assembly is timed on square plate meshes of ~500, 1k, 2k and 4k nodes (n × n cells, 2n²
triangles), and on the procedural face mesh when ``facetrack_cli.fem.mesh`` is present. The
factorization (``scipy.sparse.linalg.splu`` of the Newmark effective matrix
K + γ/(βΔt)·D + 1/(βΔt²)·M, average acceleration β = ¼, γ = ½) and the per-step cost are timed
on the full face model when ``facetrack_cli.fem.model.build_face_model`` is importable, and
skipped otherwise.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from common import measure, write_results  # noqa: E402

from facetrack_cli.fem.assembly import assemble  # noqa: E402
from facetrack_cli.fem.verify import plate_mesh  # noqa: E402

PLATE_CELLS = (21, 31, 44, 63)  # (n+1)² = 484, 1024, 2025, 4096 nodes
DT = 1 / 60  # s, a Newmark step at twice the 30 fps frame rate
BETA, GAMMA = 0.25, 0.5


def assembly_row(label: str, nodes: np.ndarray, triangles: np.ndarray,
                 thickness: float | np.ndarray = 3e-3) -> dict[str, Any]:
    K, _ = assemble(nodes, triangles, thickness=thickness)
    timing = measure(lambda: assemble(nodes, triangles, thickness=thickness), repeats=7)
    return {"mesh": label, "nodes": len(nodes), "triangles": len(triangles),
            "dofs": K.shape[0], "nnz_K": K.nnz, "median_s": timing["median"],
            "q1_s": timing["q1"], "q3_s": timing["q3"]}


def _matrix(model: Any, name: str) -> sp.csc_matrix:
    """The free-DOF matrix ``name`` (K, M or D) of a face model, whichever way it is stored."""
    A = getattr(model, f"{name}_ff", None)
    if A is None:
        A = getattr(model, name)
        free = np.asarray(model.free_dofs)
        if A.shape[0] != len(free):
            A = sp.csr_matrix(A)[free][:, free]
    return sp.csc_matrix(A)


def face_model_rows() -> tuple[list[dict[str, Any]], str]:
    """Factorization and step timings of the full face model, or ([], reason) if unavailable."""
    try:
        from facetrack_cli.fem.model import build_face_model
    except ImportError as exc:
        return [], f"face model timings skipped: {exc}"
    model = build_face_model()
    K, M, D = (_matrix(model, name) for name in ("K", "M", "D"))
    A = sp.csc_matrix(K + GAMMA / (BETA * DT) * D + 1 / (BETA * DT**2) * M)
    fact = measure(lambda: spla.splu(A), repeats=3)
    lu = spla.splu(A)
    rng = np.random.default_rng(0)
    u, v, a = (rng.normal(size=A.shape[0]) * 1e-4 for _ in range(3))
    R = rng.normal(size=A.shape[0])

    def step() -> None:
        # Newmark average acceleration: A u⁺ = R + M(c0 u + c2 v + c3 a) + D(c1 u + c4 v + c5 a)
        rhs = (R + M @ (u / (BETA * DT**2) + v / (BETA * DT) + (0.5 / BETA - 1) * a)
               + D @ (GAMMA / (BETA * DT) * u + (GAMMA / BETA - 1) * v
                      + DT * (GAMMA / (2 * BETA) - 1) * a))
        lu.solve(rhs)

    steps = 20

    def run_steps() -> None:
        for _ in range(steps):
            step()

    per_step = measure(run_steps, repeats=5)
    row = {"dofs": A.shape[0], "nnz_A": A.nnz, "nnz_LU": lu.L.nnz + lu.U.nnz,
           "splu_s": fact["median"], "splu_q1_s": fact["q1"], "splu_q3_s": fact["q3"],
           "step_ms": 1e3 * per_step["median"] / steps,
           "step_q1_ms": 1e3 * per_step["q1"] / steps, "step_q3_ms": 1e3 * per_step["q3"] / steps}
    return [row], ""


def main() -> None:
    rows = []
    for n in PLATE_CELLS:
        mesh = plate_mesh(n, lx=0.1)
        rows.append(assembly_row(f"plate {n}x{n}", mesh.nodes, mesh.triangles))
    try:
        from facetrack_cli.fem.mesh import build_face_mesh
    except ImportError:
        face_note = "face mesh not available"
    else:
        face = build_face_mesh()
        rows.append(assembly_row("face", face.nodes, face.triangles, face.thickness))
        face_note = ""
    plates = rows[: len(PLATE_CELLS)]
    nodes = np.array([r["nodes"] for r in plates], dtype=float)
    times = np.array([r["median_s"] for r in plates])
    growth = {"time_ratio_4k_over_500": times[-1] / times[0],
              "node_ratio_4k_over_500": nodes[-1] / nodes[0],
              "loglog_exponent": float(np.polyfit(np.log(nodes), np.log(times), 1)[0])}
    factor_rows, factor_note = face_model_rows()
    notes = [f"Assembly growth 500 → 4k nodes: time ×{growth['time_ratio_4k_over_500']:.2f} for "
             f"nodes ×{growth['node_ratio_4k_over_500']:.2f} (log-log exponent "
             f"{growth['loglog_exponent']:.2f}; 1 = linear). Times are medians of 7 calls."]
    if face_note:
        notes.append(face_note)
    if factor_rows:
        r = factor_rows[0]
        notes.append(f"Face model, Newmark (β=¼, γ=½, Δt={DT:.4g} s): splu {r['splu_s']:.3g} s "
                     f"for {r['dofs']} free DOFs (nnz LU {r['nnz_LU']}), one step "
                     f"{r['step_ms']:.3g} ms.")
    else:
        notes.append(factor_note)
    write_results("bench_fem", "FEM assembly and face-model factorization", rows,
                  ["mesh", "nodes", "triangles", "dofs", "nnz_K", "median_s", "q1_s", "q3_s"],
                  notes="\n\n".join(notes),
                  extra={"growth": growth, "face_model": factor_rows,
                         "face_model_note": factor_note,
                         "newmark": {"beta": BETA, "gamma": GAMMA, "dt_s": DT}})


if __name__ == "__main__":
    main()
