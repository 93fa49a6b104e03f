"""Every parser of files from elsewhere, on mutated files (``support.fuzz``): each outcome
is a result that passes the parser's oracle or the one-line :class:`FacetrackError`, never
another exception. A short, deterministic budget here; ``benchmarks/bench_fuzz.py`` runs
a long one."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from support.fuzz import PARSERS, Parser

from facetrack_cli.errors import FacetrackError

#: Examples per parser in CI (the issue's budget), the same ones on every run.
EXAMPLES = 500


def outcome(parser: Parser, folder: Path, data: bytes) -> str:
    """``"ok"`` or ``"refused"``; any other exception escapes (the test fails on it)."""
    path = folder / parser.target
    path.write_bytes(data)
    try:
        parser.run(path)
    except FacetrackError as e:
        message = str(e)
        assert len(message.splitlines()) == 1 and len(message) < 1000, repr(message)
        assert e.exit_code in (1, 2)
        return "refused"
    return "ok"


@pytest.mark.parametrize("name", sorted(PARSERS))
def test_mutated_files_give_a_result_or_one_line(name: str) -> None:
    parser = PARSERS[name]
    seen: dict[str, int] = {"ok": 0, "refused": 0}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        mutations = parser.setup(folder)

        @settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                  suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
        @given(mutations)
        def check(data: bytes) -> None:
            seen[outcome(parser, folder, data)] += 1

        check()
    # both kinds of outcome happen: the mutations reach past the first check and are not
    # all harmless
    assert seen["ok"] > 0 and seen["refused"] > 0, seen
    assert sum(seen.values()) >= EXAMPLES, seen
