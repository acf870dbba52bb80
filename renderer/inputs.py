"""Reading the platform's input files: regular files only, with a size limit, parser failures as one line.

A pipe (FIFO) would block a reader forever, a device such as ``/dev/zero`` never ends, and a
TOML parser fails in ways of its own on hostile text (``RecursionError`` on arrays nested a
thousand deep, ``ValueError`` on an integer of 5000 digits): each is an :class:`InputError`
naming the file. The file is opened without blocking and checked on the open descriptor, so
a file swapped for a pipe between a check and the read cannot block either.

>>> document = load_toml("protocols/demo.toml", "protocol file")
>>> document["name"]
'demo'
"""

from __future__ import annotations

import os
import stat
import tomllib
from pathlib import Path

from thaumatrope.errors import InputError, one_line
from thaumatrope.inputs import check_nesting

#: The largest text file (scene, protocol, observer model) read, bytes: these files are a few kilobytes.
MAX_TEXT_BYTES = 4 * 1024 * 1024
#: The deepest nesting of tables and arrays a document may have (a scene's is 4): deeper ones
#: would exhaust the recursion of the schema check.
MAX_DEPTH = 32


def path_problem(text: str) -> str | None:
    """Why ``text`` can name no file on Linux or macOS (None: it can): a NUL byte, or a part
    longer than 255 bytes."""
    if "\x00" in text:
        return "holds a NUL byte"
    if any(len(part.encode("utf-8", "surrogateescape")) > 255 for part in Path(text).parts):
        return "has a part longer than 255 bytes, the longest file name"
    return None


def regular_file_problem(path: Path) -> str | None:
    """Why ``path`` is no regular file to read (None: it is one); links are followed."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return "not found"
    except (OSError, ValueError) as error:  # ValueError: a NUL byte in the path
        return one_line(f"cannot read ({getattr(error, 'strerror', None) or error})")
    if stat.S_ISDIR(mode):
        return "is a folder, not a file"
    if not stat.S_ISREG(mode):
        return "is not a regular file (a pipe or a device); give a file"
    return None


def read_bytes(path: str | Path, what: str, limit: int = MAX_TEXT_BYTES) -> bytes:
    """The content of the regular file ``path`` (``what`` names it in errors: "scene file"), at
    most ``limit`` bytes, else an :class:`InputError`."""
    path = Path(path)
    if "\x00" in str(path):
        raise InputError(f"{str(path)!r}: a path with a NUL byte names no {what}")
    if found := regular_file_problem(path):
        raise InputError(f"{path}: {what} {found}" if found == "not found" else f"{path}: {found}")
    try:
        descriptor = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as error:
        raise InputError(one_line(f"{path}: cannot read {what} ({error.strerror or error})")) from None
    with os.fdopen(descriptor, "rb") as handle:
        try:
            if not stat.S_ISREG(os.fstat(handle.fileno()).st_mode):
                raise InputError(f"{path}: is not a regular file (a pipe or a device); give a file")
            content = handle.read(limit + 1)
        except OSError as error:
            raise InputError(one_line(f"{path}: cannot read {what} ({error.strerror or error})")) from None
    if len(content) > limit:
        raise InputError(f"{path}: larger than {limit // (1024 * 1024)} MiB: not a {what}")
    return content


def read_text(path: str | Path, what: str, limit: int = MAX_TEXT_BYTES) -> str:
    """:func:`read_bytes` decoded as UTF-8."""
    content = read_bytes(path, what, limit)
    try:
        return content.decode("utf-8")
    except UnicodeDecodeError as error:
        raise InputError(one_line(f"{path}: cannot read {what} (not UTF-8 text: {error})")) from None


def parse_toml(text: str, path: str | Path) -> dict:
    """``text`` parsed as TOML; every failure of the parser (invalid TOML, nesting too deep, an
    integer too long to convert) one :class:`InputError` naming ``path``; text nested deeper
    than :data:`MAX_DEPTH` is refused before the parser sees it."""
    check_nesting(text, str(path), comments=True, limit=MAX_DEPTH)
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise InputError(one_line(f"{path}: not valid TOML ({error})")) from None
    except RecursionError:
        raise InputError(f"{path}: not valid TOML here (nested too deep for the parser)") from None
    except (ValueError, MemoryError) as error:  # ValueError: int() refuses more than 4300 digits
        raise InputError(one_line(f"{path}: not valid TOML here ({error})")) from None
    if nesting_depth(document) > MAX_DEPTH:
        raise InputError(f"{path}: tables and arrays nested deeper than {MAX_DEPTH} levels: not a platform file")
    return document


def nesting_depth(document: object) -> int:
    """How deep tables and arrays nest in ``document`` (a number: 0), counted without recursion."""
    deepest, pending = 0, [(document, 0)]
    while pending:
        value, depth = pending.pop()
        children = value.values() if isinstance(value, dict) else value if isinstance(value, list) else None
        if children is None:
            continue
        deepest = max(deepest, depth + 1)
        pending.extend((child, depth + 1) for child in children)
    return deepest


def load_toml(path: str | Path, what: str) -> dict:
    """A TOML file read with :func:`read_text` and parsed with :func:`parse_toml`."""
    return parse_toml(read_text(path, what), path)
