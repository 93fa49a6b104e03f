"""The one exception type that reaches the user as a one-line message.

Commands raise :class:`FacetrackError` for anything the user can fix (bad input file,
unwritable output, ...). ``cli.main`` prints ``facetrack: error: <message>`` and exits
with :attr:`FacetrackError.exit_code` — 2 for usage problems, 1 for failures — never a
traceback.
"""

from __future__ import annotations

USAGE = 2
FAILURE = 1


class FacetrackError(Exception):
    """A problem with the user's input or environment, with its exit status.

    Parameters
    ----------
    message : str
        One line naming the file (or option) and the problem.
    exit_code : int
        ``errors.FAILURE`` (1) or ``errors.USAGE`` (2).
    """

    def __init__(self, message: str, exit_code: int = FAILURE) -> None:
        super().__init__(message)
        self.exit_code = exit_code


class UsageProblem(FacetrackError):
    """Bad command-line usage found after parsing (exit status 2)."""

    def __init__(self, message: str) -> None:
        super().__init__(message, USAGE)
