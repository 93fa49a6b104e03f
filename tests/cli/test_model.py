"""``facetrack model info|verify``: the printed description and verification table, parsed."""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any

from facetrack_cli.fem.muscles import MUSCLE_NAMES

Facetrack = Callable[..., Any]  # the `facetrack` fixture of conftest.py


def fields(text: str) -> dict[str, str]:
    """``key  value`` lines of ``model info`` as a dict."""
    out = {}
    for line in text.splitlines():
        key, _, value = line.partition(" ")
        out[key] = value.strip()
    return out


def test_info_describes_the_face_model(facetrack: Facetrack) -> None:
    outcome = facetrack("model", "info")
    assert outcome.code == 0, outcome.stderr
    info = fields(outcome.stdout)
    nodes = int(info["nodes"])
    assert nodes >= 1500
    assert int(info["elements"].split()[0]) > nodes  # a triangulated surface: ~2 per node
    assert int(info["DOF"].split()[0]) == 6 * nodes
    count, _, names = info["muscles"].partition(":")
    assert int(count) == len(MUSCLE_NAMES)
    assert [n.strip() for n in names.split(",")] == list(MUSCLE_NAMES)
    frequencies = [float(f) for f in re.findall(r"[\d.]+", info["frequencies"].split("Hz")[0])]
    assert len(frequencies) == 6 and frequencies == sorted(frequencies) and frequencies[0] > 0


def test_verify_quick_passes_every_case(facetrack: Facetrack) -> None:
    outcome = facetrack("model", "verify", "--quick")
    assert outcome.code == 0, outcome.stderr
    lines = outcome.stdout.splitlines()
    assert lines[0].split()[:2] == ["case", "value"] and set(lines[1]) == {"-"}
    rows = [line.rsplit(maxsplit=5) for line in lines[2:] if line.strip()]
    assert len(rows) >= 5
    for name, _value, _expected, error, tolerance, result in rows:
        assert result == "ok", name
        assert float(error) <= float(tolerance), name
