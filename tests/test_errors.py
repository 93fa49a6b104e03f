"""The one-line error (facetrack_cli.errors)."""

from __future__ import annotations

import pytest

from facetrack_cli.errors import FacetrackError, UsageProblem


@pytest.mark.parametrize("kind", [FacetrackError, UsageProblem])
def test_line_breaks_quoted_from_a_file_are_shown_escaped(kind: type[FacetrackError]) -> None:
    """Every character ``str.splitlines`` breaks at, as a cell of a CSV may hold it."""
    breaks = "\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"
    message = str(kind(f"s.csv: unknown column '{breaks}'"))
    assert message.splitlines() == [message]
    assert message == "s.csv: unknown column '" + repr(breaks)[1:-1] + "'"
