"""``prepare`` in a log (standard error not a terminal): a line per stimulus rendered, with the time left."""

from __future__ import annotations

import re

from helpers import PROTOCOLS, run_cli

from study.cli import progress_lines_due


def test_prepare_prints_a_line_per_stimulus_with_the_time_left_when_not_on_a_terminal(tmp_path, monkeypatch):
    monkeypatch.setenv("THAUMATROPE_CACHE", str(tmp_path / "cache"))
    shells = [f'"{PROTOCOLS}/scenes/shells_{setting}.toml"' for setting in "AB"]
    protocol = tmp_path / "shells.toml"  # the demo's two shells scenes x 2 conditions
    text = (PROTOCOLS / "demo.toml").read_text()
    protocol.write_text(re.sub(r"scenes = \[.*?\]", f"scenes = [{', '.join(shells)}]", text, flags=re.DOTALL))
    code, out, err = run_cli("prepare", protocol, "--stimulus-size", "160x120")
    assert code == 0, err
    lines = [line for line in err.splitlines() if line.startswith("stimuli: ")]
    assert [int(re.match(r"stimuli: (\d+) of 4 rendered, ", line)[1]) for line in lines] == list(range(1, 5)), err
    assert all(re.search(r"about \d+ (s|min) left$", line) for line in lines[:-1]), lines
    assert re.search(r"done in \d+ s$", lines[-1]) and "4 stimuli ready" in out
    code, _, err = run_cli("prepare", protocol, "--stimulus-size", "160x120")  # all cached: nothing to say
    assert code == 0 and "stimuli: " not in err


def test_beyond_ten_stimuli_a_line_per_tenth():
    for total in (11, 37, 250):
        due, last = [], 0
        for done in range(1, total + 1):
            if progress_lines_due(done, total, last):
                due.append(done)
                last = done
        assert len(due) == 10 and due[-1] == total
        assert [d * 10 // total for d in due] == list(range(1, 11))
