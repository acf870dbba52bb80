"""Every benchmark command the docs name (``python -m benchmarks.*`` in docs/*.md and README.md) parses as
written, and the window benchmarks run in their quick form, so the docs cannot point at a broken command.

Each documented command's arguments go through the benchmark's own parser (in one interpreter, argparse's
``parse_args`` stopped right after it parsed): an option renamed or removed fails here. ``<name>`` stands for
every benchmark (``benchmarks.all``'s list, or every module of ``benchmarks/dev``), ``[...]`` groups are
optional and dropped, upper-case words are placeholders (:data:`PLACEHOLDERS`). The rendering benchmarks'
quick forms take minutes and run in ``make bench-quick``; the window benchmarks (:data:`RUNS`) run here.
"""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys

import pytest
from helpers import ROOT

DOCS = sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md"]
COMMAND = re.compile(r"python -m (benchmarks(?:\.(?:\w+|<name>))+)([^`#()\n]*)")
#: What a placeholder of the docs stands for when the command is parsed.
PLACEHOLDERS = {"BASE": "HEAD~1", "NEW": "HEAD"}
#: The documented commands run here, in their quick form: (module, arguments), under Xvfb (the window ones).
RUNS = (
    ("benchmarks.key_latency", ["--quick"]),
    ("benchmarks.frame_cost", ["--frames", "10", "--size", "160x120"]),  # no quick form: a minimal size
    ("benchmarks.clocks", ["--quick"]),
)

PARSE_ONLY = """
import argparse, json, runpy, sys

class Parsed(Exception):
    pass

original = argparse.ArgumentParser.parse_args

def parse_args(self, args=None, namespace=None):
    original(self, args, namespace)
    raise Parsed

argparse.ArgumentParser.parse_args = parse_args
results = []
for module, arguments in json.load(sys.stdin):
    sys.argv = [module, *arguments]
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
        results.append("ran without parsing its arguments")
    except Parsed:
        results.append(None)
    except SystemExit as error:
        results.append(f"exit {error.code}")
    except Exception as error:
        results.append(f"{type(error).__name__}: {error}")
print("results:", json.dumps(results))
"""


def expand(module: str) -> list[str]:
    """``benchmarks.<name>``: every benchmark of ``benchmarks.all``; ``benchmarks.dev.<name>``: every dev module."""
    if module == "benchmarks.<name>":
        from benchmarks.all import BENCHMARKS

        return [f"benchmarks.{name}" for name, _, _ in BENCHMARKS]
    if module == "benchmarks.dev.<name>":
        return sorted(f"benchmarks.dev.{p.stem}" for p in (ROOT / "benchmarks/dev").glob("[a-z]*.py"))
    return [module]


def arguments(text: str, where: str) -> list[str]:
    """The arguments of a documented command, optional ``[...]`` groups dropped, placeholders replaced."""
    words = shlex.split(re.sub(r"\[[^]]*\]", " ", text))
    unknown = [w for w in words if re.fullmatch(r"[A-Z][A-Z_]*", w) and w not in PLACEHOLDERS]
    assert not unknown, f"{where}: placeholders {unknown}: add them to PLACEHOLDERS"
    return [PLACEHOLDERS.get(w, w) for w in words]


def documented() -> list[tuple[str, list[str], str]]:
    """``(module, arguments, where)`` of every benchmark command in the docs: a line of a code block, or inline
    code in prose (which may wrap). ``<name>`` stands for the modules the docs give no command of their own."""
    found = []
    for path in DOCS:
        prose, code, fenced = [], [], False
        for line in path.read_text().splitlines():
            if line.startswith("```"):
                fenced = not fenced
                line = ""
            (code if fenced else prose).append(line)
            (prose if fenced else code).append("")
        inline = re.findall(r"`([^`]*)`", "\n".join(prose))
        for text in [*code, *(span.replace("\n", " ") for span in inline)]:
            for match in COMMAND.finditer(text):
                found.append((match.group(1), match.group(2), f"{path.relative_to(ROOT)}: {match.group(0).rstrip()}"))
    own = {module for module, _, _ in found if "<name>" not in module}
    return [
        (module, arguments(text, where), where)
        for pattern, text, where in found
        for module in (expand(pattern) if "<name>" in pattern else [pattern])
        if module == pattern or module not in own
    ]


def test_the_docs_name_the_benchmarks():
    named = {module for module, _, _ in documented()}
    assert {"benchmarks.all", "benchmarks.key_latency", "benchmarks.frame_cost", "benchmarks.table1"} <= named


def test_every_documented_benchmark_command_parses():
    commands = documented()
    result = subprocess.run([sys.executable, "-c", PARSE_ONLY], input=json.dumps([c[:2] for c in commands]),
                            capture_output=True, text=True, cwd=ROOT, timeout=300)  # fmt: skip
    assert result.returncode == 0, result.stderr
    outcomes = json.loads(result.stdout.rsplit("results: ", 1)[-1])
    problems = [f"{where} -> {outcome}" for (_, _, where), outcome in zip(commands, outcomes) if outcome is not None]
    assert not problems, "\n".join(problems) + "\n" + result.stderr[-3000:]


@pytest.mark.parametrize("module,args", RUNS, ids=[m for m, _ in RUNS])
def test_documented_window_benchmark_runs_quick(xvfb, module, args):
    assert module in {m for m, _, _ in documented()}, f"{module}: no longer in the docs"
    result = subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, cwd=ROOT,
                            timeout=120)  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.strip(), result.stderr
