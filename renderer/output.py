"""Writing results without losing what is there: every file goes to a temporary name first."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from PIL import Image


def _replace(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.partial")
    write(temporary)
    os.replace(temporary, path)


def write_png(path: Path, rgb: np.ndarray) -> None:
    """Lossless 8-bit PNG from float RGB in [0, 1] (rounded to nearest)."""
    data = np.clip(np.rint(np.asarray(rgb) * 255.0), 0, 255).astype(np.uint8)
    _replace(path, lambda p: Image.fromarray(data, "RGB").save(p, format="PNG"))


def write_json(path: Path, document: dict) -> None:
    """Pretty JSON, atomically."""
    _replace(path, lambda p: p.write_text(json.dumps(document, indent=2, sort_keys=True) + "\n"))


def write_npy(path: Path, array: np.ndarray) -> None:
    """A ``.npy`` file, atomically."""

    def write(p: Path) -> None:
        with open(p, "wb") as handle:
            np.save(handle, array)

    _replace(path, write)
