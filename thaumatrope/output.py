"""Writing results without losing what is there: every file goes to a temporary name first."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
from PIL import Image

from thaumatrope.errors import InputError, one_line

#: The first 16 bytes of every SQLite database (a study's data).
SQLITE_MAGIC = b"SQLite format 3\x00"
#: The longest file name (one path component) Linux and macOS file systems take, in bytes.
MAX_NAME_BYTES = 255


def name_problem(name: str) -> str | None:
    """Why ``name`` cannot be one plain file name inside a folder (None: it can): a separator,
    ``.`` or ``..``, a NUL byte, or more than :data:`MAX_NAME_BYTES` bytes."""
    if not name or name in (".", ".."):
        return f"{name!r} is not a file name"
    if "/" in name or "\\" in name:
        return f"{name!r} holds a path separator: a file name stays in its folder"
    if "\x00" in name:
        return f"{name!r} holds a NUL byte"
    if len(name.encode("utf-8", "surrogateescape")) > MAX_NAME_BYTES:
        return f"{name[:40]!r}... is longer than {MAX_NAME_BYTES} bytes, the longest file name"
    return None


def file_in(folder: Path, name: str) -> Path:
    """``folder / name`` where ``name`` (often built from data: a study's name) must be one plain
    file name (:func:`name_problem`), so that the file stays in ``folder``."""
    if found := name_problem(name):
        raise InputError(f"{folder}: refusing to write {found}")
    return Path(folder) / name


def is_sqlite_file(path: Path) -> bool:
    """True when ``path`` is a file that starts with the SQLite header."""
    try:
        with Path(path).open("rb") as handle:
            return handle.read(16) == SQLITE_MAGIC
    except OSError:
        return False


def check_target(path: Path) -> Path:
    """The file ``path`` names, if :func:`write_atomically` may replace it; else an
    :class:`InputError` (a command checks its outputs before the work that fills them)."""
    path = Path(path)
    if "\x00" in str(path):
        raise InputError(f"{str(path)!r}: a path with a NUL byte names no file")
    if found := name_problem(path.name):
        raise InputError(f"{path.parent}: refusing to write {found}")
    try:
        link = path.is_symlink()
        target = Path(os.path.realpath(path))
        folder, exists, regular = target.is_dir(), target.exists(), target.is_file()
    except OSError as error:  # a folder name too long, a permission
        raise InputError(one_line(f"{path}: cannot write ({error.strerror or error})")) from None
    if link:
        raise InputError(
            f"{path}: is a symbolic link; refusing to write through it (remove it or give another file name)"
        )
    if folder:
        raise InputError(f"{path}: is a folder, not a file to write")
    if exists and not regular:
        raise InputError(f"{path}: is not a regular file (a pipe or a device); give a file to write")
    if is_sqlite_file(target):
        raise InputError(f"{path}: is an SQLite database; refusing to overwrite it (give another file name)")
    return target


def write_atomically(path: Path, content: str | Callable[[Path], object]) -> Path:
    """Write ``content`` (text, or a function that writes the file it is given) to ``.<name>.partial``
    beside ``path``, sync it, then rename it onto ``path``; return ``path``.

    A failure leaves ``path`` as it was and removes the partial file; an ``OSError`` becomes an
    :class:`InputError` naming ``path``. A folder, an SQLite database or anything else that is
    not a regular file (a pipe, a device) at ``path`` is refused (never read, never replaced),
    and so is a symbolic link (writing through it would replace a file elsewhere, outside the
    output folder); any other existing file is replaced. A name longer than a file system takes
    or with a NUL byte is refused in one line too.
    """
    path = Path(path)
    target = check_target(path)
    partial = target.parent / f".{target.name}.partial"
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, str):
            partial.write_text(content)
        else:
            content(partial)
        with partial.open("rb") as handle:
            os.fsync(handle.fileno())
        os.replace(partial, target)
    except OSError as error:
        _discard(partial)
        raise InputError(one_line(f"{path}: cannot write ({error.strerror or error})")) from None
    except BaseException:
        _discard(partial)
        raise
    return path


def _discard(partial: Path) -> None:
    """Remove a partial file if there is one (its folder may not even exist)."""
    try:
        partial.unlink(missing_ok=True)
    except OSError:
        pass


def ensure_folder(path: Path, what: str, create: bool = True) -> Path:
    """``path`` as a folder to write into, made if missing; one clear line when it cannot be.

    ``create=False`` only checks: the folder, or where it would be made (its nearest existing
    parent), is a writable folder; nothing is made.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{path}: {what} must be a folder, and this is a file")
    if create:
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise InputError(f"{path}: cannot create the {what} folder ({error.strerror or error})") from None
    existing = next(p for p in (path, *path.absolute().parents) if p.exists())
    if not existing.is_dir():
        raise InputError(f"{path}: cannot create the {what} folder ({existing} is a file)")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise InputError(f"{path}: cannot write into the {what} folder ({existing}: permission denied)")
    return path


def write_png(path: Path, rgb: np.ndarray) -> None:
    """Lossless 8-bit PNG from float RGB in [0, 1] (rounded to nearest)."""
    data = np.clip(np.rint(np.asarray(rgb) * 255.0), 0, 255).astype(np.uint8)
    write_atomically(path, lambda p: Image.fromarray(data, "RGB").save(p, format="PNG"))


def write_json(path: Path, document: dict) -> None:
    """Pretty JSON, atomically."""
    write_atomically(path, json.dumps(document, indent=2, sort_keys=True) + "\n")


def write_npy(path: Path, array: np.ndarray) -> None:
    """A ``.npy`` file, atomically."""

    def write(p: Path) -> None:
        with open(p, "wb") as handle:
            np.save(handle, array)

    write_atomically(path, write)
