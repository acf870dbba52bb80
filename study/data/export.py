"""Exports of a study database: one CSV of all trials, and a BIDS behavioural dataset.

- CSV (:func:`export_csv`): one row per trial, the columns of ``data_schema/trial.schema.json``
  in its order, then ``participant_status`` (``active`` = unfinished, ``finished``,
  ``withdrawn``: the slot was given back; their rows are kept and marked, never dropped).
- BIDS (:func:`export_bids`): ``dataset_description.json``, ``participants.tsv`` (+ ``.json``)
  and per participant and session ``sub-<label>/beh/sub-<label>_task-depth_run-<k>_events.tsv``
  with a JSON sidecar that describes every column (from the trial schema: description, units,
  levels) and the stimulus presentation (display mode, refresh rate, frame statistics). BIDS
  labels are alphanumeric, so a label is the participant ID without ``-`` and ``_`` (``sim-01``
  -> ``sub-sim01``); ``participants.tsv`` keeps the ID. ``onset`` is the stimulus onset flip in
  seconds from the zero of the trial's session (``session_id``; ``session_clocks``), so each session
  has its own events file: ``run-1``, ``run-2``, ... in session order (``run-1`` alone for a
  participant with one session). Rows are in presentation order (the CSV's too: per session the
  practice trials, then the trials). ``duration`` is the time the stimulus was shown,
  ``trial_type`` the condition, or ``practice_<condition>`` for a practice trial.
- Pause events (the experimenter's Escape dialogs, table ``pause_events``): in the CSV export a
  second file beside the first (``trials.csv`` -> ``trials_pauses.csv``); in BIDS, rows of
  ``trial_type`` ``pause`` among the trials of their session's events file (``onset`` the
  dialog's onset, ``duration`` the dialog's, ``pause_*`` columns; a dialog before the first
  fixation of a session has no onset on the session clock and is in the CSV only).
- Key events (every key press of a person's session, table ``key_events``): in the CSV export a
  tab-separated file beside the first (``trials.csv`` -> ``trials_keys.tsv``,
  ``data_schema/keys_tsv.schema.json``); in BIDS, rows of ``trial_type`` ``key`` among the trials
  of their session's events file (``onset`` the key's stamp, negative before the session's zero;
  ``duration`` 0; ``key_*`` columns).

Simulated studies and stand-in volumes are named as such in the CSV (``simulated``,
``stand_in``), in every events file and sidecar, in ``participants.tsv`` and in the dataset
description. Files are written under a temporary name and renamed (:func:`write_atomically`):
an existing file is replaced, but never a folder, an SQLite database or the study database.
A BIDS export goes to a new or empty folder, or brings an earlier export of the same study
database up to date; any other folder is refused (:func:`check_bids`).
"""

from __future__ import annotations

import json
import os
import re
import tomllib
from pathlib import Path

import pandas as pd

from data_schema import schema, validate
from study.data.store import TRIAL_COLUMNS, StudyStore
from thaumatrope.errors import InputError, one_line
from thaumatrope.output import check_folders, check_target, is_sqlite_file, make_folders, write_atomically
from thaumatrope.version import package_version

BIDS_VERSION = "1.9.0"
CONDITION_LEVELS = {
    "traditional": "the actual content only (paper: the traditional method)",
    "static": "content and selected feature added in one image (paper: the static combination)",
    "thaumatrope": "content and selected feature fused by interleaved scanlines and frames (paper: "
                   "the thaumatrope approach)",
}
PROBE_LEVELS = {"red": "the red probe", "green": "the green probe"}
LEVELS = {
    "condition": CONDITION_LEVELS,
    "nearer_probe": PROBE_LEVELS,
    "answer": PROBE_LEVELS,
    "rating": {str(r): "worst" if r == 0 else "best" if r == 5 else f"grade {r}" for r in range(6)},
}
#: BIDS columns that replace trial columns in an events file.
EVENTS_COLUMNS = {"onset": "onset_s", "duration": "duration_s", "trial_type": "condition"}


def _refuse_database(path: Path, store: StudyStore) -> None:
    """Refuse an export target that is the study database or one of its journal files."""
    database = Path(store.path)
    for own in (database, *(database.with_name(database.name + s) for s in ("-wal", "-shm", "-journal"))):
        try:
            same = path.resolve() == own.resolve() or (path.exists() and own.exists() and os.path.samefile(path, own))
        except (OSError, RuntimeError):  # RuntimeError: a link loop (Python 3.11's resolve)
            same = False
        if same:
            what = "the study database itself" if own == database else f"the study database's journal {own.name}"
            raise InputError(f"{path}: is {what}; give another file to export to")


def checked_rows(store: StudyStore) -> list[dict]:
    """Every trial row, each checked against the trial schema as ``analyze`` checks it, one trial
    per participant's scene and position (among the trials, and among the practice trials), and
    every participant known to the study: a database
    changed outside thaumatrope is refused (naming the first damaged row), never exported."""
    rows = store.trial_rows()
    known = {p["participant_id"] for p in store.participant_rows()}
    seen: dict[tuple, int] = {}
    for number, row in enumerate(rows, start=1):
        where = f"{store.path}: trial row {number} (participant {row.get('participant_id')}, scene {row.get('scene')})"
        validate(row, "trial", f"{where}: damaged, not exported")
        if row["participant_id"] not in known:
            raise InputError(f"{where}: the participant is not in the participants table; damaged, not exported")
        for column in ("scene", "order_position"):
            key = (column, row["participant_id"], bool(row["practice"]), row[column])
            if key in seen:
                raise InputError(f"{where}: the same {column} as row {seen[key]}: a trial twice; damaged, not exported")
            seen[key] = number
    return rows


#: Decimals of ``depth_difference_mm`` in the exports: 0.01 mm, far below the depth step one pixel of
#: disparity makes (pitch x depth^2 / (interocular x viewing distance): 3.2 mm for the default camera, 1024
#: pixels over 345 mm at 600 mm with 63 mm between the eyes; docs/study.md, Export).
DEPTH_DECIMALS = 2


def presentation_order(frame: pd.DataFrame) -> pd.DataFrame:
    """Trials in the order they were shown: by participant (as the store lists them), session, then within a
    session the practice trials before the trials, each by ``order_position``."""
    participant = frame["participant_id"].map({p: i for i, p in enumerate(dict.fromkeys(frame["participant_id"]))})
    keys = pd.DataFrame({"participant": participant, "session": frame["session_id"],
                         "main": ~frame["practice"].astype(bool), "position": frame["order_position"]})  # fmt: skip
    return frame.loc[keys.sort_values(list(keys.columns), kind="stable").index].reset_index(drop=True)


def trials_frame(store: StudyStore) -> pd.DataFrame:
    """All trials as a table (trial-schema columns, then ``participant_status``), checked (:func:`checked_rows`),
    in presentation order (:func:`presentation_order`), ``depth_difference_mm`` to :data:`DEPTH_DECIMALS`."""
    rows = checked_rows(store)
    status = {p["participant_id"]: p["status"] for p in store.participant_rows()}
    frame = presentation_order(pd.DataFrame(rows, columns=list(TRIAL_COLUMNS)))
    frame["depth_difference_mm"] = frame["depth_difference_mm"].round(DEPTH_DECIMALS)
    frame["participant_status"] = frame["participant_id"].map(status)
    return frame


#: The first line of every CSV export: the trial columns, then ``participant_status``.
CSV_HEADER = ",".join((*TRIAL_COLUMNS, "participant_status"))
#: The files SQLite keeps beside a database; overwriting one destroys its trials.
JOURNAL_SUFFIXES = ("-wal", "-shm", "-journal")


def check_csv_target(
    path: Path, store: StudyStore, force: bool = False, header: str = CSV_HEADER, create_folder: bool = False
) -> None:
    """Refuse a CSV target that is the study database or its journals, the journal of any
    database (``-wal``, ``-shm``, ``-journal``: overwriting one destroys trials), or, unless
    ``force``, an existing file that is not an earlier CSV export of its kind (first line ``header``);
    and whatever the output guard refuses (:func:`~thaumatrope.output.check_target`: a link, a
    folder that does not exist unless ``create_folder``: the CSV inside the BIDS folder the same
    command makes)."""
    path = Path(path)
    _refuse_database(path, store)
    check_target(path, create_folder=create_folder)  # the output guard: a link, a journal name, a missing folder
    if path.name.endswith(JOURNAL_SUFFIXES):
        raise InputError(
            f"{path}: is named as an SQLite journal (-wal, -shm, -journal); give another file to export to"
        )
    if is_sqlite_file(path):
        raise InputError(f"{path}: is an SQLite database; refusing to overwrite it (give another file name)")
    if force or path.is_symlink() or not path.is_file():
        return  # a link, a folder or a pipe: the writer refuses it in one line
    try:
        with path.open("rb") as handle:
            first = handle.read(len(header) + 2).decode("utf-8", "replace").splitlines()[:1]
    except OSError as error:
        raise InputError(one_line(f"{path}: cannot read the existing file ({error.strerror or error})")) from None
    if first != [header]:
        raise InputError(
            f"{path}: exists and is not a thaumatrope CSV export; refusing to replace it (--force replaces it)"
        )


def export_csv(store: StudyStore, path: Path, force: bool = False, create_folder: bool = False) -> int:
    """Write every trial to ``path`` (CSV; an earlier export is replaced, any other file refused
    unless ``force``, see :func:`check_csv_target`) and every pause event to :func:`pauses_path`
    beside it; return the trial rows."""
    path = Path(path)
    check_csv_target(path, store, force, create_folder=create_folder)
    check_csv_target(pauses_path(path), store, force, PAUSES_HEADER, create_folder)
    check_csv_target(keys_path(path), store, force, "\t".join(("study", *KEY_COLUMNS)), create_folder)
    frame = trials_frame(store)
    write_atomically(path, frame.to_csv(index=False))
    write_atomically(pauses_path(path), pauses_frame(store).to_csv(index=False))
    write_atomically(keys_path(path), keys_frame(store).to_csv(sep="\t", index=False, na_rep="n/a"))
    return len(frame)


#: Columns of a pause event (``pause_events``, written by the window presenter), in the exports' order.
PAUSE_COLUMNS = ("participant_id", "session_id", "order_position", "practice", "screen", "onset_s", "shown_s",
                 "dialog_s", "outcome", "recorded_utc")  # fmt: skip
#: The first line of every pause-event CSV.
PAUSES_HEADER = ",".join(("study", *PAUSE_COLUMNS))


def pauses_path(path: Path) -> Path:
    """The pause-event CSV beside the trial CSV ``path``: ``trials.csv`` -> ``trials_pauses.csv``."""
    return path.with_name(f"{path.stem}_pauses{path.suffix or '.csv'}")


def pauses_frame(store: StudyStore) -> pd.DataFrame:
    """Every Escape dialog of the study (``data_schema/pauses_csv.schema.json``): empty where no
    person's session has run (the store makes the presenter's tables then)."""
    frame = pd.DataFrame(store.pause_events(PAUSE_COLUMNS), columns=list(PAUSE_COLUMNS))
    frame = frame.astype({"order_position": "Int64", "practice": "boolean"})
    frame.insert(0, "study", store.name)
    return frame


def pause_events(frame: pd.DataFrame) -> pd.DataFrame:
    """Pause events as BIDS events rows (``trial_type`` ``pause``, ``duration`` the dialog's) for an events
    file: those with an onset on the session clock (a dialog before the first fixation has none)."""
    frame = frame[frame["onset_s"].notna()]
    return pd.DataFrame(
        {
            "onset": frame["onset_s"],
            "duration": frame["dialog_s"],
            "trial_type": "pause",
            "study": frame["study"],
            "participant_id": frame["participant_id"],
            "session_id": frame["session_id"],
            "order_position": frame["order_position"],
            "practice": frame["practice"],
            "pause_screen": frame["screen"],
            "pause_shown_s": frame["shown_s"],
            "pause_outcome": frame["outcome"],
        }
    )


#: Columns of a key event (``key_events``, written by the window presenter), in the exports' order.
KEY_COLUMNS = ("participant_id", "session_id", "order_position", "practice", "screen", "key", "onset_s",
               "monotonic_s", "fate")  # fmt: skip


def keys_path(path: Path) -> Path:
    """The key-event TSV beside the trial CSV ``path``: ``trials.csv`` -> ``trials_keys.tsv``."""
    return path.with_name(f"{path.stem}_keys.tsv")


def keys_frame(store: StudyStore) -> pd.DataFrame:
    """Every key press of the study (``data_schema/keys_tsv.schema.json``), in the order pressed per session:
    empty where no person's session has run."""
    frame = pd.DataFrame(store.key_events(KEY_COLUMNS), columns=list(KEY_COLUMNS))
    frame = frame.astype({"order_position": "Int64", "practice": "boolean"})
    frame.insert(0, "study", store.name)
    return frame


def key_events(frame: pd.DataFrame) -> pd.DataFrame:
    """Key presses as BIDS events rows (``trial_type`` ``key``, ``duration`` 0): those with an onset on the
    session clock (a session that ended before its zero has none)."""
    frame = frame[frame["onset_s"].notna()]
    return pd.DataFrame(
        {
            "onset": frame["onset_s"],
            "duration": 0.0,
            "trial_type": "key",
            "study": frame["study"],
            "participant_id": frame["participant_id"],
            "session_id": frame["session_id"],
            "order_position": frame["order_position"],
            "practice": frame["practice"],
            "key_name": frame["key"],
            "key_screen": frame["screen"],
            "key_fate": frame["fate"],
        }
    )


#: BIDS sidecar entries of the key columns of an events file.
KEY_DESCRIPTIONS = {
    "key_name": {"Description": "trial_type key: the key pressed, as the window names it (r, 3, space, escape)"},
    "key_screen": {"Description": "trial_type key: the screen up at the key's stamp (study database key_events)"},
    "key_fate": {
        "Description": "trial_type key: what became of the key (rating, judgment: the answers; continue; escape; "
                       "abort, resume; before_onset, repeat, before_prompt, unmapped, after_answer, rating_restarted: "
                       "ignored, see the study database's key_events)"
    },
}

#: BIDS sidecar entries of the pause columns of an events file.
PAUSE_DESCRIPTIONS = {
    "pause_screen": {
        "Description": "trial_type pause: the screen the experimenter's Escape dialog replaced (fixation and stimulus: "
                       "the trial restarted from its fixation; its row's times are the showing after the pause)"
    },
    "pause_shown_s": {"Description": "trial_type pause: how long the interrupted screen had been up", "Units": "s"},
    "pause_outcome": {
        "Description": "trial_type pause: resumed (the experimenter went on) or aborted (the session ended)"
    },
}


def bids_label(participant_id: str) -> str:
    """The BIDS subject label of a participant ID (letters and digits only)."""
    return re.sub(r"[^A-Za-z0-9]", "", participant_id)


def column_descriptions() -> dict[str, dict]:
    """BIDS column descriptions of the events file, from the trial schema."""
    properties = schema("trial")["properties"]
    described = {}
    for bids_name, trial_name in EVENTS_COLUMNS.items():
        described[bids_name] = {"LongName": trial_name, **_describe(trial_name, properties[trial_name])}
    for name, spec in properties.items():
        if name not in EVENTS_COLUMNS.values():
            described[name] = _describe(name, spec)
    return described


def _describe(name: str, spec: dict) -> dict:
    entry = {"Description": spec["description"]}
    if "units" in spec:
        entry["Units"] = spec["units"]
    if name in LEVELS:
        entry["Levels"] = LEVELS[name]
    return entry


def presentation_summary(frame: pd.DataFrame, store: StudyStore) -> dict:
    """How one participant's stimuli were shown: display modes, refresh rates, frame statistics."""
    shown = frame[frame["dropped_frames"].notna() & frame["refresh_hz"].notna()]
    summary = {
        "SoftwareName": "thaumatrope",
        "SoftwareVersion": ", ".join(sorted(frame["software_version"].unique())),
        "DisplayMode": sorted(frame["display_mode"].unique().tolist()),
        "Simulated": bool(store.simulated),
        "StandInDatasets": sorted(frame.loc[frame["stand_in"], "dataset"].unique().tolist()),
        "DisplayCheck": sorted(frame["display_check"].dropna().unique().tolist()),
    }
    if shown.empty:
        summary["RefreshRate"] = None
        summary["FrameStatistics"] = "not applicable: no trial was shown on a display (simulated participant)"
        return summary
    expected = float((shown["duration_s"] * shown["refresh_hz"]).sum())
    dropped = int(shown["dropped_frames"].sum())
    summary["RefreshRate"] = {
        "Units": "Hz",
        "Mean": float(shown["refresh_hz"].mean()),
        "Min": float(shown["refresh_hz"].min()),
        "Max": float(shown["refresh_hz"].max()),
    }
    summary["FrameStatistics"] = {
        "TrialsOnDisplay": len(shown),
        "ExpectedFrames": round(expected),
        "DroppedFrames": dropped,
        "DroppedFraction": dropped / expected if expected else 0.0,
        "TrialsWithDroppedFrames": int((shown["dropped_frames"] > 0).sum()),
        "MaxDroppedFramesInATrial": int(shown["dropped_frames"].max()),
    }
    return summary


def protocol_document(store: StudyStore) -> dict:
    """The protocol the study database holds, parsed (its ``[bids]`` table and instructions)."""
    text = store.connection.execute("SELECT protocol_text FROM study").fetchone()[0]
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError:  # written by `run` from a loaded protocol: only an outside edit breaks it
        return {}


def readme_text(store: StudyStore, description: dict, protocol: dict, stand_ins: list[str]) -> str:
    """The dataset's README: what it holds, where it comes from, the task, its license."""
    origin = ("SIMULATED participants (an observer model answered), not people" if store.simulated
              else "people, recorded with thaumatrope")
    lines = [
        f"# {store.title}",
        "",
        f"Behavioural data of the study `{store.name}`: {origin}.",
    ]
    if stand_ins:
        lines.append(f"DRY RUN: procedural stand-in phantoms replaced the volumes of {', '.join(stand_ins)}; "
                     "their trials say nothing about those scans.")
    lines += [
        "",
        ("Each participant rated the stereoscopic quality of volume renderings (0-5) and judged which of a red "
        "and a green probe is closer, per scene, in the conditions "
        f"{' and '.join(json.loads(store.connection.execute('SELECT conditions FROM study').fetchone()[0]))} "
        "(`trial_type`)."),
        ("One events file per participant and session: `sub-<label>/beh/sub-<label>_task-depth_run-<k>_events.tsv`; "
        "its JSON sidecar describes every column, the instructions and how the stimuli were shown."),
        "`participants.tsv` maps each subject to the study's pseudonymous ID (`source_id`).",
        "",
        f"Generated by thaumatrope {package_version()} from {generated_by(store)}.",
        f"License: {description.get('License', 'not stated in the protocol')}.",
        "",
        "## Instructions given to participants",
        "",
        *[f"    {line}" for line in str(protocol.get("instructions", "")).strip().splitlines()],
        "",
    ]
    return "\n".join(lines)


def generated_by(store: StudyStore) -> str:
    """What a BIDS export names as its source: the study, its database's creation time and the protocol hash."""
    return f"study {store.name} (database created {store.created_utc}), protocol sha256 {store.protocol_sha256}"


def _earlier_sources(store: StudyStore) -> set[str]:
    """What an earlier export of this study names as its source: :func:`generated_by`, or the
    form before the database's creation time was added."""
    return {generated_by(store), f"study {store.name}, protocol sha256 {store.protocol_sha256}"}


def _exported_from(folder: Path) -> str | None:
    """The source an earlier export in ``folder`` names (:func:`generated_by`), or None."""
    try:
        return json.loads((folder / "dataset_description.json").read_text())["GeneratedBy"][0]["Description"]
    except (OSError, ValueError, LookupError, TypeError):
        return None


def check_bids(store: StudyStore, folder: Path) -> dict[str, str]:
    """Refuse a BIDS target that is a file, or a non-empty folder other than an earlier export of
    this study database (two studies never mix); return each participant's BIDS label, by ID."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{folder}: is a file, not a folder for the BIDS dataset")
    try:  # hidden entries (.git, .datalad of a dataset made for the export) do not count
        occupied = folder.is_dir() and any(not entry.name.startswith(".") for entry in folder.iterdir())
    except OSError as error:
        raise InputError(one_line(f"{folder}: cannot read the folder ({error.strerror or error})")) from None
    if occupied and _exported_from(folder) not in _earlier_sources(store):
        raise InputError(
            f"{folder}: not empty, and not an earlier BIDS export of this study database ({store.path}); "
            "give a new or empty folder"
        )
    labels: dict[str, str] = {}
    for participant in store.participant_rows():
        label = bids_label(participant["participant_id"])
        if not label:
            raise InputError(
                f"participant {participant['participant_id']} has no letter or digit for a BIDS subject label"
            )
        if label in labels.values():
            other = next(pid for pid, lab in labels.items() if lab == label)
            raise InputError(
                f"participants {other} and {participant['participant_id']} both become BIDS subject sub-{label}; "
                "BIDS labels are letters and digits only"
            )
        labels[participant["participant_id"]] = label
        check_folders(folder / f"sub-{label}" / "beh", folder)  # a link in the tree would take the files elsewhere
    return labels


def export_bids(store: StudyStore, folder: Path, labels: dict[str, str] | None = None) -> dict[str, list[Path]]:
    """Write the BIDS dataset to ``folder``; return each participant's events files (one per session), by ID.

    ``labels``: what :func:`check_bids` returned for this folder, when the caller checked it
    before writing something else there (the CSV); else the folder is checked here.
    """
    folder = Path(folder)
    labels = check_bids(store, folder) if labels is None else labels
    frame = trials_frame(store)
    participants = store.participant_rows()
    simulated = " (SIMULATED participants, not people)" if store.simulated else ""
    stand_ins = sorted(frame.loc[frame["stand_in"], "dataset"].unique().tolist())
    description = {
        "Name": f"{store.title}{simulated}",
        "BIDSVersion": BIDS_VERSION,
        "DatasetType": "raw",
        "GeneratedBy": [
            {
                "Name": "thaumatrope",
                "Version": package_version(),
                "Description": generated_by(store),
            }
        ],
        "Simulated": store.simulated,
        "StandInDatasets": stand_ins,
    }
    if stand_ins:
        description["Name"] += f" (DRY RUN: stand-in phantoms for {', '.join(stand_ins)})"
    protocol = protocol_document(store)
    bids = protocol.get("bids", {})
    if bids.get("authors"):
        description["Authors"] = list(bids["authors"])
    if bids.get("license"):
        description["License"] = bids["license"]
    write_atomically(folder / "dataset_description.json", json.dumps(description, indent=2) + "\n")
    write_atomically(folder / "README.md", readme_text(store, description, protocol, stand_ins))
    institution = {key: bids[name] for key, name in (("InstitutionName", "institution_name"),
                                                      ("InstitutionAddress", "institution_address"),
                                                      ("InstitutionalDepartmentName", "institutional_department_name"))
                   if bids.get(name)}

    table = pd.DataFrame(
        [
            {
                "participant_id": f"sub-{labels[p['participant_id']]}",
                "source_id": p["participant_id"],
                "slot": p["slot"],
                "status": p["status"],
                "simulated": p["simulated"],
                "trials": p["trials"],
            }
            for p in participants
        ],
        columns=["participant_id", "source_id", "slot", "status", "simulated", "trials"],
    )
    write_atomically(folder / "participants.tsv", table.to_csv(sep="\t", index=False, na_rep="n/a"))
    write_atomically(
        folder / "participants.json",
        json.dumps(
            {
                "source_id": {"Description": "Participant ID in the study database (pseudonymous)"},
                "slot": {"Description": "Design slot (0-based): fixes conditions and trial order"},
                "status": {
                    "Description": "Participation",
                    "Levels": {
                        "active": "unfinished (interrupted)",
                        "finished": "all trials done",
                        "withdrawn": "aborted; the slot was given back",
                    },
                },
                "simulated": {"Description": "True: a simulated observer, not a person"},
                "trials": {"Description": "Trials written"},
            },
            indent=2,
        )
        + "\n",
    )

    written: dict[str, list[Path]] = {}
    descriptions = column_descriptions()
    conditions = descriptions["trial_type"].get("Levels", {})
    levels = {**conditions,
              **{f"practice_{name}": f"a practice trial (never analysed): {text}" for name, text in conditions.items()},
              "pause": "the experimenter's Escape dialog (duration: the dialog's)",
              "key": "a key press (onset: its stamp; every key of the session, key_* columns)"}  # fmt: skip
    descriptions["trial_type"] = {**descriptions["trial_type"], "Levels": levels}
    pauses = pauses_frame(store)
    keys = keys_frame(store)
    zeros = {row[0]: row[1:] for row in store.session_clocks(("session_id", "zero", "zero_utc", "zero_monotonic_s"))}
    for participant_id, rows in frame.groupby("participant_id", sort=False):
        label = labels[participant_id]
        beh = make_folders(folder / f"sub-{label}" / "beh", folder)
        sessions = sorted(rows["session_id"].unique())
        files = []
        for run, session_id in enumerate(sessions, start=1):
            # One events file per session: onsets count from that session's zero.
            runs = rows[rows["session_id"] == session_id]
            base = beh / f"sub-{label}_task-depth_run-{run}_events"
            events = runs.rename(columns={v: k for k, v in EVENTS_COLUMNS.items()})
            events["trial_type"] = events["trial_type"].where(~events["practice"].astype(bool),
                                                              "practice_" + events["trial_type"])  # fmt: skip
            session_pauses = pause_events(
                pauses[(pauses["participant_id"] == participant_id) & (pauses["session_id"] == session_id)]
            )
            if len(session_pauses):  # the pauses among the trials, by onset
                pause_rows = session_pauses.assign(participant_status=events["participant_status"].iloc[0])
                events = pd.concat([events.astype(object), pause_rows.astype(object)])  # object: integers stay integers
                events = events.sort_values("onset", kind="stable")
            session_keys = key_events(
                keys[(keys["participant_id"] == participant_id) & (keys["session_id"] == session_id)]
            )
            if len(session_keys):  # every key among the trials, by onset
                key_rows = session_keys.assign(participant_status=events["participant_status"].iloc[0])
                events = pd.concat([events.astype(object), key_rows.astype(object)])
                events = events.sort_values("onset", kind="stable")
            events = events.reindex(columns=list(descriptions) + list(PAUSE_DESCRIPTIONS) + list(KEY_DESCRIPTIONS)
                                    + ["participant_status"])  # fmt: skip
            events = events.assign(participant_id=f"sub-{label}")
            write_atomically(base.with_suffix(".tsv"), events.to_csv(sep="\t", index=False, na_rep="n/a"))
            sidecar = {
                "TaskName": "depth",
                "TaskDescription": "Rate the stereoscopic quality of a volume rendering (0-5), "
                                   "then judge which of a red and a green probe is closer.",
                "Instructions": str(protocol.get("instructions", "")).strip() or "none given",
                **institution,
                **descriptions,
                **PAUSE_DESCRIPTIONS,
                **KEY_DESCRIPTIONS,
                "participant_id": {
                    "Description": "BIDS subject (sub-<label>, as the folder); participants.tsv maps it "
                    "to the study's pseudonymous ID (source_id)"
                },
                "participant_status": {
                    "Description": "Participation of this participant (active = unfinished, finished, withdrawn)"
                },
                "StimulusPresentation": presentation_summary(runs, store),
            }
            if session_id in zeros:  # a person's session: its zero, to align it with other recordings
                zero, utc, monotonic = zeros[session_id]
                sidecar["onset"] = {**sidecar["onset"], "Description": (
                    f"{sidecar['onset']['Description']} This session's zero: {zero}, at {utc} (UTC), "
                    f"{monotonic:.6f} s on the machine's monotonic clock (CLOCK_MONOTONIC; LSL's local_clock)")}
            write_atomically(base.with_suffix(".json"), json.dumps(sidecar, indent=2) + "\n")
            files.append(base.with_suffix(".tsv"))
        _remove_stale_events(beh, label, files)
        written[participant_id] = files
    return written


def _remove_stale_events(beh: Path, label: str, kept: list[Path]) -> None:
    """Remove events files of an earlier export with another run split (a participant resumed since)."""
    pattern = re.compile(rf"sub-{label}_task-depth(_run-\d+)?_events\.(tsv|json)")
    names = {p.name for p in kept} | {p.with_suffix(".json").name for p in kept}
    for path in beh.iterdir():
        if pattern.fullmatch(path.name) and path.name not in names:
            try:
                path.unlink()
            except OSError as error:
                raise InputError(
                    one_line(f"{path}: cannot remove an events file of an earlier export ({error.strerror or error})")
                ) from None
