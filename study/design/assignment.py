"""Assignment of conditions to participants and trial orders (paper Sec. 4.1): pure functions.

Slot ``s`` of a protocol gets:

- **Conditions.** Slots come in complementary pairs ``(2k, 2k + 1)``. Pair ``k`` draws a
  balanced bit per dataset (a seeded permutation of ``0, 1, 0, 1, ...``); in slot ``2k`` a
  dataset's first scene (by setting, A before B) gets condition ``bit`` and its second scene
  the other one, and slot ``2k + 1`` gets the complement. So every participant sees each
  scene once, the two scenes of a dataset in different conditions, half of the scenes in each
  condition (and, with an even number of datasets, half of the A scenes in each); and after
  any number of slots each scene's condition counts differ by at most one (an odd count, like
  the paper's 33, leaves the last pair half filled: 17 vs 16).
- **Order.** A seeded shuffle of all scenes.

Randomness comes from ``numpy.random.default_rng([seed, PURPOSE, index])``: ``PURPOSE`` keeps
the streams apart (:data:`ORDER_STREAM` with the slot, :data:`PATTERN_STREAM` with the pair,
the simulated observers use :data:`SIMULATION_STREAM`). The design is recorded in the study
database when the study is created, so a later change of numpy or of this module never changes
a running study.

>>> from study.design.protocol import load_protocol
>>> trials = assign(load_protocol("protocols/demo.toml"), 0)
>>> sorted(t.condition for t in trials)
['thaumatrope', 'thaumatrope', 'traditional', 'traditional']
>>> [t.position for t in trials]
[1, 2, 3, 4]
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from study.design.protocol import Protocol

ORDER_STREAM = 0
PATTERN_STREAM = 1
SIMULATION_STREAM = 2


@dataclass(frozen=True)
class Assignment:
    """One planned trial: slot ``slot`` sees ``scene`` in ``condition`` at ``position`` (1-based)."""

    slot: int
    position: int
    scene: str
    dataset: str
    setting: str
    condition: str


def condition_bits(protocol: Protocol, slot: int) -> dict[str, int]:
    """Condition index (0 or 1, into ``protocol.conditions``) of every scene for ``slot``."""
    datasets = protocol.datasets_in_order()
    pair, second = divmod(slot, 2)
    rng = np.random.default_rng([protocol.seed, PATTERN_STREAM, pair])
    pattern = rng.permutation(np.arange(len(datasets)) % 2)
    bits = {}
    for dataset, bit in zip(datasets, pattern):
        first, other = sorted((s for s in protocol.scenes if s.dataset == dataset), key=lambda s: s.setting)
        bits[first.name] = int(bit) ^ second
        bits[other.name] = 1 - bits[first.name]
    return bits


def assign(protocol: Protocol, slot: int) -> list[Assignment]:
    """The trials of ``slot`` in the order they are shown."""
    if not 0 <= slot < protocol.participants:
        raise ValueError(f"slot {slot} is outside 0..{protocol.participants - 1}")
    bits = condition_bits(protocol, slot)
    order = np.random.default_rng([protocol.seed, ORDER_STREAM, slot]).permutation(len(protocol.scenes))
    return [
        Assignment(slot, position, scene.name, scene.dataset, scene.setting, protocol.conditions[bits[scene.name]])
        for position, scene in enumerate((protocol.scenes[i] for i in order), start=1)
    ]


def practice_plan(protocol: Protocol, slot: int) -> list[Assignment]:
    """The practice trials (``[practice] trials``), the same for every slot: practice trial k shows
    scene k of the protocol's list (cycling) in the conditions taken in turn, so that a
    participant has seen both kinds of stimulus before the first trial."""
    scenes, conditions = protocol.scenes, protocol.conditions
    return [
        Assignment(slot, k, scenes[(k - 1) % len(scenes)].name, scenes[(k - 1) % len(scenes)].dataset,
                   scenes[(k - 1) % len(scenes)].setting, conditions[(k - 1) % 2])
        for k in range(1, protocol.practice_trials + 1)
    ]  # fmt: skip


def design(protocol: Protocol) -> list[list[Assignment]]:
    """The trials of every slot, slot by slot."""
    return [assign(protocol, slot) for slot in range(protocol.participants)]


def condition_counts(plan: list[list[Assignment]]) -> dict[str, Counter]:
    """Per scene, how many slots see it in each condition."""
    counts: dict[str, Counter] = {}
    for trials in plan:
        for trial in trials:
            counts.setdefault(trial.scene, Counter())[trial.condition] += 1
    return counts


def balance_problems(protocol: Protocol, plan: list[list[Assignment]]) -> list[str]:
    """Every way ``plan`` breaks the design rules; empty when it is balanced."""
    problems = []
    names = [s.name for s in protocol.scenes]
    first, second = protocol.conditions
    for trials in plan:
        slot = trials[0].slot if trials else "?"
        seen = Counter(t.scene for t in trials)
        if sorted(seen) != sorted(names) or max(seen.values(), default=0) != 1:
            problems.append(f"slot {slot}: does not see every scene exactly once")
        if sorted(t.position for t in trials) != list(range(1, len(names) + 1)):
            problems.append(f"slot {slot}: order positions are not 1..{len(names)}")
        per_condition = Counter(t.condition for t in trials)
        if per_condition[first] != per_condition[second] or set(per_condition) - {first, second}:
            problems.append(f"slot {slot}: {dict(per_condition)} is not half of the scenes in each condition")
        by_dataset: dict[str, set] = {}
        for trial in trials:
            by_dataset.setdefault(trial.dataset, set()).add(trial.condition)
        for dataset, conditions in by_dataset.items():
            if len(conditions) != 2:
                problems.append(f"slot {slot}: both scenes of {dataset} are in {conditions.pop()}")
    for scene, counts in condition_counts(plan).items():
        if abs(counts[first] - counts[second]) > 1:
            problems.append(
                f"scene {scene}: {counts[first]} {first} vs {counts[second]} {second} differ by more than one"
            )
    return problems


def station_blocks(participants: int, stations: int, first_slot: int = 0) -> list[tuple[int, int]]:
    """Split slots ``first_slot .. participants - 1`` into ``stations`` blocks ``(first, last)`` of whole pairs.

    Blocks are contiguous runs of complementary pairs, as equal as possible (the earlier blocks
    get the extra pair; a half-filled last pair stays in the last block). Each block is then
    balanced on its own by the pair rule. ``first_slot`` (even) splits only the slots from
    there on: stations added later take slots no block has been given, and the blocks already
    handed out stay as they are.

    >>> station_blocks(33, 3)
    [(0, 11), (12, 23), (24, 32)]
    >>> station_blocks(33, 2, first_slot=24)
    [(24, 29), (30, 32)]
    """
    if first_slot % 2 or not 0 <= first_slot < participants:
        raise ValueError(f"first slot {first_slot} must be even and inside 0..{participants - 1}")
    pairs = (participants - first_slot + 1) // 2
    if not 1 <= stations <= pairs:
        raise ValueError(f"{stations} stations for {pairs} pairs of slots: give 1 to {pairs}")
    blocks = []
    start = first_slot
    for index in range(stations):
        size = pairs // stations + (index < pairs % stations)
        last = min(start + 2 * size, participants) - 1
        blocks.append((start, last))
        start = last + 1
    return blocks


def block_problem(participants: int, first: int, last: int) -> str | None:
    """Why slots ``first .. last`` cannot be a station's block (None if they can): whole pairs inside the study."""
    if not 0 <= first <= last < participants:
        return f"slots {first}-{last} are not inside 0..{participants - 1}"
    if first % 2 or (last % 2 == 0 and last != participants - 1):
        return (
            f"slots {first}-{last} split a complementary pair: a block starts at an even slot and ends at an odd one "
            "(or at the study's last slot), so that it is balanced on its own"
        )
    return None


def block_plan(plan: list[list[Assignment]], first: int, last: int) -> list[list[Assignment]]:
    """The slots ``first .. last`` of ``plan``."""
    return [trials for trials in plan if trials and first <= trials[0].slot <= last]
