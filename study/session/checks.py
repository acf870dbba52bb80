"""The checks before a run, written once for a simulated run and for a person's.

A run is checked whole before anything is written: the protocol, the participant ID, what
the responder needs (the observer model, or the display), the volume files, then the study
database if it exists (:func:`check_store`: it opens, holds this protocol, holds people or
simulated participants as this run does, can run the participant) and the station asked for;
only after the stimuli are prepared is the database created where missing
(:func:`create_store`).

:class:`Checks` is how a reason to refuse travels. A person's run collects every reason and
reports them together in one line (:func:`refused`), the window-free ones before the window
opens, so that the experimenter fixes them all at once; a simulated run stops at the first,
as a batch job does. Each keeps its own order of the database and station checks
(``station_first``), so each reports what it reported before.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from study.data.store import Station, StudyStore, check_station_name
from study.design.assignment import block_problem, station_blocks
from study.design.protocol import Protocol
from thaumatrope.errors import InputError

T = TypeVar("T")


def refused(reasons: list[str]) -> InputError:
    """One error naming every reason a command refuses to start (each once)."""
    reasons = list(dict.fromkeys(reasons))
    if len(reasons) == 1:
        return InputError(reasons[0])
    return InputError(
        f"refused for {len(reasons)} reasons: " + " ".join(f"({n}) {r};" for n, r in enumerate(reasons, 1))[:-1]
    )


class Checks:
    """The reasons to refuse a command: with ``collect`` every one is kept (:meth:`raise_if_any`
    reports them together); without, the first raises at once."""

    def __init__(self, collect: bool) -> None:
        self.collect = collect
        self.reasons: list[str] = []

    def run(self, check: Callable[..., T], *args) -> T | None:
        """``check(*args)``; collecting, an InputError it raises becomes one more reason (None returned)."""
        if not self.collect:
            return check(*args)
        try:
            return check(*args)
        except InputError as error:
            self.reasons.append(str(error))
            return None

    def add(self, reason: str) -> None:
        """One more reason (collecting), or the error (not)."""
        if not self.collect:
            raise InputError(reason)
        self.reasons.append(reason)

    def raise_if_any(self) -> None:
        """Refuse with every reason collected, if there is one."""
        if self.reasons:
            raise refused(self.reasons)


def requested_station(
    protocol: Protocol, name: str | None, slots: tuple[int, int] | None, store: StudyStore | None
) -> Station | None:
    """The station ``run --station NAME [--slots A-B]`` names (None without), checked against the
    protocol and ``store``."""
    if name is None:
        if slots is not None:
            raise InputError("--slots needs --station NAME: a block of slots is a station's")
        if store is not None:
            store.check_station(None)
        return None
    check_station_name(name)
    if slots is not None:
        first, last = slots
    elif store is not None and store.station is not None and store.station.name == name:
        first, last = store.station.first_slot, store.station.last_slot
    elif name.isdigit() and 1 <= int(name) <= protocol.stations and protocol.stations > 1:
        first, last = station_blocks(protocol.participants, protocol.stations)[int(name) - 1]
    else:
        raise InputError(
            f"--station {name}: "
            f"give its block with --slots A-B (`thaumatrope plan {protocol.path} --stations N` prints them)"
        )
    if problem := block_problem(protocol.participants, first, last):
        raise InputError(f"--slots {first}-{last}: {problem}")
    station = Station(name, first, last)
    if store is not None:
        store.check_station(station)
    return station


def check_store(
    checks: Checks,
    path: Path,
    protocol: Protocol,
    simulated: bool,
    participant_id: str | None,
    station_name: str | None,
    slots: tuple[int, int] | None,
    station_first: bool = False,
) -> tuple[StudyStore | None, Station | None]:
    """The study database at ``path`` if it exists (None: not yet, or it failed), checked, and the station asked for.

    The database must open, hold ``protocol``, hold people or simulated participants as
    ``simulated`` says, and be able to run ``participant_id`` (None: a whole simulated study);
    the station (:func:`requested_station`) must be the database's. ``station_first`` checks
    the station before the database's protocol (the simulated run's order); otherwise after it
    (a person's run).
    """
    from thaumatrope.output import check_target

    guarded = checks.run(check_target, path, False, True)  # no link, no journal name, an existing folder
    store = checks.run(StudyStore.open, path) if guarded is not None and path.exists() else None
    station = checks.run(requested_station, protocol, station_name, slots, store) if station_first else None
    if store is not None:
        checks.run(store.check_protocol, protocol)
        checks.run(store.check_simulated, simulated)
        if participant_id is not None:
            checks.run(store.check_can_run, participant_id)
    if not station_first:
        station = checks.run(requested_station, protocol, station_name, slots, store)  # None: no station, or refused
    return store, station


def create_store(
    store: StudyStore | None,
    path: Path,
    protocol: Protocol,
    simulated: bool,
    software_version: str,
    station: Station | None,
) -> StudyStore:
    """``store``, or where there was none the study database created at ``path``: checked once more, since
    another process may have created it a moment ago."""
    if store is not None:
        return store
    store = StudyStore.create(path, protocol, simulated=simulated, software_version=software_version, station=station)
    try:
        store.check_protocol(protocol)
        store.check_station(station)
    except InputError:
        store.close()
        raise
    return store
