"""Writing results without losing what is there: one guard for every output path, and atomic writers.

Every file the platform writes goes through :func:`check_target` (called by the writers here, and
by a command before the work that fills its outputs) and is written to a temporary name beside it,
then renamed. The guard refuses, in one line:

- a name that is no plain file name (empty, a separator, ``..``, a NUL byte, over 255 bytes);
- the name of an SQLite journal (``-journal``, ``-wal``, ``-shm``) of any database: the next
  command that opens the database would take it for a stale journal and delete it;
- a symbolic link, dangling or not (writing through it would put a file elsewhere);
- a folder, a pipe or a device, or an existing SQLite database;
- a folder that does not exist, unless the caller makes output folders (``create_folder``:
  a command's ``--out DIR`` and the folders inside it, documented per command); folders made
  inside an output folder are checked to be no links (:func:`make_folders`).

A writer holds :func:`output_lock` on its target while it writes: a second writer of the same
output waits for the first (at most :data:`LOCK_WAIT_S`) and then writes on top of the whole
result, never beside it. What a killed writer left (``.<name>.<pid>.partial`` and the other
staging names of :data:`STAGING`) is removed by the next writer once that process is gone
(:func:`remove_stale`).
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import re
import shutil
import stat
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from PIL import Image

from thaumatrope.errors import InputError, one_line

#: The first 16 bytes of every SQLite database (a study's data).
SQLITE_MAGIC = b"SQLite format 3\x00"
#: The longest file name (one path component) Linux and macOS file systems take, in bytes.
MAX_NAME_BYTES = 255
#: The files SQLite keeps beside a database ``DB``: ``DB-journal``, ``DB-wal``, ``DB-shm``.
JOURNAL_SUFFIXES = ("-journal", "-wal", "-shm")
#: Seconds a writer waits for another process writing the same output before it refuses.
LOCK_WAIT_S = 600.0
#: What the platform's writers stage beside an output ``NAME`` while they write it:
#: ``.NAME.PID.KIND`` (a file or a folder; a database's journals too).
STAGING = ("partial", "creating", "merging", "staging")
_STAGED = re.compile(r"\.(?P<name>.+)\.(?P<pid>\d+)\.(?P<kind>" + "|".join(STAGING) + r")(-journal|-wal|-shm)?")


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
    """True when ``path`` is a regular file that starts with the SQLite header (never blocks on a pipe)."""
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            return False
        with Path(path).open("rb") as handle:
            return handle.read(16) == SQLITE_MAGIC
    except (OSError, ValueError):
        return False


def _lstat(path: Path) -> os.stat_result | None:
    try:
        return os.lstat(path)
    except FileNotFoundError:
        return None
    except OSError as error:  # a folder name too long, a permission, a file where a folder should be
        if error.errno == errno.ENOTDIR:
            return None
        raise InputError(one_line(f"{path}: cannot write ({error.strerror or error})")) from None


def check_target(path: Path, create_folder: bool = True, database: bool = False) -> Path:
    """``path``, if a writer here may write it (see the module's list); else an :class:`InputError`.

    A command calls it for each of its outputs before the work that fills them. Without
    ``create_folder`` the folder must exist already (a file output: ``--csv FILE``, ``--out DB``).
    ``database``: the output is a study database, which may exist (the caller opens and checks it).
    """
    text = str(path)
    if text in ("", "."):
        raise InputError(f"{text!r}: names no file to write (give a file name)")
    if "\x00" in text:
        raise InputError(f"{text!r}: a path with a NUL byte names no file")
    path = Path(path)
    if found := name_problem(path.name):
        raise InputError(f"{path.parent}: refusing to write {found}")
    if path.name.endswith(JOURNAL_SUFFIXES):
        raise InputError(
            f"{path}: is named as an SQLite journal (-journal, -wal, -shm), which the next command to open its "
            "database deletes; give another file name"
        )
    found = _lstat(path)
    if found is not None and stat.S_ISLNK(found.st_mode):
        dangling = "" if os.path.exists(path) else " (dangling)"
        raise InputError(
            f"{path}: is a symbolic link{dangling}; refusing to write through it (remove it or give another file name)"
        )
    folder = path.parent
    try:
        folder_mode: int | None = os.stat(folder).st_mode
    except (FileNotFoundError, NotADirectoryError):
        folder_mode = None
    except OSError as error:  # a link loop, a permission
        raise InputError(one_line(f"{path}: cannot write into folder {folder} ({error.strerror or error})")) from None
    if folder_mode is None:
        if not create_folder:
            raise InputError(f"{path}: cannot write: folder {folder} does not exist (make it first)")
    elif not stat.S_ISDIR(folder_mode):
        raise InputError(f"{path}: cannot write: {folder} is a file, not a folder")
    elif not (database and found is not None) and not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{path}: cannot write into folder {folder} (permission denied)")
    if found is not None:
        if stat.S_ISDIR(found.st_mode):
            raise InputError(f"{path}: is a folder, not a file to write")
        if not stat.S_ISREG(found.st_mode):
            raise InputError(f"{path}: is not a regular file (a pipe or a device); give a file to write")
        if not database and is_sqlite_file(path):
            raise InputError(f"{path}: is an SQLite database; refusing to overwrite it (give another file name)")
    return path


def check_folders(path: Path, within: Path) -> Path:
    """Check that the folders from ``within`` down to ``path`` are real folders or missing, never
    links (what :func:`make_folders` would make); nothing is made."""
    return make_folders(path, within, create=False)


def make_folders(path: Path, within: Path, create: bool = True) -> Path:
    """Make the folder ``path`` inside the output folder ``within`` (and the folders between), each
    checked to be a real folder, never a link: a link in an output tree would take the files
    written below it elsewhere."""
    path, within = Path(path), Path(within)
    current = within
    for part in (within, *path.relative_to(within).parts):
        current = within if part is within else current / part
        found = _lstat(current)
        if found is not None and stat.S_ISLNK(found.st_mode):
            where = "the output folder" if current == within else f"a folder inside the output folder {within}"
            raise InputError(f"{current}: {where} is a symbolic link; refusing to write through it")
        if found is not None and not stat.S_ISDIR(found.st_mode):
            raise InputError(f"{current}: is a file, where the output needs a folder")
        if found is None and create:
            try:
                os.mkdir(current)
            except OSError as error:
                raise InputError(one_line(f"{current}: cannot create the folder ({error.strerror or error})")) from None
    return path


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` runs on this machine (ours counts)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return pid > 0
    return True


def staging_name(path: Path, kind: str) -> Path:
    """``.NAME.PID.KIND`` beside ``path``: where this process stages ``path`` (:data:`STAGING`)."""
    return Path(path).parent / f".{Path(path).name}.{os.getpid()}.{kind}"


def remove_stale(path: Path) -> list[Path]:
    """Remove what killed writers of ``path`` staged beside it (:data:`STAGING` names of a process
    no longer running); return what was removed. Entries of running processes are left alone."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        match = _STAGED.fullmatch(entry.name)
        if not match or match["name"] != path.name or pid_alive(int(match["pid"])):
            continue
        try:
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path)
            else:
                os.unlink(entry.path)
            removed.append(Path(entry.path))
        except OSError:
            pass
    return removed


@contextmanager
def output_lock(path: Path, wait_s: float = LOCK_WAIT_S) -> Iterator[None]:
    """Hold the write lock of the output ``path`` (``.NAME.lock`` beside it, ``flock``): a second
    writer of the same output waits until the first is done (at most ``wait_s``), then refuses
    in one line. The lock file is removed when the lock is released."""
    path = Path(path)
    lock = path.parent / f".{path.name}.lock"
    deadline = time.monotonic() + wait_s
    while True:
        try:
            descriptor = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
        except OSError as error:
            raise InputError(one_line(f"{path}: cannot lock the output ({lock}: {error.strerror or error})")) from None
        try:
            while True:
                try:
                    fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() > deadline:
                        holder = os.pread(descriptor, 32, 0).decode(errors="replace").strip() or "?"
                        raise InputError(
                            f"{path}: another process (pid {holder}) has been writing it for over {wait_s:g} s; "
                            "try again when it is done"
                        ) from None
                    time.sleep(0.05)
            try:  # the file locked must still be the one at the lock's name (a releaser removes it)
                same = os.fstat(descriptor).st_ino == os.stat(lock).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
        except BaseException:
            os.close(descriptor)
            raise
        os.close(descriptor)
    try:
        os.ftruncate(descriptor, 0)
        os.pwrite(descriptor, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        try:
            os.unlink(lock)
        except OSError:
            pass
        os.close(descriptor)


def write_atomically(path: Path, content: str | Callable[[Path], object], create_folder: bool = True) -> Path:
    """Write ``content`` (text, or a function that writes the file it is given) to
    ``.<name>.<pid>.partial`` beside ``path``, sync it, then rename it onto ``path``; return ``path``.

    ``path`` passes :func:`check_target` first (``create_folder``: a missing folder is made);
    the write holds :func:`output_lock`. A failure leaves ``path`` as it was and removes the
    partial file; an ``OSError`` becomes an :class:`InputError` naming ``path``.
    """
    path = check_target(Path(path), create_folder)
    partial = staging_name(path, "partial")
    if create_folder:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise InputError(one_line(f"{path}: cannot create its folder ({error.strerror or error})")) from None
    with output_lock(path):
        check_target(path, create_folder)  # as it is now that no other writer is at work
        remove_stale(path)
        try:
            if isinstance(content, str):
                partial.write_text(content)
            else:
                content(partial)
            with partial.open("rb") as handle:
                os.fsync(handle.fileno())
            os.replace(partial, path)
        except OSError as error:
            _discard(partial)
            raise InputError(one_line(f"{path}: cannot write ({_cause(error)})")) from None
        except BaseException:
            _discard(partial)
            raise
    return path


def check_in_place(path: Path) -> Path:
    """``path`` if :func:`write_in_place` may change it: an existing regular file, no link (the
    output guard), writable (a read-only file, one without any write bit, is refused, never made
    writable)."""
    path = check_target(Path(path), create_folder=False)
    if not path.exists():
        raise InputError(f"{path}: no such file to change")
    if not os.access(path, os.W_OK) or not os.stat(path).st_mode & 0o222:  # no write bit: read-only for root too
        raise InputError(f"{path}: is read-only; refusing to change it (make it writable first)")
    return path


def write_in_place(path: Path, text: str) -> Path:
    """Replace the text of the existing file ``path`` keeping the file itself (its mode, owner and
    hard links): for a file the user keeps, such as a scene.

    The new text is first written and synced beside it (``.<name>.<pid>.partial``: a full disk
    fails there, the file untouched); the file is then opened without following a link, checked
    to be the regular, writable file that was checked before, and overwritten and synced. A
    read-only file is refused, never made writable.
    """
    path = check_in_place(path)
    before = os.stat(path)
    data = text.encode()
    partial = staging_name(path, "partial")
    with output_lock(path):
        remove_stale(path)
        try:
            partial.write_bytes(data)
            with partial.open("rb") as handle:
                os.fsync(handle.fileno())
            descriptor = os.open(path, os.O_WRONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
            try:
                now = os.fstat(descriptor)
                if (now.st_dev, now.st_ino) != (before.st_dev, before.st_ino) or not stat.S_ISREG(now.st_mode):
                    raise InputError(f"{path}: was replaced while it was being written; nothing written")
                os.pwrite(descriptor, data, 0)
                os.ftruncate(descriptor, len(data))
                os.fsync(descriptor)
            finally:
                os.close(descriptor)
        except OSError as error:
            raise InputError(
                one_line(f"{path}: cannot write ({_cause(error)}); its new text is in {partial}")
            ) from None
        _discard(partial)
    return path


def _cause(error: OSError) -> str:
    """What an ``OSError`` of a write says (a full disk: "No space left on device")."""
    return str(error.strerror or error)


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
