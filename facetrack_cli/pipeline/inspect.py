"""``facetrack inspect``: describe a bundle and draw its templates as a contact sheet."""

from __future__ import annotations

import json
from pathlib import Path

from facetrack_cli.io.atomic import atomic_path
from facetrack_cli.pipeline.trackmodel import load_model
from facetrack_cli.report import template_sheet


def describe(path: Path) -> str:
    """The manifest as indented JSON, array table last."""
    model = load_model(path)
    manifest = dict(model.manifest)
    arrays = manifest.pop("arrays", {})
    text = json.dumps(manifest, indent=2)
    return text + f"\narrays: {len(arrays)}, sha256 of the file: {model.hash}"


def write_sheet(path: Path, sheet: Path) -> None:
    """A PNG grid of the templates, labeled by name, grouped by region."""
    model = load_model(path)
    with atomic_path(sheet) as tmp:
        templates = [*model.local.templates, *model.face.templates]
        template_sheet(templates, list(model.manifest["templates"]), tmp)
