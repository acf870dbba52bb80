"""The one error type for bad user input: a file, a flag, a scene field, a key.

The command line turns an :class:`InputError` into one line on stderr and exit code 2;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from contextlib import contextmanager

#: The longest error line the command line prints, characters; a longer one is cut, saying so.
MAX_LINE = 1000


class InputError(Exception):
    """Bad input, described in one line that names the problem (and the file or field)."""


def one_line(text: object) -> str:
    """``text`` with every run of whitespace (newlines included) made one space: a library's
    message quoted in an error (pandas', SQLite's) may span lines."""
    return " ".join(str(text).split())


def bounded(text: str, limit: int = MAX_LINE) -> str:
    """``text`` cut to ``limit`` characters, saying how long it was."""
    return text if len(text) <= limit else f"{text[:limit]}... (cut: {len(text)} characters)"


class Notice(UserWarning):
    """A warning of the platform's own (:func:`warn`): printed as ``thaumatrope: warning: ...``."""


def warn(text: str) -> None:
    """Warn the user in one line, held like a library's warning while the command runs: printed
    after a command that succeeds, dropped before an error's one line."""
    warnings.warn(one_line(text), Notice, stacklevel=2)


@contextmanager
def naming(where: str) -> Iterator[None]:
    """Re-raise an :class:`InputError` from inside as ``<where>: <its message>``: the file and
    field a deeper check could not know of (``scene.toml: [window]``)."""
    try:
        yield
    except InputError as error:
        raise InputError(f"{where}: {error}") from None
