"""Live Link Face and ARKit curve CSVs: names against the published lists, timecodes and
values read back by a reader written here (csv module), never by the code under test."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from facetrack_cli.errors import FacetrackError
from facetrack_cli.io import livelink
from facetrack_cli.io.livelink import (
    ARKIT_BLENDSHAPES,
    BLENDSHAPE_COUNT,
    LIVE_LINK_HEADER,
    timecode,
    write_blendshapes,
    write_live_link,
)

# Apple, ARFaceAnchor.BlendShapeLocation, in the page's order (left eye, right eye, mouth and
# jaw, eyebrows, cheeks, nose, tongue); the same order as Unreal's EARFaceBlendShape.
ARKIT_DOCS = [
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft",
    "eyeSquintLeft", "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight",
    "eyeLookOutRight", "eyeLookUpRight", "eyeSquintRight", "eyeWideRight", "jawForward",
    "jawLeft", "jawRight", "jawOpen", "mouthClose", "mouthFunnel", "mouthPucker", "mouthLeft",
    "mouthRight", "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft", "mouthFrownRight",
    "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight",
    "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper", "mouthPressLeft",
    "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft",
    "mouthUpperUpRight", "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft",
    "browOuterUpRight", "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft",
    "noseSneerRight", "tongueOut",
]  # fmt: skip

# The header row of a Live Link Face recording (as a public test copied it from a capture,
# with the second column spelled as Unreal's LiveLinkFaceImporter names it).
LIVE_LINK_FACE_HEADER = (
    "Timecode,BlendShapeCount,EyeBlinkLeft,EyeLookDownLeft,EyeLookInLeft,EyeLookOutLeft,"
    "EyeLookUpLeft,EyeSquintLeft,EyeWideLeft,EyeBlinkRight,EyeLookDownRight,EyeLookInRight,"
    "EyeLookOutRight,EyeLookUpRight,EyeSquintRight,EyeWideRight,JawForward,JawRight,JawLeft,"
    "JawOpen,MouthClose,MouthFunnel,MouthPucker,MouthRight,MouthLeft,MouthSmileLeft,"
    "MouthSmileRight,MouthFrownLeft,MouthFrownRight,MouthDimpleLeft,MouthDimpleRight,"
    "MouthStretchLeft,MouthStretchRight,MouthRollLower,MouthRollUpper,MouthShrugLower,"
    "MouthShrugUpper,MouthPressLeft,MouthPressRight,MouthLowerDownLeft,MouthLowerDownRight,"
    "MouthUpperUpLeft,MouthUpperUpRight,BrowDownLeft,BrowDownRight,BrowInnerUp,BrowOuterUpLeft,"
    "BrowOuterUpRight,CheekPuff,CheekSquintLeft,CheekSquintRight,NoseSneerLeft,NoseSneerRight,"
    "TongueOut,HeadYaw,HeadPitch,HeadRoll,LeftEyeYaw,LeftEyePitch,LeftEyeRoll,RightEyeYaw,"
    "RightEyePitch,RightEyeRoll"
)


def seconds_of(code: str, fps: float) -> float:
    """The reading Unreal's importer makes of ``HH:MM:SS:FF.mmm``: fractional frames."""
    hours, minutes, secs, frames = code.split(":")
    return int(hours) * 3600 + int(minutes) * 60 + int(secs) + float(frames) / fps


def read(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def test_curve_names_are_arkits_published_list_in_its_order() -> None:
    assert list(ARKIT_BLENDSHAPES) == ARKIT_DOCS


def test_live_link_header_is_the_apps() -> None:
    assert ",".join(LIVE_LINK_HEADER) == LIVE_LINK_FACE_HEADER
    assert BLENDSHAPE_COUNT == 61 == len(LIVE_LINK_HEADER) - 2


def test_the_apps_order_is_arkits_but_for_the_two_sideways_pairs() -> None:
    app = [n[0].lower() + n[1:] for n in LIVE_LINK_FACE_HEADER.split(",")[2:54]]
    assert sorted(app) == sorted(ARKIT_DOCS)
    moved = [(a, d) for a, d in zip(app, ARKIT_DOCS, strict=True) if a != d]
    assert moved == [
        ("jawRight", "jawLeft"), ("jawLeft", "jawRight"),
        ("mouthRight", "mouthLeft"), ("mouthLeft", "mouthRight"),
    ]  # fmt: skip


@pytest.mark.parametrize(
    ("t", "fps", "code"),
    [
        (0.0, 30.0, "00:00:00:00.000"),
        (29 / 30, 30.0, "00:00:00:29.000"),
        (30 / 30, 30.0, "00:00:01:00.000"),
        (61.5, 60.0, "00:01:01:30.000"),
        (2 + 2.944 / 60, 60.0, "00:00:02:02.944"),
        (3600 * 25 + 0.02, 25.0, "25:00:00:00.500"),
    ],
)
def test_timecode_known_values(t: float, fps: float, code: str) -> None:
    assert timecode(np.array([t]), fps) == [code]


@settings(max_examples=200, deadline=None)
@given(
    st.floats(0, 7200, allow_nan=False),
    st.sampled_from([24.0, 25.0, 30.0, 30000 / 1001, 50.0, 60.0]),
)
def test_timecode_reads_back_to_half_a_thousandth_of_a_frame(t: float, fps: float) -> None:
    (code,) = timecode(np.array([t]), fps)
    hours, minutes, secs, rest = code.split(":")
    frames, thousandths = rest.split(".")
    assert 0 <= int(minutes) < 60 and 0 <= int(secs) < 60
    assert 0 <= int(frames) < math.ceil(fps) and len(thousandths) == 3
    assert abs(seconds_of(code, fps) - t) <= 0.5e-3 / fps + 1e-9


@pytest.mark.parametrize("bad", [[-0.1], [float("nan")], [[0.0]]])
def test_timecode_refuses_bad_times(bad: list) -> None:
    with pytest.raises(ValueError):
        timecode(np.array(bad), 30.0)


def test_live_link_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    n, fps = 75, 30.0
    seconds = np.arange(n) / fps + 12.0
    curves = rng.uniform(0, 1, (n, 52))
    turns = rng.uniform(-1, 1, (n, 9))
    path = tmp_path / "take.csv"
    write_live_link(path, seconds, fps, [(curves, turns)])
    header, rows = read(path)
    assert ",".join(header) == LIVE_LINK_FACE_HEADER
    assert len(rows) == n and all(len(r) == 63 for r in rows)
    assert {r[1] for r in rows} == {"61"}
    back = np.array([seconds_of(r[0], fps) for r in rows])
    np.testing.assert_allclose(back, seconds, atol=1e-9)
    by_name = {name: j for j, name in enumerate(header)}
    for k, name in enumerate(ARKIT_DOCS):
        column = by_name[name[0].upper() + name[1:]]
        got = np.array([float(r[column]) for r in rows])
        np.testing.assert_allclose(got, curves[:, k], atol=5e-9)
    got = np.array([[float(v) for v in r[54:]] for r in rows])
    np.testing.assert_allclose(got, turns, atol=5e-9)


def test_blendshapes_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    n = 20
    frames = np.arange(5, 5 + n)
    seconds = frames / 29.97
    curves = rng.uniform(0, 1, (n, 52))
    path = tmp_path / "curves.csv"
    write_blendshapes(path, frames, seconds, [curves])
    header, rows = read(path)
    assert header == ["frame", "timestamp", *ARKIT_DOCS]
    assert [int(r[0]) for r in rows] == frames.tolist()
    assert [float(r[1]) for r in rows] == seconds.tolist()  # exact
    np.testing.assert_allclose([[float(v) for v in r[2:]] for r in rows], curves, atol=5e-9)


def test_writers_are_deterministic(tmp_path: Path) -> None:
    curves = np.full((3, 52), 0.25)
    for name in ("a.csv", "b.csv"):
        write_live_link(tmp_path / name, np.arange(3) / 30, 30.0, [(curves, np.zeros((3, 9)))])
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()


def test_a_write_failing_midway_leaves_the_old_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "take.csv"
    target.write_text("mine\n")

    class FailingBar:
        """Stands in for the progress bar; the disk fills after the first block of rows."""

        def __init__(self, **_: object) -> None:
            self.blocks = 0

        def __enter__(self) -> FailingBar:
            return self

        def __exit__(self, *_: object) -> None:
            return None

        def update(self, n: int) -> None:
            self.blocks += 1
            if self.blocks == 2:
                raise OSError("disk full")

    monkeypatch.setattr(livelink, "_ROWS_PER_WRITE", 10)
    monkeypatch.setattr(livelink, "progress", FailingBar)
    with pytest.raises(FacetrackError, match=r"take\.csv: cannot write \(disk full\)"):
        write_live_link(target, np.arange(50) / 30, 30.0,
                        [(np.zeros((50, 52)), np.zeros((50, 9)))])
    assert target.read_text() == "mine\n"
    assert [p.name for p in tmp_path.iterdir()] == ["take.csv"]
