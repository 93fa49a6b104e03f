"""The bulk CSV writer (facetrack_cli.io.csvtext) against pandas' own ``to_csv``: the same bytes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from facetrack_cli.io.csvtext import csv_lines, float32_shortest, supported, write_csv

F32 = np.float32


def pandas_text(df: pd.DataFrame) -> str:
    return df.to_csv(index=False)


def bulk_text(df: pd.DataFrame, block: int = 2048) -> str:
    return "".join(csv_lines(df, block=block))


def edge_float32() -> np.ndarray:
    """Values at every edge the writer reasons about."""
    tiny = np.finfo(F32).tiny
    edges = [
        np.nan, np.inf, -np.inf, 0.0, -0.0, 1.0, -1.0, 3.0, 0.1, 0.5, 1 / 3, 2 / 3, 120.0,
        1e-4, 1.0001e-4, 9.9999e-5, 1e6, 999999.94, 999999.0, 1e5, 1e7, 16777216.0, 123456.7,
        tiny, tiny / 2, np.finfo(F32).smallest_subnormal, float(np.finfo(F32).max), 1e-45,
        3.4028235e38, 9.999999e-5, 0.00012345678, 12345.679, 65504.0, 0.3, 0.7, 2.675,
    ]
    values = np.array(edges, dtype=F32)
    powers = np.ldexp(np.ones(80, F32), np.arange(-40, 40)).astype(F32)  # lopsided intervals
    with np.errstate(over="ignore"):
        near = np.concatenate([np.nextafter(values, F32(np.inf)),
                               np.nextafter(values, F32(-np.inf))])
    decimals = (np.arange(1, 2000, dtype=np.float64) / 1000).astype(F32)  # many short ones
    out = np.concatenate([values, powers, near, decimals])
    return np.concatenate([out, -out])


def test_edge_values_give_pandas_bytes() -> None:
    values = edge_float32()
    df = pd.DataFrame({"frame": np.arange(len(values)), "v": values,
                       "t": values.astype(np.float64)})
    assert bulk_text(df) == pandas_text(df)


def test_random_bit_patterns_give_pandas_bytes() -> None:
    rng = np.random.default_rng(14)
    bits = rng.integers(0, 2**32, 200_000, dtype=np.uint64).astype(np.uint32)
    df = pd.DataFrame({"f32": bits.view(F32),
                       "f64": rng.integers(0, 2**63, 200_000).view(np.float64)})
    assert bulk_text(df) == pandas_text(df)


@pytest.mark.parametrize("scale", [1e-6, 1e-3, 1.0, 320.0, 2e5])
def test_tracking_like_magnitudes_give_pandas_bytes(scale: float) -> None:
    rng = np.random.default_rng(int(scale * 1e6) % 2**32)
    n = 20_000
    df = pd.DataFrame({
        "frame": np.arange(n),
        "timestamp": np.arange(n) / 29.97,
        "success": rng.integers(0, 2, n),
        **{f"x.{i}": (rng.standard_normal(n) * scale).astype(F32) for i in range(4)},
    })
    df.loc[::7, "x.0"] = np.nan
    assert bulk_text(df) == pandas_text(df)


def test_the_fast_path_covers_ordinary_values() -> None:
    """The cells numpy formats itself are the edges, not the bulk (else no gain)."""
    rng = np.random.default_rng(3)
    values = (rng.standard_normal(100_000) * 50).astype(F32)
    values = values[np.abs(values) >= 1e-4]
    _, _, exact = float32_shortest(values)
    assert exact.mean() > 0.99


def test_blocks_ints_bools_and_odd_names() -> None:
    rng = np.random.default_rng(5)
    n = 37
    df = pd.DataFrame({
        "frame": np.arange(n, dtype=np.int64),
        "a,b": rng.integers(-(2**63), 2**63 - 1, n, dtype=np.int64),
        'q"uote': rng.integers(0, 2**64 - 1, n, dtype=np.uint64),
        "small": rng.integers(-5, 5, n).astype(np.int8),
        "flag": rng.integers(0, 2, n).astype(bool),
        "y": rng.standard_normal(n).astype(F32),
    })
    expected = pandas_text(df)
    for block in (1, 4, 36, 37, 1000):
        assert bulk_text(df, block=block) == expected
    assert bulk_text(df.iloc[:0]) == pandas_text(df.iloc[:0])


@settings(max_examples=60, deadline=None)
@given(
    hnp.arrays(F32, st.integers(1, 40), elements=st.floats(width=32, allow_nan=True)),
    hnp.arrays(np.float64, 1, elements=st.floats(allow_nan=True)),
)
def test_any_floats_give_pandas_bytes(f32: np.ndarray, f64: np.ndarray) -> None:
    df = pd.DataFrame({"a": f32, "b": np.resize(f64, len(f32)), "c": -f32})
    assert bulk_text(df, block=7) == pandas_text(df)


def test_write_csv_writes_pandas_bytes_and_hands_other_columns_to_pandas(tmp_path: Path) -> None:
    df = pd.DataFrame({"frame": [0, 1, 2], "v": np.array([0.25, np.nan, -3.5], F32)})
    write_csv(tmp_path / "a.csv", df)
    assert (tmp_path / "a.csv").read_bytes() == pandas_text(df).encode()
    nullable = df.assign(n=pd.array([1, None, 3], dtype="Int64"))
    assert not supported(nullable)
    write_csv(tmp_path / "b.csv", nullable)
    assert (tmp_path / "b.csv").read_bytes() == pandas_text(nullable).encode()
    with pytest.raises(ValueError, match="columns only"):
        next(csv_lines(nullable))
