"""Collect every ``results/<name>.md`` into ``results/SUMMARY.md`` with the machine metadata,
the issue 14 targets first (``bench_targets.json``, and the MediaPipe comparison when
``results/peers.json`` exists: ``{"mediapipe_fps_640x480": float,
"facetrack_fps_640x480": float}``, frames per second on the same 640×480 video)."""

from __future__ import annotations

import json
from typing import Any

from common import RESULTS, machine_metadata

#: facetrack's frames per second over MediaPipe FaceMesh's, on the same video (issue 14).
PEERS_GOAL = 10.0


def targets() -> list[str]:
    """The targets table (markdown lines), or nothing before ``bench_targets.py`` has run."""
    path = RESULTS / "bench_targets.json"
    if not path.exists():
        return []
    data = json.loads(path.read_text())
    rows: list[dict[str, Any]] = list(data["targets"])
    peers = RESULTS / "peers.json"
    if peers.exists():
        fps = json.loads(peers.read_text())
        ratio = fps["facetrack_fps_640x480"] / fps["mediapipe_fps_640x480"]
        rows.append({"target": "facetrack / MediaPipe FaceMesh frames/s, 640x480",
                     "value": ratio, "goal": f">= {PEERS_GOAL:g}",
                     "met": "yes" if ratio >= PEERS_GOAL else "NO"})
    load = data["load_average"]
    return ["## Targets (issue 14)", "", "| target | value | goal | met |", "|---|---|---|---|",
            *(f"| {r['target']} | {r['value']:.3g} | {r['goal']} | {r['met']} |" for r in rows),
            "", f"Measured {data['machine']['date']}, load average (1, 5, 15 min) "
            f"{', '.join(f'{v:.2f}' for v in load['before'])} before and "
            f"{', '.join(f'{v:.2f}' for v in load['after'])} after "
            f"({'--quick, ' if data['settings']['quick'] else ''}"
            f"{data['settings']['seconds']} s inputs).", ""]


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
