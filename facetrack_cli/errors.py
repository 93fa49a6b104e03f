"""The one exception type that reaches the user as a one-line message.

Commands raise :class:`FacetrackError` for anything the user can fix (bad input file,
unwritable output, ...). ``cli.main`` prints ``facetrack: error: <message>`` and exits
with :attr:`FacetrackError.exit_code` — 2 for usage problems, 1 for failures — never a
traceback.
"""

from __future__ import annotations

USAGE = 2
FAILURE = 1


#: Every character ``str.splitlines`` breaks a line at, as Python escapes it.
_LINE_BREAKS = {ord(c): repr(c)[1:-1] for c in "\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"}


class FacetrackError(Exception):
    """A problem with the user's input or environment, with its exit status.

    Parameters
    ----------
    message : str
        One line naming the file (or option) and the problem. Line breaks in it (quoted
        from a file: a CSV cell or column name may hold them) are shown escaped, so the
        message stays one line whatever it quotes.
    exit_code : int
        ``errors.FAILURE`` (1) or ``errors.USAGE`` (2).

    >>> print(FacetrackError("s.csv: no column 'frame' (columns: 'a\\nb', 'x.c')"))
    s.csv: no column 'frame' (columns: 'a\\nb', 'x.c')
    """

    def __init__(self, message: str, exit_code: int = FAILURE) -> None:
        super().__init__(message.translate(_LINE_BREAKS))
        self.exit_code = exit_code


class UsageProblem(FacetrackError):
    """Bad command-line usage found after parsing (exit status 2)."""

    def __init__(self, message: str) -> None:
        super().__init__(message, USAGE)
