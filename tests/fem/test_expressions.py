"""Facial-action library, timelines and timeline files (fem/expressions.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facetrack_cli.errors import FacetrackError
from facetrack_cli.fem.expressions import (
    BUILTIN_TIMELINES,
    LIBRARY,
    MUSCLE_NAMES,
    Timeline,
    Track,
    activation_vector,
    builtin_timeline,
    load_timeline,
    random_mixture,
)

CONTRACT_NAMES = [
    "frontalis_inner_l", "frontalis_inner_r", "frontalis_outer_l", "frontalis_outer_r",
    "corrugator_l", "corrugator_r", "orbicularis_oculi_l", "orbicularis_oculi_r",
    "levator_labii_l", "levator_labii_r", "zygomatic_major_l", "zygomatic_major_r",
    "depressor_anguli_l", "depressor_anguli_r", "orbicularis_oris", "jaw_open", "gaze_x",
]  # fmt: skip
GAZE = MUSCLE_NAMES.index("gaze_x")
LOW = np.where(np.arange(17) == GAZE, -1.0, 0.0)


def col(name):
    return MUSCLE_NAMES.index(name)


# ---------------------------------------------------------------- library


def test_library_names_and_values():
    assert list(MUSCLE_NAMES) == CONTRACT_NAMES
    required = {
        "neutral", "smile", "surprise", "brow_raise", "frown", "blink_l", "blink_r",
        "eyes_closed", "gaze_left", "gaze_right", "mouth_open", "lip_purse",
    }  # fmt: skip
    assert required <= set(LIBRARY)
    assert sum(name.startswith("viseme_") for name in LIBRARY) >= 4
    for action, mapping in LIBRARY.items():
        assert set(mapping) <= set(MUSCLE_NAMES), action
        a = activation_vector(mapping)
        assert a.shape == (17,) and a.dtype == np.float64
        assert np.all(a >= LOW) and np.all(a <= 1), action
        assert action == "neutral" or np.any(a != 0), action
    assert not activation_vector(LIBRARY["neutral"]).any()


def test_library_sides_follow_the_subjects_own_left():
    # gaze_x = +1 turns the eyes toward +x, the subject's left (contract).
    assert activation_vector(LIBRARY["gaze_left"])[GAZE] > 0
    assert activation_vector(LIBRARY["gaze_right"])[GAZE] < 0
    blink_l = activation_vector(LIBRARY["blink_l"])
    assert blink_l[col("orbicularis_oculi_l")] == 1 and blink_l[col("orbicularis_oculi_r")] == 0
    assert activation_vector(LIBRARY["smile"])[col("zygomatic_major_l")] == 1.0


def test_activation_vector_refuses_unknown_or_out_of_range():
    with pytest.raises(ValueError, match="unknown muscle 'risorius'"):
        activation_vector({"risorius": 0.5})
    with pytest.raises(ValueError, match="outside"):
        activation_vector({"jaw_open": 1.5})
    with pytest.raises(ValueError, match="outside"):
        activation_vector({"jaw_open": float("nan")})
    assert activation_vector({"gaze_x": -0.5})[GAZE] == -0.5


# ---------------------------------------------------------------- timelines


def test_track_eases_with_a_raised_cosine_and_holds_outside():
    v = np.zeros((3, 17))
    v[1, 0] = 1.0
    track = Track(np.array([1.0, 2.0, 4.0]), v)
    t = np.array([0.0, 1.0, 1.25, 1.5, 2.0, 3.0, 4.0, 9.0])
    expected = [0, 0, (1 - np.cos(np.pi / 4)) / 2, 0.5, 1, 0.5, 0, 0]
    np.testing.assert_allclose(track.evaluate(t)[:, 0], expected, atol=1e-15)
    with pytest.raises(ValueError, match="increasing"):
        Track(np.array([0.0, 0.0]), np.zeros((2, 17)))


def test_timeline_sums_tracks_and_clips():
    a, b = np.zeros((1, 17)), np.zeros((1, 17))
    a[0, 0], b[0, 0] = 0.7, 0.6
    a[0, GAZE], b[0, GAZE] = -0.8, -0.9
    tl = Timeline((Track(np.zeros(1), a), Track(np.zeros(1), b)), duration=1.0)
    out = tl.activations(np.linspace(0, 1, 5))
    assert out.shape == (5, 17)
    np.testing.assert_array_equal(out[:, 0], 1.0)
    np.testing.assert_array_equal(out[:, GAZE], -1.0)


@pytest.mark.parametrize("name", BUILTIN_TIMELINES)
@pytest.mark.parametrize("duration", [4.0, 15.0, 40.0])
def test_builtin_timelines_scale_to_the_duration(name, duration):
    tl = builtin_timeline(name, duration, np.random.default_rng(0))
    assert tl.duration == duration
    for track in tl.tracks:
        assert track.times[0] >= 0 and track.times[-1] <= duration
    t = np.linspace(0, duration, round(duration * 200) + 1)
    a = tl.activations(t)
    assert np.all(a >= LOW) and np.all(a <= 1)
    np.testing.assert_array_equal(a[0], 0)  # starts at rest
    active = np.flatnonzero(np.abs(a).max(axis=1) > 0.05)
    assert active.size > 0
    if name != "blinks" or duration > 3.8 / 0.4:  # blinks are up to 3.8 s apart
        assert t[active[-1]] > 0.6 * duration  # fills the time rather than stopping early


def test_blink_count_grows_with_duration():
    def blinks(duration):
        tl = builtin_timeline("blinks", duration, np.random.default_rng(3))
        lid = tl.activations(np.arange(0, duration, 0.005))[:, col("orbicularis_oculi_l")]
        return np.count_nonzero((lid[1:] > 0.5) & (lid[:-1] <= 0.5))

    short, long = blinks(15.0), blinks(60.0)
    assert short >= 3 and 2.5 < long / short < 6
    assert blinks(0.2) == 1


@pytest.mark.parametrize("name", BUILTIN_TIMELINES)
def test_ramps_are_continuous(name):
    tl = builtin_timeline(name, 20.0, np.random.default_rng(1))
    dt = 1e-3
    a = tl.activations(np.arange(0, 20.0, dt))
    # Raised-cosine easing: no step can exceed the summed peak slopes × dt (before clipping,
    # which only lowers differences).
    bound = np.sum([track.peak_slope() for track in tl.tracks], axis=0)
    assert np.all(np.abs(np.diff(a, axis=0)) <= bound * dt * (1 + 1e-9) + 1e-12)
    assert bound.max() < 40.0  # fastest change ~0.1 s for a full-range move (a blink)


@pytest.mark.parametrize("name", BUILTIN_TIMELINES)
def test_builtin_timelines_are_deterministic_per_seed(name):
    t = np.linspace(0, 12, 600)
    first = builtin_timeline(name, 12.0, np.random.default_rng(7)).activations(t)
    again = builtin_timeline(name, 12.0, np.random.default_rng(7)).activations(t)
    np.testing.assert_array_equal(first, again)
    other = builtin_timeline(name, 12.0, np.random.default_rng(8)).activations(t)
    if name == "random":
        assert np.abs(first - other).max() > 0.1


def test_default_visits_every_action():
    tl = builtin_timeline("default", 30.0, np.random.default_rng(2))
    a = tl.activations(np.arange(0, 30.0, 0.01))
    for action, mapping in LIBRARY.items():
        err = np.abs(a - activation_vector(mapping)).max(axis=1)
        assert err.min() < 1e-9, action


def test_builtin_timeline_refuses_bad_arguments():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="unknown timeline 'dance'"):
        builtin_timeline("dance", 5.0, rng)
    with pytest.raises(ValueError, match="duration"):
        builtin_timeline("default", 0.0, rng)


# ---------------------------------------------------------------- timeline files


def test_csv_action_timeline_parses(tmp_path):
    path = tmp_path / "tl.csv"
    path.write_text("time,action,intensity\n0,neutral,1\n0.5,smile,0.5\n1.5,smile,0.5\n2,neutral,1\n")
    tl = load_timeline(path)
    assert tl.duration == 2.0
    a = tl.activations(np.array([0.0, 1.0, 2.0]))
    np.testing.assert_allclose(a[1], 0.5 * activation_vector(LIBRARY["smile"]))
    assert not a[[0, 2]].any()


def test_csv_muscle_columns_parse(tmp_path):
    path = tmp_path / "tl.csv"
    path.write_text("time,a.jaw_open,a.gaze_x\n0,0,0\n1,0.8,-0.5\n")
    a = load_timeline(path).activations(np.array([1.0]))[0]
    assert a[col("jaw_open")] == 0.8 and a[GAZE] == -0.5
    assert np.count_nonzero(a) == 2


def test_json_timeline_parses(tmp_path):
    path = tmp_path / "tl.json"
    doc = {
        "keyframes": [
            {"time": 0, "action": "neutral"},
            {"time": 1, "action": "surprise", "intensity": 1.0},
            {"time": 2, "activations": {"orbicularis_oris": 0.25, "gaze_x": 1}},
        ]
    }
    path.write_text(json.dumps(doc))
    tl = load_timeline(path)
    a = tl.activations(np.array([1.0, 2.0, 5.0]))
    np.testing.assert_allclose(a[0], activation_vector(LIBRARY["surprise"]))
    np.testing.assert_allclose(a[1], activation_vector({"orbicularis_oris": 0.25, "gaze_x": 1}))
    np.testing.assert_array_equal(a[2], a[1])


BAD_CSV = {
    "unknown action": ("time,action\n0,neutral\n1,grin\n", "row 2: unknown action 'grin'"),
    "unknown muscle": ("time,a.risorius\n0,0.5\n", "unknown muscle 'risorius'"),
    "non-numeric value": ("time,a.jaw_open\n0,0\n1,wide\n", "row 2: a.jaw_open: value 'wide'"),
    "NaN value": ("time,a.jaw_open\n0,nan\n", "row 1: a.jaw_open: value 'nan'"),
    "out of range": ("time,a.jaw_open\n0,1.2\n", "row 1: jaw_open: value 1.2 outside"),
    "bad intensity": ("time,action,intensity\n0,smile,x\n", "row 1: intensity 'x'"),
    "non-numeric time": ("time,action\nsoon,smile\n", "row 1: time 'soon'"),
    "times not increasing": ("time,action\n0,neutral\n1,smile\n1,neutral\n", "row 3: time 1"),
    "empty": ("", "empty file"),
    "header only": ("time,action\n", "no keyframes"),
    "no time column": ("t,action\n0,smile\n", "unknown column 't'"),
    "both kinds": ("time,action,a.jaw_open\n0,smile,1\n", "either"),
    "short row": ("time,action\n0,smile\n1\n", "row 2: 1 fields, expected 2"),
}


@pytest.mark.parametrize("case", sorted(BAD_CSV))
def test_malformed_csv_raises_naming_the_file(tmp_path, case):
    text, message = BAD_CSV[case]
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(FacetrackError, match=str(path)) as info:
        load_timeline(path)
    assert message in str(info.value)
    assert "\n" not in str(info.value)


BAD_JSON = {
    "bad JSON": ('{"keyframes": [', "bad JSON"),
    "empty": ("", "empty file"),
    "not an object": ("[1, 2]", "'keyframes' list"),
    "no keyframes": ('{"keyframes": []}', "no keyframes"),
    "unknown action": ('{"keyframes": [{"time": 0, "action": "grin"}]}', "keyframe 1: unknown"),
    "unknown muscle": (
        '{"keyframes": [{"time": 0, "activations": {"nose_wrinkle": 1}}]}',
        "keyframe 1: unknown muscle 'nose_wrinkle'",
    ),
    "NaN": ('{"keyframes": [{"time": 0, "activations": {"jaw_open": NaN}}]}', "keyframe 1"),
    "non-numeric time": ('{"keyframes": [{"time": "0", "action": "smile"}]}', "time '0'"),
    "times not increasing": (
        '{"keyframes": [{"time": 1, "action": "smile"}, {"time": 0.5, "action": "neutral"}]}',
        "keyframe 2: time 0.5 is not after 1",
    ),
    "extra key": ('{"keyframes": [{"time": 0, "action": "smile", "x": 1}]}', "expected keys"),
    "boolean value": (
        '{"keyframes": [{"time": 0, "activations": {"jaw_open": true}}]}',
        "not a number",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_JSON))
def test_malformed_json_raises_naming_the_file(tmp_path, case):
    text, message = BAD_JSON[case]
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(FacetrackError, match=str(path)) as info:
        load_timeline(path)
    assert message in str(info.value)


def test_unreadable_or_unknown_files_raise(tmp_path):
    with pytest.raises(FacetrackError, match="cannot read"):
        load_timeline(tmp_path / "missing.csv")
    with pytest.raises(FacetrackError, match="unknown timeline format"):
        load_timeline(tmp_path / "tl.txt")
    binary = tmp_path / "tl.csv"
    binary.write_bytes(b"\xff\xfe\x00time")
    with pytest.raises(FacetrackError, match="UTF-8"):
        load_timeline(binary)


def test_random_mixtures_combine_actions_within_the_controls_range() -> None:
    rng = np.random.default_rng(4)
    draws = np.array([random_mixture(rng) for _ in range(600)])
    low = np.where(np.array(MUSCLE_NAMES) == "gaze_x", -1.0, 0.0)
    assert (draws >= low).all() and (draws <= 1.0).all()
    neutral = (draws == 0).all(axis=1).mean()
    assert 0.15 < neutral < 0.25  # one draw in five is the rest pose
    jaw, brow = MUSCLE_NAMES.index("jaw_open"), MUSCLE_NAMES.index("corrugator_l")
    both = (draws[:, jaw] > 0) & (draws[:, brow] > 0)  # an open mouth with a frown
    assert both.any()
    # no draw is outside what 1-3 library actions at intensities 0.4-1 can make
    actions = [activation_vector(v) for k, v in LIBRARY.items() if k != "neutral"]
    strongest = np.clip(np.sort(np.abs(actions), axis=0)[-3:].sum(axis=0), 0, 1)
    assert (np.abs(draws) <= strongest + 1e-12).all()


BAD_FIXTURES = {
    "timeline_late.csv": "row 2: time 3600.5 s is after 3600 s, the end of the longest take",
    "timeline_deep.json": "JSON nested 2000 levels deep, more than 32",
    "timeline_huge_number.json": "bad JSON: Exceeds the limit (4300 digits)",
    "timeline_overflow.json": "keyframe 1: time 100000000000000000000000000000000000000…",
}


@pytest.mark.parametrize("name", sorted(BAD_FIXTURES))
def test_timelines_over_the_limits_are_refused_in_one_line(fixtures_dir, name):
    path = fixtures_dir / "bad" / name
    with pytest.raises(FacetrackError) as info:
        load_timeline(path)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and BAD_FIXTURES[name] in message, message
    assert "\n" not in message and len(message) < 200 + len(str(path))


def test_keyframe_count_and_file_size_are_bounded(tmp_path, monkeypatch):
    from facetrack_cli.fem import expressions

    rows = "".join(f"{t},neutral\n" for t in range(4))
    csv_path, json_path = tmp_path / "t.csv", tmp_path / "t.json"
    csv_path.write_text("time,action\n" + rows)
    json_path.write_text(json.dumps(
        {"keyframes": [{"time": t, "action": "neutral"} for t in range(4)]}))
    monkeypatch.setattr(expressions, "MAX_KEYFRAMES", 4)
    for path in (csv_path, json_path):
        assert list(load_timeline(path).tracks[0].times) == [0, 1, 2, 3]
    monkeypatch.setattr(expressions, "MAX_KEYFRAMES", 3)
    with pytest.raises(FacetrackError, match="row 4: more than 3 keyframes"):
        load_timeline(csv_path)
    with pytest.raises(FacetrackError, match="4 keyframes, more than 3"):
        load_timeline(json_path)
    size = csv_path.stat().st_size
    monkeypatch.setattr(expressions, "MAX_TIMELINE_BYTES", size - 1)
    with pytest.raises(FacetrackError, match=f"{size:,} bytes, more than the {size - 1:,}"):
        load_timeline(csv_path)


def test_an_activation_beyond_a_float_is_out_of_range(tmp_path):
    path = tmp_path / "t.json"
    path.write_text('{"keyframes": [{"time": 0, "activations": {"jaw_open": 1' + "0" * 400
                    + "}}]}")
    with pytest.raises(FacetrackError, match=r"keyframe 1: jaw_open: value 1000\d*… outside"):
        load_timeline(path)
