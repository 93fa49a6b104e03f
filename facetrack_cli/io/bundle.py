"""The model bundle ``.ftm``: one zip of ``manifest.json`` and ``.npy`` arrays (DESIGN.md).

Layout::

    manifest.json          {"schema_version": 1, "facetrack_version": ..., "created_by": ...,
                            <the caller's keys>, "arrays": {name: {sha256, dtype, shape}}}
    arrays/<name>.npy      one per array, saved and loaded with allow_pickle=False

Loading trusts nothing in the file: every member must be listed in the manifest, every array
must match its recorded SHA-256, dtype and shape, and pickled (object) arrays are refused —
a bundle never carries code. Saving is deterministic (fixed zip timestamps, insertion order),
so the same model gives the same bytes and the same :func:`bundle_hash`.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import platform
import re
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from facetrack_cli import __version__
from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.io.atomic import atomic_path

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
        tampered, mis-typed or object array, or a file in the zip the manifest does not list.
    """
    source = Path(path)
    if not source.exists():
        raise UsageProblem(f"{source}: no such model bundle")
    return _open(source, source)


def load_bundle_bytes(
    data: bytes, source: str | os.PathLike[str]
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """:func:`load_bundle` on a bundle's bytes held in memory (e.g. sent to a cluster
    worker once rather than read from a path each worker may not see); ``source`` names
    the bundle in error messages. The same checks, the same result."""
    return _open(Path(source), io.BytesIO(data))


def _open(
    source: Path, file: Path | io.BytesIO
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    try:
        archive = zipfile.ZipFile(file)
    except zipfile.BadZipFile as e:
        raise FacetrackError(f"{source}: not a facetrack model bundle (not a zip file)") from e
    except OSError as e:
        raise FacetrackError(f"{source}: cannot read ({e.strerror or e})") from e
    try:
        with archive:
            return _load(source, archive)
    except (zipfile.BadZipFile, zlib.error, OSError, EOFError, NotImplementedError) as e:
        raise FacetrackError(f"{source}: corrupt model bundle ({e})") from e
    except RuntimeError as e:  # zipfile: an encrypted member
        raise FacetrackError(f"{source}: unreadable model bundle ({e})") from e


def _load(
    source: Path, archive: zipfile.ZipFile
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    def refuse(problem: str) -> FacetrackError:
        return FacetrackError(f"{source}: {problem}")

    members = archive.namelist()
    if len(set(members)) != len(members):
        raise refuse("the zip lists a file twice")
    if MANIFEST not in members:
        raise refuse(f"no {MANIFEST} (not a facetrack model bundle)")
    try:
        manifest = json.loads(archive.read(MANIFEST).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise refuse(f"{MANIFEST} is not valid JSON ({e})") from e
    if not isinstance(manifest, dict):
        raise refuse(f"{MANIFEST} is not a JSON object")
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
    arrays = {name: _load_array(source, archive, name, entry) for name, entry in table.items()}
    return manifest, arrays


def _load_array(source: Path, archive: zipfile.ZipFile, name: str, entry: Any) -> np.ndarray:
    def refuse(problem: str) -> FacetrackError:
        return FacetrackError(f"{source}: array {name!r} {problem}")

    if not (
        isinstance(entry, dict)
        and isinstance(entry.get("sha256"), str)
        and isinstance(entry.get("dtype"), str)
        and isinstance(entry.get("shape"), list)
    ):
        raise refuse(f"has a malformed entry in {MANIFEST} (needs sha256, dtype, shape)")
    member = _member(name)
    if member not in archive.namelist():
        raise refuse(f"is missing (no {member} in the bundle)")
    data = archive.read(member)
    if hashlib.sha256(data).hexdigest() != entry["sha256"]:
        raise refuse("does not match its recorded SHA-256 (the bundle was altered or damaged)")
    try:
        array = np.load(io.BytesIO(data), allow_pickle=False)
    except ValueError as e:
        if "allow_pickle" in str(e):
            raise refuse("is an object array; bundles never load pickled data") from e
        raise refuse(f"is not a valid .npy array ({e})") from e
    if array.dtype.str != entry["dtype"] or list(array.shape) != entry["shape"]:
        raise refuse(
            f"is {array.dtype.str} {list(array.shape)} but {MANIFEST} records "
            f"{entry['dtype']} {entry['shape']}"
        )
    return array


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
