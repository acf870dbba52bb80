"""``thaumatrope check``: every file the platform writes passes its schema; a hand-edited one is named."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers import assert_one_line_error, run_cli, write_protocol

from analysis.check import infer_schema


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("check")
    db = folder / "s.db"
    assert run_cli("run", write_protocol(folder, participants=4), "--simulate-study", "--data", db)[0] == 0
    assert run_cli("export", db, "--csv", folder / "trials.csv", "--bids", folder / "bids")[0] == 0
    assert run_cli("analyze", db, "--out", folder / "analysis")[0] == 0
    return folder


def test_every_file_written_passes_check_with_the_schema_its_name_gives(written):
    files = [
        written / "s.db",
        written / "trials.csv",
        written / "protocol.toml",
        *sorted(written.glob("scenes/*.toml")),
    ]
    files += sorted(p for p in (written / "bids").rglob("*") if p.is_file() and p.name != "README.md")  # free text
    files += sorted(p for p in (written / "analysis").glob("*.csv"))
    code, out, err = run_cli("check", *files)
    assert code == 0, err
    assert len(out.strip().splitlines()) == len(files)
    assert {infer_schema(p) for p in files} == {
        "study_database",
        "trials_csv",
        "protocol",
        "scene",
        "bids_dataset_description",
        "bids_sidecar",
        "bids_participants",
        "bids_events",
        "analysis_paper_table",
        "analysis_comparison",
        "analysis_models",
        "analysis_across",
        "analysis_response_times",
        "analysis_presentation",
    }


def test_a_hand_edited_export_is_refused_naming_row_and_field(written, tmp_path):
    lines = (written / "trials.csv").read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[2].split(",")
    cells[header.index("rating")] = "6"
    edited = tmp_path / "trials.csv"
    edited.write_text("\n".join([lines[0], lines[1], ",".join(cells), *lines[3:]]) + "\n")
    code, _, err = run_cli("check", edited)
    assert_one_line_error(code, err)
    assert "row 2: rating: 6 is greater than the maximum of 5" in err
    code, _, err = run_cli("check", edited, "--schema", "bids_events")
    assert_one_line_error(code, err)
    code, _, err = run_cli("check", written / "analysis" / "report.html")
    assert_one_line_error(code, err)
    assert "--schema NAME" in err
