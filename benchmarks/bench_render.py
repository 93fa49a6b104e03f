"""How long does one rendered frame of the face take, and where does the time go?

Run from the repository root: ``python benchmarks/bench_render.py``. Writes
``benchmarks/results/bench_render.{json,md}``.

Times ``render`` (deform, pose, rasterize, shade, composite, downsample) of the procedural face
(`build_face_mesh(1.0)`, plus eyeballs, sockets and mouth interior) with a mid-size expression,
a turned head and side light, at 320×240 and 640×480 with supersampling 1 and 2, and the
rasterizer alone on the same frame, as medians of repeated calls on one thread.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from common import measure, write_results  # noqa: E402

from facetrack_cli.fem.mesh import build_face_mesh  # noqa: E402
from facetrack_cli.render.camera import Camera, Pose  # noqa: E402
from facetrack_cli.render.rasterizer import rasterize  # noqa: E402
from facetrack_cli.render.scene import FaceScene, Light, render  # noqa: E402
from facetrack_cli.render.textures import procedural_texture  # noqa: E402

SIZES = ((320, 240), (640, 480))
SUPERSAMPLES = (1, 2)


def jaw_half_open(mesh: Any) -> np.ndarray:
    """Half the jaw opening as a displacement field (the lips part, the mouth shows)."""
    a = np.radians(7.5)
    r = mesh.nodes - mesh.jaw_pivot
    turned = np.column_stack([r[:, 0], np.cos(a) * r[:, 1] - np.sin(a) * r[:, 2],
                              np.sin(a) * r[:, 1] + np.cos(a) * r[:, 2]])
    return mesh.jaw_weight[:, None] * (turned - r)


def main() -> None:
    cv2.setNumThreads(1)
    mesh = build_face_mesh(1.0)
    scene = FaceScene.from_mesh(mesh, procedural_texture(mesh, np.random.default_rng(0)))
    D = jaw_half_open(mesh)
    pose = Pose(yaw=12.0, pitch=-4.0, roll=3.0)
    light = Light(azimuth_deg=25.0, elevation_deg=15.0)
    rows: list[dict[str, Any]] = []
    for width, height in SIZES:
        camera = Camera(width, height)
        for s in SUPERSAMPLES:
            frame = measure(lambda c=camera, s=s: render(scene, D, 0.3, pose, light, c, s),
                            repeats=15, warmup=2)
            cam = camera.scaled(s) if s > 1 else camera
            V = scene.deformed(D, 0.3)
            Vc = pose.transform(V, cam, scene.head)
            xy = cam.project(Vc)
            frag = rasterize(xy, Vc[:, 2], scene.triangles, cam.width, cam.height, True)
            raster = measure(lambda xy=xy, Vc=Vc, cam=cam: rasterize(
                xy, Vc[:, 2], scene.triangles, cam.width, cam.height, True), repeats=15)
            rows.append({
                "size": f"{width}x{height}", "supersample": s,
                "render_ms": 1e3 * frame["median"], "q1_ms": 1e3 * frame["q1"],
                "q3_ms": 1e3 * frame["q3"], "fps": 1.0 / frame["median"],
                "rasterize_ms": 1e3 * raster["median"],
                "raster_share": raster["median"] / frame["median"],
                "fragments": int(frag.pixel.size), "triangles": int(len(scene.triangles)),
            })
    write_results(
        "bench_render", "Rendering one frame of the face (1 thread)", rows,
        ["size", "supersample", "render_ms", "q1_ms", "q3_ms", "fps", "rasterize_ms",
         "raster_share", "fragments", "triangles"],
        notes=("Face mesh at resolution 1 with skirt, eyeballs, sockets, mouth cavity, teeth, "
               "head and neck; jaw half open, head turned 12°, side light. Median of 15 calls "
               "after 2 warm-ups; render_ms includes deformation, normals, rasterization, "
               "shading, compositing and the area downsampling."),
        extra={"mesh_nodes": mesh.n_nodes, "face_triangles": mesh.n_triangles})


if __name__ == "__main__":
    main()
