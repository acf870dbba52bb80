"""The BIDS export against the schema-based BIDS validator (bids-validator-deno, from PyPI) and BIDS's naming rules."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from helpers import run_cli, write_protocol

#: What the validator may still say: nothing in the data fills these (docs/study.md).
UNFILLABLE = {("JSON_KEY_RECOMMENDED", "HEDVersion"), ("JSON_KEY_RECOMMENDED", "SourceDatasets"),
              ("SIDECAR_KEY_RECOMMENDED", "CogAtlasID"), ("SIDECAR_KEY_RECOMMENDED", "CogPOID")}
BIDS = {"authors": ["A. Researcher", "B. Researcher"], "license": "CC0-1.0", "institution_name": "Example University",
        "institution_address": "1 Example Street, Example City", "institutional_department_name": "Visualization"}


def validator() -> str | None:
    """The validator's command, beside this Python (the test extra installs it) or on PATH."""
    beside = Path(sys.executable).with_name("bids-validator-deno")
    return str(beside) if beside.exists() else shutil.which("bids-validator-deno")


@pytest.fixture(scope="module")
def export(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("bids")
    protocol = write_protocol(folder, participants=4, bids=BIDS)
    assert run_cli("run", protocol, "--simulate-study", "--data", folder / "s.db")[0] == 0
    assert run_cli("export", folder / "s.db", "--bids", folder / "bids")[0] == 0
    return folder / "bids"


def test_the_export_carries_readme_authors_license_instructions_and_subject_ids(export):
    description = json.loads((export / "dataset_description.json").read_text())
    assert description["Authors"] == BIDS["authors"] and description["License"] == "CC0-1.0"
    readme = (export / "README.md").read_text()
    assert "SIMULATED participants" in readme and "License: CC0-1.0." in readme and "    Rate, then judge." in readme
    for events in sorted(export.glob("sub-*/beh/*_events.tsv")):
        subject = events.parts[-3]
        assert set(pd.read_csv(events, sep="\t")["participant_id"]) == {subject}
        sidecar = json.loads(events.with_suffix(".json").read_text())
        assert sidecar["TaskName"] == "depth" and sidecar["Instructions"] == "Rate, then judge."
        assert sidecar["InstitutionName"] == "Example University"
    participants = pd.read_csv(export / "participants.tsv", sep="\t")
    assert sorted(participants["participant_id"]) == sorted(p.name for p in export.glob("sub-*"))


@pytest.mark.skipif(validator() is None, reason="bids-validator-deno is not installed (pip install -e '.[test]')")
def test_the_bids_validator_reports_no_error_and_only_warnings_the_data_cannot_fill(export):
    result = subprocess.run([validator(), str(export), "--format", "json"], capture_output=True, text=True, timeout=300)
    issues = json.loads(result.stdout)["issues"]["issues"]
    assert [i for i in issues if i["severity"] == "error"] == []
    assert {(i["code"], i.get("subCode")) for i in issues} <= UNFILLABLE
    assert result.returncode == 0
