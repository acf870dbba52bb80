"""The benchmarks' shared helpers (benchmarks/timing.py) that do not time anything."""

from __future__ import annotations

import csv

from benchmarks.timing import write_rows


def test_write_rows_makes_the_folder_and_a_column_per_key_in_first_seen_order(tmp_path):
    out = write_rows(tmp_path / "new" / "rows.csv", [{"scan": "engine", "ms": 1.5}, {"scan": "bonsai", "extra": 2}])
    with out.open(newline="") as handle:
        rows = list(csv.reader(handle))
    assert rows == [["scan", "ms", "extra"], ["engine", "1.5", ""], ["bonsai", "", "2"]]
