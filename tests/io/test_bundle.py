"""Model bundle round trip and refusals (facetrack_cli.io.bundle)."""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from support.bombs import npy_header, write_bomb

from facetrack_cli import __version__
from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.io import bundle as bundle_module
from facetrack_cli.io.bundle import (
    MANIFEST,
    MAX_BUNDLE_BYTES,
    SCHEMA_VERSION,
    bundle_hash,
    check_bundle,
    load_bundle,
    load_bundle_bytes,
    save_bundle,
)


def sample_arrays(rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {
        "K_r": rng.standard_normal((4, 4)),
        "templates/mouth": rng.random((3, 12, 16)).astype(np.float32),
        "template_sizes": np.array([[12, 16], [8, 8]], dtype=np.int32),
        "valid": np.array([True, False, True]),
        "gain": np.float64(2.5) * np.ones(()),
        "empty": np.zeros((0, 3)),
        "pixels": rng.integers(0, 256, (5, 7, 3), dtype=np.uint8),
    }


def sample_manifest() -> dict:
    return {
        "muscles": ["jaw_open", "gaze_x"],
        "resolution": [320, 240],
        "loo_error": np.array([0.1, 0.2]),
        "n_frames": np.int64(40),
    }



def rewrite(source: Path, target: Path, replace: dict[str, bytes | None]) -> None:
    """Copy a bundle's zip, replacing (bytes) or dropping (None) members, or adding new ones."""
    with zipfile.ZipFile(source) as old, zipfile.ZipFile(target, "w") as new:
        for name in old.namelist():
            if name not in replace:
                new.writestr(name, old.read(name))
        for name, data in replace.items():
            if data is not None:
                new.writestr(name, data)


def with_arrays(source: Path, entries: dict) -> bytes:
    """The bundle's manifest with ``entries`` added to (or replacing rows of) its arrays table."""
    with zipfile.ZipFile(source) as archive:
        table = json.loads(archive.read(MANIFEST))["arrays"]
    return edited_manifest(source, arrays={**table, **entries})


def edited_manifest(source: Path, **changes) -> bytes:
    with zipfile.ZipFile(source) as archive:
        manifest = json.loads(archive.read(MANIFEST))
    manifest.update(changes)
    return json.dumps(manifest).encode()


@pytest.fixture
def bundle(tmp_path: Path) -> Path:
    path = tmp_path / "model.ftm"
    save_bundle(path, sample_manifest(), sample_arrays(np.random.default_rng(0)))
    return path


def test_round_trip(bundle: Path) -> None:
    arrays = sample_arrays(np.random.default_rng(0))
    manifest, loaded = load_bundle(bundle)
    assert list(loaded) == list(arrays)
    for name, array in arrays.items():
        assert loaded[name].dtype == array.dtype and loaded[name].shape == array.shape, name
        np.testing.assert_array_equal(loaded[name], array, err_msg=name)
    assert manifest["schema_version"] == SCHEMA_VERSION
    assert manifest["facetrack_version"] == __version__
    assert manifest["created_by"].startswith(f"facetrack {__version__}")
    assert manifest["muscles"] == ["jaw_open", "gaze_x"]
    assert manifest["loo_error"] == [0.1, 0.2] and manifest["n_frames"] == 40
    entry = manifest["arrays"]["templates/mouth"]
    assert entry["dtype"] == "<f4" and entry["shape"] == [3, 12, 16]


def test_layout_is_plain_zip_of_json_and_npy(bundle: Path) -> None:
    with zipfile.ZipFile(bundle) as archive:
        names = archive.namelist()
        manifest = json.loads(archive.read(MANIFEST))
        data = archive.read("arrays/K_r.npy")
    assert names[0] == MANIFEST
    assert set(names) == {MANIFEST, *(f"arrays/{n}.npy" for n in manifest["arrays"])}
    assert hashlib.sha256(data).hexdigest() == manifest["arrays"]["K_r"]["sha256"]
    np.testing.assert_array_equal(
        np.load(io.BytesIO(data)), sample_arrays(np.random.default_rng(0))["K_r"]
    )


def test_same_model_same_bytes(tmp_path: Path, bundle: Path) -> None:
    again = tmp_path / "again.ftm"
    save_bundle(again, sample_manifest(), sample_arrays(np.random.default_rng(0)))
    assert bundle_hash(again) == bundle_hash(bundle)
    assert bundle_hash(bundle) == hashlib.sha256(bundle.read_bytes()).hexdigest()


@pytest.mark.parametrize(
    ("manifest", "arrays", "problem"),
    [
        ({"arrays": {}}, {}, "reserved"),
        ({"schema_version": 2}, {}, "reserved"),
        ({}, {"../x": np.zeros(1)}, "array name"),
        ({}, {".hidden": np.zeros(1)}, "array name"),
        ({}, {"a b": np.zeros(1)}, "array name"),
        ({}, {"a/": np.zeros(1)}, "array name"),
        ({}, {"objects": np.array([{"a": 1}], dtype=object)}, "dtype object"),
        ({"error": float("nan")}, {}, "manifest"),
        ({"path": Path("x")}, {}, "manifest: cannot store PosixPath"),
    ],
)
def test_save_refusals_write_nothing(
    tmp_path: Path, manifest: dict, arrays: dict, problem: str
) -> None:
    with pytest.raises(ValueError, match=problem):
        save_bundle(tmp_path / "m.ftm", manifest, arrays)
    assert list(tmp_path.iterdir()) == []


def test_save_refuses_a_missing_directory(tmp_path: Path) -> None:
    with pytest.raises(FacetrackError, match="does not exist"):
        save_bundle(tmp_path / "nowhere" / "m.ftm", {}, {})


@pytest.mark.parametrize(
    ("name", "problem"),
    [
        ("corrupt_bundle.ftm", "not a zip file"),
        ("tampered_bundle.ftm", "'weights' does not match its recorded SHA-256"),
        ("bundle_big_directory.ftm", "directory takes 67,108,864 bytes, more than the 4,194,304"),
        ("bundle_bzip2.ftm", "'arrays/weights.npy' is compressed by zip method 12"),
        ("bundle_deep_manifest.ftm", "manifest.json: JSON nested 2000 levels deep"),
        ("bundle_forged_size.ftm",
         r"'weights' is <f8 \[3\] in manifest.json \(24 bytes\), but arrays/weights.npy "
         "inflates to 3,000,000,128"),
        ("bundle_huge_number.ftm", "manifest.json is not valid JSON"),
    ],
)
def test_bad_bundle_fixtures_are_refused(fixtures_dir: Path, name: str, problem: str) -> None:
    path = fixtures_dir / "bad" / name
    with pytest.raises(FacetrackError, match=problem) as info:
        load_bundle(path)
    assert str(path) in str(info.value) and info.value.exit_code == 1
    with pytest.raises(FacetrackError, match=problem) as info:  # the same from its bytes
        load_bundle_bytes(path.read_bytes(), path)
    assert str(path) in str(info.value) and info.value.exit_code == 1


def test_bytes_load_like_the_file(bundle: Path) -> None:
    manifest, arrays = load_bundle(bundle)
    got_manifest, got = load_bundle_bytes(bundle.read_bytes(), "model.ftm")
    assert got_manifest == manifest and list(got) == list(arrays)
    for name, array in arrays.items():
        np.testing.assert_array_equal(got[name], array)
        assert got[name].dtype == array.dtype


def pickled_object_array() -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, np.array([{"code": "os.system"}], dtype=object), allow_pickle=True)
    return buffer.getvalue()


def npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def table_entry(data: bytes, dtype: str, shape: list[int]) -> dict:
    return {"sha256": hashlib.sha256(data).hexdigest(), "dtype": dtype, "shape": shape}


def test_load_refusals(tmp_path: Path, bundle: Path) -> None:
    def refused(replace: dict[str, bytes | None], problem: str) -> None:
        broken = tmp_path / "broken.ftm"
        rewrite(bundle, broken, replace)
        with pytest.raises(FacetrackError, match=problem) as info:
            load_bundle(broken)
        assert str(broken) in str(info.value) and "\n" not in str(info.value)

    refused({MANIFEST: None}, "no manifest.json")
    refused({MANIFEST: b"{not json"}, "not valid JSON")
    refused({MANIFEST: b"[1, 2]"}, "not a JSON object")
    refused({MANIFEST: edited_manifest(bundle, schema_version=2)}, "schema version 2")
    refused({MANIFEST: edited_manifest(bundle, schema_version=None)}, "schema version None")
    refused({MANIFEST: edited_manifest(bundle, arrays=None)}, "no 'arrays' table")
    refused({"arrays/K_r.npy": None}, "'K_r' is missing")
    refused({"../evil.sh": b"rm -rf /"}, "unexpected file '../evil.sh'")
    refused({"/etc/cron.d/x": b"x"}, "unexpected file '/etc/cron.d/x'")
    refused({"notes.txt": b"hello"}, "unexpected file 'notes.txt'")
    evil = {"../evil": table_entry(b"", "|O", [1])}
    refused({MANIFEST: with_arrays(bundle, evil)}, "invalid name '../evil'")
    refused({MANIFEST: with_arrays(bundle, {"K_r": {"sha256": 1}})}, "'K_r' has a malformed entry")

    pickled = pickled_object_array()
    objects = {"objects": table_entry(pickled, "|O", [1])}
    refused(
        {MANIFEST: with_arrays(bundle, objects), "arrays/objects.npy": pickled},
        "'objects' is an object array",
    )
    garbage = b"\x93NUMPY garbage"
    entry = {"junk": table_entry(garbage, "<f8", [1])}
    refused(
        {MANIFEST: with_arrays(bundle, entry), "arrays/junk.npy": garbage},
        "'junk' is not a valid .npy",
    )
    data = npy(np.zeros(3))
    entry = {"z": table_entry(data, "<f4", [3])}
    refused(
        {MANIFEST: with_arrays(bundle, entry), "arrays/z.npy": data},
        r"'z' is <f8 \[3\] but manifest.json records <f4 \[3\]",
    )


def test_damaged_zip_member_is_refused(tmp_path: Path, bundle: Path) -> None:
    data = bytearray(bundle.read_bytes())
    with zipfile.ZipFile(bundle) as archive:
        info = archive.getinfo("arrays/K_r.npy")
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    data[start + info.compress_size // 2] ^= 0xFF  # flip bits inside the compressed stream
    damaged = tmp_path / "damaged.ftm"
    damaged.write_bytes(bytes(data))
    with pytest.raises(FacetrackError, match="corrupt model bundle|SHA-256"):
        load_bundle(damaged)


def test_missing_and_unreadable_paths(tmp_path: Path) -> None:
    with pytest.raises(UsageProblem, match="no such model bundle") as info:
        load_bundle(tmp_path / "missing.ftm")
    assert info.value.exit_code == 2
    with pytest.raises(UsageProblem):
        bundle_hash(tmp_path / "missing.ftm")
    (tmp_path / "folder.ftm").mkdir()
    with pytest.raises(FacetrackError, match="cannot read"):
        load_bundle(tmp_path / "folder.ftm")
    with pytest.raises(FacetrackError, match="cannot read"):
        bundle_hash(tmp_path / "folder.ftm")


def test_save_refuses_an_unwritable_directory(unwritable_dir: Path) -> None:
    target = unwritable_dir / "m.ftm"
    with pytest.raises(FacetrackError, match=str(target)):
        save_bundle(target, {}, {"a": np.zeros(2)})


def test_a_bomb_is_refused_before_anything_is_inflated(tmp_path: Path) -> None:
    """A 3 MB bundle whose one array inflates to 3 GB (a valid ``.npy`` of zeros, its true
    dtype and shape in the manifest): refused on its stated size, naming the entry and both
    sizes; what Python allocated meanwhile (tracemalloc sees numpy's buffers and zipfile's)
    stays far below one inflated megabyte per stated one."""
    import tracemalloc

    bomb = tmp_path / "bomb.ftm"
    write_bomb(bomb, 3_000_000_000)
    assert bomb.stat().st_size < 4_000_000
    for read in (load_bundle, check_bundle, lambda p: load_bundle_bytes(p.read_bytes(), p)):
        tracemalloc.start()
        try:
            with pytest.raises(FacetrackError) as info:
                read(bomb)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        message = str(info.value)
        assert message == (f"{bomb}: arrays/bomb.npy inflates to 3,000,000,128 bytes, more "
                           f"than the {MAX_BUNDLE_BYTES:,} a bundle may hold uncompressed")
        assert peak < 3 * bomb.stat().st_size + (16 << 20), peak  # the bytes read, and parsing


def test_an_array_larger_than_its_manifest_row_is_refused_unread(tmp_path: Path) -> None:
    """100 MB of zeros where the manifest records three float64 values."""
    bomb = tmp_path / "bomb.ftm"
    write_bomb(bomb, 100_000_000, recorded=[3])
    with pytest.raises(FacetrackError, match=r"'bomb' is <f8 \[3\] in manifest.json \(24 "
                       r"bytes\), but arrays/bomb.npy inflates to 100,000,128"):
        check_bundle(bomb)


def test_the_total_is_bounded_as_well_as_each_entry(
    bundle: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With the limit one byte under the manifest and the first two arrays, the second
    array (smaller than the limit itself) is the one named, with the running total."""
    with zipfile.ZipFile(bundle) as archive:
        sizes = {i.filename: i.file_size for i in archive.infolist()}
    first, second = (f"arrays/{name}.npy" for name in ("K_r", "templates/mouth"))
    total = sizes[MANIFEST] + sizes[first] + sizes[second]
    limit = total - 1
    assert sizes[second] < limit
    monkeypatch.setattr(bundle_module, "MAX_BUNDLE_BYTES", limit)
    with pytest.raises(FacetrackError) as info:
        load_bundle(bundle)
    assert str(info.value) == (
        f"{bundle}: {second} ({sizes[second]:,} bytes) brings the bundle to {total:,} bytes "
        f"uncompressed, more than the {limit:,} it may hold")


def test_a_manifest_over_its_limit_is_refused_unparsed(
    bundle: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with zipfile.ZipFile(bundle) as archive:
        size = archive.getinfo(MANIFEST).file_size
    monkeypatch.setattr(bundle_module, "MAX_MANIFEST_BYTES", size - 1)
    with pytest.raises(FacetrackError, match=f"manifest.json inflates to {size:,} bytes"):
        load_bundle(bundle)


def test_an_npy_header_that_disagrees_with_its_entry_is_refused(
    tmp_path: Path, bundle: Path
) -> None:
    """Header and manifest agree on [3] float64 but the entry holds 8 bytes more: the
    stated sizes must add up before the data is read."""
    data = npy(np.zeros(3)) + bytes(8)
    entry = {"z": table_entry(data, "<f8", [3])}
    broken = tmp_path / "broken.ftm"
    rewrite(bundle, broken, {MANIFEST: with_arrays(bundle, entry), "arrays/z.npy": data})
    with pytest.raises(FacetrackError, match=r"'z' is not a valid .npy array \(160 bytes "
                       r"where its header calls for 152\)"):
        load_bundle(broken)


def test_a_header_over_numpys_bound_is_refused_unread(tmp_path: Path, bundle: Path) -> None:
    """A 20,000-byte ``.npy`` header: its entry is larger than the data the manifest
    records and the largest header numpy parses, together."""
    header = npy_header("<f8", (3,))
    padded = header[:8] + (20_000).to_bytes(2, "little") + header[10:-1] + b" " * (
        20_000 - len(header) + 10) + b"\n"
    data = padded + bytes(24)
    entry = {"z": table_entry(data, "<f8", [3])}
    broken = tmp_path / "broken.ftm"
    rewrite(bundle, broken, {MANIFEST: with_arrays(bundle, entry), "arrays/z.npy": data})
    with pytest.raises(FacetrackError, match=r"'z' is <f8 \[3\] in manifest.json \(24 bytes\), "
                       "but arrays/z.npy inflates to 20,034"):
        load_bundle(broken)


def test_arrays_stream_in_fortran_order_and_zero_sized(tmp_path: Path) -> None:
    """The streaming reader against ``np.load`` on the same bytes: Fortran order, empty
    arrays, scalars and bytes-per-item of 1."""
    arrays = {
        "fortran": np.asfortranarray(np.arange(24.0).reshape(2, 3, 4)),
        "empty": np.zeros((0, 5), np.float32),
        "scalar": np.array(7, np.int16),
        "flags": np.array([True, False]),
    }
    path = tmp_path / "m.ftm"
    save_bundle(path, {}, arrays)
    _, got = load_bundle(path)
    with zipfile.ZipFile(path) as archive:
        for name, array in arrays.items():
            expected = np.load(io.BytesIO(archive.read(f"arrays/{name}.npy")))
            np.testing.assert_array_equal(got[name], expected)
            assert got[name].dtype == expected.dtype and got[name].shape == array.shape


def test_a_zip_without_its_first_byte_is_refused(tmp_path: Path, bundle: Path) -> None:
    """Every offset in the directory then points one byte past its record, the first one
    before the file's start."""
    cut = tmp_path / "cut.ftm"
    cut.write_bytes(bundle.read_bytes()[1:])
    with pytest.raises(FacetrackError, match="corrupt model bundle"):
        load_bundle(cut)


def test_a_mangled_npy_header_dict_is_refused(tmp_path: Path, bundle: Path) -> None:
    """numpy reads the header's dict with ``ast``: what it raises on a broken one is
    the parser's own (SyntaxError, tokenize.TokenError), not ValueError."""
    for mangled in (b"(3,{3)", b"(3,"):
        header = npy_header("<f8", (3,)).replace(b"(3,)", mangled.ljust(4))
        data = header + bytes(24)
        entry = {"z": table_entry(data, "<f8", [3])}
        broken = tmp_path / "broken.ftm"
        rewrite(bundle, broken, {MANIFEST: with_arrays(bundle, entry), "arrays/z.npy": data})
        with pytest.raises(FacetrackError, match="'z' is not a valid .npy array"):
            load_bundle(broken)


def test_a_zip_version_zipfile_lacks_is_refused(tmp_path: Path, bundle: Path) -> None:
    """The directory's record of the first file says it needs zip version 8.4."""
    data = bytearray(bundle.read_bytes())
    at = data.index(b"PK\x01\x02")
    data[at + 6] = 84  # "version needed to extract", in tenths
    damaged = tmp_path / "v84.ftm"
    damaged.write_bytes(bytes(data))
    with pytest.raises(FacetrackError, match=r"corrupt model bundle \(zip file version 8.4\)"):
        load_bundle(damaged)
