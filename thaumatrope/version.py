"""The installed version, recorded in every file a command writes."""

from __future__ import annotations

from importlib.metadata import version


def package_version() -> str:
    """The installed distribution's version."""
    try:
        return version("thaumatrope")
    except Exception:
        return "0+unknown"
