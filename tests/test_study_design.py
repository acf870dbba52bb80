"""Assignment (paper Sec. 4.1): balance for any slot count and seed, determinism, and the checker itself."""

from __future__ import annotations

import dataclasses
from collections import Counter
from pathlib import Path

from helpers import PROTOCOLS
from hypothesis import given, settings
from hypothesis import strategies as st

from study.design.assignment import assign, balance_problems, condition_counts, design
from study.design.protocol import Protocol, StudyScene, load_protocol


def fake_protocol(datasets: int, participants: int, seed: int, conditions=("traditional", "thaumatrope")) -> Protocol:
    """A protocol with ``datasets`` x (A, B) scenes and no files (the design reads labels only)."""
    scenes = tuple(
        StudyScene(f"d{d}_{s}", f"D{d}", s, Path(f"d{d}_{s}.toml"), None) for d in range(datasets) for s in "BA"
    )
    return Protocol(
        name="fake",
        title="fake",
        path=Path("fake.toml"),
        text="",
        scene_texts={},
        sha256="0" * 64,
        seed=seed,
        participants=participants,
        conditions=conditions,
        scenes=scenes,
        rating_keys=tuple("012345"),
        red_key="r",
        green_key="g",
        fixation_s=0.5,
        max_viewing_s=10.0,
        instructions="-",
        datasets={},
    )


@settings(max_examples=60, deadline=None)
@given(datasets=st.integers(1, 7), participants=st.integers(1, 60), seed=st.integers(0, 2**32 - 1))
def test_every_prefix_of_slots_is_balanced(datasets, participants, seed):
    """After any number of slots, odd ones included, every rule holds."""
    protocol = fake_protocol(datasets, participants, seed)
    plan = design(protocol)
    for filled in range(1, participants + 1):
        assert balance_problems(protocol, plan[:filled]) == []
        counts = condition_counts(plan[:filled])
        assert all(abs(c["traditional"] - c["thaumatrope"]) <= 1 for c in counts.values())


@settings(max_examples=30, deadline=None)
@given(datasets=st.sampled_from([2, 4, 6]), slot=st.integers(0, 99), seed=st.integers(0, 2**32 - 1))
def test_settings_are_split_across_conditions_too(datasets, slot, seed):
    """With an even number of datasets, half of a participant's A scenes are in each condition."""
    trials = assign(fake_protocol(datasets, 100, seed), slot)
    a_scenes = Counter(t.condition for t in trials if t.setting == "A")
    assert a_scenes["traditional"] == a_scenes["thaumatrope"] == datasets // 2


def test_experiment1_design_for_33_participants():
    protocol = load_protocol(PROTOCOLS / "experiment1.toml")
    plan = design(protocol)
    assert len(plan) == 33 and balance_problems(protocol, plan) == []
    counts = condition_counts(plan)
    assert sorted(tuple(sorted(c.values())) for c in counts.values()) == [(16, 17)] * 12
    for trials in plan:
        assert Counter(t.condition for t in trials) == {"traditional": 6, "thaumatrope": 6}
    orders = {tuple(t.scene for t in trials) for trials in plan}
    assert len(orders) == 33  # every participant has an order of their own


def test_assignment_is_a_pure_function_of_seed_and_slot():
    protocol = fake_protocol(6, 33, 1234)
    assert assign(protocol, 7) == assign(protocol, 7)
    # More slots later do not change the slots already planned.
    assert design(dataclasses.replace(protocol, participants=40))[:33] == design(protocol)
    assert [t.scene for t in assign(protocol, 7)] != [
        t.scene for t in assign(dataclasses.replace(protocol, seed=1235), 7)
    ]


def test_demo_design_is_pinned():
    """The recorded design follows from the seed; this pins it (a numpy stream change would show here)."""
    trials = assign(load_protocol(PROTOCOLS / "demo.toml"), 0)
    assert [(t.position, t.scene, t.condition) for t in trials] == [
        (1, "shells_A", "traditional"),
        (2, "machined_part_A", "thaumatrope"),
        (3, "shells_B", "thaumatrope"),
        (4, "machined_part_B", "traditional"),
    ]


def test_balance_checker_finds_each_broken_rule():
    protocol = fake_protocol(2, 4, 9)
    plan = design(protocol)
    flip = lambda t: dataclasses.replace(t, condition="thaumatrope" if t.condition == "traditional" else "traditional")
    one_flipped = [list(trials) for trials in plan]
    one_flipped[0][0] = flip(one_flipped[0][0])
    problems = balance_problems(protocol, one_flipped)
    assert any("not half of the scenes" in p for p in problems) and any("both scenes of" in p for p in problems)
    forced = {"d0_A": "traditional", "d0_B": "thaumatrope"}  # each slot still split, but d0_A is 4 vs 0
    skewed = [[dataclasses.replace(t, condition=forced.get(t.scene, t.condition)) for t in trials] for trials in plan]
    assert [p for p in balance_problems(protocol, skewed) if "slot" in p] == []
    assert any("scene d0_A: 4 traditional vs 0 thaumatrope" in p for p in balance_problems(protocol, skewed))
    repeated = [trials[:-1] + [dataclasses.replace(trials[0], position=len(trials))] for trials in plan]
    assert any("exactly once" in p for p in balance_problems(protocol, repeated))
    shifted = [[dataclasses.replace(t, position=t.position + 1) for t in trials] for trials in plan]
    assert any("order positions" in p for p in balance_problems(protocol, shifted))
