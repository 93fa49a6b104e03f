"""Collect every ``results/<name>.md`` into ``results/SUMMARY.md`` with the machine metadata."""

from __future__ import annotations

import json

from common import RESULTS, machine_metadata


def main() -> None:
    meta = machine_metadata()
    parts = ["# facetrack benchmarks", "",
             f"- CPU: {meta['cpu']} ({meta['cores']} cores)",
             f"- Python {meta['python']} on {meta['platform']}",
             "- Libraries: " + ", ".join(f"{k} {v}" for k, v in meta["libraries"].items() if v),
             f"- Threads: {json.dumps(meta['threads'])}",
             f"- Date: {meta['date']}", ""]
    for md in sorted(RESULTS.glob("*.md")):
        if md.name != "SUMMARY.md":
            parts += [md.read_text(), ""]
    (RESULTS / "SUMMARY.md").write_text("\n".join(parts))
    print(f"wrote {RESULTS / 'SUMMARY.md'}")


if __name__ == "__main__":
    main()
