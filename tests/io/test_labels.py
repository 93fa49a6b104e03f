"""The labels folder reader (facetrack_cli.io.labels): values, paths and every refusal."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.io import labels as labels_module
from facetrack_cli.io.labels import MAX_IMAGE_SIDE, REGIONS, image_problem, parse_box, read_labels

MUSCLES = ["jaw_open", "gaze_x", "orbicularis_oris"]
LIBRARY = {"neutral": {}, "smile": {"jaw_open": 0.1, "orbicularis_oris": 0.4}}
W, H = 32, 24
BOXES = {
    "brows": (4, 2, 24, 5),
    "eye_l": (18, 6, 8, 5),
    "eye_r": (6, 6, 8, 5),
    "mouth": (10.5, 15.25, 12, 6),
    "face": (0, 0, 32, 24),
}
ROI_HEADER = [f"roi.{r}.{f}" for r in REGIONS for f in "xywh"]
ROI_CELLS = [str(v) for r in REGIONS for v in BOXES[r]]


def write_image(path: Path, rng: np.random.Generator) -> np.ndarray:
    path.parent.mkdir(parents=True, exist_ok=True)
    image = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    assert cv2.imwrite(str(path), image)
    return image


def write_csv(folder: Path, header: list[str], rows: list[list[str]]) -> None:
    lines = [",".join(header)] + [",".join(row) for row in rows]
    (folder / "labels.csv").write_text("\n".join(lines) + "\n")


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    rng = np.random.default_rng(0)
    for name in ("a.png", "b.png", "sub/c.png"):
        write_image(tmp_path / name, rng)
    return tmp_path


def good_rows() -> tuple[list[str], list[list[str]]]:
    header = ["image", "expression", "a.jaw_open", "a.gaze_x", *ROI_HEADER, "note"]
    rows = [
        ["a.png", "smile", "", "-0.5", *ROI_CELLS, "extra columns are ignored"],
        ["b.png", "", "0.75", "0.25", *ROI_CELLS, ""],
        ["sub/c.png", "smile", "0.9", "", *ROI_CELLS, ""],
    ]
    return header, rows


def test_reads_activations_expressions_and_rois(folder: Path) -> None:
    write_csv(folder, *good_rows())
    labels = read_labels(folder, MUSCLES, LIBRARY)
    assert labels.folder == folder
    assert labels.images == [folder / "a.png", folder / "b.png", folder / "sub" / "c.png"]
    assert labels.expressions == ["smile", None, "smile"]
    assert labels.muscles == MUSCLES
    expected = np.array(
        [
            [0.1, -0.5, 0.4],  # library jaw_open and orbicularis_oris, explicit gaze_x added
            [0.75, 0.25, 0.0],  # no expression: explicit values, unlisted muscle 0
            [0.9, 0.0, 0.4],  # explicit jaw_open overrides the library's 0.1
        ]
    )
    assert labels.activations.dtype == np.float64
    np.testing.assert_array_equal(labels.activations, expected)
    assert set(labels.rois) == set(REGIONS)
    for region in REGIONS:
        assert labels.rois[region].shape == (3, 4)
        np.testing.assert_array_equal(labels.rois[region], np.tile(BOXES[region], (3, 1)))
    assert labels.sizes == [(W, H)] * 3


def test_load_image_matches_opencv(folder: Path) -> None:
    write_csv(folder, *good_rows())
    labels = read_labels(folder, MUSCLES, LIBRARY)
    bgr = cv2.imread(str(folder / "b.png"))
    assert bgr is not None
    grey = labels.load_image(1)
    assert grey.dtype == np.float32 and grey.shape == (H, W)
    np.testing.assert_array_equal(grey, cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(np.float32))
    colour = labels.load_image(1, gray=False)
    assert colour.shape == (H, W, 3)
    np.testing.assert_array_equal(colour, bgr.astype(np.float32))


def test_each_image_is_decoded_once_and_its_grey_kept(folder: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    write_csv(folder, *good_rows())
    decoded: list[str] = []
    read = cv2.imread

    def imread(path: str, flags: int) -> np.ndarray | None:
        decoded.append(Path(path).name)
        return read(path, flags)

    monkeypatch.setattr(labels_module.cv2, "imread", imread)
    labels = read_labels(folder, MUSCLES, LIBRARY)
    greys = [labels.grey_image(i) for i in range(3)]
    assert decoded == ["a.png", "b.png", "c.png"]  # read_labels checks each by decoding it
    monkeypatch.undo()
    for path, grey in zip(labels.images, greys, strict=True):
        bgr = cv2.imread(str(path))
        assert grey.dtype == np.uint8 and not grey.flags.writeable
        np.testing.assert_array_equal(grey, cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))
    # a set built without them decodes the file when asked
    bare = labels_module.LabelSet(labels.folder, labels.images, labels.activations,
                                  labels.rois, labels.expressions, labels.muscles,
                                  labels.sizes, labels.templates)
    np.testing.assert_array_equal(bare.grey_image(2), greys[2])


def test_relative_path_spellings_inside_the_folder(folder: Path) -> None:
    header = ["image", "a.jaw_open", *ROI_HEADER]
    rows = [["./a.png", "0", *ROI_CELLS], ["sub\\c.png", "0", *ROI_CELLS]]
    rows.append(["sub/../b.png", "0", *ROI_CELLS])
    write_csv(folder, header, rows)
    labels = read_labels(folder, MUSCLES)
    assert labels.images == [folder / "a.png", folder / "sub" / "c.png", folder / "b.png"]
    assert labels.expressions == [None] * 3


def test_rois_optional_when_not_required(folder: Path) -> None:
    write_csv(folder, ["image", "a.jaw_open"], [["a.png", "0.5"]])
    labels = read_labels(folder, MUSCLES, require_rois=False)
    assert labels.rois == {}
    header = ["image", "a.jaw_open", "roi.mouth.x", "roi.mouth.y", "roi.mouth.w", "roi.mouth.h"]
    write_csv(folder, header, [["a.png", "0.5", "0", "0", "32", "24"]])
    labels = read_labels(folder, MUSCLES, require_rois=False)
    assert list(labels.rois) == ["mouth"]
    np.testing.assert_array_equal(labels.rois["mouth"], [[0, 0, 32, 24]])


def test_bom_and_blank_lines_keep_line_numbers(folder: Path) -> None:
    text = "\ufeffimage,a.jaw_open\n\na.png,0.5\n\nb.png,oops\n"
    (folder / "labels.csv").write_text(text, encoding="utf-8")
    with pytest.raises(FacetrackError, match=r"labels.csv line 5: a.jaw_open = 'oops'"):
        read_labels(folder, MUSCLES, require_rois=False)


def test_template_column_marks_frames_that_only_train_the_networks(folder: Path) -> None:
    header, rows = good_rows()
    write_csv(folder, [*header, "template"], [rows[0] + ["1"], rows[1] + ["0"], rows[2] + [""]])
    labels = read_labels(folder, MUSCLES, LIBRARY)
    assert labels.templates.tolist() == [True, False, True]  # empty means 1
    write_csv(folder, *good_rows())
    assert read_labels(folder, MUSCLES, LIBRARY).templates.tolist() == [True] * 3


def test_view_and_pose_columns(folder: Path) -> None:
    header, rows = good_rows()
    extra = [["", "1.5", "-2"], ["yaw+20", "19", "0.5"], ["", "0", "0"]]
    write_csv(folder, [*header, "view", "pose.yaw", "pose.pitch"],
              [r + e for r, e in zip(rows, extra, strict=True)])
    labels = read_labels(folder, MUSCLES, LIBRARY)
    # an empty view is the first view named in the file
    assert labels.views == ["yaw+20"] * 3
    np.testing.assert_array_equal(labels.poses, [[1.5, -2], [19, 0.5], [0, 0]])
    write_csv(folder, [*header, "view"], [rows[0] + ["front"], rows[1] + ["up"], rows[2] + [""]])
    labels = read_labels(folder, MUSCLES, LIBRARY)
    assert labels.views == ["front", "up", "front"] and labels.view_names == ["front", "up"]
    assert np.isnan(labels.poses).all()
    write_csv(folder, *good_rows())
    assert read_labels(folder, MUSCLES, LIBRARY).views == ["front"] * 3


# Fixture folder → (CSV line, problem). Line 1 is the header, line 2 the first data row.
FIXTURES = {
    "labels_no_csv": (None, "labels.csv: not found"),
    "labels_empty": (None, "labels.csv: empty file"),
    "labels_no_rows": (None, "labels.csv: no label rows"),
    "labels_missing_image": (3, "image file 'missing.png' not found"),
    "labels_unreadable_image": (3, "image 'broken.png' is not an image OpenCV can read"),
    "labels_nan": (2, "a.jaw_open = 'nan' is not a finite number"),
    "labels_non_numeric": (2, "a.jaw_open = 'wide' is not a number"),
    "labels_unknown_expression": (2, "unknown expression 'grimace' \\(known: neutral, smile\\)"),
    "labels_unknown_muscle": (1, "unknown muscle column 'a.nose_wrinkle'"),
    "labels_duplicate": (3, "image 'face.png' is listed twice \\(also on line 2\\)"),
    "labels_outside": (3, "points outside the labels folder"),
    "labels_absolute": (2, "absolute image path '/etc/hostname'"),
    "labels_no_rois": (1, "the ROIs are needed unless the images come from `facetrack synth`"),
    "labels_roi_outside": (2, r"roi.mouth \(x=25, y=15, w=12, h=6\) lies outside the 32x24"),
    "labels_roi_nonpositive": (2, "roi.eye_l has a non-positive size 0 x 5"),
    "labels_bad_template": (2, "template = 'yes' is not 0 or 1 \\(or empty\\)"),
    "labels_pose_half": (1, "pose.yaw and pose.pitch come together; only pose.yaw is given"),
    "labels_pose_range": (2, "pose.yaw = 120 degrees lies outside ±90"),
    "labels_huge_image": (2, "image 'face.png' is over 178,956,970 pixels"),
    "labels_wide": (1, "1,024 fields, more than the 1,000 columns allowed"),
}


@pytest.mark.parametrize("name", sorted(FIXTURES))
def test_bad_label_folders_are_refused(fixtures_dir: Path, name: str) -> None:
    line, problem = FIXTURES[name]
    csv_path = fixtures_dir / "bad" / name / "labels.csv"
    where = f"{csv_path} line {line}: " if line else f"{csv_path}: "
    with pytest.raises(FacetrackError) as info:
        read_labels(fixtures_dir / "bad" / name, MUSCLES, LIBRARY)
    message = str(info.value)
    assert message.startswith(where), message
    assert re.search(problem, message), message
    assert info.value.exit_code == 1 and "\n" not in message


@pytest.mark.parametrize(
    ("header", "row", "line", "problem"),
    [
        (["a.jaw_open"], ["0"], 1, "no 'image' column"),
        (["image", "image"], ["a.png", "a.png"], 1, "column 'image' appears twice"),
        (["image", "roi.nose.x"], ["a.png", "1"], 1, "unknown ROI column 'roi.nose.x'"),
        (["image", "roi.mouth.z"], ["a.png", "1"], 1, "unknown ROI column 'roi.mouth.z'"),
        (["image", "roi.mouth.x"], ["a.png", "1"], 1, "missing ROI column"),
        (["image", "a.jaw_open"], ["a.png"], 2, "1 fields, but the header has 2"),
        (["image", "a.jaw_open"], ["", "0"], 2, "empty 'image' cell"),
        (["image", "a.jaw_open"], ["a.png", ""], 2, "a.jaw_open is empty"),
        (["image", "a.jaw_open"], ["a.png", "inf"], 2, "not a finite number"),
        (["image", "a.jaw_open"], ["..", "0"], 2, "points outside"),
        (["image", "a.jaw_open"], ["sub/../../x.png", "0"], 2, "points outside"),
        (["image", "a.jaw_open"], ["C:\\faces\\a.png", "0"], 2, "absolute image path"),
        (["image", "expression"], ["a.png", "smile"], 2, "unknown expression 'smile'"),
    ],
)
def test_row_and_header_refusals(
    folder: Path, header: list[str], row: list[str], line: int, problem: str
) -> None:
    write_csv(folder, header, [row])
    with pytest.raises(FacetrackError, match=problem) as info:
        read_labels(folder, MUSCLES, library=None, require_rois=False)
    assert str(info.value).startswith(f"{folder / 'labels.csv'} line {line}: ")


def test_roi_on_the_image_border_is_inside(folder: Path) -> None:
    header = ["image", *ROI_HEADER]
    cells = list(ROI_CELLS)
    cells[ROI_HEADER.index("roi.mouth.x")] = "20.5"  # 20.5 + 12 > 32: outside
    write_csv(folder, header, [["a.png", *cells]])
    with pytest.raises(FacetrackError, match="outside"):
        read_labels(folder, MUSCLES)
    cells[ROI_HEADER.index("roi.mouth.x")] = "20"  # ends exactly on the border
    write_csv(folder, header, [["a.png", *cells]])
    assert read_labels(folder, MUSCLES).rois["mouth"][0, 0] == 20.0


def test_non_utf8_labels_are_refused(folder: Path) -> None:
    (folder / "labels.csv").write_bytes(b"image\n\xff\xfe.png\n")
    with pytest.raises(FacetrackError, match="not UTF-8"):
        read_labels(folder, MUSCLES, require_rois=False)


def test_missing_folder_is_a_usage_problem(tmp_path: Path) -> None:
    with pytest.raises(UsageProblem, match="no such labels folder") as info:
        read_labels(tmp_path / "missing", MUSCLES)
    assert info.value.exit_code == 2
    (tmp_path / "file").write_text("x")
    with pytest.raises(UsageProblem, match="is not a folder"):
        read_labels(tmp_path / "file", MUSCLES)


def test_an_image_over_the_side_limit_is_refused_before_decoding(folder: Path) -> None:
    """A real 8193 x 1 PNG (its header true): refused on the size its header states."""
    cv2.imwrite(str(folder / "wide.png"), np.zeros((1, MAX_IMAGE_SIDE + 1), np.uint8))
    assert image_problem(folder / "wide.png") == (
        f"{MAX_IMAGE_SIDE + 1}x1 pixels (a labeled image has at most {MAX_IMAGE_SIDE} a side)")
    cv2.imwrite(str(folder / "edge.png"), np.zeros((1, MAX_IMAGE_SIDE), np.uint8))
    assert image_problem(folder / "edge.png") is None
    write_csv(folder, ["image"], [["wide.png"]])
    with pytest.raises(FacetrackError, match=f"line 2: image 'wide.png' is {MAX_IMAGE_SIDE + 1}x1"):
        read_labels(folder, MUSCLES, require_rois=False)


def test_rows_and_bytes_over_their_limits_are_refused(
    folder: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    write_csv(folder, ["image"], [["a.png"], ["b.png"], ["sub/c.png"]])
    assert len(read_labels(folder, MUSCLES, require_rois=False).images) == 3
    monkeypatch.setattr(labels_module, "MAX_LABEL_ROWS", 2)
    with pytest.raises(FacetrackError, match="line 4: more than 2 label rows"):
        read_labels(folder, MUSCLES, require_rois=False)
    size = (folder / "labels.csv").stat().st_size
    monkeypatch.setattr(labels_module, "MAX_LABELS_BYTES", size - 1)
    with pytest.raises(FacetrackError, match=f"{size:,} bytes, more than the {size - 1:,}"):
        read_labels(folder, MUSCLES, require_rois=False)


def test_an_image_name_too_long_for_the_file_system_is_refused(folder: Path) -> None:
    write_csv(folder, ["image"], [["9" * 400]])
    with pytest.raises(FacetrackError, match="line 2: image file '9999\\d*… cannot be looked up "
                       r"\(File name too long\)"):
        read_labels(folder, MUSCLES, require_rois=False)


def test_a_box_is_a_known_region_and_four_numbers() -> None:
    assert parse_box(" eye_r=1,2.5,3,4 ", "--roi x") == ("eye_r", (1.0, 2.5, 3.0, 4.0))
    for text, words in [("mouth", "REGION=x,y,w,h"), ("Mouth=1,2,3,4", "REGION=x,y,w,h"),
                        ("nose=1,2,3,4", "unknown region 'nose'"),
                        ("mouth=1,2,3", "four numbers"), ("mouth=1,2,3,x", "four numbers"),
                        ("mouth=-1,2,3,4", "x, y ≥ 0"), ("mouth=1,2,0,4", "w, h > 0"),
                        ("mouth=1,2,nan,4", "w, h > 0")]:
        with pytest.raises(UsageProblem, match=words) as caught:
            parse_box(text, "--roi given")
        assert str(caught.value).startswith("--roi given: ")
