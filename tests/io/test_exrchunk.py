"""Chosen channels of a one-row ZIP state image read a piece at a time
(facetrack_cli.io.exrchunk), against OpenEXR reading the whole image."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenEXR
import pytest

from facetrack_cli.io import exrchunk


def channels(rng: np.random.Generator, width: int, count: int) -> dict[str, np.ndarray]:
    """float32 channels of one row, with NaN, ±inf and -0.0 among them."""
    out = {}
    for j in range(count):
        values = (rng.standard_normal(width) * 10.0 ** rng.uniform(-5, 5, width))
        values = values.astype(np.float32)
        values[rng.random(width) < 0.1] = np.nan
        values[: min(width, 3)] = [np.inf, -np.inf, -0.0][: min(width, 3)]
        out[f"c{j:03d}.{'xy'[j % 2]}"] = values
    return out


def write(path: Path, pixels: dict[str, np.ndarray], compression: object,
          rows: int = 1) -> None:
    header = {"compression": compression, "type": OpenEXR.scanlineimage}
    data = {name: np.ascontiguousarray(np.tile(v, (rows, 1))) for name, v in pixels.items()}
    with OpenEXR.File(header, data) as exr:
        exr.write(str(path))


def openexr(path: Path) -> dict[str, np.ndarray]:
    with OpenEXR.File(str(path), separate_channels=True) as exr:
        return {name: np.array(ch.pixels)[0] for name, ch in exr.channels().items()}


def bits(values: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(values, dtype=np.float32).view(np.uint32)


@pytest.mark.parametrize(("width", "count", "piece"),
                         [(1, 1, 1 << 20), (5, 3, 7), (2000, 40, 1000), (3000, 300, 1 << 16)])
def test_the_chosen_channels_are_openexrs_bit_for_bit(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, width: int, count: int,
        piece: int) -> None:
    """Pieces smaller than a channel, than a value, and larger than the chunk."""
    monkeypatch.setattr(exrchunk, "PIECE", piece)
    path = tmp_path / "states.exr"
    write(path, channels(np.random.default_rng(width), width, count), OpenEXR.ZIP_COMPRESSION)
    whole = openexr(path)
    for keep in (lambda name: True, lambda name: name.endswith(".y") or name == "c000.x"):
        read = exrchunk.read_channels(path, keep)
        assert read is not None
        got, got_width = read
        assert got_width == width
        assert list(got) == [name for name in sorted(whole) if keep(name)]
        for name, values in got.items():
            assert values.dtype == np.float32
            assert np.array_equal(bits(values), bits(whole[name]))


def test_a_chunk_stored_as_it_is_is_read(tmp_path: Path) -> None:
    """Values deflate cannot shrink: OpenEXR stores the chunk uncompressed."""
    rng = np.random.default_rng(3)
    pixels = {f"c{j}": rng.integers(0, 2**32, 4, dtype=np.uint32).view(np.float32)
              for j in range(2)}
    path = tmp_path / "raw.exr"
    write(path, pixels, OpenEXR.ZIP_COMPRESSION)
    assert path.read_bytes()[-36:-32] == (32).to_bytes(4, "little")  # 2 × 4 float32, as is
    read = exrchunk.read_channels(path, lambda name: name == "c1")
    assert read is not None and list(read[0]) == ["c1"]
    assert np.array_equal(bits(read[0]["c1"]), bits(pixels["c1"]))


@pytest.mark.parametrize("layout",
                         ["two rows", "piz", "no compression", "not an exr", "cut short"])
def test_other_layouts_are_left_to_openexr(tmp_path: Path, layout: str) -> None:
    pixels = channels(np.random.default_rng(4), 50, 3)
    path = tmp_path / "other.exr"
    if layout == "not an exr":
        path.write_bytes(b"frame,x.a\n0,1\n")
    elif layout == "cut short":  # inside the channel list
        write(path, pixels, OpenEXR.ZIP_COMPRESSION)
        path.write_bytes(path.read_bytes()[:40])
    else:
        compression = {"two rows": OpenEXR.ZIP_COMPRESSION, "piz": OpenEXR.PIZ_COMPRESSION,
                       "no compression": OpenEXR.NO_COMPRESSION}[layout]
        write(path, pixels, compression, rows=2 if layout == "two rows" else 1)
    assert exrchunk.read_channels(path, lambda name: True) is None


def test_a_damaged_chunk_is_left_to_openexr(tmp_path: Path) -> None:
    path = tmp_path / "damaged.exr"
    write(path, channels(np.random.default_rng(5), 500, 4), OpenEXR.ZIP_COMPRESSION)
    data = bytearray(path.read_bytes())
    data[-40:] = bytes(40)
    path.write_bytes(bytes(data))
    assert exrchunk.read_channels(path, lambda name: True) is None


def header_bytes(path: Path) -> bytes:
    """A file's magic, version and attributes, up to the offset table."""
    data = path.read_bytes()
    at = 8
    while data[at] != 0:
        name_end = data.index(b"\0", at)
        type_end = data.index(b"\0", name_end + 1)
        size = int.from_bytes(data[type_end + 1:type_end + 5], "little")
        at = type_end + 5 + size
    return data[:at + 1]


ATTRIBUTES = {"fps": np.array([29.97]), "source": "v.mp4", "muscles": ["a", "bb"],
              "centre": np.array([0.5, 1.5]), "point": np.array([1.0, 2.0, 3.0]),
              "f2": np.array([1, 2], np.float32), "f3": np.array([1, 2, 3], np.float32),
              "weights": np.arange(5, dtype=np.float32), "type": "scanlineimage"}


@pytest.mark.parametrize(("width", "count", "long"), [(1, 1, False), (7, 3, True),
                                                      (2000, 40, False), (3000, 300, True)])
def test_written_images_are_openexrs_header_and_pixels(
        tmp_path: Path, width: int, count: int, long: bool) -> None:
    """The header's bytes are those OpenEXR writes for the same attributes and channels
    (with the long-names flag when a name has more than 31 bytes), and OpenEXR reads back
    every value bit for bit: NaN, ±inf, -0.0 among them. One pixel of one channel is
    stored as it is (deflate does not shrink it); the rest are deflated."""
    rng = np.random.default_rng(width)
    pixels = channels(rng, width, count)
    if long:
        pixels = {f"{name}.{'n' * 40}": v for name, v in pixels.items()}
    theirs, ours = tmp_path / "theirs.exr", tmp_path / "ours.exr"
    header = {"compression": OpenEXR.ZIP_COMPRESSION, **ATTRIBUTES}
    header["type"] = OpenEXR.scanlineimage
    with OpenEXR.File(header, {k: v.reshape(1, -1) for k, v in pixels.items()}) as exr:
        exr.write(str(theirs))
    reads = {name: 0 for name in pixels}

    def column(name: str) -> np.ndarray:
        reads[name] += 1
        return pixels[name]

    with ours.open("w+b") as f:
        exrchunk.write_row_image(
            f, {k: exrchunk.attribute(v) for k, v in ATTRIBUTES.items()},
            list(reversed(pixels)), column, width)
    assert header_bytes(ours) == header_bytes(theirs)
    assert header_bytes(ours)[5] == (0x04 if long else 0x00)
    back = openexr(ours)
    assert list(back) == sorted(pixels)
    for name, values in pixels.items():
        np.testing.assert_array_equal(bits(back[name]), bits(values))
    raw = 4 * width * count
    packed = int.from_bytes(ours.read_bytes()[len(header_bytes(ours)) + 12:][:4], "little")
    assert (packed == raw) == (width * count == 1) and packed <= raw
    assert set(reads.values()) == {3 if packed == raw else 2}  # twice, and once more raw
    got = exrchunk.read_channels(ours, lambda name: True)
    assert got is not None and got[1] == width


def test_attributes_openexr_has_no_type_for_are_refused() -> None:
    for value in (np.arange(4.0), 3, [1, "a"], np.zeros((2, 2), np.float32)):
        with pytest.raises(ValueError, match="no attribute type"):
            exrchunk.attribute(value)


def test_a_column_of_the_wrong_length_is_refused(tmp_path: Path) -> None:
    with (tmp_path / "a.exr").open("w+b") as f, pytest.raises(ValueError, match="3 values"):
        exrchunk.write_row_image(f, {}, ["a"], lambda name: np.zeros(3, np.float32), 4)
