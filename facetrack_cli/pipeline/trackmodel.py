"""A model bundle as ``track`` uses it: each head view's templates, layout and networks.

:func:`load_model` reads and checks a bundle written by ``facetrack train``
(:mod:`facetrack_cli.io.bundle` bounds and verifies the file); :class:`TrackModel` makes
the per-video tracker and turns a group's readings into the motor observations Y(t).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from facetrack_cli.errors import FacetrackError
from facetrack_cli.interp.rbf import LocalNetworks, RBFNetwork
from facetrack_cli.io.bundle import bundle_hash, load_bundle, load_bundle_bytes
from facetrack_cli.io.video import VideoSource
from facetrack_cli.match.bank import TemplateBank
from facetrack_cli.match.regions import COMMAND_ENGINES
from facetrack_cli.match.tracker import FaceLayout, FaceTracker
from facetrack_cli.match.views import POSE_REGION, Readings, ViewTracker
from facetrack_cli.pipeline.scaling import FrameScale, frame_scale


@dataclass
class ViewModel:
    """One head view of a model: its templates, where they sit, and its networks."""

    name: str
    yaw: float
    pitch: float
    local: TemplateBank
    face: TemplateBank
    layout: FaceLayout
    networks: LocalNetworks


@dataclass
class TrackModel:
    """Everything track needs, loaded from a bundle. ``local``, ``face``, ``layout`` and
    ``networks`` are the reference (front) view's, ``views`` every view's (the reference
    first), ``pose`` the head-turn network of a model with several views."""

    path: Path
    manifest: dict[str, Any]
    local: TemplateBank
    face: TemplateBank
    layout: FaceLayout
    networks: LocalNetworks
    feature_index: np.ndarray
    dynamics: dict[str, np.ndarray]
    loo: np.ndarray
    muscles: list[str]
    hash: str
    views: list[ViewModel]
    pose: RBFNetwork | None
    pose_index: np.ndarray

    def tracker(self, face_scale: float = 1.0, engine: str = "auto") -> ViewTracker:
        """A fresh tracker for one video, with a face tracker per view; ``face_scale``: the
        face's expected size in the frames (:class:`~facetrack_cli.match.tracker.FaceTracker`),
        ``engine``: the correlation engine of its searches, by its name in
        :data:`~facetrack_cli.match.regions.COMMAND_ENGINES`."""
        method = COMMAND_ENGINES[engine]
        trackers = [FaceTracker(v.local, v.face, v.layout, method=method, face_scale=face_scale)
                    for v in self.views]
        pose = self.pose
        index = self.pose_index
        estimate = None if pose is None else (lambda scores: pose.predict(scores[:, index]))
        return ViewTracker(trackers, np.array([[v.yaw, v.pitch] for v in self.views]), estimate)

    def observe(self, readings: Readings) -> np.ndarray:
        """Y(t) (B, k) = Σ_v w_v · f_v(V_v(t)): the networks f_v of the views around each
        frame's head turn on their own scores, weighted as ``readings`` says (a frame
        inside a view's cell, and every frame of a one-view model: its view's alone)."""
        W = readings.weights
        Y = np.zeros((len(W), len(self.muscles)))
        for v, scores in readings.scores.items():
            idx = np.flatnonzero(W[:, v] > 0)
            if idx.size:
                Y[idx] += W[idx, v, None] * self.views[v].networks.predict(
                    scores[idx][:, self.feature_index])
        return Y

    @property
    def size(self) -> tuple[int, int]:
        w, h = self.manifest["training_size"]
        return int(w), int(h)


def load_model(path: Path) -> TrackModel:
    """Read and check a bundle written by ``facetrack train``."""
    manifest, arrays = load_bundle(path)
    return _model(path, manifest, arrays, bundle_hash(path))


def model_from_bytes(data: bytes, path: Path) -> TrackModel:
    """:func:`load_model` from the bundle's bytes (``path`` names it in messages): the
    same model and the same ``hash``, for workers that receive the bundle once."""
    manifest, arrays = load_bundle_bytes(data, path)
    return _model(path, manifest, arrays, hashlib.sha256(data).hexdigest())


def _view(manifest: dict[str, Any], arrays: dict[str, np.ndarray], prefix: str,
          name: str, yaw: float, pitch: float, boxes: dict[str, Any]) -> ViewModel:
    """One view of a bundle: arrays ``<prefix>bank.*``, ``<prefix>rbf.*``,
    ``<prefix>layout.centres`` (the reference view's prefix is empty)."""
    def part(key: str) -> dict[str, np.ndarray]:
        head = f"{prefix}{key}."
        return {k[len(head):]: v for k, v in arrays.items() if k.startswith(head)}

    names, regions = manifest["templates"], manifest["template_regions"]
    n_local = regions.index("face")
    local = TemplateBank.from_arrays(part("bank.local"), names[:n_local], regions[:n_local])
    face = TemplateBank.from_arrays(part("bank.face"), names[n_local:], regions[n_local:])
    layout = FaceLayout(
        size=tuple(manifest["training_size"]),
        centres=arrays[f"{prefix}layout.centres"],
        boxes={r: tuple(b) for r, b in boxes.items()},
        face_template=int(manifest["face_template"]),
    )
    networks = LocalNetworks.from_arrays(manifest["muscles"], part("rbf"))
    return ViewModel(name, yaw, pitch, local, face, layout, networks)


def _model(
    path: Path, manifest: dict[str, Any], arrays: dict[str, np.ndarray], digest: str
) -> TrackModel:
    if manifest.get("kind") != "facetrack-model":
        raise FacetrackError(f"{path}: not a facetrack model bundle")
    try:
        listed = manifest.get("views") or [{"name": "front", "yaw": 0.0, "pitch": 0.0,
                                            "boxes": manifest["boxes"]}]
        views = [_view(manifest, arrays, "" if k == 0 else f"view{k}.", v["name"],
                       float(v["yaw"]), float(v["pitch"]), v["boxes"])
                 for k, v in enumerate(listed)]
        pose_arrays = {k[len("pose.rbf."):]: v for k, v in arrays.items()
                       if k.startswith("pose.rbf.")}
        pose = RBFNetwork.from_arrays(pose_arrays) if pose_arrays else None
        pose_index = np.array([i for i, r in enumerate(manifest["template_regions"])
                               if r == POSE_REGION], dtype=np.int64)
        if (pose is None) != (len(views) == 1):
            raise ValueError("the head-turn network and the views disagree")
        feature_index = np.array(
            [manifest["templates"].index(n) for n in manifest["feature_templates"]], dtype=np.int64
        )
        loo = arrays["loo_error"]
        dynamics = {k.split(".", 1)[1]: v for k, v in arrays.items() if k.startswith("dynamics.")}
    except (KeyError, ValueError, TypeError) as exc:
        raise FacetrackError(f"{path}: incomplete model bundle ({exc})") from None
    ref = views[0]
    return TrackModel(
        path=Path(path),
        manifest=manifest,
        local=ref.local,
        face=ref.face,
        layout=ref.layout,
        networks=ref.networks,
        feature_index=feature_index,
        dynamics=dynamics,
        loo=loo,
        muscles=list(manifest["muscles"]),
        hash=digest,
        views=views,
        pose=pose,
        pose_index=pose_index,
    )



def check_engine(engine: str) -> None:
    """Refuse an ``--engine`` that is not a name of
    :data:`~facetrack_cli.match.regions.COMMAND_ENGINES` (a usage error)."""
    if engine not in COMMAND_ENGINES:
        raise FacetrackError(f"--engine: unknown engine '{engine}' "
                             f"({', '.join(COMMAND_ENGINES)})", 2)


def video_scale(video: VideoSource, model: TrackModel, engine: str = "auto") -> FrameScale:
    """How ``video``'s frames are resized for ``model``: the face's size against the face
    of the model's training frames, found in its first frames with the reference view
    (:func:`~facetrack_cli.pipeline.scaling.frame_scale`) searched by ``engine``."""
    return frame_scale(video, model.local, model.face, model.layout, COMMAND_ENGINES[engine])

