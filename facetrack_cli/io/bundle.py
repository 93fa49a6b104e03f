"""The model bundle ``.ftm``: one zip of ``manifest.json`` and ``.npy`` arrays (DESIGN.md).

Layout::

    manifest.json          {"schema_version": 1, "facetrack_version": ..., "created_by": ...,
                            <the caller's keys>, "arrays": {name: {sha256, dtype, shape}}}
    arrays/<name>.npy      one per array, saved and loaded with allow_pickle=False

Loading trusts nothing in the file: every member must be listed in the manifest, every array
must match its recorded SHA-256, dtype and shape, and pickled (object) arrays are refused —
a bundle never carries code. Sizes are checked before anything is inflated (the zip's
directory, ``manifest.json``, each entry against its manifest row and all of them against
:data:`MAX_BUNDLE_BYTES`), so a small file that would inflate to gigabytes is refused at once.
Saving is deterministic (fixed zip timestamps, insertion order), so the same model gives the
same bytes and the same :func:`bundle_hash`.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import platform
import re
import tokenize
import zipfile
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, BinaryIO, TypeVar

import numpy as np

from facetrack_cli import __version__
from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.io.atomic import atomic_path
from facetrack_cli.limits import check_json_depth, reason

#: Most bytes the files of a bundle may hold in all, uncompressed (1 GiB). A bundle's
#: size grows with its templates' pixels (its training size squared) and its views: a views
#: model trained at 320x240 holds about 20 MB, so this leaves room for views models trained
#: on HD frames, while a file of a few MB that inflates to gigabytes is refused unread.
MAX_BUNDLE_BYTES = 1 << 30
#: Most bytes ``manifest.json`` may hold (16 MiB): it lists names and one row per array,
#: growing with templates and views but not with pixels (about 150 KB for a views model).
MAX_MANIFEST_BYTES = 16 << 20
#: Most bytes the zip's central directory may take (4 MiB, tens of thousands of files):
#: ``zipfile`` keeps an object of about 0.6 KB per file it lists, so an unchecked
#: directory of a large file would cost gigabytes before a single name could be checked.
MAX_DIRECTORY_BYTES = 4 << 20
#: Most bytes of an array's ``.npy`` header: numpy's own bound for headers it parses
#: (``np.load(max_header_size=...)``); the headers ``np.save`` writes take 128.
MAX_NPY_HEADER = 10_000
_NPY_PREAMBLE = 12  # magic string, format version and header length (format 2.0)
_NPY_HEADERS = {
    (1, 0): np.lib.format.read_array_header_1_0,
    (2, 0): np.lib.format.read_array_header_2_0,
}
_MAX_DIMS = 64  # numpy's limit on an array's dimensions
_CHUNK = 1 << 20  # bytes inflated at a time

SCHEMA_VERSION = 1
MANIFEST = "manifest.json"
RESERVED_KEYS = ("schema_version", "facetrack_version", "created_by", "arrays")
# Array names may group with "/" (e.g. "rbf/mouth/weights"); no component starts with "."
_ARRAY_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]*(/[A-Za-z0-9_][A-Za-z0-9_.\-]*)*")
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def _member(name: str) -> str:
    return f"arrays/{name}.npy"


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot store {type(value).__name__} in manifest.json")


def _npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def _add(archive: zipfile.ZipFile, name: str, data: bytes) -> None:
    info = zipfile.ZipInfo(name, date_time=_ZIP_EPOCH)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = 0o644 << 16
    archive.writestr(info, data)


def save_bundle(
    path: str | os.PathLike[str], manifest: Mapping[str, Any], arrays: Mapping[str, np.ndarray]
) -> None:
    """Write a model bundle atomically.

    Parameters
    ----------
    path : path-like
        Output ``.ftm`` file.
    manifest : mapping
        JSON-serializable content (numpy scalars and arrays become numbers and lists); must not
        use the keys in ``RESERVED_KEYS``. NaN and infinity are refused (not JSON).
    arrays : mapping of str to np.ndarray
        Numeric arrays; names of letters, digits, ``_ . -`` with ``/`` to group.

    Raises
    ------
    ValueError
        A reserved key, a bad array name, an object array, or content JSON cannot hold.
    FacetrackError
        The file cannot be written.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "model.ftm"
    >>> save_bundle(path, {"muscles": ["jaw_open"]}, {"K_r": np.eye(2)})
    >>> manifest, arrays = load_bundle(path)
    >>> manifest["muscles"], arrays["K_r"].shape, manifest["arrays"]["K_r"]["dtype"]
    (['jaw_open'], (2, 2), '<f8')
    """
    clash = [key for key in RESERVED_KEYS if key in manifest]
    if clash:
        raise ValueError(f"manifest keys {clash} are reserved for the bundle itself")
    blobs: dict[str, bytes] = {}
    table: dict[str, dict[str, Any]] = {}
    for name, value in arrays.items():
        if not isinstance(name, str) or not _ARRAY_NAME.fullmatch(name):
            raise ValueError(f"array name {name!r}: use letters, digits, '_', '.', '-' and '/'")
        array = np.asarray(value)
        if array.dtype.hasobject:
            raise ValueError(f"array {name!r} has dtype object; bundles hold numeric arrays only")
        blobs[name] = _npy_bytes(array)
        table[name] = {
            "sha256": hashlib.sha256(blobs[name]).hexdigest(),
            "dtype": array.dtype.str,
            "shape": list(array.shape),
        }
    content = {
        "schema_version": SCHEMA_VERSION,
        "facetrack_version": __version__,
        "created_by": (
            f"facetrack {__version__} (Python {platform.python_version()}, "
            f"NumPy {np.__version__})"
        ),
        **manifest,
        "arrays": table,
    }
    try:
        text = json.dumps(content, indent=2, allow_nan=False, default=_json_default)
    except (TypeError, ValueError) as e:
        raise ValueError(f"manifest: {e}") from e
    target = Path(path)
    try:
        with atomic_path(target) as tmp, zipfile.ZipFile(tmp, "w") as archive:
            _add(archive, MANIFEST, text.encode("utf-8"))
            for name, data in blobs.items():
                _add(archive, _member(name), data)
    except OSError as e:
        raise FacetrackError(f"{target}: cannot write ({e.strerror or e})") from e


def load_bundle(path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read and verify a model bundle written by :func:`save_bundle`.

    Nothing is inflated before the zip's directory, ``manifest.json`` and every array's
    size have been checked against the limits (:data:`MAX_BUNDLE_BYTES` and the others) and
    against each other; an array's ``.npy`` header is checked against the manifest before
    its data is read, and its SHA-256 is computed as it streams in.

    Returns
    -------
    manifest : dict
        The whole manifest: ``schema_version``, ``facetrack_version``, ``created_by``, the
        ``arrays`` table and the caller's keys.
    arrays : dict of str to np.ndarray
        In the manifest's order.

    Raises
    ------
    UsageProblem
        The file does not exist.
    FacetrackError
        Unreadable, not a zip, no or invalid manifest, another schema version, a missing,
        tampered, mis-typed or object array, a file in the zip the manifest does not list,
        or a bundle over one of the limits.
    """
    return _from_path(Path(path), _load)


def check_bundle(path: str | os.PathLike[str]) -> None:
    """The checks of :func:`load_bundle` that read no array: the zip's directory, the
    manifest, every entry's stated size against its manifest row and all of them against
    the limits. They inflate nothing but the manifest, whatever the arrays hold, so a
    command can refuse a bundle before it imports what tracking needs.

    Raises
    ------
    UsageProblem, FacetrackError
        As :func:`load_bundle`, for every problem found without reading an array.
    """
    _from_path(Path(path), _checked)


def load_bundle_bytes(
    data: bytes, source: str | os.PathLike[str]
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """:func:`load_bundle` on a bundle's bytes held in memory (e.g. sent to a cluster
    worker once rather than read from a path each worker may not see); ``source`` names
    the bundle in error messages. The same checks, the same result."""
    return _open(Path(source), io.BytesIO(data), _load)


R = TypeVar("R")


def _from_path(source: Path, read: Callable[[Path, zipfile.ZipFile], R]) -> R:
    if not source.exists():
        raise UsageProblem(f"{source}: no such model bundle")
    try:
        file = source.open("rb")
    except OSError as e:
        raise FacetrackError(f"{source}: cannot read ({e.strerror or e})") from e
    with file:
        return _open(source, file, read)


def _open(source: Path, file: BinaryIO, read: Callable[[Path, zipfile.ZipFile], R]) -> R:
    try:
        _check_directory(source, file)
        archive = zipfile.ZipFile(file)
    except zipfile.BadZipFile as e:
        raise FacetrackError(f"{source}: not a facetrack model bundle (not a zip file)") from e
    # zipfile: a directory whose offsets point outside the file, or a zip version it lacks
    except (ValueError, NotImplementedError, EOFError) as e:
        raise FacetrackError(f"{source}: corrupt model bundle ({reason(e)})") from e
    except OSError as e:
        raise FacetrackError(f"{source}: cannot read ({e.strerror or e})") from e
    try:
        with archive:
            return read(source, archive)
    # ValueError: zipfile on offsets that point outside the file (a negative seek)
    except (zipfile.BadZipFile, zlib.error, OSError, EOFError, NotImplementedError,
            ValueError) as e:
        raise FacetrackError(f"{source}: corrupt model bundle ({reason(e)})") from e
    except RuntimeError as e:  # zipfile: an encrypted member
        raise FacetrackError(f"{source}: unreadable model bundle ({reason(e)})") from e


def _check_directory(source: Path, file: BinaryIO) -> None:
    """Refuse a zip whose central directory is larger than :data:`MAX_DIRECTORY_BYTES`
    before ``zipfile`` lists it (it holds every entry it lists in memory)."""
    # zipfile's own reader of the end records, so that the size checked is the one it uses
    record = zipfile._EndRecData(file)  # type: ignore[attr-defined]
    file.seek(0)
    if record is None:
        return  # not a zip: zipfile says so
    size = record[zipfile._ECD_SIZE]  # type: ignore[attr-defined]
    if size > MAX_DIRECTORY_BYTES:
        raise FacetrackError(
            f"{source}: the zip's directory takes {size:,} bytes, more than the "
            f"{MAX_DIRECTORY_BYTES:,} a model bundle's may"
        )


def _load(
    source: Path, archive: zipfile.ZipFile
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    manifest, plans = _checked(source, archive)
    return manifest, {plan.name: _read_array(source, archive, plan) for plan in plans}


def _checked(source: Path, archive: zipfile.ZipFile) -> tuple[dict[str, Any], list[_Plan]]:
    """The manifest and the plan of every array, all checked; nothing inflated but the
    manifest."""
    def refuse(problem: str) -> FacetrackError:
        return FacetrackError(f"{source}: {problem}")

    members = archive.namelist()
    if len(set(members)) != len(members):
        raise refuse("the zip lists a file twice")
    if MANIFEST not in members:
        raise refuse(f"no {MANIFEST} (not a facetrack model bundle)")
    for info in archive.infolist():
        if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
            raise refuse(f"{info.filename!r} is compressed by zip method "
                         f"{info.compress_type}; a bundle's files are deflated or stored")
    manifest = _read_manifest(source, archive)
    version = manifest.get("schema_version")
    if version != SCHEMA_VERSION:
        raise refuse(
            f"bundle schema version {version!r}, but facetrack {__version__} reads version "
            f"{SCHEMA_VERSION}; train the model again with this version"
        )
    table = manifest.get("arrays")
    if not isinstance(table, dict):
        raise refuse(f"{MANIFEST} has no 'arrays' table")
    for name in table:
        if not _ARRAY_NAME.fullmatch(name):
            raise refuse(f"{MANIFEST} lists an array with an invalid name {name!r}")
    expected = {MANIFEST, *(_member(name) for name in table)}
    for member in members:
        if member not in expected:
            raise refuse(f"unexpected file {member!r} in the bundle (not listed in {MANIFEST})")
    total = archive.getinfo(MANIFEST).file_size
    plans = []
    for name, entry in table.items():
        plan = _plan(source, archive, name, entry)
        total += plan.info.file_size
        if total > MAX_BUNDLE_BYTES:
            member, size = plan.info.filename, plan.info.file_size
            if size > MAX_BUNDLE_BYTES:
                raise refuse(f"{member} inflates to {size:,} bytes, more than the "
                             f"{MAX_BUNDLE_BYTES:,} a bundle may hold uncompressed")
            raise refuse(f"{member} ({size:,} bytes) brings the bundle to {total:,} bytes "
                         f"uncompressed, more than the {MAX_BUNDLE_BYTES:,} it may hold")
        plans.append(plan)
    return manifest, plans


def _read_manifest(source: Path, archive: zipfile.ZipFile) -> dict[str, Any]:
    """The manifest's JSON object, its size and nesting checked before it is parsed."""
    size = archive.getinfo(MANIFEST).file_size
    if size > MAX_MANIFEST_BYTES:
        raise FacetrackError(f"{source}: {MANIFEST} inflates to {size:,} bytes, more than the "
                             f"{MAX_MANIFEST_BYTES:,} it may hold")
    with archive.open(MANIFEST) as f:
        data = f.read(MAX_MANIFEST_BYTES + 1)  # zipfile stops at the size checked above
    try:
        text = data.decode("utf-8")
        check_json_depth(text, f"{source}: {MANIFEST}")
        manifest = json.loads(text)
    except (UnicodeDecodeError, ValueError) as e:  # ValueError: JSON, or a 5,000-digit int
        raise FacetrackError(f"{source}: {MANIFEST} is not valid JSON ({reason(e)})") from e
    if not isinstance(manifest, dict):
        raise FacetrackError(f"{source}: {MANIFEST} is not a JSON object")
    return manifest


@dataclass(frozen=True)
class _Plan:
    """An array as the manifest records it, and its zip entry, checked before reading."""

    name: str
    sha256: str
    dtype: str
    shape: list[int]
    nbytes: int
    info: zipfile.ZipInfo


def _plan(source: Path, archive: zipfile.ZipFile, name: str, entry: Any) -> _Plan:
    """Check a manifest entry and its zip entry's stated sizes; inflate nothing."""
    def refuse(problem: str) -> FacetrackError:
        return FacetrackError(f"{source}: array {name!r} {problem}")

    if not (
        isinstance(entry, dict)
        and isinstance(entry.get("sha256"), str)
        and isinstance(entry.get("dtype"), str)
        and isinstance(entry.get("shape"), list)
    ):
        raise refuse(f"has a malformed entry in {MANIFEST} (needs sha256, dtype, shape)")
    shape = entry["shape"]
    if len(shape) > _MAX_DIMS or not all(
        isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape
    ):
        raise refuse(f"has a malformed shape {shape!r} in {MANIFEST}")
    try:
        dtype = np.dtype(entry["dtype"])
    except (TypeError, ValueError):
        raise refuse(f"has an unknown dtype {entry['dtype']!r} in {MANIFEST}") from None
    if dtype.hasobject:
        raise refuse("is an object array; bundles never load pickled data")
    member = _member(name)
    try:
        info = archive.getinfo(member)
    except KeyError:
        raise refuse(f"is missing (no {member} in the bundle)") from None
    nbytes = max(dtype.itemsize, 1) * math.prod(shape)
    if info.file_size > nbytes + _NPY_PREAMBLE + MAX_NPY_HEADER:
        raise refuse(
            f"is {entry['dtype']} {shape} in {MANIFEST} ({nbytes:,} bytes), but {member} "
            f"inflates to {info.file_size:,}"
        )
    return _Plan(name, entry["sha256"], entry["dtype"], shape, nbytes, info)


class _Hashing:
    """A file's ``read`` that hashes what it returns and counts it."""

    def __init__(self, file: IO[bytes]) -> None:
        self.file = file
        self.digest = hashlib.sha256()
        self.count = 0

    def read(self, n: int = -1, /) -> bytes:
        data = self.file.read(n)
        self.digest.update(data)
        self.count += len(data)
        return data


def _read_array(source: Path, archive: zipfile.ZipFile, plan: _Plan) -> np.ndarray:
    """The array of a checked plan: its ``.npy`` header read and compared with the manifest,
    then its data streamed into place and hashed."""
    def refuse(problem: str) -> FacetrackError:
        return FacetrackError(f"{source}: array {plan.name!r} {problem}")

    with archive.open(plan.info) as f:
        reader = _Hashing(f)
        try:
            version = np.lib.format.read_magic(reader)
            if version not in _NPY_HEADERS:
                raise ValueError(f".npy format version {version[0]}.{version[1]}")
            shape, fortran, dtype = _NPY_HEADERS[version](reader, max_header_size=MAX_NPY_HEADER)
        # numpy parses the header's dict with ast: a mangled one raises what the parser does
        except (ValueError, SyntaxError, tokenize.TokenError) as e:
            raise refuse(f"is not a valid .npy array ({reason(e)})") from e
        if dtype.hasobject:
            raise refuse("is an object array; bundles never load pickled data")
        if dtype.str != plan.dtype or list(shape) != plan.shape:
            raise refuse(
                f"is {dtype.str} {list(shape)} but {MANIFEST} records {plan.dtype} {plan.shape}"
            )
        size = reader.count + dtype.itemsize * math.prod(shape)
        if size != plan.info.file_size:
            raise refuse(f"is not a valid .npy array ({plan.info.file_size:,} bytes where its "
                         f"header calls for {size:,})")
        flat = np.empty(math.prod(shape), dtype)
        done = 0
        while done < flat.nbytes:
            chunk = reader.read(min(_CHUNK, flat.nbytes - done))
            if not chunk:
                raise refuse("is cut short")
            flat.view(np.uint8)[done:done + len(chunk)] = np.frombuffer(chunk, np.uint8)
            done += len(chunk)
    if reader.digest.hexdigest() != plan.sha256:
        raise refuse("does not match its recorded SHA-256 (the bundle was altered or damaged)")
    return flat.reshape(shape[::-1]).transpose() if fortran else flat.reshape(shape)


def bundle_hash(path: str | os.PathLike[str]) -> str:
    """SHA-256 (hex) of the bundle file's bytes, e.g. for a state file's ``model_hash``."""
    source = Path(path)
    if not source.exists():
        raise UsageProblem(f"{source}: no such model bundle")
    digest = hashlib.sha256()
    try:
        with source.open("rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                digest.update(chunk)
    except OSError as e:
        raise FacetrackError(f"{source}: cannot read ({e.strerror or e})") from e
    return digest.hexdigest()
