"""Stimulus cache: keyed by the volume's bytes, the scene's settings and the code that shapes a stimulus.

A study prepares every stimulus before its first trial and shows only cached files, so it
never renders during a trial; because the key covers everything that shapes the image, a
changed volume, setting or renderer can never bring back a stale one.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from renderer.volume import Volume
from thaumatrope.errors import InputError
from thaumatrope.output import remove_stale, staging_name, write_atomically

#: The folder holding the ``renderer`` package: :data:`STIMULUS_SOURCES` are relative to it.
SOURCE_ROOT = Path(__file__).resolve().parent.parent

#: The sources that shape a stimulus, as ``Path.glob`` patterns under :data:`SOURCE_ROOT`, along
#: the way a stimulus is made: scene file -> volume (its readers and phantoms, windowing) ->
#: transfer function (tables) -> march inputs (placement, probes, light volume) -> the GPU
#: march (caster, GL, shaders) -> thaumatrope stages -> stimulus files. Patterns, so that a
#: stage split into a folder of modules (``renderer/readers/*.py``) or a shader split into
#: pieces (every ``.glsl`` under ``renderer/``, at any depth) is covered without an edit here.
#: What a stimulus imports but that shapes none of its bytes (messages, checks, file guards,
#: the cache itself) is in :data:`NOT_SHAPING`; ``tests/test_stimulus.py`` walks the imports of
#: ``renderer.stimulus`` and ``renderer.raycast`` and fails on a module in neither list.
STIMULUS_SOURCES = (
    "renderer/scene.py",
    "renderer/readers/*.py",
    "renderer/phantoms.py",
    "renderer/volume.py",
    "renderer/transfer.py",
    "renderer/march.py",
    "renderer/render.py",
    "renderer/camera.py",
    "renderer/shading.py",
    "renderer/raycast.py",
    "thaumatrope/gl.py",
    "renderer/**/*.glsl",
    "renderer/thaumatrope.py",
    "renderer/brightness.py",
    "renderer/stimulus.py",
    "thaumatrope/output.py",
)
#: On the stimulus's way, shaping none of its bytes.
NOT_SHAPING = (
    "renderer/__init__.py",
    "thaumatrope/errors.py",
    "renderer/memory.py",
    "renderer/inputs.py",
    "thaumatrope/inputs.py",
    "data_schema/__init__.py",
    "renderer/cache.py",
)


def default_cache_dir() -> Path:
    """``$THAUMATROPE_CACHE``, else ``~/.cache/thaumatrope/stimuli``."""
    return Path(os.environ.get("THAUMATROPE_CACHE", Path.home() / ".cache" / "thaumatrope" / "stimuli"))


def stimulus_source_files() -> list[Path]:
    """The files :data:`STIMULUS_SOURCES` names, sorted, each once (a pattern that matches none adds none)."""
    return sorted({path for pattern in STIMULUS_SOURCES for path in SOURCE_ROOT.glob(pattern) if path.is_file()})


def code_version() -> str:
    """Digest of the sources that shape a stimulus (:data:`STIMULUS_SOURCES`): an edit of any changes it."""
    digest = hashlib.sha256()
    for path in stimulus_source_files():
        digest.update(path.relative_to(SOURCE_ROOT).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def volume_digest(volume: Volume) -> str:
    """Digest of the voxel values, their type and shape, and the geometry."""
    digest = hashlib.sha256()
    digest.update(str((volume.data.dtype.str, volume.data.shape)).encode())
    digest.update(np.ascontiguousarray(volume.data).tobytes())
    digest.update(np.asarray(volume.affine, dtype=np.float64).tobytes())
    return digest.hexdigest()


def stimulus_key(volume: Volume, settings: dict, condition: str) -> str:
    """The cache key of one condition of one scene."""
    settings = {k: v for k, v in settings.items() if k not in ("name", "dataset", "setting")}
    settings["volume"] = {k: v for k, v in settings["volume"].items() if k != "path"}  # the bytes decide
    payload = json.dumps(
        {"volume": volume_digest(volume), "settings": settings, "condition": condition, "code": code_version()},
        sort_keys=True,
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:32]


#: In every cache entry: the SHA-256 of each of its files, checked on every lookup.
MANIFEST = "manifest.sha256"
#: The frame files of a stimulus folder (``left_1.png``, ``right_2.png``, ...).
FRAME_NAME = re.compile(r"(left|right)_[0-9]+\.png")


def _file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _listed(folder: Path) -> dict[str, str]:
    """The manifest of a cache entry: file name -> SHA-256."""
    return {
        name: digest for digest, name in (line.split("  ", 1) for line in (folder / MANIFEST).read_text().splitlines())
    }


def lookup(cache_dir: Path, key: str) -> Path | None:
    """The cached folder for ``key`` if it is whole: every file its manifest lists, byte for byte.

    Anything else (no entry, a file changed or gone since it was stored, a read error) is a
    miss: the stimulus is built again and :func:`store` replaces the entry. Nothing is deleted
    here, so a lookup never races another process's store.
    """
    folder = cache_dir / key
    try:
        listed = _listed(folder)
        whole = bool(listed) and all(_file_digest(folder / name) == digest for name, digest in listed.items())
    except (OSError, ValueError):
        whole = False
    return folder if whole else None


def store(cache_dir: Path, key: str, source: Path) -> Path:
    """Copy a finished stimulus folder into the cache atomically, with its manifest.

    The copy is staged under a name of its own, so two processes storing the same stimulus do
    not disturb each other: a whole entry already there (the other's) is kept, a damaged one
    replaced.
    """
    cache_dir.mkdir(parents=True, exist_ok=True)
    remove_stale(cache_dir / key)
    staging = staging_name(cache_dir / key, "staging")
    shutil.rmtree(staging, ignore_errors=True)
    try:
        shutil.copytree(source, staging, dirs_exist_ok=True)
        names = sorted(p.name for p in staging.iterdir())
        (staging / MANIFEST).write_text("".join(f"{_file_digest(staging / name)}  {name}\n" for name in names))
        final = cache_dir / key
        if lookup(cache_dir, key) is None:
            shutil.rmtree(final, ignore_errors=True)
            try:
                staging.rename(final)
            except OSError:  # another process stored it in the meantime
                if lookup(cache_dir, key) is None:
                    raise
        return final
    finally:
        shutil.rmtree(staging, ignore_errors=True)


@contextmanager
def staging(cache_dir: Path, key: str) -> Iterator[Path]:
    """A folder of this process's own in the cache (``.KEY.PID.partial``) to build a stimulus in,
    removed afterwards; one that a killed process left for the same key is removed first. Frames
    are built here, never in the system's temporary folder, and never left behind there."""
    cache_dir.mkdir(parents=True, exist_ok=True)
    remove_stale(cache_dir / key)
    folder = staging_name(cache_dir / key, "partial")
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir()
    try:
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def copy_out(folder: Path, out_dir: Path) -> None:
    """Copy a cached stimulus (the files its manifest lists) to ``out_dir``, file by file
    atomically, stimulus.json last.

    Frames of an earlier stimulus there that this one does not have (``left_2.png`` after a
    two-frame condition) are removed first, so the folder holds one stimulus.
    """
    names = sorted(_listed(folder), key=lambda name: name == "stimulus.json")
    if out_dir.is_dir():
        for stale in out_dir.iterdir():
            if FRAME_NAME.fullmatch(stale.name) and stale.name not in names and stale.is_file():
                try:
                    stale.unlink()
                except OSError as error:
                    raise InputError(
                        f"{stale}: cannot remove this frame of an earlier stimulus ({error.strerror or error})"
                    ) from None
    for name in names:
        write_atomically(out_dir / name, lambda partial, source=folder / name: shutil.copyfile(source, partial))
