"""Rows kept on disk as they are measured (facetrack_cli.pipeline.rowstore), against the
table built in memory (``rows_table``), and the state files written from them against
those written from that table."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from facetrack_cli.io import states as states_io
from facetrack_cli.io.states import read_states, write_states
from facetrack_cli.pipeline import rowstore
from facetrack_cli.pipeline.measure import rows_table, value_columns
from facetrack_cli.pipeline.rowstore import Rows, RowStore, StoredTable
from facetrack_cli.pipeline.track import EstimatedTable, with_estimates

MUSCLES = ["jaw_open", "corrugator_l"]
TEMPLATES = ["mouth", "brow"]
COLUMNS = value_columns(MUSCLES, TEMPLATES, turns=True)


def groups(rng: np.random.Generator, sizes: list[int], start: float = 0.0) -> list[Rows]:
    out = []
    for size in sizes:
        stamps = start + np.arange(size) / 30.0
        start = float(stamps[-1]) + 1 / 30.0
        values = rng.standard_normal((size, len(COLUMNS))).astype(np.float32)
        values[rng.random(values.shape) < 0.05] = np.nan
        out.append(Rows(stamps, (rng.random(size) > 0.2).astype(np.int64), values))
    return out


@pytest.fixture
def passes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
           ) -> tuple[list[RowStore], list[Rows], np.ndarray]:
    """Two passes of groups of 3 and 2 rows, flushed every 5 rows; the second leaves out
    its first 4 rows (an overlap). The stores, the rows they keep, the overlap's times."""
    monkeypatch.setattr(rowstore, "FLUSH_ROWS", 5)
    rng = np.random.default_rng(5)
    first, second = groups(rng, [3, 2, 3, 3, 1]), groups(rng, [3, 3, 2, 3], start=1.0)
    a, b = RowStore(tmp_path / "a", COLUMNS), RowStore(tmp_path / "b", COLUMNS, skip=4)
    for rows in first:
        a.append(rows)
    for rows in second:
        b.append(rows)
    joined = np.concatenate([r.timestamp for r in second])
    kept = Rows(*(np.concatenate(part)[4:] for part in zip(*second, strict=True)))
    return [a, b], [*first, kept], joined[:4]


def test_stores_read_back_the_table_rows_table_builds(
        passes: tuple[list[RowStore], list[Rows], np.ndarray]) -> None:
    stores, kept, overlap = passes
    table = StoredTable(stores)
    expected = rows_table(list(kept), MUSCLES, TEMPLATES, turns=True)
    assert len(table) == len(expected) == 12 + 7
    assert table.columns == list(expected.columns)
    pd.testing.assert_frame_equal(table.frame(), expected, check_exact=True)
    np.testing.assert_array_equal(stores[1].skipped, overlap)
    for start, stop in [(0, 19), (3, 11), (11, 13), (12, 12), (17, 40)]:
        pd.testing.assert_frame_equal(
            table.block(start, stop), expected.iloc[start:stop], check_exact=True)
        for name in ("frame", "timestamp", "success", "pose.yaw"):
            np.testing.assert_array_equal(table.values(name, start, stop),
                                          expected[name].to_numpy()[start:stop])
            assert table.values(name).dtype == expected[name].dtype


def test_a_store_pickles_only_once_flushed(
        passes: tuple[list[RowStore], list[Rows], np.ndarray], tmp_path: Path) -> None:
    stores, _, _ = passes
    with pytest.raises(ValueError, match="flush"):
        pickle.dumps(stores[0])  # 12 rows, the last 2 held in memory
    stores[0].flush()
    back = pickle.loads(pickle.dumps(stores[0]))
    pd.testing.assert_frame_equal(StoredTable([back]).frame(), StoredTable([stores[0]]).frame())
    empty = RowStore(tmp_path / "empty", COLUMNS, skip=3)
    assert len(empty) == 0 and empty.values("timestamp").dtype == np.float64


@pytest.mark.parametrize("suffix", [".csv", ".exr"])
def test_state_files_from_disk_are_those_of_the_table_in_memory(
        passes: tuple[list[RowStore], list[Rows], np.ndarray], tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch, suffix: str) -> None:
    """The CSV a block of 4 rows at a time: the same bytes as the whole DataFrame's; the
    EXR a column at a time: the same values and attributes."""
    monkeypatch.setattr(states_io, "CSV_BLOCK_ROWS", 4)
    stores, _, _ = passes
    table = StoredTable(stores)
    X = np.random.default_rng(2).random((len(table), len(MUSCLES))).astype(np.float32)
    estimated = EstimatedTable(table, X, MUSCLES)
    frame = with_estimates(table.frame(), X, MUSCLES)
    pd.testing.assert_frame_equal(estimated.frame(), frame, check_exact=True)
    ours, theirs = tmp_path / f"disk{suffix}", tmp_path / f"memory{suffix}"
    states_io.write_state_files([(ours, estimated, {"fps": 30.0})])
    write_states(theirs, frame, {"fps": 30.0})
    assert ours.read_bytes() == theirs.read_bytes()
    back = read_states(ours)
    assert list(back.columns) == list(frame.columns)
    if suffix == ".exr":
        assert back.attrs["fps"] == 30.0
        pd.testing.assert_frame_equal(back.drop(columns="timestamp"),
                                      frame.drop(columns="timestamp"), check_exact=True)
