"""Crash safety: simulated sessions killed with SIGKILL at random moments and resumed each time.

Five moments here (``scripts/kill_resume.py`` does fifty). The checks are this test's own: after
the last run, one row per participant and scene, the design's order, every participant
finished, and the same answers as an uninterrupted run.
"""

from __future__ import annotations

import random
import signal
import sqlite3

from helpers import kill_resume_script, run_cli

from study.design.assignment import assign
from study.design.protocol import load_protocol


def test_sigkill_at_random_moments_loses_and_duplicates_nothing(tmp_path):
    script = kill_resume_script()
    protocol_path = script.write_quick_protocol(tmp_path, participants=4)
    protocol = load_protocol(protocol_path)
    total = protocol.participants * len(protocol.scenes)
    db = tmp_path / "killed.db"
    kills = script.kill_and_resume(protocol_path, db, moments=5, rng=random.Random(3), delay=0.05, max_wait_s=0.3)

    assert all(k.exit_code == -signal.SIGKILL for k in kills)  # each run was killed, none had finished
    assert all(k.lost_or_changed == 0 for k in kills)  # rows written before a kill survive it unchanged
    assert [k.rows_before for k in kills[1:]] == [k.rows_after for k in kills[:-1]]
    assert kills[-1].rows_after < total  # the kills fell inside the study, the last run finished it

    connection = sqlite3.connect(db)
    rows = connection.execute(
        "SELECT participant_id, slot, scene, condition, order_position, rating, answer, judgment_rt_s FROM trials"
    ).fetchall()
    statuses = {s for (s,) in connection.execute("SELECT status FROM participants")}
    connection.close()
    assert len(rows) == total and len({(r[0], r[2]) for r in rows}) == total and statuses == {"finished"}
    for participant in {r[0] for r in rows}:
        mine = [r for r in rows if r[0] == participant]
        assert {(r[2], r[3], r[4]) for r in mine} == {
            (a.scene, a.condition, a.position) for a in assign(protocol, mine[0][1])
        }

    reference = tmp_path / "reference.db"
    assert run_cli("run", protocol_path, "--simulate-study", "--data", reference)[0] == 0
    connection = sqlite3.connect(reference)
    expected = connection.execute(
        "SELECT participant_id, slot, scene, condition, order_position, rating, answer, judgment_rt_s FROM trials"
    ).fetchall()
    connection.close()
    assert sorted(rows) == sorted(expected)
