"""Mutated files for every parser of files that come from elsewhere (``tests/test_fuzz.py``
runs a short budget, ``benchmarks/bench_fuzz.py`` a long one).

Each :class:`Parser` starts from one valid file it writes itself and reads files that
Hypothesis derives from it: cut short, bytes flipped, inserted, dropped or repeated;
for text, cells replaced by NaN, inf, huge or odd numbers and odd characters, columns
dropped or repeated, the whole re-encoded; for a bundle, its members mutated and zipped
again with true checksums, so the mutations reach the manifest and the ``.npy`` headers.
Every outcome must be a result that passes the parser's own oracle, or
:class:`~facetrack_cli.errors.FacetrackError` (the one-line error of exit status 1 or 2).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import tempfile
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
from hypothesis import strategies as st

from facetrack_cli import api
from facetrack_cli.errors import FacetrackError
from facetrack_cli.fem.expressions import LIBRARY, MAX_KEYFRAME_TIME, load_timeline
from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.io.bundle import load_bundle_bytes, save_bundle
from facetrack_cli.io.labels import read_labels
from facetrack_cli.io.states import read_states, spill_states, write_states
from facetrack_cli.io.truth import read_truth
from facetrack_cli.pipeline.label import MAX_FRAME, read_keyframes

#: Cells that once broke parsers somewhere: non-finite, overflowing, huge, empty, quoted,
#: control and non-ASCII characters.
ODD_CELLS = ("nan", "NaN", "inf", "-inf", "1e308", "1e309", "-0", "0x10", "1_000", "9" * 400,
             "", " ", '"', '""', "\x00", "\t", "é", "\u202e", "1,5", "True", "-1", "3600.5")
ENCODINGS = ("utf-8", "utf-8-sig", "utf-16", "latin-1")


def byte_mutations(data: bytes) -> st.SearchStrategy[bytes]:
    """``data`` cut short, or with 1–4 of: a byte flipped, bytes inserted, a range dropped
    or repeated."""
    n = len(data)

    def flip(d: bytearray, draw: Any) -> None:
        if d:
            i = draw(st.integers(0, len(d) - 1))
            d[i] ^= draw(st.integers(1, 255))

    def insert(d: bytearray, draw: Any) -> None:
        i = draw(st.integers(0, len(d)))
        d[i:i] = draw(st.binary(min_size=1, max_size=8))

    def drop(d: bytearray, draw: Any) -> None:
        if d:
            i = draw(st.integers(0, len(d) - 1))
            del d[i:i + draw(st.integers(1, 16))]

    def repeat(d: bytearray, draw: Any) -> None:
        if d:
            i = draw(st.integers(0, len(d) - 1))
            piece = d[i:i + draw(st.integers(1, 64))]
            d[i:i] = piece * draw(st.integers(1, 4))

    @st.composite
    def edited(draw: Any) -> bytes:
        d = bytearray(data)
        for _ in range(draw(st.integers(1, 4))):
            draw(st.sampled_from((flip, insert, drop, repeat)))(d, draw)
        return bytes(d)

    return st.one_of(st.integers(0, max(n - 1, 0)).map(lambda i: data[:i]), edited())


def csv_mutations(text: str) -> st.SearchStrategy[bytes]:
    """A CSV's text with cells replaced, a column dropped or repeated, or re-encoded, or its
    bytes mutated (:func:`byte_mutations`)."""
    rows = list(csv.reader(io.StringIO(text)))
    width = max(len(r) for r in rows)

    def written(table: list[list[str]]) -> str:
        out = io.StringIO()
        csv.writer(out, lineterminator="\n").writerows(table)
        return out.getvalue()

    @st.composite
    def cells(draw: Any) -> bytes:
        table = [list(r) for r in rows]
        for _ in range(draw(st.integers(1, 3))):
            r = draw(st.integers(0, len(table) - 1))
            if table[r]:
                c = draw(st.integers(0, len(table[r]) - 1))
                table[r][c] = draw(st.sampled_from(ODD_CELLS) | st.text(max_size=6))
        return written(table).encode()

    @st.composite
    def columns(draw: Any) -> bytes:
        c = draw(st.integers(0, width - 1))
        times = draw(st.sampled_from((0, 2, 3)))  # dropped, or repeated
        table = [r[:c] + r[c:c + 1] * times + r[c + 1:] for r in rows]
        return written(table).encode()

    @st.composite
    def encoded(draw: Any) -> bytes:
        encoding = draw(st.sampled_from(ENCODINGS))
        ending = draw(st.sampled_from(("\n", "\r\n", "\r")))
        return text.replace("\n", ending).encode(encoding, errors="replace")

    return st.one_of(cells(), columns(), encoded(), byte_mutations(text.encode()))


def json_mutations(document: Any) -> st.SearchStrategy[bytes]:
    """A JSON document with one value replaced by an odd one (NaN, inf, a huge or negative
    number, a string, a list, null, deep nesting) or a key dropped, or its text's bytes
    mutated."""
    odd = st.sampled_from([math.nan, math.inf, -1, 10**400, 1e308, -0.0, "0", "", None, True,
                           [], {}, [[[[0]]]], "é" * 3]) | st.integers() | st.floats()

    def paths(value: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
        found = [prefix]
        items = value.items() if isinstance(value, dict) else enumerate(value) \
            if isinstance(value, list) else ()
        for key, child in items:
            found += paths(child, (*prefix, key))
        return found

    every = paths(document)[1:]

    @st.composite
    def valued(draw: Any) -> bytes:
        copy = json.loads(json.dumps(document))
        where = draw(st.sampled_from(every))
        parent = copy
        for key in where[:-1]:
            parent = parent[key]
        if isinstance(parent, dict) and draw(st.booleans()):
            del parent[where[-1]]
        else:
            parent[where[-1]] = draw(odd)
        return json.dumps(copy).encode()

    text = json.dumps(document, indent=1).encode()
    return st.one_of(valued(), byte_mutations(text)) if every else byte_mutations(text)


def png(path: Path, seed: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    image = np.random.default_rng(seed).integers(0, 256, (24, 32, 3), dtype=np.uint8)
    cv2.imwrite(str(path), image)


# ------------------------------------------------------------------ the parsers and oracles


@dataclass(frozen=True)
class Parser:
    """One parser: where its file goes in a folder, the valid file's mutations, and a run
    that reads the mutated file and checks a result against the parser's oracle."""

    name: str
    setup: Callable[[Path], st.SearchStrategy[bytes]]  # writes what stays fixed, → mutations
    target: str  # the mutated file, relative to the folder
    run: Callable[[Path], None]  # reads folder/target; raises AssertionError on a wrong result


def _bundle_members(folder: Path) -> dict[str, bytes]:
    rng = np.random.default_rng(0)
    arrays = {"K_r": rng.standard_normal((3, 3)),
              "templates/mouth": rng.random((2, 4, 5)).astype(np.float32),
              "valid": np.array([True, False]),
              "fortran": np.asfortranarray(np.arange(6, dtype=np.int16).reshape(2, 3))}
    save_bundle(folder / "seed.ftm", {"muscles": ["jaw_open"], "resolution": [32, 24]}, arrays)
    with zipfile.ZipFile(folder / "seed.ftm") as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def _zipped(members: dict[str, bytes]) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return out.getvalue()


def _bundle_setup(folder: Path) -> st.SearchStrategy[bytes]:
    members = _bundle_members(folder)
    manifest = json.loads(members["manifest.json"])

    @st.composite
    def member_mutated(draw: Any) -> bytes:
        name = draw(st.sampled_from(sorted(members)))
        changed = dict(members)
        if name == "manifest.json" and draw(st.booleans()):
            changed[name] = draw(json_mutations(manifest))
        else:
            changed[name] = draw(byte_mutations(members[name]))
        return _zipped(changed)

    return st.one_of(member_mutated(), byte_mutations((folder / "seed.ftm").read_bytes()))


def _bundle_run(path: Path) -> None:
    data = path.read_bytes()
    manifest, arrays = load_bundle_bytes(data, path)
    with zipfile.ZipFile(io.BytesIO(data)) as archive:  # the oracle: np.load on each member
        for name, entry in manifest["arrays"].items():
            raw = archive.read(f"arrays/{name}.npy")
            assert hashlib.sha256(raw).hexdigest() == entry["sha256"]
            expected = np.load(io.BytesIO(raw), allow_pickle=False)
            assert arrays[name].dtype == expected.dtype and arrays[name].shape == expected.shape
            np.testing.assert_array_equal(arrays[name], expected)


LABEL_HEADER = ["image", "expression", "a.jaw_open", "a.gaze_x",
                *(f"roi.{r}.{f}" for r in ("brows", "eye_l", "eye_r", "mouth", "face")
                  for f in "xywh")]
LABEL_BOXES = ["4", "2", "24", "5", "18", "6", "8", "5", "6", "6", "8", "5", "10", "15", "12",
               "6", "0", "0", "32", "24"]


def _labels_setup(folder: Path) -> st.SearchStrategy[bytes]:
    png(folder / "a.png", 0)
    png(folder / "sub" / "b.png", 1)
    rows = [LABEL_HEADER, ["a.png", "smile", "", "-0.5", *LABEL_BOXES],
            ["sub/b.png", "", "0.75", "0.25", *LABEL_BOXES]]
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows(rows)
    return csv_mutations(out.getvalue())


def _labels_run(path: Path) -> None:
    labels = read_labels(path.parent, MUSCLE_NAMES, LIBRARY)
    n = len(labels.images)
    assert 1 <= n <= 2 and labels.activations.shape == (n, len(MUSCLE_NAMES))
    assert np.isfinite(labels.activations).all()
    for image in labels.images:
        assert image.resolve().is_relative_to(path.parent.resolve())
    for boxes in labels.rois.values():
        assert boxes.shape == (n, 4) and (boxes[:, 2:] > 0).all()
        assert (boxes[:, :2] >= 0).all() and (boxes[:, 0] + boxes[:, 2] <= 32).all()


TIMELINE_CSV = "time,action,intensity\n0,neutral,\n0.5,smile,0.8\n1.25,mouth_open,1\n"
TIMELINE_JSON = {"keyframes": [{"time": 0, "action": "neutral"},
                               {"time": 0.5, "activations": {"jaw_open": 0.5, "gaze_x": -0.25}},
                               {"time": 2, "action": "smile", "intensity": 0.3}]}


def _timeline_run(path: Path) -> None:
    timeline = load_timeline(path)
    for track in timeline.tracks:
        times = np.asarray(track.times)
        assert (times >= 0).all() and (np.diff(times) > 0).all()
        assert times[-1] <= MAX_KEYFRAME_TIME
    a = timeline.activations(np.linspace(0, timeline.duration + 1, 7))
    low = np.where(np.array(MUSCLE_NAMES) == "gaze_x", -1.0, 0.0)
    assert np.isfinite(a).all() and (a >= low).all() and (a <= 1).all()


def _timeline_csv_setup(folder: Path) -> st.SearchStrategy[bytes]:
    return csv_mutations(TIMELINE_CSV)


def _timeline_json_setup(folder: Path) -> st.SearchStrategy[bytes]:
    return json_mutations(TIMELINE_JSON)


LABEL_KEYFRAMES = "frame,expression,intensity\n0,neutral,\n55,smile,0.7\n120,mouth_open,1\n"


def _label_keyframes_setup(folder: Path) -> st.SearchStrategy[bytes]:
    return csv_mutations(LABEL_KEYFRAMES)


def _label_keyframes_run(path: Path) -> None:
    for spec in read_keyframes(path):
        assert spec.kind in ("frame", "time") and spec.expression in LIBRARY
        assert 0 < spec.intensity <= 1
        if spec.kind == "frame":
            assert isinstance(spec.where, int) and 0 <= spec.where <= MAX_FRAME
        else:
            assert isinstance(spec.where, float) and math.isfinite(spec.where) and spec.where >= 0


def _table(n: int = 6) -> pd.DataFrame:
    rng = np.random.default_rng(3)
    return pd.DataFrame({"frame": np.arange(n), "timestamp": np.arange(n) / 30.0,
                         "success": np.ones(n, np.int64), "a.jaw_open": rng.random(n),
                         "x.gaze_x": rng.uniform(-1, 1, n)})


def _states_csv_setup(folder: Path) -> st.SearchStrategy[bytes]:
    write_states(folder / "seed.csv", _table())
    return csv_mutations((folder / "seed.csv").read_text())


def _states_exr_setup(folder: Path) -> st.SearchStrategy[bytes]:
    write_states(folder / "seed.exr", _table(), {"fps": 30.0, "source": "take/video.mkv"})
    return byte_mutations((folder / "seed.exr").read_bytes())


def _states_run(path: Path) -> None:
    table = read_states(path)
    assert table["frame"].dtype == np.int64
    assert len(table.columns) == len(set(table.columns))


def _spilled_run(path: Path) -> None:
    """spill_states reads a file as read_states does, or leaves it to read_states: all
    columns, and some (as eval asks for them)."""
    for columns in (None, lambda name: name.startswith(("x.", "timestamp", "success"))):
        with tempfile.TemporaryDirectory() as tmp:
            spilled = spill_states(path, Path(tmp), columns)
            try:
                whole = read_states(path, columns)
            except FacetrackError:
                assert spilled is None, "spill_states read a file that read_states refuses"
                raise
            if spilled is None:
                continue
            assert spilled.columns == list(whole.columns)
            assert spilled.attrs.keys() == whole.attrs.keys()
            for column in whole.columns:
                values, expected = spilled.values(column), whole[column].to_numpy()
                if expected.dtype.kind == "i" and values.dtype == np.float64:
                    expected = expected.astype(np.float64)  # a CSV's numbers, as eval reads them
                assert values.dtype == expected.dtype, column
                np.testing.assert_array_equal(values, expected)


def _truth_run(path: Path) -> None:
    truth = read_truth(path)
    assert truth["frame"].dtype == np.int64
    for column in ["timestamp", *(c for c in truth.columns if c.startswith("a."))]:
        assert np.isfinite(pd.to_numeric(truth[column]).to_numpy(np.float64)).all()


def _meta_setup(folder: Path) -> st.SearchStrategy[bytes]:
    for name in ("video.mp4", "video.mkv", "truth.csv"):
        (folder / name).write_bytes(b"")
    (folder / "labels").mkdir(exist_ok=True)
    record = {"facetrack_version": "0.1.0", "command": "synth", "frames": 120,
              "options": {"seed": 7, "duration": 4.0, "fps": 30.0, "size": [320, 240],
                          "codec": "mp4v"}}
    return json_mutations(record)


def _meta_run(path: Path) -> None:
    take = api.open_take(path.parent)
    record = json.loads(path.read_text(encoding="utf-8"))
    assert take.frames == record["frames"] and isinstance(take.frames, int)
    assert take.frames >= 0 and take.video.parent == path.parent


PARSERS = {
    parser.name: parser
    for parser in (
        Parser("bundle", _bundle_setup, "model.ftm", _bundle_run),
        Parser("labels", _labels_setup, "labels.csv", _labels_run),
        Parser("keyframes_csv", _timeline_csv_setup, "timeline.csv", _timeline_run),
        Parser("keyframes_json", _timeline_json_setup, "timeline.json", _timeline_run),
        Parser("label_keyframes", _label_keyframes_setup, "keys.csv", _label_keyframes_run),
        Parser("states_csv", _states_csv_setup, "states.csv", _states_run),
        Parser("states_exr", _states_exr_setup, "states.exr", _states_run),
        Parser("spilled_states_csv", _states_csv_setup, "states.csv", _spilled_run),
        Parser("spilled_states_exr", _states_exr_setup, "states.exr", _spilled_run),
        Parser("truth", _states_csv_setup, "truth.csv", _truth_run),
        Parser("meta_json", _meta_setup, "meta.json", _meta_run),
    )
}
