"""Video helpers shared by the tests."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from facetrack_cli.io.video import VideoSink


def first_frames(video: Path, count: int) -> list[np.ndarray]:
    """The first ``count`` BGR frames of ``video``, read by OpenCV itself (not facetrack)."""
    capture = cv2.VideoCapture(str(video), cv2.CAP_FFMPEG)
    frames: list[np.ndarray] = []
    while len(frames) < count:
        ok, frame = capture.read()
        assert ok, f"{video} has fewer than {count} frames"
        frames.append(frame)
    return frames


def opencv_frames(video: Path) -> np.ndarray:
    """Every frame of ``video``, (N, H, W, 3) uint8 BGR, by OpenCV's own capture (which turns
    rotated videos upright by itself)."""
    capture = cv2.VideoCapture(str(video), cv2.CAP_FFMPEG)
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame)
    capture.release()
    return np.stack(frames)


def write_video(path: Path, frames: list[np.ndarray]) -> Path:
    """``frames`` (BGR) as a lossless HuffYUV video at 30 fps (synth's codec)."""
    h, w = frames[0].shape[:2]
    with VideoSink(path, 30.0, (w, h), codec="huffyuv") as sink:
        for frame in frames:
            sink.write(frame)
    return path


def placed(frames: list[np.ndarray], k: float, size: tuple[int, int]
           ) -> tuple[list[np.ndarray], tuple[int, int]]:
    """``frames`` resized by ``k`` (area averaging, bilinear to enlarge) and centred on black
    frames of ``size`` (W, H); and their offset (x, y) there."""
    out = []
    x = y = 0
    for frame in frames:
        if k != 1:
            frame = cv2.resize(frame, None, fx=k, fy=k,
                               interpolation=cv2.INTER_AREA if k < 1 else cv2.INTER_LINEAR)
        h, w = frame.shape[:2]
        x, y = (size[0] - w) // 2, (size[1] - h) // 2
        canvas = np.zeros((size[1], size[0], 3), np.uint8)
        canvas[y:y + h, x:x + w] = frame
        out.append(canvas)
    return out, (x, y)
