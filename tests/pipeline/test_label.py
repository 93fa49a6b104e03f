"""Keyframe files of ``facetrack label`` (facetrack_cli.pipeline.label.read_keyframes):
the limits on what they may hold."""

from __future__ import annotations

from pathlib import Path

import pytest

from facetrack_cli.errors import FacetrackError
from facetrack_cli.pipeline import label
from facetrack_cli.pipeline.label import MAX_FRAME, read_keyframes


def test_a_frame_number_of_thousands_of_digits_is_refused_unconverted(
    fixtures_dir: Path,
) -> None:
    path = fixtures_dir / "bad" / "keys_huge_frame.csv"
    with pytest.raises(FacetrackError) as info:
        read_keyframes(path)
    quoted = ("'1" + "0" * 37)[:39] + "…"  # repr of the cell, cut to 40 characters
    assert str(info.value) == (f"{path} line 2: frame {quoted} is past {MAX_FRAME:,}, the "
                               "last frame a label may name")


def test_the_last_frame_a_label_may_name(tmp_path: Path) -> None:
    path = tmp_path / "keys.csv"
    path.write_text(f"frame,expression\n{MAX_FRAME},neutral\n")
    assert [spec.where for spec in read_keyframes(path)] == [MAX_FRAME]
    path.write_text(f"frame,expression\n{MAX_FRAME + 1},neutral\n")
    with pytest.raises(FacetrackError, match=f"line 2: frame '{MAX_FRAME + 1}' is past"):
        read_keyframes(path)


def test_rows_and_bytes_over_their_limits_are_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "keys.csv"
    path.write_text("frame,expression\n0,neutral\n5,smile\n9,neutral\n")
    assert len(read_keyframes(path)) == 3
    monkeypatch.setattr(label, "MAX_LABEL_ROWS", 2)
    with pytest.raises(FacetrackError, match="3 keyframe rows, more than the 2 labels"):
        read_keyframes(path)
    size = path.stat().st_size
    monkeypatch.setattr(label, "MAX_KEYFRAMES_BYTES", size - 1)
    with pytest.raises(FacetrackError, match=f"{size:,} bytes, more than the {size - 1:,}"):
        read_keyframes(path)


def test_a_long_cell_is_quoted_short(tmp_path: Path) -> None:
    path = tmp_path / "keys.csv"
    path.write_text(f"frame,expression\n3,{'x' * 100_000}\n")
    with pytest.raises(FacetrackError) as info:
        read_keyframes(path)
    assert "unknown expression 'xxxx" in str(info.value) and len(str(info.value)) < 1000
