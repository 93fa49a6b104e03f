"""Bounded reading of files that come from elsewhere (DESIGN.md "Reliability rules").

Model bundles, labels, keyframes, state files and takes travel between people and machines.
Every parser reads them only up to limits it states beside itself (its ``MAX_*`` constants),
so that a damaged or hostile file costs a bounded amount of memory and time and ends in
the one-line error. This module holds the reading that every text and JSON parser shares:
a file read up to a byte limit, and a JSON document refused past a nesting depth.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from facetrack_cli.errors import FacetrackError

#: Deepest nesting of arrays and objects a JSON file may have. facetrack's own files nest
#: at most 4 deep (a bundle's manifest, a take's ``meta.json``, a keyframe timeline);
#: Python's parser recurses once per level and raises ``RecursionError`` near 1,000.
MAX_JSON_DEPTH = 32

_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"', re.DOTALL)
_BRACKET = re.compile(r"[\[\]{}]")


def read_bytes(path: str | os.PathLike[str], limit: int, what: str) -> bytes:
    """The bytes of the file ``path``, reading no more than ``limit`` + 1 of them.

    Parameters
    ----------
    path : path-like
        The file (a FIFO or a device is read the same way, up to the limit).
    limit : int
        Most bytes the file may hold.
    what : str
        What the file is, for the refusal ("a labels.csv", "a keyframe file", ...).

    Raises
    ------
    FacetrackError
        The file holds more than ``limit`` bytes (the message names both sizes).
    OSError
        The file cannot be opened or read (callers word their own message).
    """
    source = Path(path)
    with source.open("rb") as f:
        size = os.fstat(f.fileno()).st_size
        if size > limit:
            raise FacetrackError(
                f"{source}: {size:,} bytes, more than the {limit:,} {what} may hold")
        data = f.read(limit + 1)
    if len(data) > limit:
        raise FacetrackError(f"{source}: more than the {limit:,} bytes {what} may hold")
    return data


def read_text(path: str | os.PathLike[str], limit: int, what: str,
              encoding: str = "utf-8-sig") -> str:
    """:func:`read_bytes` decoded as ``Path.read_text`` decodes: ``encoding``, and
    ``\\r\\n`` and ``\\r`` turned into ``\\n``.

    Raises
    ------
    FacetrackError, OSError
        As :func:`read_bytes`.
    UnicodeDecodeError
        The bytes are not text in ``encoding``.
    """
    text = read_bytes(path, limit, what).decode(encoding)
    return text.replace("\r\n", "\n").replace("\r", "\n")


def json_depth(text: str) -> int:
    """Deepest nesting of ``[`` and ``{`` in a JSON text, outside its strings.

    The text need not be valid JSON: an unclosed string counts the brackets after its
    opening quote, which only makes the answer larger.

    >>> json_depth('{"a": [1, {"b": "[[["}]}'), json_depth("3"), json_depth("[[]]")
    (3, 0, 2)
    """
    depth = deepest = 0
    for bracket in _BRACKET.finditer(_STRING.sub("", text)):
        depth += 1 if bracket.group() in "[{" else -1
        deepest = max(deepest, depth)
    return deepest


def shown(value: object, width: int = 40) -> str:
    """``repr(value)`` cut to ``width`` characters, so that a refusal quoting what a file
    holds stays one readable line.

    >>> shown("smile"), shown(10**50)
    ("'smile'", '100000000000000000000000000000000000000…')
    """
    text = repr(value)
    return text if len(text) <= width else text[:width - 1] + "…"


def reason(error: BaseException, width: int = 200) -> str:
    """A library's exception as a short reason: its message on one line, cut to ``width``
    characters (zipfile, numpy and OpenEXR may quote kilobytes of the file they read).

    >>> reason(ValueError("bad header\\n" + "x" * 300))[-12:]
    'xxxxxxxxxxx…'
    """
    text = " ".join(str(error).split()) or type(error).__name__
    return text if len(text) <= width else text[:width - 1] + "…"


def check_json_depth(text: str, source: str | os.PathLike[str]) -> None:
    """Refuse a JSON text nested deeper than :data:`MAX_JSON_DEPTH` before it is parsed.

    Raises
    ------
    FacetrackError
        ``"<source>: JSON nested <n> levels deep, more than <MAX_JSON_DEPTH>"``.
    """
    depth = json_depth(text)
    if depth > MAX_JSON_DEPTH:
        raise FacetrackError(
            f"{source}: JSON nested {depth} levels deep, more than {MAX_JSON_DEPTH}")
