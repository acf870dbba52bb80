"""The ``thaumatrope`` command: one table of every subcommand, and the one error policy.

Each package's ``cli`` module adds its commands' parsers and handlers; those modules import
the pipeline only when a command runs, so ``thaumatrope --help`` stays quick. Bad input
(:class:`~thaumatrope.errors.InputError`) ends with one line on stderr and exit code 2; no
OpenGL, with one line and exit code 1. Nothing imports this module but ``__main__``.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from typing import NoReturn

from analysis import cli as analysis_cli
from renderer import cli as renderer_cli
from study import cli as study_cli
from thaumatrope.errors import InputError, Notice, bounded, one_line
from thaumatrope.gl import GLUnavailable
from thaumatrope.version import package_version

#: Every subcommand, in the order ``--help`` lists them: its name, and the function that adds its parser.
COMMANDS = {
    "analyze": analysis_cli.register_analyze,
    "brightness": renderer_cli.register_brightness,
    "check": analysis_cli.register_check,
    "display-check": study_cli.register_display_check,
    "edit": renderer_cli.register_edit,
    "export": study_cli.register_export,
    "figures": renderer_cli.register_figures,
    "merge": study_cli.register_merge,
    "place-probes": renderer_cli.register_place_probes,
    "plan": study_cli.register_plan,
    "power": analysis_cli.register_power,
    "prepare": study_cli.register_prepare,
    "render": renderer_cli.register_render,
    "run": study_cli.register_run,
    "slots": study_cli.register_slots,
    "stimulus": renderer_cli.register_stimulus,
    "tune": renderer_cli.register_tune,
}


class OneLineParser(argparse.ArgumentParser):
    """A parser whose usage errors are one line, as every other bad input's (exit code 2)."""

    def error(self, message: str) -> NoReturn:
        """``thaumatrope: error: <command>: <problem> (see <command> --help)``, then exit 2."""
        command = self.prog.removeprefix("thaumatrope").strip()
        where = f"{command}: " if command else ""
        self.exit(2, f"thaumatrope: error: {where}{message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The parser with every registered subcommand (their parsers are of its class)."""
    parser = OneLineParser(
        prog="thaumatrope", description="Stereoscopic volume rendering studies (thaumatrope approach)."
    )
    parser.add_argument("--version", action="version", version=package_version())
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for register in COMMANDS.values():
        register(commands)
    return parser


class _HeldRecords(logging.Handler):
    """Collects the WARNING (and worse) records of library loggers (nibabel's header checks)."""

    def __init__(self, held: list[str]) -> None:
        super().__init__(logging.WARNING)
        self.held = held

    def emit(self, record: logging.LogRecord) -> None:
        self.held.append(one_line(record.getMessage()))


@contextmanager
def held_warnings() -> Iterator[list[str]]:
    """Hold what libraries warn (``warnings`` and WARNING log records) during a command, as one
    line each: printed after a command that succeeds, dropped before an error's one line.
    Exceptions of the block (a bug's traceback) leave the held lines to be printed."""
    held: list[str] = []
    handler = _HeldRecords(held)
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("default")
            try:
                yield held
            finally:
                held.extend(
                    one_line(w.message) if issubclass(w.category, Notice)
                    else f"{w.category.__name__}: {one_line(w.message)}"
                    for w in caught
                )
    finally:
        root.removeHandler(handler)


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; return the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:  # --help, --version, or a usage error (one line, OneLineParser)
        return stop.code if isinstance(stop.code, int) else 2
    with held_warnings() as held:
        try:
            code = int(args.handler(args) or 0)
        except InputError as error:  # one line, whatever a quoted library message holds
            held.clear()  # a library's complaint about the same bad file would only precede the line
            print(f"thaumatrope: error: {bounded(one_line(error))}", file=sys.stderr)
            return 2
        except GLUnavailable as error:
            held.clear()
            print(f"thaumatrope: error: {error}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            print("thaumatrope: interrupted", file=sys.stderr)
            return 130
        except BrokenPipeError:  # output piped into a reader that stopped (`| head`): end quietly
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 141
    for note in dict.fromkeys(held):
        print(f"thaumatrope: warning: {bounded(note)}", file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
