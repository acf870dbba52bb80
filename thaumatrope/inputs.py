"""Input guards every reader shares: how deep a text nests, measured before any parser runs.

A parser recurses once per level of nesting (JSON's ``[[[[...``, TOML's arrays and inline
tables), so a hostile file nested thousands deep ends in a ``RecursionError``, or a deep
recursion in whatever walks the parsed document next. :func:`text_nesting` counts the depth of
brackets and braces outside strings in one pass, without recursion and without parsing, so a
reader can refuse such a file in one line first (:func:`check_nesting`).
"""

from __future__ import annotations

from thaumatrope.errors import InputError

#: The deepest nesting of tables and arrays a platform file has, with room to spare (a scene's is 4).
MAX_DEPTH = 32
_OPEN, _CLOSE = frozenset("[{"), frozenset("]}")


def text_nesting(text: str, comments: bool = False, stop: int | None = None) -> int:
    """The deepest nesting of ``[`` and ``{`` in ``text`` outside strings (``"..."`` with backslash
    escapes, ``'...'`` literal); ``comments``: ``#`` starts a comment to the end of the line
    (TOML). Counting ends at ``stop`` levels, if given. Approximate for TOML's triple-quoted
    strings, which is safe for a bound: it never counts less than the parser will nest."""
    depth = deepest = 0
    index, length = 0, len(text)
    while index < length:
        char = text[index]
        if char == '"':
            index += 1
            while index < length and text[index] != '"':
                index += 2 if text[index] == "\\" else 1
        elif char == "'":
            end = text.find("'", index + 1)
            index = length if end < 0 else end
        elif comments and char == "#":
            end = text.find("\n", index)
            index = length if end < 0 else end
        elif char in _OPEN:
            depth += 1
            if depth > deepest:
                deepest = depth
                if stop is not None and deepest >= stop:
                    return deepest
        elif char in _CLOSE:
            depth = max(0, depth - 1)
        index += 1
    return deepest


def check_nesting(text: str, source: str, comments: bool = False, limit: int = MAX_DEPTH) -> None:
    """Refuse ``text`` (from ``source``) nested deeper than ``limit`` levels, before it is parsed."""
    if text_nesting(text, comments, stop=limit + 1) > limit:
        raise InputError(f"{source}: arrays or tables nested deeper than {limit} levels: not a platform file")
