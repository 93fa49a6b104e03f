"""MediaPipe FaceMesh on one video: per-frame landmarks and timings (the peer of facetrack).

Run by the peer venv's python (``benchmarks/.peers-venv``, made by ``make bench-peers``), never
by facetrack's: MediaPipe pins numpy < 2 and its own OpenCV, so it lives apart.

    benchmarks/.peers-venv/bin/python benchmarks/peers/mediapipe_worker.py VIDEO OUT.npz

Uses the legacy ``mp.solutions.face_mesh`` graph, whose detector and 468-landmark models ship
inside the mediapipe wheel (``mediapipe/modules/face_detection``, ``.../face_landmark``):
nothing is downloaded at run time (the benchmark runs this under ``unshare -n`` where it can,
with no network at all). Video mode (``static_image_mode=False``): the detector runs until a
face is found, then the landmarks of one frame seed the next frame's region, as a user would
run it on a clip.

Writes ``OUT.npz`` with ``landmarks`` (frames, 468, 3) float32 in pixels (x, y from the
normalized coordinates times width and height, z times width; NaN where no face),
``found`` (frames,) bool, ``width``, ``height``; prints one JSON line of timings on stdout:
``setup_s`` (imports and graph construction, from this interpreter's first line),
``decode_s`` (reading and BGR→RGB), ``process_s`` (``FaceMesh.process`` alone), ``frames``.
"""

from __future__ import annotations

import time

START = time.perf_counter()

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402

import cv2  # noqa: E402
import mediapipe as mp  # noqa: E402
import numpy as np  # noqa: E402

LANDMARKS = 468


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("video")
    parser.add_argument("out")
    parser.add_argument("--max-frames", type=int, default=0, help="0: every frame")
    args = parser.parse_args()
    capture = cv2.VideoCapture(args.video)
    if not capture.isOpened():
        print(f"mediapipe_worker: error: {args.video}: cannot open the video", file=sys.stderr)
        return 1
    width = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))
    height = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
    mesh = mp.solutions.face_mesh.FaceMesh(static_image_mode=False, max_num_faces=1,
                                           refine_landmarks=False, min_detection_confidence=0.5,
                                           min_tracking_confidence=0.5)
    setup = time.perf_counter() - START
    rows: list[np.ndarray] = []
    decode = process = 0.0
    scale = np.array([width, height, width], np.float32)
    while not args.max_frames or len(rows) < args.max_frames:
        t0 = time.perf_counter()
        ok, frame = capture.read()
        if not ok:
            break
        rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
        t1 = time.perf_counter()
        result = mesh.process(rgb)
        t2 = time.perf_counter()
        decode += t1 - t0
        process += t2 - t1
        if result.multi_face_landmarks:
            points = result.multi_face_landmarks[0].landmark
            rows.append(np.array([(p.x, p.y, p.z) for p in points], np.float32)[:LANDMARKS]
                        * scale)
        else:
            rows.append(np.full((LANDMARKS, 3), np.nan, np.float32))
    mesh.close()
    landmarks = np.stack(rows) if rows else np.zeros((0, LANDMARKS, 3), np.float32)
    found = ~np.isnan(landmarks[:, 0, 0])
    np.savez_compressed(args.out, landmarks=landmarks, found=found, width=width, height=height)
    print(json.dumps({"frames": len(rows), "found": int(found.sum()), "setup_s": setup,
                      "decode_s": decode, "process_s": process, "width": width,
                      "height": height, "mediapipe": mp.__version__,
                      "numpy": np.__version__, "opencv": cv2.__version__}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
