"""``facetrack_cli.api``: the same models, states, reports and errors as the commands.

The model is trained once on the fixture clip's labels (``fixtures/clip``); states are tracked
from its 120-frame video and compared with what ``facetrack track`` and ``facetrack eval``
write, read back with pandas and json. The README's "From Python" example runs as written, in
a temporary folder (it renders a half-second 64×48 take).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import pytest
from cli.conftest import Outcome, run_facetrack, trained_model
from support.bombs import write_bomb

from facetrack_cli import api
from facetrack_cli.errors import FacetrackError, UsageProblem

ROOT = Path(__file__).resolve().parents[1]
CLIP = ROOT / "fixtures" / "clip"
BAD = ROOT / "fixtures" / "bad"
VIDEO = CLIP / "video.mp4"
TRUTH = CLIP / "truth.csv"


@pytest.fixture(scope="module")
def model() -> api.Model:
    return api.train(CLIP / "labels")


@pytest.fixture(scope="module")
def bundle(model: api.Model, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return model.save(tmp_path_factory.mktemp("model") / "face.ftm")


@pytest.fixture(scope="module")
def states(model: api.Model) -> pd.DataFrame:
    return api.track(VIDEO, model, filter="predictive")


@pytest.fixture(scope="module")
def cli_states(bundle: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """``facetrack track`` with the saved bundle: (states.csv, states.exr)."""
    folder = tmp_path_factory.mktemp("track")
    csv, exr = folder / "states.csv", folder / "states.exr"
    outcome = run_facetrack("track", VIDEO, "-m", bundle, "-o", csv, "--exr", exr, "--quiet")
    assert outcome.code == 0, outcome.stderr
    return csv, exr


def cli_report(states: Path, tmp_path: Path) -> dict[str, Any]:
    """``facetrack eval STATES --truth TRUTH --json``, read back."""
    out = tmp_path / f"{states.stem}-{states.suffix[1:]}.json"
    outcome = run_facetrack("eval", states, "--truth", TRUTH, "--json", out, "--quiet")
    assert outcome.code == 0, outcome.stderr
    document: dict[str, Any] = json.loads(out.read_text())
    return document


def cli_error(outcome: Outcome) -> str:
    """The message of a refused command, without its ``facetrack: error:`` prefix."""
    outcome.assert_refused()
    prefix = "facetrack: error: "
    assert outcome.message.startswith(prefix), outcome.message
    return outcome.message[len(prefix):]


def assert_same_numbers(ours: dict[str, Any], theirs: dict[str, Any]) -> None:
    """Equal numbers, NaN here where the JSON has null."""
    assert set(ours) == set(theirs)
    for key, value in theirs.items():
        if value is None:
            assert np.isnan(ours[key]), key
        else:
            assert ours[key] == value, key


# --- models -----------------------------------------------------------------------------------


def test_a_model_saved_and_loaded_is_the_same_bundle(model: api.Model, bundle: Path) -> None:
    import hashlib

    assert hashlib.sha256(bundle.read_bytes()).hexdigest() == model.hash
    loaded = api.load_model(bundle)
    assert loaded.hash == model.hash
    assert loaded.manifest == model.manifest
    assert loaded.summary == model.summary
    assert "leave-one-out error per muscle" in model.summary
    assert loaded.muscles == model.manifest["muscles"]


def test_train_gives_the_bundle_facetrack_train_writes(
    model: api.Model, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """Byte for byte: the command's bundle (trained once per session for the CLI tests)."""
    written = trained_model(tmp_path_factory.getbasetemp())
    assert api.load_model(written).hash == model.hash


def test_save_refuses_an_existing_bundle_unless_forced(model: api.Model, bundle: Path) -> None:
    before = bundle.read_bytes()
    with pytest.raises(UsageProblem, match="exists .use --force to overwrite."):
        model.save(bundle)
    assert model.save(bundle, force=True) == bundle
    assert bundle.read_bytes() == before


# --- states -----------------------------------------------------------------------------------


def test_tracking_with_a_model_or_its_bundle_gives_the_same_table(
    states: pd.DataFrame, bundle: Path
) -> None:
    from_path = api.track(VIDEO, bundle, filter="predictive")
    pd.testing.assert_frame_equal(from_path, states)
    assert from_path.attrs == states.attrs
    assert states.attrs["fps"] == 30.0 and states.attrs["filter"] == "predictive"
    assert states.attrs["model_hash"] == api.load_model(bundle).hash
    assert len(states) == 120


def test_the_table_holds_what_facetrack_track_writes(
    states: pd.DataFrame, cli_states: tuple[Path, Path]
) -> None:
    csv, _ = cli_states
    written = pd.read_csv(csv)
    assert list(written.columns) == list(states.columns)
    # the CSV holds each float32 value in its shortest round-trip form
    pd.testing.assert_frame_equal(written.astype(states.dtypes.to_dict()), states)


def test_read_states_reads_csv_and_exr(
    states: pd.DataFrame, cli_states: tuple[Path, Path]
) -> None:
    csv, exr = cli_states
    from_csv = api.read_states(csv)
    pd.testing.assert_frame_equal(from_csv.astype(states.dtypes.to_dict()), states)
    assert from_csv.attrs == {}
    from_exr = api.read_states(exr)
    assert list(from_exr.columns) == list(states.columns)
    # EXR channels are float32: timestamps too
    pd.testing.assert_frame_equal(
        from_exr.astype(np.float64), states.astype(np.float64).assign(
            timestamp=states["timestamp"].astype(np.float32).astype(np.float64))
    )  # fmt: skip
    assert from_exr.attrs["fps"] == 30.0
    for name in ("source", "model_hash", "muscles", "filter", "facetrack_version"):
        assert from_exr.attrs[name] == states.attrs[name], name


def test_write_states_writes_the_files_track_writes(
    states: pd.DataFrame, cli_states: tuple[Path, Path], tmp_path: Path
) -> None:
    csv, exr = cli_states
    assert api.write_states(states, tmp_path / "s.csv").read_bytes() == csv.read_bytes()
    assert api.write_states(states, tmp_path / "s.exr").read_bytes() == exr.read_bytes()


# --- reports ----------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["csv", "exr"])
def test_evaluate_gives_the_numbers_of_facetrack_eval(
    cli_states: tuple[Path, Path], tmp_path: Path, kind: str
) -> None:
    path = cli_states[0] if kind == "csv" else cli_states[1]
    expected = cli_report(path, tmp_path)
    report = api.evaluate(path, TRUTH)
    assert_same_numbers(report.summary, expected["summary"])
    assert list(report.muscles.index) == list(expected["muscles"])
    for muscle, numbers in expected["muscles"].items():
        assert_same_numbers(report.muscles.loc[muscle].to_dict(), numbers)
    assert json.loads(json.dumps(report.to_dict())) == expected


def test_evaluate_refuses_partial_truth_unless_asked_as_eval_does(tmp_path: Path) -> None:
    states, truth = ROOT / "fixtures/eval/states.csv", ROOT / "fixtures/eval/truth_first_frames.csv"
    refused = run_facetrack("eval", states, "--truth", truth, "--quiet")
    with pytest.raises(FacetrackError) as info:
        api.evaluate(states, truth)
    assert refused.code == info.value.exit_code == 1
    assert refused.message == f"facetrack: error: {info.value}"
    out = tmp_path / "partial.json"
    done = run_facetrack("eval", states, "--truth", truth, "--allow-partial", "--json", out,
                         "--quiet")  # fmt: skip
    assert done.code == 0, done.stderr
    report = api.evaluate(states, truth, allow_partial=True)
    assert report.to_dict()["coverage"] == json.loads(out.read_text())["coverage"]
    assert report.to_dict()["coverage"]["frames_evaluated"] < \
        report.to_dict()["coverage"]["frames_states"]


def test_evaluate_takes_the_tracked_table_itself(
    states: pd.DataFrame, cli_states: tuple[Path, Path], tmp_path: Path
) -> None:
    """The table's attrs carry the fps an EXR carries: the same numbers as eval of the EXR."""
    expected = cli_report(cli_states[1], tmp_path)
    report = api.evaluate(states, pd.read_csv(TRUTH))
    assert report.summary["frames"] == expected["summary"]["frames"] == 120
    for muscle, numbers in expected["muscles"].items():
        ours = report.muscles.loc[muscle]
        for key in ("rmse", "r", "lag_ms"):  # the EXR's float32 values against float32 ones
            if numbers[key] is None:
                assert np.isnan(ours[key])
            else:
                assert ours[key] == pytest.approx(numbers[key], rel=1e-5, abs=1e-7), key


# --- errors -----------------------------------------------------------------------------------


def test_train_errors_are_the_commands(tmp_path: Path) -> None:
    labels = BAD / "labels_no_csv"
    with pytest.raises(FacetrackError) as caught:
        api.train(labels)
    outcome = run_facetrack("train", labels, "-o", tmp_path / "m.ftm", "--quiet")
    assert cli_error(outcome) == str(caught.value)
    assert outcome.code == caught.value.exit_code
    assert "labels.csv" in str(caught.value)


def test_load_model_refuses_a_bomb_as_the_commands_do(tmp_path: Path) -> None:
    bomb = tmp_path / "bomb.ftm"
    write_bomb(bomb, 3_000_000_000)
    with pytest.raises(FacetrackError) as caught:
        api.load_model(bomb)
    outcome = run_facetrack("inspect", bomb)
    assert cli_error(outcome) == str(caught.value) and outcome.code == 1
    assert "arrays/bomb.npy inflates to 3,000,000,128 bytes" in str(caught.value)


def test_track_errors_are_the_commands(tmp_path: Path) -> None:
    corrupt = BAD / "corrupt_bundle.ftm"
    with pytest.raises(FacetrackError) as caught:
        api.track(VIDEO, corrupt)
    outcome = run_facetrack("track", VIDEO, "-m", corrupt, "-o", tmp_path / "s.csv", "--quiet")
    assert cli_error(outcome) == str(caught.value)
    assert outcome.code == caught.value.exit_code
    assert str(corrupt) in str(caught.value)


def test_evaluate_errors_are_the_commands() -> None:
    states = BAD / "states_no_frame.csv"
    with pytest.raises(FacetrackError) as caught:
        api.evaluate(states, TRUTH)
    outcome = run_facetrack("eval", states, "--truth", TRUTH)
    assert cli_error(outcome) == str(caught.value)


def test_synth_limits_are_the_commands(tmp_path: Path) -> None:
    with pytest.raises(UsageProblem) as caught:
        api.synth(tmp_path / "take", size=(99998, 99998))
    outcome = run_facetrack("synth", "--out", tmp_path / "take", "--size", "99998x99998")
    assert cli_error(outcome) == str(caught.value) == "--size 99998x99998: at most 4096x4096 pixels"
    assert outcome.code == caught.value.exit_code == 2
    assert list(tmp_path.iterdir()) == []


def test_importing_the_api_loads_no_heavy_library() -> None:
    """The CLI's lazy imports (``facetrack --help`` without torch) hold for the API too."""
    heavy = "{'torch', 'cv2', 'scipy', 'pandas', 'click'}"
    code = f"import sys, facetrack_cli.api; print(sorted({heavy} & set(sys.modules)))"
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True, cwd=ROOT).stdout.strip()  # fmt: skip
    assert loaded == "[]"


# --- the README's example ---------------------------------------------------------------------


def readme_example() -> str:
    """The python block of the README's "From Python" section."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## From Python", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.DOTALL)
    assert len(blocks) == 1, "the From Python section has one python block"
    return str(blocks[0])


@pytest.fixture(scope="module")
def readme_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """The example executed in a fresh folder: (folder, its variables)."""
    folder = tmp_path_factory.mktemp("readme")
    namespace: dict[str, Any] = {"__name__": "readme"}
    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(folder)
        exec(compile(readme_example(), "README.md", "exec"), namespace)
    return folder, namespace


def test_the_readme_example_renders_a_take(readme_run: tuple[Path, dict[str, Any]]) -> None:
    folder, names = readme_run
    take = names["take"]
    for base, made in ((Path("take1"), take), (folder / "take1", api.open_take(folder / "take1"))):
        assert made == api.Take(
            folder=base, video=base / "video.mkv", truth=base / "truth.csv",
            labels=base / "labels", meta=base / "meta.json", frames=15,
        )  # fmt: skip
    capture = cv2.VideoCapture(str(folder / take.video), cv2.CAP_FFMPEG)
    sizes = []
    ok, frame = capture.read()
    while ok:
        sizes.append(frame.shape)
        ok, frame = capture.read()
    capture.release()
    assert sizes == [(48, 64, 3)] * 15  # round(0.5 s × 30 frames/s)
    truth = pd.read_csv(folder / take.truth)
    assert truth["frame"].tolist() == list(range(15))
    labels = pd.read_csv(folder / take.labels / "labels.csv")
    apex, mixtures = labels[labels["template"] == 1], labels[labels["template"] == 0]
    assert len(apex) == len(set(apex["expression"])) == 17  # one render per action
    assert len(mixtures) == api.synth.__kwdefaults__["label_mixtures"]
    assert json.loads((folder / take.meta).read_text())["options"]["size"] == [64, 48]


def test_the_readme_example_tracks_and_scores_the_take(
    readme_run: tuple[Path, dict[str, Any]],
) -> None:
    folder, names = readme_run
    states, report = names["states"], names["report"]
    assert len(states) == 15 and states.attrs["source"] == str(names["take"].video)
    assert report.summary["frames"] == 15
    assert list(report.muscles.index) == names["model"].muscles
    exr = api.read_states(folder / "states.exr")
    np.testing.assert_array_equal(exr["x.jaw_open"].to_numpy(), states["x.jaw_open"].to_numpy())
    assert exr.attrs["fps"] == 30.0


def test_open_take_refuses_a_folder_that_is_not_a_take(tmp_path: Path) -> None:
    with pytest.raises(UsageProblem, match="no such take folder"):
        api.open_take(tmp_path / "missing")
    with pytest.raises(FacetrackError, match="meta.json: not found"):
        api.open_take(tmp_path)


@pytest.mark.parametrize(
    ("name", "problem"),
    [
        ("take_meta_deep", "JSON nested 2000 levels deep, more than 32"),
        ("take_meta_infinite", "frames = inf is not a whole number of frames"),
    ],
)
def test_open_take_refuses_a_meta_json_past_the_limits(name: str, problem: str) -> None:
    meta = BAD / name / "meta.json"
    with pytest.raises(FacetrackError) as info:
        api.open_take(BAD / name)
    assert str(info.value).startswith(f"{meta}: ") and problem in str(info.value)
    assert "\n" not in str(info.value) and info.value.exit_code == 1
