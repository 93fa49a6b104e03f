"""Which muscles each local template region drives (paper §3.1: local templates, local effect).

A region map sends a template region (brows, eye_l, eye_r, mouth) to the muscles its
network outputs. Full-face templates (region ``face``) are not in the map: their network,
when present, drives every muscle (see :class:`facetrack_cli.interp.rbf.LocalNetworks`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

from facetrack_cli.errors import FacetrackError
from facetrack_cli.limits import check_json_depth, read_text

LOCAL_REGIONS: tuple[str, ...] = ("brows", "eye_l", "eye_r", "mouth")
FULL_FACE = "face"
#: Most bytes of a ``--region-map`` file: a map names each of a few dozen muscles once.
MAX_REGION_MAP_BYTES = 1 << 20

DEFAULT_REGION_MAP: dict[str, list[str]] = {
    "brows": [
        "frontalis_inner_l",
        "frontalis_inner_r",
        "frontalis_outer_l",
        "frontalis_outer_r",
        "corrugator_l",
        "corrugator_r",
    ],
    # Both eyes see the gaze; LocalNetworks averages the two estimates.
    "eye_l": ["orbicularis_oculi_l", "gaze_x"],
    "eye_r": ["orbicularis_oculi_r", "gaze_x"],
    "mouth": [
        "levator_labii_l",
        "levator_labii_r",
        "zygomatic_major_l",
        "zygomatic_major_r",
        "depressor_anguli_l",
        "depressor_anguli_r",
        "orbicularis_oris",
        "jaw_open",
    ],
}


def check_region_map(
    mapping: object, muscle_names: Sequence[str], source: str = "region map"
) -> dict[str, list[str]]:
    """Validate a region map and return it as ``{region: [muscle, ...]}`` in file order.

    Parameters
    ----------
    mapping : object
        Parsed JSON: an object whose keys are regions of :data:`LOCAL_REGIONS` and whose
        values are non-empty lists of distinct muscle names.
    muscle_names : sequence of str
        The muscles the model knows (``MUSCLE_NAMES``).
    source : str
        What to name in error messages (the file).

    Raises
    ------
    FacetrackError
        ``"<source>: <problem>"`` for a non-object, an unknown region, a value that is not
        a list of names, an unknown or repeated muscle, or an empty map.

    Examples
    --------
    >>> check_region_map({"mouth": ["jaw_open"]}, ["jaw_open", "gaze_x"])
    {'mouth': ['jaw_open']}
    """
    if not isinstance(mapping, dict):
        raise FacetrackError(f"{source}: expected a JSON object {{region: [muscles]}}")
    if not mapping:
        raise FacetrackError(f"{source}: no regions")
    known = set(muscle_names)
    checked: dict[str, list[str]] = {}
    for region, muscles in mapping.items():
        if region not in LOCAL_REGIONS:
            hint = ""
            if region == FULL_FACE:
                hint = " (the full-face network always drives every muscle)"
            raise FacetrackError(
                f"{source}: unknown region {region!r}{hint}; "
                f"expected one of {', '.join(LOCAL_REGIONS)}"
            )
        if not isinstance(muscles, list) or not all(isinstance(m, str) for m in muscles):
            raise FacetrackError(f"{source}: region {region!r} must list muscle names")
        if not muscles:
            raise FacetrackError(f"{source}: region {region!r} lists no muscles")
        unknown = [m for m in muscles if m not in known]
        if unknown:
            raise FacetrackError(
                f"{source}: region {region!r}: unknown muscle(s) {', '.join(unknown)}"
            )
        repeated = sorted({m for m in muscles if muscles.count(m) > 1})
        if repeated:
            raise FacetrackError(
                f"{source}: region {region!r}: muscle(s) listed twice: {', '.join(repeated)}"
            )
        checked[region] = list(muscles)
    return checked


def load_region_map(
    path: str | os.PathLike[str], muscle_names: Sequence[str]
) -> dict[str, list[str]]:
    """Read a region map from a JSON file ``{"mouth": ["jaw_open", ...], ...}``.

    Parameters
    ----------
    path : path-like
        The JSON file.
    muscle_names : sequence of str
        The muscles the model knows.

    Returns
    -------
    dict[str, list[str]]
        Region → muscles, validated by :func:`check_region_map`.

    Raises
    ------
    FacetrackError
        When the file cannot be read, is not valid JSON, or fails the checks.
    """
    path = Path(path)
    try:
        text = read_text(path, MAX_REGION_MAP_BYTES, "a region map", encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise FacetrackError(f"{path}: cannot read region map: {reason}") from None
    check_json_depth(text, path)
    try:
        mapping = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FacetrackError(
            f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})"
        ) from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise FacetrackError(f"{path}: not valid JSON ({exc})") from None
    return check_region_map(mapping, muscle_names, source=str(path))

