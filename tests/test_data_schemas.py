"""``data_schema/``: every schema is valid and resolves, and every file a study's export and
analysis write matches its schema, read back as a reader reads it; each schema refuses a
corrupted row or document (so the checks can fail)."""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import jsonschema
import pytest
from helpers import database_document, run_cli, write_protocol

from data_schema import SCHEMA_DIR, Validator, _registry, schema, typed_cell, validate, validate_table
from study.data.store import TRIAL_COLUMNS
from thaumatrope.errors import InputError

ROOT = Path(__file__).resolve().parent.parent
NAMES = sorted(p.name.removesuffix(".schema.json") for p in SCHEMA_DIR.glob("*.schema.json"))


def _refs(node):
    if isinstance(node, dict):
        if "$ref" in node:
            yield node["$ref"]
        for value in node.values():
            yield from _refs(value)
    elif isinstance(node, list):
        for value in node:
            yield from _refs(value)


@pytest.mark.parametrize("name", NAMES)
def test_schema_is_valid_its_id_names_its_file_and_every_reference_resolves(name):
    document = schema(name)
    assert document["$schema"] == "https://json-schema.org/draft/2020-12/schema"  # the validator assumes it
    jsonschema.Draft202012Validator.check_schema(document)
    assert document["$id"] == f"https://thaumatrope.invalid/schema/{name}.schema.json"
    resolver = _registry().resolver(base_uri=document["$id"])
    for ref in _refs(document):
        resolver.lookup(ref)  # raises on a reference to nothing


def test_readme_names_every_schema():
    readme = (ROOT / "README.md").read_text()
    assert [n for n in NAMES if f"{n}.schema.json" not in readme] == []


@pytest.mark.parametrize("name", ["bids_events", "trials_csv"])
def test_exported_trial_columns_are_the_trial_schemas_in_its_order(name):
    """The export schemas name the trial row's columns by reference, so the two cannot drift apart."""
    renamed = {"onset": "onset_s", "duration": "duration_s", "trial_type": "condition"} if name == "bids_events" else {}
    properties = schema(name)["properties"]
    own = ("key_name", "key_screen", "key_fate")  # key rows' own, as pause rows' pause_*
    columns = [c for c in properties if c != "participant_status" and not c.startswith("pause_") and c not in own]
    assert [renamed.get(c, c) for c in columns][len(renamed) :] == [
        c for c in TRIAL_COLUMNS if c not in renamed.values()
    ]
    trial_rows = properties if name == "trials_csv" else {**properties, **schema(name)["else"]["properties"]}
    for column in columns:
        if name == "bids_events" and column == "participant_id":  # the BIDS subject, sub-<label>
            assert properties[column]["pattern"] == "^sub-[A-Za-z0-9]+$"
            continue
        reference = {"$ref": f"trial.schema.json#/properties/{renamed.get(column, column)}"}
        # trial_type: or pause
        assert trial_rows[column] == reference or reference in trial_rows[column].get("anyOf", [])
    required = schema(name)["required"] if name == "trials_csv" else schema(name)["else"]["required"]
    assert required == [c for c in properties if not c.startswith("pause_") and c not in own]


def test_typed_cell_gives_the_columns_json_type():
    assert typed_cell("3", {"type": "integer"}) == 3 and isinstance(typed_cell("3.0", {"type": "integer"}), int)
    assert typed_cell("0.25", {"type": ["number", "null"]}) == 0.25
    assert typed_cell("inf", {"type": "number"}) == float("inf")
    assert typed_cell("fast", {"type": "number"}) == "fast"  # left for the schema check to name
    assert typed_cell("True", {"type": "boolean"}) is True and typed_cell(0, {"type": "boolean"}) is False
    assert typed_cell(7, {"type": "string"}) == "7" and typed_cell(None, {"type": "number"}) is None
    assert typed_cell(" 3", {"type": "integer"}) == 3 and typed_cell("1e3", {"type": "number"}) == 1000.0
    for text in ("1_0", "\u0663", "\u00a03", "0x10", "3 4"):  # float() would take the first three
        assert typed_cell(text, {"type": "number"}) == text
    assert typed_cell("9007199254740993", {"type": "integer"}) == 9007199254740993  # exact beyond 2**53
    assert typed_cell("1", {"enum": [0, 1]}) == 1 and typed_cell("1", {"const": 1}) == 1  # typed by its values
    assert typed_cell("1", {"enum": ["1", "2"]}) == "1"


def test_infinities_may_pass_where_the_tables_allow_them_but_nan_never():
    row = {
        "condition": "ours",
        "trials": 4,
        "rated_trials": 4,
        "timed_judgments": 4,
        "judged_trials": 4,
        "mean_rating_rt_s": 1.0,
        "sd_rating_rt_s": 0.5,
        "mean_judgment_time_s": float("inf"),
        "sd_judgment_time_s": 0.5,
        "correct_rate": 0.5,
        "data_origin": "Data: x.",
    }
    validate(row, "analysis_response_times", "row", infinite_ok=True)
    with pytest.raises(InputError, match="mean_judgment_time_s: must be a finite number, got inf"):
        validate(row, "analysis_response_times", "row")
    with pytest.raises(InputError, match="mean_judgment_time_s: must be a finite number, got nan"):
        validate({**row, "mean_judgment_time_s": float("nan")}, "analysis_response_times", "row", infinite_ok=True)


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> Path:
    """A simulated study's CSV and BIDS exports and its analysis, written by the commands."""
    folder = tmp_path_factory.mktemp("schemas")
    protocol = write_protocol(folder, participants=4)
    db = folder / "s.db"
    assert run_cli("run", protocol, "--simulate-study", "--data", db)[0] == 0
    assert run_cli("export", db, "--csv", folder / "trials.csv", "--bids", folder / "bids")[0] == 0
    assert run_cli("analyze", db, "--out", folder / "analysis")[0] == 0
    return folder


def _tables(folder: Path) -> list[tuple[Path, str, str, tuple[str, ...]]]:
    """Every table written, with its schema, separator and missing-cell marks."""
    bids = folder / "bids"
    tables = [
        (folder / "trials.csv", "trials_csv", ",", ("",)),
        (bids / "participants.tsv", "bids_participants", "\t", ("n/a",)),
    ]
    tables += [(p, "bids_events", "\t", ("n/a",)) for p in sorted(bids.glob("sub-*/beh/*_events.tsv"))]
    analysis = folder / "analysis"
    tables += [(p, "analysis_paper_table", ",", ("",)) for p in sorted(analysis.glob("table?.csv"))]
    tables += [(p, "analysis_comparison", ",", ("",)) for p in sorted(analysis.glob("table?_full.csv"))]
    tables += [(p, "analysis_models", ",", ("",)) for p in sorted(analysis.glob("table?_models.csv"))]
    tables += [(p, "analysis_across", ",", ("",)) for p in sorted(analysis.glob("table?_across.csv"))]
    tables += [(p, "analysis_response_times", ",", ("",)) for p in sorted(analysis.glob("response_times_*.csv"))]
    tables += [(p, "analysis_presentation", ",", ("",)) for p in sorted(analysis.glob("presentation_*.csv"))]
    return tables


def test_every_table_written_matches_its_schema(written):
    tables = _tables(written)
    assert sorted({name for _, name, _, _ in tables}) == [
        "analysis_across",
        "analysis_comparison",
        "analysis_models",
        "analysis_paper_table",
        "analysis_presentation",
        "analysis_response_times",
        "bids_events",
        "bids_participants",
        "trials_csv",
    ]
    assert len([t for t in tables if t[1] == "bids_events"]) == 4  # one per participant
    for path, name, separator, missing in tables:
        rows = validate_table(path, name, separator, missing)
        assert rows, path
        if schema(name).get("additionalProperties") is False and not schema(name).get("patternProperties"):
            ordered = [c for c in schema(name)["properties"] if c in rows[0]]
            assert list(rows[0]) == ordered, f"{path}: columns not in the schema's order"


def test_every_bids_document_written_matches_its_schema(written):
    bids = written / "bids"
    validate(json.loads((bids / "dataset_description.json").read_text()), "bids_dataset_description", "description")
    participants = json.loads((bids / "participants.json").read_text())
    validate(participants, "bids_sidecar", "participants.json")
    sidecars = sorted(bids.glob("sub-*/beh/*_events.json"))
    assert len(sidecars) == 4
    for path in sidecars:
        sidecar = json.loads(path.read_text())
        validate(sidecar, "bids_sidecar", str(path))
        columns = (path.with_suffix(".tsv").read_text().splitlines()[0]).split("\t")
        assert set(sidecar) - {"TaskName", "TaskDescription", "Instructions", "StimulusPresentation"} == set(columns), (
            path
        )


def _first_row(folder: Path, name: str) -> dict:
    path, _, separator, missing = next(t for t in _tables(folder) if t[1] == name)
    return validate_table(path, name, separator, missing)[0]


CORRUPTED_ROWS = {
    "trials_csv": [("participant_status", "gone"), ("rating", 6)],
    "bids_events": [("onset", -1.0), ("trial_type", "plain")],
    "bids_participants": [("participant_id", "sub-sim_01"), ("trials", -1)],
    "analysis_comparison": [("p", 1.5), ("alternative", "one-sided"), ("n_x", -1)],
    "analysis_models": [("student_p", -0.1), ("glm_p", 0.5), ("lmm_dof", -1.0)],
    "analysis_across": [("p", 1.5), ("statistic_name", "chi"), ("scene_sd", -0.1)],
    "analysis_paper_table": [("row", "mean"), ("Engine", "")],
    "analysis_response_times": [("condition", "traditional"), ("correct_rate", 1.2)],
    "analysis_presentation": [("vsync", "maybe"), ("trials", 0)],
}


@pytest.mark.parametrize("name,column,value", [(n, c, v) for n, cases in CORRUPTED_ROWS.items() for c, v in cases])
def test_a_corrupted_row_is_refused(written, name, column, value):
    row = _first_row(written, name)
    validate(row, name, "row", infinite_ok=True)  # the real row passes
    with pytest.raises(InputError, match=re.escape(column) if column in row else "row"):
        validate({**row, column: value}, name, "row", infinite_ok=True)


def test_a_rating_table_cannot_carry_depth_judgment_effect_sizes(written):
    rows = validate_table(written / "analysis" / "table2_full.csv", "analysis_comparison")
    with pytest.raises(InputError):
        validate({**rows[0], "odds_ratio": 1.0}, "analysis_comparison", "row", infinite_ok=True)
    without = {k: v for k, v in rows[0].items() if k != "cohen_d"}
    with pytest.raises(InputError, match="cohen_d"):
        validate(without, "analysis_comparison", "row", infinite_ok=True)


def test_corrupted_bids_documents_are_refused(written):
    bids = written / "bids"
    description = json.loads((bids / "dataset_description.json").read_text())
    broken = copy.deepcopy(description)
    broken["GeneratedBy"][0]["Description"] = "somebody else's study"
    with pytest.raises(InputError, match="GeneratedBy.0.Description"):
        validate(broken, "bids_dataset_description", "description")
    sidecar = json.loads(next(bids.glob("sub-*/beh/*_events.json")).read_text())
    broken = copy.deepcopy(sidecar)
    del broken["rating"]["Description"]
    with pytest.raises(InputError, match="rating"):
        validate(broken, "bids_sidecar", "sidecar")
    broken = copy.deepcopy(sidecar)
    del broken["StimulusPresentation"]
    with pytest.raises(InputError, match="StimulusPresentation"):
        validate(broken, "bids_sidecar", "sidecar")


def test_a_brightness_row_needs_both_conditions_and_a_known_mode():
    row = {
        "scene": "s",
        "mode": "linear",
        "static_luminance": 1.0,
        "static_lightness": 1.02,
        "static_clipped": 0.0,
        "static_gain": 0.7,
        "static_feature_weight": 1.0,
        "static_feature_contrast": -0.2,
        "static_strategy": "level",
        "static_within": True,
        "thaumatrope_luminance": 0.99,
        "thaumatrope_lightness": 1.05,
        "thaumatrope_clipped": 0.01,
        "thaumatrope_key": 0.3,
        "thaumatrope_fill": 0.0,
        "thaumatrope_modulation": 1.8,
        "thaumatrope_paper_modulation": 1.8,
        "thaumatrope_modulation_share": 1.0,
        "thaumatrope_feature_contrast": 0.9,
        "thaumatrope_strategy": "level",
        "thaumatrope_within": True,
        "traditional_gain": 1.0,
        "note": "",
    }
    validate(row, "brightness", "row")
    with pytest.raises(InputError, match="thaumatrope_key"):
        validate({k: v for k, v in row.items() if k != "thaumatrope_key"}, "brightness", "row")
    with pytest.raises(InputError, match="mode"):
        validate({**row, "mode": "calibrated"}, "brightness", "row")
    with pytest.raises(InputError, match="thaumatrope_strategy"):
        validate({**row, "thaumatrope_strategy": "guessed"}, "brightness", "row")


def test_the_study_database_matches_its_schema_and_json_text_is_checked(written):
    """Every table's rows; a JSON text column must decode and match its contentSchema."""
    document = database_document(written / "s.db")
    validate(document, "study_database", "s.db")
    assert len(document["trials"]) == 16 and "presentation_sessions" not in document  # simulated: no display
    for column, text in [("stand_in_datasets", "[1]"), ("stand_in_datasets", "not json")]:
        broken = copy.deepcopy(document)
        broken["sessions"][0][column] = text
        with pytest.raises(InputError, match=f"sessions.0.{column}"):
            validate(broken, "study_database", "s.db")
    broken = copy.deepcopy(document)
    broken["study"][0]["conditions"] = json.dumps(["traditional", "plain"])
    with pytest.raises(InputError, match="study.0.conditions"):
        validate(broken, "study_database", "s.db")
    broken = copy.deepcopy(document)
    broken["sessions"][0]["stand_in_datasets"] = "[NaN]"  # Python's json reads it
    with pytest.raises(InputError, match="sessions.0.stand_in_datasets: JSON text holds nan"):
        validate(broken, "study_database", "s.db")
    broken = copy.deepcopy(document)
    broken["trials"][0]["rating"] = 9
    with pytest.raises(InputError, match="trials.0.rating"):
        validate(broken, "study_database", "s.db")


def test_json_text_is_checked_through_a_reference_to_a_whole_file():
    """jsonschema switches to its stock validator (which only annotates contentSchema) where a
    reference enters a resource that names its dialect; the registry's copies name none."""
    checker = Validator({"$ref": schema("study_database")["$id"]}, registry=_registry())
    row = {
        "session_id": 1,
        "participant_id": "P01",
        "started_utc": "2026-01-01T00:00:00Z",
        "ended_utc": None,
        "outcome": None,
        "software_version": "test",
        "responder": "keys",
        "stand_in_datasets": "[1]",
    }
    document = {"study": [], "assignments": [], "participants": [], "sessions": [row], "trials": []}
    paths = [list(e.absolute_path) for e in checker.iter_errors(document)]
    assert ["sessions", 0, "stand_in_datasets", 0] in paths or ["sessions", 0, "stand_in_datasets"] in paths, paths
