"""The one error type for bad user input: a file, a flag, a scene field, a key.

The command line turns an :class:`InputError` into one line on stderr and exit code 2;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager


class InputError(Exception):
    """Bad input, described in one line that names the problem (and the file or field)."""


def one_line(text: object) -> str:
    """``text`` with every run of whitespace (newlines included) made one space: a library's
    message quoted in an error (pandas', SQLite's) may span lines."""
    return " ".join(str(text).split())


@contextmanager
def naming(where: str) -> Iterator[None]:
    """Re-raise an :class:`InputError` from inside as ``<where>: <its message>``: the file and
    field a deeper check could not know of (``scene.toml: [window]``)."""
    try:
        yield
    except InputError as error:
        raise InputError(f"{where}: {error}") from None
