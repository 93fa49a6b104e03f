"""``facetrack model``: describe the face model and run the verification cases."""

from __future__ import annotations

import numpy as np

from facetrack_cli.fem.model import build_face_model, natural_frequencies
from facetrack_cli.fem.verify import VerificationCase, run_verification


def model_summary(resolution: float = 1.0) -> str:
    """A few lines describing the face model at ``resolution``."""
    model = build_face_model(resolution=resolution)
    mesh = model.mesh
    freqs = natural_frequencies(model, k=6)
    lines = [
        f"nodes      {mesh.nodes.shape[0]}",
        f"elements   {mesh.triangles.shape[0]} (flat shells: CST membrane + DKT bending)",
        f"DOF        {6 * mesh.nodes.shape[0]} ({len(model.free_dofs)} free after skull "
        "attachment)",
        f"thickness  {1e3 * mesh.thickness.min():.1f}–{1e3 * mesh.thickness.max():.1f} mm",
        "frequencies " + ", ".join(f"{f:.1f}" for f in np.asarray(freqs)) + " Hz (lowest six)",
        f"muscles    {len(model.reduced.names)}: " + ", ".join(model.reduced.names),
        "regions    " + ", ".join(f"{name} ({len(idx)})" for name, idx in mesh.regions.items()),
    ]
    gain = np.linalg.solve(model.reduced.K_r, model.reduced.B_r)
    lines.append(f"static gain |K_r⁻¹B_r − I|max = {np.abs(gain - np.eye(len(gain))).max():.2e}")
    return "\n".join(lines)


def _static_gain_case() -> VerificationCase:
    model = build_face_model(resolution=0.5)
    gain = np.linalg.solve(model.reduced.K_r, model.reduced.B_r)
    error = float(np.abs(gain - np.eye(len(gain))).max())
    return VerificationCase(
        name="reduced model static gain = I",
        value=error,
        expected=0.0,
        error=error,
        tolerance=1e-8,
        passed=error <= 1e-8,
    )


def verification_table(quick: bool = False) -> tuple[str, bool]:
    """The verification cases as an aligned text table, and whether all passed."""
    cases = [*run_verification(quick=quick), _static_gain_case()]
    width = max(len(c.name) for c in cases)
    header = f"{'case':<{width}} {'value':>12} {'expected':>12} {'error':>10} {'tol':>8}  result"
    rows = [header, "-" * len(header)]
    for c in cases:
        rows.append(
            f"{c.name:<{width}} {c.value:>12.6g} {c.expected:>12.6g} {c.error:>10.2e} "
            f"{c.tolerance:>8.1e}  {'ok' if c.passed else 'FAIL'}"
        )
    return "\n".join(rows), all(c.passed for c in cases)
