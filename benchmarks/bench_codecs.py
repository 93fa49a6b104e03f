"""What bounds issue 29's decode target: the lossless codecs FFmpeg has, decoded to grey.

Run from the repository root: ``.venv/bin/python benchmarks/bench_codecs.py [--quick]``.
Writes ``benchmarks/results/bench_codecs.{json,md}``.

The target (``bench_targets.py``, part ``decode``) asks a synth take to decode to the grey
tracking reads in at most 0.9 ms of CPU a frame at 320×240, with the same luma bytes. synth
writes HuffYUV (packed ``bgr0``), which meets it on a still take and not on a noisy one. This
benchmark asks whether another lossless codec would, on the same frames: the two takes of
the decode part (``bench_targets.DECODE_TAKES``; 10 s, ``--quick`` 2 s), each written by
PyAV in

- exact BGR, planar ``gbrp``: UtVideo, MagicYUV and FFmpeg's HuffYUV variant (ffvhuff);
  read as a reader of them would, the three planes merged into BGR and turned to grey with
  ``cv2.COLOR_BGR2GRAY``;
- exact luma, ``yuv444p`` whose Y plane is ``cv2.COLOR_BGR2GRAY`` of the frame and whose
  chroma is OpenCV's full-range BT.601 Cb and Cr (so the colour is no longer bit for bit
  the render's): UtVideo and ffvhuff, read as the Y plane alone;
- grey alone (``gray``): ffvhuff, the plane itself.

Beside them, synth's own file decoded as tracking decodes it (``open_video(path).batches(16,
grey=True)``). Each file's grey must equal ``COLOR_BGR2GRAY`` of the frames (and its BGR the
frames, where it keeps them) before anything is timed. Decoding is timed round-robin
(``common.interleaved``), one decoder thread, process CPU per frame, the median of three.
"""

from __future__ import annotations

import argparse
import functools
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import av
import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench_targets import DECODE_TAKES, TARGETS, decode_pass, decode_take  # noqa: E402
from common import interleaved, write_results  # noqa: E402

from facetrack_cli.io.video import open_video  # noqa: E402

#: The goal of the decode target, CPU ms a frame (``bench_targets.TARGETS``).
GOAL_MS = TARGETS["decoding a synth take (still), 320x240, CPU ms per frame"][1]
#: Candidates: name → (PyAV encoder, pixel format, what the file keeps).
CANDIDATES: dict[str, tuple[str, str, str]] = {
    "utvideo gbrp": ("utvideo", "gbrp", "BGR"),
    "magicyuv gbrp": ("magicyuv", "gbrp", "BGR"),
    "ffvhuff gbrp": ("ffvhuff", "gbrp", "BGR"),
    "utvideo yuv444p, Y = grey": ("utvideo", "yuv444p", "luma"),
    "ffvhuff yuv444p, Y = grey": ("ffvhuff", "yuv444p", "luma"),
    "ffvhuff gray": ("ffvhuff", "gray", "luma"),
}


def _plane(plane: av.video.plane.VideoPlane) -> np.ndarray:
    """One 8-bit plane as an (H, W) view (its rows padded to ``line_size``)."""
    rows = np.frombuffer(plane, np.uint8).reshape(plane.height, plane.line_size)
    return rows[:, :plane.width]


def _frame(bgr: np.ndarray, pix: str) -> av.VideoFrame:
    """``bgr`` as a frame of ``pix``: planar BGR exactly, or a Y plane that is its grey."""
    if pix == "gbrp":
        return av.VideoFrame.from_ndarray(bgr, format="bgr24").reformat(format="gbrp")
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    if pix == "gray":
        return av.VideoFrame.from_ndarray(grey, format="gray")
    ycc = cv2.cvtColor(bgr, cv2.COLOR_BGR2YCrCb)
    return av.VideoFrame.from_ndarray(np.stack([grey, ycc[..., 2], ycc[..., 1]]),
                                      format="yuv444p")


def write(frames: np.ndarray, path: Path, codec: str, pix: str) -> None:
    with av.open(str(path), "w") as container:
        stream = container.add_stream(codec, rate=30)
        stream.width, stream.height, stream.pix_fmt = frames.shape[2], frames.shape[1], pix
        for bgr in frames:
            container.mux(stream.encode(_frame(bgr, pix)))
        container.mux(stream.encode())


def read(path: Path, keeps: str, sink: Callable[[np.ndarray, np.ndarray | None], None]
         ) -> None:
    """Decode ``path`` on one thread, handing ``sink`` each frame's grey (and BGR, for a
    file that keeps it)."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "NONE"
        for frame in container.decode(stream):
            if keeps == "BGR":
                g, b, r = (_plane(p) for p in frame.planes[:3])
                bgr = cv2.merge([b, g, r])
                sink(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), bgr)
            else:
                sink(_plane(frame.planes[0]).copy(), None)


def _held(path: Path, keeps: str, frames: np.ndarray, grey: np.ndarray) -> dict[str, bool]:
    greys: list[np.ndarray] = []
    bgrs: list[np.ndarray] = []

    def keep(g: np.ndarray, bgr: np.ndarray | None) -> None:
        greys.append(g)
        if bgr is not None:
            bgrs.append(bgr)

    read(path, keeps, keep)
    held = {"same luma bytes": len(greys) == len(grey) and np.array_equal(np.stack(greys), grey)}
    if keeps == "BGR":
        held["same BGR frames"] = len(bgrs) == len(frames) and np.array_equal(np.stack(bgrs),
                                                                              frames)
    return held


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="2 s takes, one repeat")
    args = parser.parse_args()
    seconds, repeats = (2.0, 1) if args.quick else (10.0, 3)
    rows: list[dict[str, Any]] = []
    checks: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label in DECODE_TAKES:
            take = decode_take(label, seconds)
            video = take / "video.mkv"
            frames = np.concatenate([f.copy() for f, _ in open_video(video).batches(64)])
            grey = np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames])
            paths: dict[str, Path] = {}
            keeps: dict[str, str] = {}
            for name, (codec, pix, kept) in CANDIDATES.items():
                paths[name] = Path(tmp) / f"{label.replace(' ', '_')}-{codec}-{pix}.avi"
                keeps[name] = kept
                write(frames, paths[name], codec, pix)
            checks[label] = {name: _held(path, keeps[name], frames, grey)
                             for name, path in paths.items()}
            tracked = np.concatenate([g.copy() for g, _ in open_video(video).batches(
                16, grey=True)])
            checks[label]["synth's HuffYUV"] = {"same luma bytes": np.array_equal(tracked, grey)}
            failed = {n: h for n, h in checks[label].items() if not all(h.values())}
            if failed:
                raise SystemExit(f"{label}: files that do not hold their frames: {failed}")
            calls: dict[str, Callable[[], object]] = {
                "synth's HuffYUV bgr0, as tracking reads it": functools.partial(decode_pass,
                                                                                video)}
            for name, path in paths.items():
                calls[name] = functools.partial(read, path, keeps[name], lambda g, b: None)
            times = interleaved(calls, repeats=repeats)
            sizes = {"synth's HuffYUV bgr0, as tracking reads it": video.stat().st_size,
                     **{name: path.stat().st_size for name, path in paths.items()}}
            for name, t in times.items():
                ms = 1e3 * t["cpu_median"] / len(frames)
                kept = keeps.get(name, "BGR")
                rows.append({"take": label, "codec": name, "keeps": kept,
                             "frames": len(frames), "cpu_ms_per_frame": ms,
                             "kb_per_frame": sizes[name] / len(frames) / 1e3,
                             "meets_goal": "yes" if ms <= GOAL_MS else "no"})
    notes = (
        f"Goal: at most {GOAL_MS} ms of CPU a frame to the grey tracking reads, with the same "
        "luma bytes. `keeps`: `BGR`, the rendered frames bit for bit; `luma`, their "
        "`COLOR_BGR2GRAY` bit for bit (the 4:4:4 files' chroma is OpenCV's full-range "
        "Cb/Cr, not the render's exact colour; `ffvhuff gray` keeps no colour). Every file "
        "was checked to hold them before it was timed. Candidates are decoded by this "
        "benchmark (PyAV, one thread), not by `open_video`, which reads packed BGR and "
        "limited-range YUV only.")
    write_results("bench_codecs", "Lossless codecs for a synth take: decoding to grey", rows,
                  ["take", "codec", "keeps", "frames", "cpu_ms_per_frame", "kb_per_frame",
                   "meets_goal"], notes=notes, extra={"checks": checks},
                  write=not args.quick)


if __name__ == "__main__":
    main()
