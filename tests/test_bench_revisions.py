"""The revision comparison's arithmetic and argument checks (benchmarks/dev/revisions.py)."""

from __future__ import annotations

from benchmarks.dev.revisions import CHILD, merge, table


def test_merge_takes_the_least_time_over_rounds_and_table_the_ratio_to_the_first():
    first = [{"engine": {"cpu_ms": [12.0, 10.0], "samples": 2e6}}, {"engine": {"cpu_ms": [11.0, 9.0], "samples": 2e6}}]
    second = [{"engine": {"cpu_ms": [5.0, 6.0], "samples": 1e6}}, {"engine": {"cpu_ms": [4.5, 7.0], "samples": 1e6}}]
    merged = [merge(first), merge(second)]
    assert merged == [{"engine": {"cpu_ms": 9.0, "samples": 2e6}}, {"engine": {"cpu_ms": 4.5, "samples": 1e6}}]
    lines = table(["base", "new"], merged)
    assert lines[1].split()[0] == "engine" and "(1.000)" in lines[1] and "(0.500)" in lines[1]


def test_the_child_is_valid_python():
    compile(CHILD, "child", "exec")
