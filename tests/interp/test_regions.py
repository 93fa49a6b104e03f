"""Region maps: the default against the contract, and every refusal of a map file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from facetrack_cli.errors import FacetrackError
from facetrack_cli.interp.regions import DEFAULT_REGION_MAP, LOCAL_REGIONS, load_region_map

MUSCLES = [
    "frontalis_inner_l", "frontalis_inner_r", "frontalis_outer_l", "frontalis_outer_r",
    "corrugator_l", "corrugator_r", "orbicularis_oculi_l", "orbicularis_oculi_r",
    "levator_labii_l", "levator_labii_r", "zygomatic_major_l", "zygomatic_major_r",
    "depressor_anguli_l", "depressor_anguli_r", "orbicularis_oris", "jaw_open", "gaze_x",
]


def test_default_map_follows_the_contract() -> None:
    assert set(DEFAULT_REGION_MAP) == set(LOCAL_REGIONS)
    covered = [m for muscles in DEFAULT_REGION_MAP.values() for m in muscles]
    assert set(covered) == set(MUSCLES)
    assert all(m.startswith(("frontalis", "corrugator")) for m in DEFAULT_REGION_MAP["brows"])
    assert DEFAULT_REGION_MAP["eye_l"] == ["orbicularis_oculi_l", "gaze_x"]
    assert DEFAULT_REGION_MAP["eye_r"] == ["orbicularis_oculi_r", "gaze_x"]
    assert covered.count("gaze_x") == 2 and len(covered) == len(MUSCLES) + 1


def test_load_a_valid_map(tmp_path: Path) -> None:
    path = tmp_path / "map.json"
    path.write_text(json.dumps({"mouth": ["jaw_open"], "eye_l": ["gaze_x"]}))
    assert load_region_map(path, MUSCLES) == {"mouth": ["jaw_open"], "eye_l": ["gaze_x"]}


def test_the_default_map_loads_from_json(tmp_path: Path) -> None:
    path = tmp_path / "map.json"
    path.write_text(json.dumps(DEFAULT_REGION_MAP))
    assert load_region_map(path, MUSCLES) == DEFAULT_REGION_MAP


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{"mouth": ["jaw_open"', "not valid JSON"),
        ('["jaw_open"]', "expected a JSON object"),
        ("{}", "no regions"),
        ('{"nose": ["jaw_open"]}', "unknown region 'nose'"),
        ('{"face": ["jaw_open"]}', "full-face network"),
        ('{"mouth": "jaw_open"}', "must list muscle names"),
        ('{"mouth": [1, 2]}', "must list muscle names"),
        ('{"mouth": []}', "lists no muscles"),
        ('{"mouth": ["jaw_open", "smile"]}', "unknown muscle(s) smile"),
        ('{"mouth": ["jaw_open", "jaw_open"]}', "listed twice: jaw_open"),
    ],
)
def test_bad_maps_are_refused_in_one_line(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "map.json"
    path.write_text(text)
    with pytest.raises(FacetrackError) as info:
        load_region_map(path, MUSCLES)
    text_of_error = str(info.value)
    assert message in text_of_error and str(path) in text_of_error
    assert "\n" not in text_of_error and info.value.exit_code == 1


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(FacetrackError, match="cannot read region map"):
        load_region_map(tmp_path / "absent.json", MUSCLES)


def test_binary_file(tmp_path: Path) -> None:
    path = tmp_path / "map.json"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(FacetrackError, match="map.json"):
        load_region_map(path, MUSCLES)


def test_a_map_nested_past_the_json_limit_is_refused(fixtures_dir: Path) -> None:
    path = fixtures_dir / "bad" / "regions_deep.json"
    with pytest.raises(FacetrackError) as info:
        load_region_map(path, MUSCLES)
    assert str(info.value) == f"{path}: JSON nested 2000 levels deep, more than 32"
