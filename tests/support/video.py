"""Video helpers shared by the tests."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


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
