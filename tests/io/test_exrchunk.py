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
