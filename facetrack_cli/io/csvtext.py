"""CSV text of a numeric table, formatted a block of rows at a time.

The text is byte for byte what ``DataFrame.to_csv(path, index=False)`` writes (pandas 3):
a header line, then each cell as numpy's ``str`` of its value — the shortest decimal that
reads back as the same float32 or float64 — NaN as an empty cell, lines ending in
``os.linesep``. pandas gets there through numpy's Dragon4, one cell at a time, and
Python's ``csv`` writer.

Here a float32 cell's shortest decimal is found for whole blocks with array arithmetic
(:func:`float32_shortest`: the fewest decimal places whose rounding reads back as the same
float32), and its digits are written into a byte matrix, a fixed-width slot per cell, whose
unused bytes are dropped at the end. Cells where that reasoning has an edge (near-ties of
the rounding; magnitudes numpy writes in scientific notation, or not at all: NaN is an
empty cell) are formatted by numpy itself, so the text never differs.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterator

import numpy as np
import pandas as pd

#: Rows formatted at once: a block's byte matrix and the temporaries of its digits take a
#: few MB for a table of a few hundred columns, so memory stays flat in the video's length
#: and the temporaries stay in cache (``benchmarks/bench_track.py`` measures memory, and the
#: CSV writing among a run's fixed costs).
BLOCK = 256
#: Bytes of a cell's slot: enough for any int64, float64 repr or float32 str.
SLOT = 24
# numpy writes a float32 positionally for 1e-4 <= |x| < 1e6 (float64: < 1e16, as Python)
_F32_POSITIONAL = (1e-4, 1e6)
_POW10 = np.array([float(10**k) for k in range(23)])  # each exact
_POW10_INT = np.array([10**k for k in range(19)], dtype=np.int64)
# a float64 that is exactly halfway between two float32 values: bit 28 set, bits 0–27 clear
_HALF32 = np.uint64(1 << 28)
_LOW29 = np.uint64((1 << 29) - 1)
# a positional float32 slot: the sign and up to 6 whole digits, the point at byte 10,
# up to 13 fraction digits (4 zeros and 9 significant ones)
_POINT = 10


def supported(df: pd.DataFrame) -> bool:
    """Whether every column is a plain numpy bool, integer, float32 or float64 column
    (others, e.g. nullable extension types, go through pandas)."""
    if isinstance(df.columns, pd.MultiIndex):
        return False
    return all(
        isinstance(dtype, np.dtype) and (dtype.kind in "biu" or dtype in (np.float32, np.float64))
        for dtype in df.dtypes
    )


def float32_shortest(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shortest round-trip decimals of float32 values, a block at once.

    Parameters
    ----------
    values : (n,) float32

    Returns
    -------
    integer : (n,) int64
        N with ``N · 10**-places`` the shortest decimal that reads back as the value (of
        those, the nearest to it): what numpy's ``str`` writes. Meaningful where ``exact``.
    places : (n,) int64
        Decimal places of that decimal (≤ 0: a whole number).
    exact : (n,) bool
        True where the value is written positionally from (integer, places); False where
        numpy must format the cell: zero, NaN, ±inf, magnitudes outside [1e-4, 1e6),
        near-ties of the rounding, and decimals whose float64 is a float32 halfway point
        (where reading back would round twice).
    """
    x32 = np.asarray(values, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        magnitude = np.abs(x32.astype(np.float64))
        exact = (magnitude >= _F32_POSITIONAL[0]) & (magnitude < _F32_POSITIONAL[1])
    integer = np.zeros(len(x32), np.int64)
    places = np.zeros(len(x32), np.int64)
    cells = np.flatnonzero(exact)
    m = magnitude[cells]
    m32 = m.astype(np.float32)
    # Decimal places k to try: from rounding to the digit above the leading one (slack
    # for log10's rounding) to 9 significant digits or more, which always read back.
    # Reading back is monotone in k (the interval around a value is symmetric but at
    # powers of two, the 33 of which in range the tests check one by one), so the fewest
    # places are found by bisection.
    low = -np.floor(np.log10(m)).astype(np.int64) - 1
    high = low + 10
    doubtful = np.zeros(len(cells), bool)
    while (open_ := low < high).any():
        mid = (low + high) // 2
        _, value, unsure = _rounded(m, mid)
        reads_back = value.astype(np.float32) == m32
        doubtful |= open_ & (unsure | _halfway(value))
        high = np.where(open_ & reads_back, mid, high)
        low = np.where(open_ & ~reads_back, mid + 1, low)
    whole, value, unsure = _rounded(m, high)
    exact[cells[doubtful | unsure | _halfway(value)]] = False
    integer[cells], places[cells] = whole.astype(np.int64), high
    return integer, places, exact


def _rounded(magnitude: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Magnitudes rounded to ``k`` decimal places (|k| ≤ 22): the integer
    N = round(m·10**k), the float64 nearest N·10**-k, and whether m·10**k was too near a
    tie for its one rounding (relative 1.1e-16) to say which way N goes."""
    up = k >= 0
    scale = _POW10[np.abs(k)]
    t = np.where(up, magnitude * scale, magnitude / scale)
    whole = np.floor(t + 0.5)
    near_tie = np.abs(t - np.floor(t) - 0.5) < 1e-12 * np.maximum(t, 1.0)
    # N / 10**k and N · 10**-k are each one correctly rounded operation on exact operands
    return whole, np.where(up, whole / scale, whole * scale), near_tie


def _halfway(value: np.ndarray) -> np.ndarray:
    """Whether each float64 lies exactly halfway between two float32 values."""
    return (value.view(np.uint64) & _LOW29) == _HALF32


def _positional(integer: np.ndarray, places: np.ndarray, negative: np.ndarray) -> np.ndarray:
    """(n, SLOT) uint8: ``±N·10**-places`` written as numpy writes a float32 positionally
    (at least one digit after the point, a zero before it), 0 where no byte is written:
    the whole part right-aligned before the point, the fraction after it.

    One pass per digit position, over as many positions as the longest whole part and
    fraction of the block need (3 and 12 for a state table, not the slot's 9 and 13), each
    pass a division by the constant 10 (which numpy does by multiplication)."""
    shown = np.maximum(places, 1)  # 3 → "3.0"
    whole, fraction = np.divmod(integer * _POW10_INT[shown - places], _POW10_INT[shown])
    out = np.zeros((len(integer), SLOT), np.uint8)
    width = np.maximum(np.searchsorted(_POW10_INT, whole, side="right"), 1)
    for r in range(int(width.max(initial=1))):  # digit r from the right of the whole part
        whole = _digit_into(out[:, _POINT - 1 - r], whole, r < width)
    out[np.flatnonzero(negative), (_POINT - 1 - width)[negative]] = ord("-")
    out[:, _POINT] = ord(".")
    # the fraction's digits, left-aligned after the point, written from the right
    most = int(shown.max(initial=1))
    fraction *= _POW10_INT[most - shown]
    for j in range(most - 1, -1, -1):
        fraction = _digit_into(out[:, _POINT + 1 + j], fraction, j < shown)
    return out


def _digit_into(column: np.ndarray, number: np.ndarray, written: np.ndarray) -> np.ndarray:
    """Write the last decimal digit of each ``number`` into ``column`` as ASCII where
    ``written`` (else 0); the numbers without it."""
    rest = number // 10
    digit = (number - rest * 10).astype(np.uint8)
    digit += ord("0")
    digit *= written
    column[:] = digit
    return rest


def _slots(block: np.ndarray) -> np.ndarray:
    """(B, C) values of one dtype → (B, C, SLOT) uint8: each cell's text, 0 where no byte
    is written."""
    if block.dtype.kind == "b":
        text = np.where(block, b"True", b"False").astype(f"S{SLOT}")
    elif block.dtype.kind in "iu":
        text = block.astype(f"S{SLOT}")
    elif block.dtype == np.float64:
        # Python's repr is the same shortest, nearest decimal as numpy's str
        text = np.array([[repr(v) for v in row] for row in block.tolist()], dtype=f"S{SLOT}")
        text[np.isnan(block)] = b""
    else:
        values = block.ravel()
        integer, places, exact = float32_shortest(values)
        out = np.zeros((len(values), SLOT), np.uint8)
        out[exact] = _positional(integer[exact], places[exact], values[exact] < 0)
        other = ~exact & ~np.isnan(values)
        if other.any():
            out[other] = _bytes(values[other].astype(str))
        return out.reshape(*block.shape, SLOT)
    return _bytes(text.ravel()).reshape(*block.shape, SLOT)


def _bytes(text: np.ndarray, width: int = SLOT) -> np.ndarray:
    """(n,) strings → (n, width) uint8, 0-padded."""
    return np.ascontiguousarray(text, dtype=f"S{width}").view(np.uint8).reshape(len(text), width)


def csv_lines(df: pd.DataFrame, block: int = BLOCK) -> Iterator[str]:
    """The CSV text of ``df`` (index left out), a header then blocks of ``block`` rows.

    Parameters
    ----------
    df : pandas.DataFrame
        Columns of numpy bool, integer, float32 or float64 (:func:`supported`).
    block : int
        Rows per piece of text.

    Yields
    ------
    str
        The header line, then the text of each block of rows, lines ending ``os.linesep``.
    """
    if not supported(df):
        raise ValueError("csv_lines formats numpy bool, integer and float32/64 columns only")
    header = io.StringIO()
    csv.writer(header, lineterminator=os.linesep).writerow([str(c) for c in df.columns])
    yield header.getvalue()
    # columns of one dtype are formatted together, as one block
    groups: dict[np.dtype, list[int]] = {}
    for j, dtype in enumerate(df.dtypes):
        groups.setdefault(dtype, []).append(j)
    # the columns as they are held (views, no copy): a block's cells are copied per block,
    # so the writer's memory does not grow with the table
    columns = [df.iloc[:, j].to_numpy() for j in range(df.shape[1])]
    end = np.frombuffer(os.linesep.encode(), np.uint8)
    for start in range(0, len(df), block):
        B = min(block, len(df) - start)
        # every cell a slot followed by its separator; the unused bytes are 0, dropped
        matrix = np.zeros((B, df.shape[1], SLOT + len(end)), np.uint8)
        matrix[:, :-1, SLOT] = ord(",")
        matrix[:, -1, SLOT:] = end
        for dtype, index in groups.items():
            cells = np.stack([columns[j][start:start + B] for j in index], axis=1)
            matrix[:, index, :SLOT] = _slots(cells.astype(dtype, copy=False))
        yield matrix[matrix != 0].tobytes().decode("ascii")


def write_csv(path: str | os.PathLike[str], df: pd.DataFrame) -> None:
    """Write ``df`` as CSV to ``path``: :func:`csv_lines` when every column is a plain
    numpy number, else pandas (the same text either way)."""
    if not supported(df):
        df.to_csv(path, index=False)
        return
    with open(path, "w", encoding="utf-8", newline="") as out:
        out.writelines(csv_lines(df))
