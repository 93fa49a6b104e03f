"""``make demo``: the whole pipeline on built-in data, synth → train → track → eval.

Two takes of the same procedural face: a still, evenly lit training take of mixtures of
actions, whose labels (apexes, mixtures, head views) and every 3rd frame train the model,
and a test take with head motion, light change and noise that the model has not seen.
Outputs go to ``demo-out/`` (or the folder given as argument).
"""

from __future__ import annotations

import sys
from pathlib import Path

from facetrack_cli.cli.main import cli

STEPS = (
    (
        "render the training take",
        ["synth", "--out", "{out}/train", "--duration", "60", "--seed", "1", "--timeline",
         "random", "--force"],
    ),
    (
        "render a test take with head motion, light change and noise",
        [
            "synth",
            "--out",
            "{out}/test",
            "--duration",
            "30",
            "--seed",
            "2",
            "--timeline",
            "default",
            "--pose-scale",
            "0.1",
            "--pose-roll",
            "10",
            "--pose-yaw",
            "8",
            "--pose-shift",
            "0.04",
            "--light-gain",
            "0.2",
            "--light-bias",
            "10",
            "--noise",
            "2",
            "--labels-per-expression",
            "1",
            "--label-mixtures",
            "0",
            "--label-views",
            "none",
            "--force",
        ],
    ),
    (
        "train templates and RBF networks",
        ["train", "{out}/train", "-o", "{out}/face.ftm", "--force"],
    ),
    (
        "track the test take",
        [
            "track",
            "{out}/test/video.mkv",
            "-m",
            "{out}/face.ftm",
            "-o",
            "{out}/states.csv",
            "--exr",
            "{out}/states.exr",
            "--force",
        ],
    ),
    (
        "score it against the ground truth",
        [
            "eval",
            "{out}/states.csv",
            "--truth",
            "{out}/test/truth.csv",
            "--json",
            "{out}/report.json",
            "--markdown",
            "{out}/report.md",
            "--plots",
            "{out}/plots",
        ],
    ),
)


def main(argv: list[str] | None = None) -> int:
    out = Path((argv or sys.argv[1:] or ["demo-out"])[0])
    out.mkdir(parents=True, exist_ok=True)
    for i, (what, args) in enumerate(STEPS, 1):
        command = [a.format(out=out) for a in args]
        print(f"\n[{i}/{len(STEPS)}] {what}: facetrack {' '.join(command)}", flush=True)
        try:
            cli.main(args=command, prog_name="facetrack", standalone_mode=False)
        except Exception as exc:  # the CLI's own one-line message, then stop
            print(f"facetrack: error: {exc}", file=sys.stderr)
            return 1
    print(
        f"\nDone. Outputs in {out}/: test/video.mkv, face.ftm, states.csv, states.exr, "
        f"report.md, plots/"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
