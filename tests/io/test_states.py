"""State tables as CSV and OpenEXR (facetrack_cli.io.states), checked with OpenImageIO."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import OpenEXR
import OpenImageIO as oiio  # noqa: N813 (its documented alias)
import pandas as pd
import pytest

from facetrack_cli import __version__
from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.io import states as states_module
from facetrack_cli.io.states import (
    MAX_STATE_COLUMNS,
    read_exr_attributes,
    read_states,
    write_state_files,
    write_states,
)

MUSCLES = ["jaw_open", "gaze_x", "orbicularis_oris"]


def state_table(rng: np.random.Generator, n: int = 50) -> pd.DataFrame:
    """A tracking-like table: ints, float64 times, float32 states incl. NaN, ±inf and -0.0."""
    df = pd.DataFrame(
        {
            "frame": np.arange(n),
            "timestamp": np.arange(n) / 29.97,
            "success": rng.integers(0, 2, n),
            "confidence": rng.random(n).astype(np.float32),
        }
    )
    for name in MUSCLES:
        df[f"x.{name}"] = (rng.standard_normal(n) * 10.0 ** rng.uniform(-20, 20, n)).astype(
            np.float32
        )
    df["peak.eye_l_open.x"] = rng.uniform(0, 320, n).astype(np.float32)
    df.loc[1, "x.jaw_open"] = np.nan
    df.loc[2, "x.jaw_open"] = np.inf
    df.loc[3, "x.jaw_open"] = -np.inf
    df.loc[4, "x.jaw_open"] = -0.0
    return df


def bits(values: np.ndarray) -> np.ndarray:
    """float32 bit patterns, so NaN and -0.0 compare exactly."""
    return np.ascontiguousarray(values, dtype=np.float32).view(np.uint32)



ATTRS = {"fps": 29.97, "source": "take.mkv", "model_hash": "ab12", "muscles": MUSCLES}


def test_csv_round_trip_is_exact(tmp_path: Path) -> None:
    df = state_table(np.random.default_rng(0))
    path = tmp_path / "states.csv"
    write_states(path, df)
    back = read_states(path)
    assert list(back.columns) == list(df.columns)
    assert back["frame"].dtype == np.int64 and back["success"].dtype == np.int64
    np.testing.assert_array_equal(back["frame"], df["frame"])
    np.testing.assert_array_equal(back["success"], df["success"])
    np.testing.assert_array_equal(back["timestamp"].to_numpy(), df["timestamp"].to_numpy())
    for name in df.columns:
        if df[name].dtype == np.float32:
            np.testing.assert_array_equal(bits(back[name]), bits(df[name]), err_msg=name)


def test_csv_is_plain_text_readable_by_pandas(tmp_path: Path) -> None:
    df = state_table(np.random.default_rng(1), n=6)
    path = tmp_path / "states.csv"
    write_states(path, df)
    header = path.read_text().splitlines()[0]
    assert header.split(",") == list(df.columns)
    assert len(pd.read_csv(path)) == 6


def test_exr_round_trip_is_exact(tmp_path: Path) -> None:
    df = state_table(np.random.default_rng(2))
    path = tmp_path / "states.exr"
    write_states(path, df, ATTRS)
    back = read_states(path)
    assert list(back.columns) == list(df.columns)
    assert back["frame"].dtype == np.int64 and back["success"].dtype == np.int64
    np.testing.assert_array_equal(back["frame"], df["frame"])
    np.testing.assert_array_equal(back["success"], df["success"])
    for name in df.columns:
        np.testing.assert_array_equal(bits(back[name]), bits(df[name]), err_msg=name)


def test_exr_attributes(tmp_path: Path) -> None:
    path = tmp_path / "states.exr"
    write_states(path, state_table(np.random.default_rng(3), n=5), ATTRS)
    attrs = read_exr_attributes(path)
    assert attrs["fps"].dtype == np.float64 and attrs["fps"][0] == 29.97  # a double, not float32
    assert attrs["source"] == "take.mkv"
    assert attrs["model_hash"] == "ab12"
    assert attrs["facetrack_version"] == __version__
    assert attrs["muscles"] == MUSCLES
    assert attrs["compression"] == OpenEXR.ZIP_COMPRESSION
    assert "channels" not in attrs


def test_read_states_puts_the_exr_attributes_in_the_frames_attrs(tmp_path: Path) -> None:
    """As plain values (pandas compares attrs when it combines frames); a CSV carries none."""
    df = state_table(np.random.default_rng(3), n=5)
    write_states(tmp_path / "states.exr", df, {**ATTRS, "gain": np.array([1.0, 2.0])})
    write_states(tmp_path / "states.csv", df, ATTRS)
    attrs = read_states(tmp_path / "states.exr").attrs
    assert attrs == {"fps": 29.97, "source": "take.mkv", "model_hash": "ab12",
                     "muscles": MUSCLES, "gain": [1.0, 2.0], "facetrack_version": __version__}
    assert type(attrs["fps"]) is float
    assert read_states(tmp_path / "states.csv").attrs == {}


def test_exr_layout_and_compression_in_the_raw_header(tmp_path: Path) -> None:
    df = state_table(np.random.default_rng(4), n=7)
    path = tmp_path / "states.exr"
    write_states(path, df, ATTRS)
    with OpenEXR.File(str(path), separate_channels=True) as exr:
        header = exr.header()
        assert header["compression"] == OpenEXR.ZIP_COMPRESSION
        assert header["type"] == OpenEXR.scanlineimage
        lo, hi = header["dataWindow"]
        assert (hi - lo + 1).tolist() == [7, 1]  # width n_frames, height 1
        channels = exr.channels()
        assert sorted(channels) == sorted(df.columns)
        assert all(ch.pixels.dtype == np.float32 for ch in channels.values())


def test_openimageio_reads_the_same_names_values_and_attributes(tmp_path: Path) -> None:
    df = state_table(np.random.default_rng(5), n=9)
    path = tmp_path / "states.exr"
    write_states(path, df, ATTRS)
    image = oiio.ImageInput.open(str(path))
    assert image is not None, oiio.geterror()
    try:
        spec = image.spec()
        pixels = image.read_image(oiio.FLOAT)
    finally:
        image.close()
    assert pixels is not None
    assert (spec.width, spec.height) == (9, 1)
    names = list(spec.channelnames)
    assert sorted(names) == sorted(df.columns)  # OpenImageIO lists them in its own order
    for i, name in enumerate(names):
        np.testing.assert_array_equal(bits(pixels[0, :, i]), bits(df[name]), err_msg=name)
    types = {p.name: str(p.type) for p in spec.extra_attribs}
    assert types["fps"] == "double"
    assert spec.getattribute("fps") == 29.97
    assert spec.getattribute("compression") == "zip"
    assert list(spec.getattribute("muscles")) == MUSCLES
    assert spec.getattribute("source") == "take.mkv"


def test_exr_from_another_writer_reads_alphabetically(tmp_path: Path) -> None:
    path = tmp_path / "other.exr"
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    channels = {
        "x.b": np.array([[1.0, 2.0]], np.float32),
        "frame": np.array([[0.0, 1.0]], np.float32),
        "a.a": np.array([[3.0, 4.0]], np.float32),
    }
    with OpenEXR.File(header, channels) as exr:
        exr.write(str(path))
    back = read_states(path)
    assert list(back.columns) == ["a.a", "frame", "x.b"]
    assert back["frame"].tolist() == [0, 1] and back["frame"].dtype == np.int64


def test_bool_success_and_number_attributes(tmp_path: Path) -> None:
    df = pd.DataFrame({"frame": [0, 1], "success": [True, False], "x.a": [0.5, 0.25]})
    path = tmp_path / "s.exr"
    write_states(path, df, {"fps": 25, "gain": np.array([1.0, 2.0, 3.0])})
    back = read_states(path)
    assert back["success"].tolist() == [1, 0] and back["success"].dtype == np.int64
    attrs = read_exr_attributes(path)
    assert attrs["fps"].dtype == np.float64 and attrs["fps"].tolist() == [25.0]
    assert attrs["gain"].tolist() == [1.0, 2.0, 3.0]


@pytest.mark.parametrize(
    ("attrs", "problem"),
    [
        ({"columns": ["x"]}, "reserved"),
        ({"settings": {"a": 1}}, "cannot store dict"),
        ({"names": []}, "cannot store list"),
        ({"count": np.array([1, 2])}, "cannot store ndarray"),
    ],
)
def test_attributes_exr_cannot_hold_are_refused(
    tmp_path: Path, attrs: dict, problem: str
) -> None:
    path = tmp_path / "s.exr"
    with pytest.raises(ValueError, match=problem):
        write_states(path, pd.DataFrame({"frame": [0]}), attrs)
    assert list(tmp_path.iterdir()) == []


def test_tables_that_cannot_be_written_leave_nothing(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="'frame'"):
        write_states(tmp_path / "s.csv", pd.DataFrame({"x.a": [1.0]}))
    with pytest.raises(ValueError, match="not numeric"):
        write_states(tmp_path / "s.exr", pd.DataFrame({"frame": [0], "name": ["a"]}))
    with pytest.raises(ValueError, match="2\\*\\*24"):
        write_states(tmp_path / "s.exr", pd.DataFrame({"frame": [0, 2**24 + 1]}))
    with pytest.raises(ValueError, match="at least one row"):
        write_states(tmp_path / "s.exr", pd.DataFrame({"frame": np.zeros(0, int)}))
    assert list(tmp_path.iterdir()) == []


def test_write_refuses_wrong_extension_and_missing_directory(tmp_path: Path) -> None:
    df = pd.DataFrame({"frame": [0]})
    with pytest.raises(FacetrackError, match=r"\.csv or \.exr"):
        write_states(tmp_path / "s.json", df)
    with pytest.raises(FacetrackError, match="does not exist"):
        write_states(tmp_path / "nowhere" / "s.csv", df)


def test_an_existing_file_is_replaced_atomically(tmp_path: Path) -> None:
    path = tmp_path / "s.csv"
    path.write_text("old")
    write_states(path, pd.DataFrame({"frame": [0, 1]}))
    assert read_states(path)["frame"].tolist() == [0, 1]
    assert [p.name for p in tmp_path.iterdir()] == ["s.csv"]


@pytest.mark.parametrize("suffix", [".csv", ".exr"])
def test_chosen_columns_read_as_in_the_whole_table(tmp_path: Path, suffix: str) -> None:
    df = state_table(np.random.default_rng(7))
    path = tmp_path / f"states{suffix}"
    write_states(path, df, ATTRS if suffix == ".exr" else None)
    whole = read_states(path)
    chosen = read_states(path, columns=lambda name: name.startswith("x.") or name == "success")
    assert list(chosen.columns) == ["frame", "success", *(f"x.{m}" for m in MUSCLES)]
    pd.testing.assert_frame_equal(chosen, whole[list(chosen.columns)])
    assert chosen.attrs == whole.attrs
    (tmp_path / "other.csv").write_text("x.a,y.b\n1,2\n")
    with pytest.raises(FacetrackError, match="no 'frame' column \\(columns: 'x.a', 'y.b'\\)"):
        read_states(tmp_path / "other.csv", columns=lambda name: name == "x.a")


def test_files_written_together_land_together_or_not_at_all(tmp_path: Path) -> None:
    df = state_table(np.random.default_rng(5))
    csv, exr = tmp_path / "s.csv", tmp_path / "s.exr"
    with pytest.raises(ValueError, match="'frame'"):  # the second table refused: no file
        write_state_files([(csv, df, None), (exr, df.drop(columns="frame"), ATTRS)])
    assert list(tmp_path.iterdir()) == []
    write_state_files([(csv, df, None), (exr, df, ATTRS)])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.csv", "s.exr"]
    assert np.array_equal(bits(read_states(exr)["x.gaze_x"]), bits(df["x.gaze_x"]))


def test_a_run_killed_while_writing_leaves_one_temporary_per_file_and_the_next_clears_them(
        tmp_path: Path) -> None:
    """Killed while the EXR is written (the CSV whole in its temporary): a temporary per
    file, none inside another's name; writing the files again leaves only the files."""
    csv, exr = tmp_path / "states.csv", tmp_path / "states.exr"
    script = ("import os, sys, numpy as np, pandas as pd\n"
              "from facetrack_cli.io import states\n"
              "states._write_exr = lambda *args: os._exit(9)\n"
              "df = pd.DataFrame({'frame': np.arange(3), 'x.a': np.ones(3, np.float32)})\n"
              "states.write_state_files([(sys.argv[1], df, None), (sys.argv[2], df, None)])\n")
    done = subprocess.run([sys.executable, "-c", script, str(csv), str(exr)], check=False)
    assert done.returncode == 9
    left = sorted(p.name for p in tmp_path.iterdir())
    assert sorted(name.rsplit(".", 1)[1] for name in left) == ["csv", "exr"]
    assert all(name.startswith(".states.") and name.count(".part") == 1 for name in left)
    df = state_table(np.random.default_rng(6))
    write_state_files([(csv, df, None), (exr, df, ATTRS)])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["states.csv", "states.exr"]


@pytest.mark.parametrize(
    ("name", "problem"),
    [
        ("states_no_frame.csv", "no 'frame' column"),
        ("states_bad_frame.csv", "must hold integers; data row 2 has 1.5"),
        ("states_corrupt.exr", "not a readable EXR"),
        ("states_exr_wide.exr",
         "268,435,456 frames of 2 columns, more than the 268,435,456 values"),
    ],
)
def test_bad_state_files_are_refused(fixtures_dir: Path, name: str, problem: str) -> None:
    path = fixtures_dir / "bad" / name
    with pytest.raises(FacetrackError, match=problem) as info:
        read_states(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)
    assert info.value.exit_code == 1


def test_read_refusals(tmp_path: Path, fixtures_dir: Path) -> None:
    with pytest.raises(UsageProblem, match="no such"):
        read_states(tmp_path / "missing.csv")
    (tmp_path / "s.json").write_text("{}")
    with pytest.raises(FacetrackError, match=r"\.csv or \.exr"):
        read_states(tmp_path / "s.json")
    (tmp_path / "binary.csv").write_bytes(bytes(range(256)))
    with pytest.raises(FacetrackError, match="not a readable CSV"):
        read_states(tmp_path / "binary.csv")
    (tmp_path / "empty.csv").write_bytes(b"")
    with pytest.raises(FacetrackError, match="not a readable CSV"):
        read_states(tmp_path / "empty.csv")
    (tmp_path / "folder.exr").mkdir()
    with pytest.raises(FacetrackError, match="cannot read"):
        read_states(tmp_path / "folder.exr")
    with pytest.raises(FacetrackError, match="only stored in .exr"):
        read_exr_attributes(fixtures_dir / "bad" / "states_no_frame.csv")
    (tmp_path / "text.exr").write_text("not an EXR")
    with pytest.raises(FacetrackError, match="not a readable EXR"):
        read_exr_attributes(tmp_path / "text.exr")


@pytest.mark.parametrize("name", ["s.csv", "s.exr"])
def test_write_refuses_an_unwritable_directory(unwritable_dir: Path, name: str) -> None:
    target = unwritable_dir / name
    with pytest.raises(FacetrackError, match=str(target)):
        write_states(target, pd.DataFrame({"frame": [0]}))


def test_a_csv_wider_than_the_column_limit_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "wide.csv"
    names = ["frame", *(f"x.m{i}" for i in range(MAX_STATE_COLUMNS))]
    path.write_text(",".join(names) + "\n" + ",".join("0" * len(names)) + "\n")
    with pytest.raises(FacetrackError, match=f"{MAX_STATE_COLUMNS + 1:,} columns, more than"):
        read_states(path)


@pytest.mark.parametrize("newline", ["\n", "\r\n", "\r"])
def test_frames_times_columns_are_bounded_before_reading(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, newline: str
) -> None:
    """Ten frames of three columns, in a CSV under every line ending and in an EXR,
    against a limit of 30 values and of 29."""
    table = pd.DataFrame({"frame": np.arange(10), "x.a": 0.5, "x.b": 1.5})
    csv, exr = tmp_path / "s.csv", tmp_path / "s.exr"
    csv.write_text(table.to_csv(index=False, lineterminator=newline), newline="")
    write_states(exr, table)
    monkeypatch.setattr(states_module, "MAX_STATE_VALUES", 30)
    assert len(read_states(csv)) == 10 and len(read_states(exr)) == 10
    monkeypatch.setattr(states_module, "MAX_STATE_VALUES", 29)
    for path in (csv, exr):
        with pytest.raises(FacetrackError, match="10 frames of 3 columns, more than the 29"):
            read_states(path)


def test_openexrs_own_complaints_stay_off_the_terminal(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """A state EXR with the last byte of its deflated pixels changed (120 frames: fewer
    are stored uncompressed): OpenEXR's C library and its binding print about it on file
    descriptors 2 and 1; the refusal quotes the first line and nothing reaches either."""
    path = tmp_path / "damaged.exr"
    write_states(path, pd.DataFrame({"frame": np.arange(120), "x.a": np.linspace(0, 1, 120)}))
    data = bytearray(path.read_bytes())
    data[-1] ^= 0x55
    path.write_bytes(bytes(data))
    capfd.readouterr()
    with pytest.raises(FacetrackError, match=r"not a readable EXR file \(\(EXR_ERR_"):
        read_states(path)
    assert capfd.readouterr() == ("", "")


@pytest.mark.parametrize("frame", ["1e308", "9.3e18", "-9.3e18"])
def test_frame_numbers_beyond_int64_are_refused(tmp_path: Path, frame: str) -> None:
    path = tmp_path / "s.csv"
    path.write_text(f"frame,x.a\n0,0.5\n{frame},0.5\n")
    with pytest.raises(FacetrackError, match=f"must hold integers; data row 2 has {frame[:2]}"):
        read_states(path)


def test_a_column_list_of_another_type_is_refused(tmp_path: Path) -> None:
    """A header attribute ``integer_columns`` whose type name was damaged: OpenEXR hands
    it over as an opaque attribute, not as names."""
    path = tmp_path / "s.exr"
    write_states(path, pd.DataFrame({"frame": np.arange(3), "x.a": 0.5}))
    data = path.read_bytes()
    name = b"integer_columns\0stringvector"
    assert data.count(name) == 1
    path.write_bytes(data.replace(name, name.replace(b"string", b"rtring")))
    with pytest.raises(FacetrackError,
                       match="header attribute 'integer_columns' is not a list of names"):
        read_states(path)


def test_integers_beyond_a_float_read_as_inf(tmp_path: Path) -> None:
    """pandas keeps a column of whole numbers one of which has 400 digits as Python ints,
    which ``pd.to_numeric`` (every reader of a table uses it) refuses to convert; it is
    read as ±inf instead."""
    path = tmp_path / "s.csv"
    path.write_text(f"frame,x.a,x.b\n0,{'9' * 400},-{'9' * 400}\n1,2,3\n")
    table = read_states(path)
    assert pd.to_numeric(table["x.a"]).tolist() == [np.inf, 2.0]
    assert pd.to_numeric(table["x.b"]).tolist() == [-np.inf, 3.0]
    path.write_text(f"frame,x.a\n{'9' * 400},0.5\n")
    with pytest.raises(FacetrackError, match="must hold integers; data row 1 has inf"):
        read_states(path)


def test_an_attribute_of_an_unknown_type_is_left_out(tmp_path: Path) -> None:
    """``source`` with its type name damaged: OpenEXR gives an opaque object, which the
    frame would carry into every copy pandas makes (and fail to deep-copy)."""
    path = tmp_path / "s.exr"
    write_states(path, pd.DataFrame({"frame": np.arange(3), "x.a": 0.5}),
                 {"source": "take/video.mkv", "fps": 30.0})
    data = path.read_bytes()
    assert data.count(b"source\0string") == 1
    path.write_bytes(data.replace(b"source\0string", b"source\0strinx"))
    table = read_states(path)
    assert "source" not in table.attrs and table.attrs["fps"] == 30.0
    assert table.copy()["x.a"].tolist() == [0.5] * 3
