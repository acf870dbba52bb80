"""Protocols: the shipped ones, every check of the loader, and malformed files (property-based).

A malformed protocol must end the command with one line and exit code 2, and must leave an
existing study database byte for byte as it was.
"""

from __future__ import annotations

import sqlite3
import string
import tomllib

import pytest
from helpers import (
    PROTOCOLS,
    assert_one_line_error,
    digest,
    protocol_document,
    run_cli,
    to_toml,
    write_protocol,
)
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from data_schema import validate
from study.design.protocol import load_protocol
from study.design.stimuli import require_volumes
from thaumatrope.errors import InputError

PAPER_DATASETS = ["Frog", "Engine", "Head", "Brain", "Bonsai", "Chest"]


@pytest.mark.parametrize(
    "name, participants, conditions",
    [
        ("experiment1", 33, ("traditional", "thaumatrope")),
        ("experiment2", 30, ("static", "thaumatrope")),
    ],
)
def test_experiment_protocols_are_the_papers(name, participants, conditions):
    protocol = load_protocol(PROTOCOLS / f"{name}.toml")
    assert (protocol.participants, protocol.conditions) == (participants, conditions)
    assert protocol.datasets_in_order() == PAPER_DATASETS
    assert [s.setting for s in protocol.scenes] == ["A", "B"] * 6
    assert protocol.rating_keys == tuple("012345") and (protocol.red_key, protocol.green_key) == ("r", "g")
    assert protocol.fixation_s > 0 and protocol.max_viewing_s > protocol.fixation_s and protocol.instructions
    assert set(protocol.datasets) == set(PAPER_DATASETS)
    assert protocol.datasets["Frog"].stand_in_shape == (256, 256, 44)
    assert protocol.datasets["Chest"].stand_in_shape == (384, 384, 240)


def test_demo_protocol_needs_no_scan():
    protocol = load_protocol(PROTOCOLS / "demo.toml")
    assert len(protocol.scenes) == 4 and all("phantom" in s.scene.volume for s in protocol.scenes)
    assert require_volumes(protocol, stand_in=False) == {}


def test_missing_scans_are_named_with_what_to_supply(tmp_path, monkeypatch):
    protocol = load_protocol(PROTOCOLS / "experiment1.toml")
    with pytest.raises(InputError) as caught:
        require_volumes(protocol, stand_in=False)
    message = str(caught.value)
    assert "2 volume file(s) missing" in message and "\n" not in message
    assert (
        "scene frog_A, frog_B needs the Frog volume (Frog MRI volume (Whole Frog Project, 256x256x44 uint8" in message
    )
    assert "frog_256x256x44_uint8.raw" in message and "chest_384x384x240_uint16.raw" in message
    assert "THAUMATROPE_VOLUMES" in message and "--stand-in" in message
    # With the volumes elsewhere, every scan is missing; nothing is created.
    monkeypatch.setenv("THAUMATROPE_VOLUMES", str(tmp_path / "empty"))
    code, _, err = run_cli("run", PROTOCOLS / "experiment1.toml", "--simulate-study", "--data", tmp_path / "study.db")
    assert_one_line_error(code, err)
    assert "6 volume file(s) missing" in err and not (tmp_path / "study.db").exists()


def test_protocol_hash_covers_the_scene_files(tmp_path):
    path = write_protocol(tmp_path)
    before = load_protocol(path).sha256
    scene = tmp_path / "scenes" / "shells_A.toml"
    scene.write_text(scene.read_text().replace("red = [0.815, 0.292, 0.542]", "red = [0.815, 0.292, 0.543]"))
    assert load_protocol(path).sha256 != before


SCENE_WITHOUT_PROBES = 'dataset = "Shells"\nsetting = "A"\n[volume]\nphantom = "shells"\nresolution = 8\n'


@pytest.mark.parametrize(
    "change, message",
    [
        (
            lambda d, f: d.update(scenes=d["scenes"] + ["scenes/../scenes/shells_A.toml"]),
            "is the same scene file as scenes.0",
        ),
        (lambda d, f: d.update(scenes=d["scenes"] + [d["scenes"][0]]), "has non-unique elements"),
        (
            lambda d, f: d["scenes"].__setitem__(1, "scenes/nope.toml"),
            "scenes.1: unknown scene: no scene file scenes/nope.toml",
        ),
        (lambda d, f: d.update(scenes=d["scenes"][:3]), "dataset 'Part' has 1 scene(s)"),
        (lambda d, f: (f("shells_B.toml", 'setting = "B"', 'setting = "A"')), "both scenes of dataset 'Shells'"),
        (lambda d, f: (f("shells_A.toml", 'dataset = "Shells"\n', "")), "names no dataset"),
        (lambda d, f: (f("shells_A.toml", None, SCENE_WITHOUT_PROBES)), "has no [probes]"),
        (
            lambda d, f: (f("shells_A.toml", "[volume]", "[volume]\nzoom = 2")),
            "scenes/shells_A.toml: volume: Additional properties",
        ),
        (lambda d, f: d.update(participants=33.0), "participants: must be written as an integer"),
        (lambda d, f: d.update(participants=0), "participants: 0 is less than the minimum of 1"),
        (lambda d, f: d.update(participants=True), "participants: True is not of type 'integer'"),
        (lambda d, f: d.update(seed=-1), "seed: -1 is less than the minimum of 0"),
        (lambda d, f: d.update(conditions=["traditional", "traditional"]), "conditions: "),
        (lambda d, f: d.update(conditions=["traditional", "glasses"]), "conditions.1: "),
        (lambda d, f: d["responses"].update(red_key="3"), "every key must be different"),
        (lambda d, f: d["timing"].update(max_viewing_s=0), "timing.max_viewing_s"),
        (
            lambda d, f: d.update(datasets={"Frog": {"stand_in_shape": [8, 8, 8]}}),
            "datasets.Frog: no scene of the protocol shows dataset 'Frog'",
        ),
        (
            lambda d, f: d.update(datasets={"Shells": {"stand_in_shape": [8, 8.0, 8]}}),
            "datasets.Shells.stand_in_shape.1: must be written as an integer, got 8.0",
        ),
        (lambda d, f: d.update(extra=1), "Additional properties are not allowed ('extra' was unexpected)"),
        (lambda d, f: d.pop("instructions"), "'instructions' is a required property"),
    ],
)
def test_bad_protocol_names_file_and_field(tmp_path, change, message):
    path = write_protocol(tmp_path)
    document = tomllib.loads(path.read_text())

    def edit_scene(name, old, new):
        scene = tmp_path / "scenes" / name
        scene.write_text(new if old is None else scene.read_text().replace(old, new))

    change(document, edit_scene)
    path.write_text(to_toml(document))
    with pytest.raises(InputError) as caught:
        load_protocol(path)
    assert str(path) in str(caught.value) and message in str(caught.value), str(caught.value)
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize(
    "content, message",
    [
        (None, "protocol file not found"),
        (b"\xff\xfe name", "cannot read protocol file"),
        (b"name = [", "not valid TOML"),
    ],
)
def test_unreadable_protocol(tmp_path, content, message):
    path = tmp_path / "p.toml"
    if content is not None:
        path.write_bytes(content)
    code, _, err = run_cli("plan", path)
    assert_one_line_error(code, err)
    assert message in err


def with_responses(tmp_path, field: str, key: str):
    """The tiny protocol with ``responses.<field>`` (``rating_keys.N`` for one rating key) set to ``key``; path,
    document."""
    path = write_protocol(tmp_path)
    document = tomllib.loads(path.read_text())
    table, _, index = field.partition(".")
    if index:
        document["responses"][table][int(index)] = key
    else:
        document["responses"][field] = key
    path.write_text(to_toml(document))
    return path, document


@pytest.mark.parametrize(
    "field, key, message",
    [
        (
            "red_key",
            "R",
            "responses.red_key: 'R' is not a key name the window produces (key names are lower-case: 'r')",
        ),
        (
            "green_key",
            "Space",
            "responses.green_key: 'Space' is not a key name the window produces (key names are lower-case: 'space')",
        ),
        ("red_key", "escape", "responses.red_key: 'escape' is reserved: Escape opens the abort prompt"),
        ("rating_keys.5", "Escape", "responses.rating_keys.5: 'Escape' is reserved"),
        ("red_key", "F1", "responses.red_key: 'F1' is not a key name the window produces (one lower-case character"),
        ("green_key", "tab", "responses.green_key: 'tab' is not a key name the window produces"),
        ("green_key", "key290", "responses.green_key: 'key290' is not a key name"),
        ("red_key", "", "responses.red_key: '' is not a key name the window produces"),
        (
            "rating_keys.0",
            " ",
            "responses.rating_keys.0: ' ' is not a key name the window produces (the space bar is 'space')",
        ),
        ("rating_keys.2", "\t", "responses.rating_keys.2: '\\t' is not a key name"),
        (
            "red_key",
            "Ä",
            "responses.red_key: 'Ä' is not a key name the window produces (key names are lower-case: 'ä')",
        ),
        ("green_key", "r", "responses.green_key: key 'r' is already responses.red_key: every key must be different"),
        ("red_key", "5", "responses.red_key: key '5' is already responses.rating_keys.5: every key must be different"),
        ("rating_keys.1", "0", "responses.rating_keys.1: key '0' is already responses.rating_keys.0"),
    ],
)
def test_response_keys_the_window_cannot_report_are_refused(tmp_path, field, key, message):
    """A key the window never reports (or Escape, or a key used twice) would leave a person unable to answer."""
    path, _ = with_responses(tmp_path, field, key)
    code, _, err = run_cli("run", path, "--participant", "p1", "--simulate", "paper", "--data", tmp_path / "s.db")
    assert_one_line_error(code, err)
    assert f"{path}: {message}" in err, err
    assert not (tmp_path / "s.db").exists()


@pytest.mark.parametrize("key", ["R", "Space", "escape", "F1", "tab", "key290", " ", "\t", "rr", "", "r\n"])
def test_the_protocol_schema_refuses_those_keys_too(tmp_path, key):
    _, document = with_responses(tmp_path, "red_key", key)
    with pytest.raises(InputError, match="responses.red_key"):
        validate(document, "protocol", "protocol")


def test_key_names_the_window_reports_are_accepted(tmp_path):
    path = write_protocol(tmp_path)
    document = tomllib.loads(path.read_text())
    document["responses"] = {"rating_keys": ["a", "s", "d", "f", ";", "ä"], "red_key": "space", "green_key": "return"}
    validate(document, "protocol", "protocol")
    path.write_text(to_toml(document))
    protocol = load_protocol(path)
    assert protocol.rating_keys == ("a", "s", "d", "f", ";", "ä")
    assert (protocol.red_key, protocol.green_key) == ("space", "return")


def test_odd_participant_count_is_balanced_within_one(tmp_path):
    path = write_protocol(tmp_path, participants=33)
    code, out, _ = run_cli("plan", path)
    assert code == 0 and "balanced: yes" in out
    counts = out.split("per scene (trd/tha): ")[1].splitlines()[0]
    assert sorted(c.split()[1] for c in counts.split(", ")) == ["16/17", "16/17", "17/16", "17/16"]
    assert len([line for line in out.splitlines() if line[:4].strip().isdigit()]) == 33


# ---------------------------------------------------------------- malformed files, property-based


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A tiny protocol and its database with one finished simulated participant."""
    folder = tmp_path_factory.mktemp("malformed")
    path = write_protocol(folder)
    db = folder / "study.db"
    code, _, err = run_cli("run", path, "--participant", "p1", "--simulate", "paper", "--data", db)
    assert code == 0, err
    return path, db


def refused_without_writing(study, text: str) -> None:
    """Running ``text`` as the protocol against the study database: one-line error, exit 2, database untouched."""
    path, db = study
    bad = path.parent / "bad.toml"
    bad.write_text(text)
    before = digest(db)
    code, _, err = run_cli("run", bad, "--participant", "p2", "--simulate", "paper", "--data", db)
    assert_one_line_error(code, err)
    assert digest(db) == before
    with sqlite3.connect(db) as connection:
        assert connection.execute("SELECT COUNT(*) FROM participants").fetchone() == (1,)
    connection.close()


SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
WRONG_VALUES = st.one_of(
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True),
    st.booleans(),
    st.text(string.printable, max_size=8),
    st.lists(st.integers(), max_size=3),
    st.dictionaries(st.text(string.ascii_letters, min_size=1, max_size=4), st.integers(), max_size=2),
)
FIELDS = [
    "name",
    "seed",
    "participants",
    "conditions",
    "scenes",
    "instructions",
    "responses",
    "timing",
    "datasets",
    "responses.rating_keys",
    "responses.red_key",
    "timing.fixation_s",
    "timing.max_viewing_s",
]


@SETTINGS
@given(cut=st.floats(0, 1, exclude_max=True))
def test_truncated_protocol_is_refused(study, cut):
    text = study[0].read_text()
    refused_without_writing(study, text[: int(cut * len(text))])


@SETTINGS
@given(field=st.sampled_from(FIELDS), value=WRONG_VALUES)
def test_wrong_types_are_refused(study, field, value):
    document = tomllib.loads(study[0].read_text())
    table, _, key = field.rpartition(".")
    (document[table] if table else document)[key] = value
    text = to_toml(document)
    assume(text != study[0].read_text())
    refused_without_writing(study, text)


@SETTINGS
@given(index=st.integers(0, 3), name=st.text(string.ascii_letters + string.digits + "_-", min_size=1, max_size=12))
def test_unknown_scene_is_refused(study, index, name):
    document = tomllib.loads(study[0].read_text())
    assume(f"scenes/{name}.toml" not in document["scenes"])
    document["scenes"][index] = f"scenes/{name}.toml"
    refused_without_writing(study, to_toml(document))


@SETTINGS
@given(index=st.integers(0, 3), at=st.integers(0, 4), spelling=st.sampled_from(["{}", "./{}", "scenes/../{}"]))
def test_duplicate_scene_is_refused(study, index, at, spelling):
    document = tomllib.loads(study[0].read_text())
    document["scenes"].insert(at, spelling.format(document["scenes"][index]))
    refused_without_writing(study, to_toml(document))


@SETTINGS
@given(
    count=st.one_of(
        st.integers(max_value=0),
        st.integers(min_value=10001),
        st.floats(),
        st.booleans(),
        st.text(string.digits, max_size=3),
    )
)
def test_odd_participant_counts_are_refused(study, count):
    document = tomllib.loads(study[0].read_text())
    document["participants"] = count
    refused_without_writing(study, to_toml(document))


def test_valid_protocol_of_another_study_is_refused_too(study):
    """The same protocol with one more slot is another study: refused, the database untouched."""
    document = protocol_document(tomllib.loads(study[0].read_text())["scenes"], participants=5)
    refused_without_writing(study, to_toml(document))


@pytest.mark.parametrize("title", ["", "   "])
def test_a_blank_title_is_refused(tmp_path, title):
    """The title names the study in the database and the BIDS dataset, whose schemas need one."""
    with pytest.raises(InputError, match="title"):
        load_protocol(write_protocol(tmp_path, title=title))
