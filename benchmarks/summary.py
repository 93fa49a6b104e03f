"""Collect every ``results/<name>.md`` into ``results/SUMMARY.md`` with the machine metadata,
the speed targets first: ``bench_targets.json``'s, and the MediaPipe comparison over ten
minutes when ``results/peers-600s.json`` exists (``bench_peers.py --seconds 600``: the
ratios ``ratio_marginal_per_frame`` and ``ratio_facetrack_over_mediapipe`` with their goals
``goal_ratio_marginal`` and ``goal_ratio_whole_process_10min``, issue 29's)."""

from __future__ import annotations

import json
from typing import Any

from common import RESULTS, machine_metadata

#: The MediaPipe rows: (target, ratio key, goal key) of ``peers-600s.json``.
PEER_TARGETS = (
    ("facetrack / MediaPipe FaceMesh, 640x480, per frame", "ratio_marginal_per_frame",
     "goal_ratio_marginal"),
    ("facetrack / MediaPipe FaceMesh, 640x480, 10-minute video, whole process",
     "ratio_facetrack_over_mediapipe", "goal_ratio_whole_process_10min"),
)


def targets() -> list[str]:
    """The targets table (markdown lines), or nothing before ``bench_targets.py`` has run."""
    path = RESULTS / "bench_targets.json"
    if not path.exists():
        return []
    data = json.loads(path.read_text())
    rows: list[dict[str, Any]] = list(data["targets"])
    peers = RESULTS / "peers-600s.json"
    runs = json.loads(peers.read_text()) if peers.exists() else None
    for target, key, goal in PEER_TARGETS if runs else ():
        rows.append({"target": target, "value": runs[key], "goal": f">= {runs[goal]:g}",
                     "met": "yes" if runs[key] >= runs[goal] else "NO"})
    load = data["load_average"]
    return ["## Speed targets (issues 14 and 29, issue 29's goals)", "",
            "| target | value | goal | met |", "|---|---|---|---|",
            *(f"| {r['target']} | {r['value']:.3g} | {r['goal']} | {r['met']} |" for r in rows),
            "", f"Measured {data['machine']['date']}, load average (1, 5, 15 min) "
            f"{', '.join(f'{v:.2f}' for v in load['before'])} before and "
            f"{', '.join(f'{v:.2f}' for v in load['after'])} after "
            f"({'--quick, ' if data['settings']['quick'] else ''}"
            f"{data['settings']['seconds']} s inputs)"
            + (f"; MediaPipe's rows {runs['machine']['date']}" if runs else "") + ".", ""]


def main() -> None:
    meta = machine_metadata()
    parts = ["# facetrack benchmarks", "",
             f"- CPU: {meta['cpu']} ({meta['cores']} cores)",
             f"- Python {meta['python']} on {meta['platform']}",
             "- Libraries: " + ", ".join(f"{k} {v}" for k, v in meta["libraries"].items() if v),
             f"- Threads: {json.dumps(meta['threads'])}",
             f"- Date: {meta['date']}", "", *targets()]
    for md in sorted(RESULTS.glob("*.md")):
        if md.name != "SUMMARY.md":
            parts += [md.read_text(), ""]
    (RESULTS / "SUMMARY.md").write_text("\n".join(parts))
    print(f"wrote {RESULTS / 'SUMMARY.md'}")


if __name__ == "__main__":
    main()
