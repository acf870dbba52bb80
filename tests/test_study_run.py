"""Sessions: a whole simulated study, resume, stand-ins, the probe truth, observer models, the Responder interface."""

from __future__ import annotations

import dataclasses
import itertools
import sqlite3
from collections import Counter

import pytest
from helpers import PROTOCOLS, ROOT, Interrupting, Person, assert_one_line_error, run_cli, write_protocol

from data_schema import validate
from renderer.camera import probe_depth_truth
from renderer.render import march_inputs, prepare_volume
from renderer.scene import load_scene
from study.data.store import StudyStore
from study.design.assignment import assign
from study.design.protocol import load_protocol
from study.design.stimuli import StudyStimuli, probe_truth
from study.observers.simulate import SimulatedObserver, load_model
from study.session.run import run_participant
from thaumatrope.errors import InputError

SIX_DATASETS = {
    name: f'phantom = "{phantom}"\nresolution = 10'
    for name, phantom in [
        ("Frog", "shepp_logan"),
        ("Engine", "machined_part"),
        ("Head", "shepp_logan"),
        ("Brain", "shells"),
        ("Bonsai", "marschner_lobb"),
        ("Chest", "shells"),
    ]
}


@pytest.fixture(scope="module")
def paper_sized_study(tmp_path_factory):
    """The paper's design (33 participants x 12 scenes) on small phantoms, simulated."""
    folder = tmp_path_factory.mktemp("study")
    path = write_protocol(folder, SIX_DATASETS, participants=33)
    db = folder / "study.db"
    code, out, err = run_cli("run", path, "--simulate-study", "--data", db)
    assert code == 0, err
    store = StudyStore.open(db)
    rows = store.trial_rows()
    store.close()
    return load_protocol(path), rows, out


def test_simulated_study_writes_396_valid_balanced_rows(paper_sized_study):
    protocol, rows, out = paper_sized_study
    assert len(rows) == 396 and "396 trials in" in out and "33 of 33 slots finished; SIMULATED (model paper)" in out
    for row in rows:
        validate(row, "trial", "row")
    assert len({(r["participant_id"], r["scene"]) for r in rows}) == 396
    per_scene = Counter((r["scene"], r["condition"]) for r in rows)
    for scene in protocol.scenes:
        assert abs(per_scene[scene.name, "traditional"] - per_scene[scene.name, "thaumatrope"]) <= 1
    for participant in {r["participant_id"] for r in rows}:
        mine = [r for r in rows if r["participant_id"] == participant]
        assert Counter(r["condition"] for r in mine) == {"traditional": 6, "thaumatrope": 6}
        assert all(len({r["condition"] for r in mine if r["dataset"] == d}) == 2 for d in SIX_DATASETS)
        planned = {(a.scene, a.condition, a.position) for a in assign(protocol, mine[0]["slot"])}
        assert {(r["scene"], r["condition"], r["order_position"]) for r in mine} == planned
    assert Counter(r["nearer_probe"] for r in rows) == {"red": 198, "green": 198}
    assert all(r["simulated"] and r["observer_model"] == "paper (seed 0)" and not r["stand_in"] for r in rows)
    assert all(r["correct"] == (r["answer"] == r["nearer_probe"]) for r in rows)
    assert all(r["judgment_rt_s"] > r["rating_rt_s"] > 0 for r in rows)


def test_paper_model_makes_the_thaumatrope_condition_better(paper_sized_study):
    _, rows, _ = paper_sized_study
    rate = {c: sum(r["correct"] for r in rows if r["condition"] == c) / 198 for c in ("traditional", "thaumatrope")}
    assert rate["thaumatrope"] - rate["traditional"] > 0.08
    assert 0.45 < rate["traditional"] < 0.68 and 0.6 < rate["thaumatrope"] < 0.8


def test_simulated_clock_runs_from_the_session_start(paper_sized_study):
    protocol, rows, _ = paper_sized_study
    first = [r for r in rows if r["participant_id"] == "sim-01"]
    assert first[0]["onset_s"] == protocol.fixation_s
    for before, after in itertools.pairwise(first):
        assert after["onset_s"] == pytest.approx(before["onset_s"] + before["judgment_rt_s"] + protocol.fixation_s)
    assert all(r["duration_s"] == min(r["judgment_rt_s"], protocol.max_viewing_s) for r in first)


def test_interrupted_session_resumes_at_the_first_unfinished_trial(tmp_path):
    protocol = load_protocol(write_protocol(tmp_path))
    stimuli = StudyStimuli(protocol, stand_in=False)
    store = StudyStore.create(tmp_path / "s.db", protocol, simulated=True, software_version="test")
    model = load_model("paper")
    with pytest.raises(KeyboardInterrupt):
        run_participant(protocol, store, stimuli, "p1", Interrupting(SimulatedObserver(model, protocol), at=3), "test")
    assert [r["order_position"] for r in store.trial_rows()] == [1, 2]
    result = run_participant(protocol, store, stimuli, "p1", SimulatedObserver(model, protocol), "test")
    assert (result.first_position, result.written) == (3, 2)
    rows = store.trial_rows()
    assert [(r["scene"], r["order_position"]) for r in rows] == [(a.scene, a.position) for a in assign(protocol, 0)]
    assert [r["session_id"] for r in rows] == [1, 1, 2, 2]
    outcomes = store.connection.execute("SELECT outcome FROM sessions ORDER BY session_id").fetchall()
    assert outcomes == [("interrupted",), ("finished",)]
    # The answers are those of an uninterrupted session.
    other = StudyStore.create(tmp_path / "t.db", protocol, simulated=True, software_version="test")
    run_participant(protocol, other, stimuli, "p1", SimulatedObserver(model, protocol), "test")
    keys = ("scene", "rating", "rating_rt_s", "answer", "judgment_rt_s")
    assert [[r[k] for k in keys] for r in other.trial_rows()] == [[r[k] for k in keys] for r in rows]
    with pytest.raises(InputError, match="has finished"):
        run_participant(protocol, store, stimuli, "p1", SimulatedObserver(model, protocol), "test")
    store.close()
    other.close()


@pytest.mark.parametrize(
    "error", [RuntimeError("presenter crashed"), InputError("cached stimulus has no left frames"), MemoryError()]
)
def test_a_session_ended_by_any_error_is_marked_interrupted(tmp_path, error):
    """Not only Ctrl-C: a crash mid-session ends the session ``interrupted``, never with outcome NULL."""
    protocol = load_protocol(write_protocol(tmp_path))
    stimuli = StudyStimuli(protocol, stand_in=False)
    store = StudyStore.create(tmp_path / "s.db", protocol, simulated=True, software_version="test")
    model = load_model("paper")
    with pytest.raises(type(error)):
        run_participant(
            protocol, store, stimuli, "p1", Interrupting(SimulatedObserver(model, protocol), 3, error), "test"
        )
    sessions = store.connection.execute("SELECT outcome, ended_utc FROM sessions").fetchall()
    assert [outcome for outcome, _ in sessions] == ["interrupted"] and sessions[0][1] is not None
    assert [r["order_position"] for r in store.trial_rows()] == [1, 2]
    assert store.participant_status("p1") == "active"  # resumable
    store.close()


def test_stand_in_replaces_a_missing_scan_and_says_so(tmp_path):
    datasets = {"Shells": 'phantom = "shells"\nresolution = 10', "Frog": f'path = "{tmp_path}/frog_16x16x8_uint8.raw"'}
    path = write_protocol(
        tmp_path,
        datasets,
        participants=2,
        datasets={"Frog": {"description": "Frog MRI, 16x16x8 uint8", "stand_in_shape": [16, 16, 8]}},
    )
    db = tmp_path / "s.db"
    code, _, err = run_cli("run", path, "--simulate-study", "--data", db)
    assert_one_line_error(code, err)
    assert "scene frog_A, frog_B needs the Frog volume (Frog MRI, 16x16x8 uint8) at" in err and "--stand-in" in err
    assert not db.exists()
    code, out, err = run_cli("run", path, "--simulate-study", "--stand-in", "--data", db)
    assert code == 0, err
    assert "stand-in phantoms for Frog" in out
    store = StudyStore.open(db)
    rows = store.trial_rows()
    store.close()
    for row in rows:
        assert row["stand_in"] == (row["dataset"] == "Frog")
    frog = next(r for r in rows if r["dataset"] == "Frog")
    assert (
        frog["volume_source"].startswith("stand-in: shepp_logan phantom 16x16x8 for the missing")
        and "frog_16x16x8_uint8.raw" in frog["volume_source"]
    )
    assert {r["nearer_probe"] for r in rows if r["scene"] == "frog_A"} == {"red"}  # the stand-in's geometry
    connection = sqlite3.connect(db)
    assert connection.execute("SELECT DISTINCT stand_in_datasets FROM sessions").fetchall() == [('["Frog"]',)]
    connection.close()


def test_stand_in_needs_a_stated_size(tmp_path):
    path = write_protocol(tmp_path, {"Frog": f'path = "{tmp_path}/frog.raw"'})
    code, _, err = run_cli("run", path, "--simulate-study", "--stand-in", "--data", tmp_path / "s.db")
    assert_one_line_error(code, err)
    assert "stand_in_shape" in err


def test_probe_truth_matches_the_ray_march_placement():
    scene = load_scene(ROOT / "protocols" / "scenes" / "shells_B.toml")
    scene = dataclasses.replace(scene, volume={"phantom": "shells", "resolution": 20}, azimuth=37.0, elevation=-20.0)
    prepared = prepare_volume(scene)
    inputs = march_inputs(scene, prepared)
    expected = probe_depth_truth(scene.camera, inputs.probes[0, :3], inputs.probes[1, :3])
    assert probe_truth(scene, prepared.volume) == pytest.approx(expected)


def test_preparing_renders_from_the_loaded_volume_windowed_once_per_scene(tmp_path, monkeypatch):
    """A cold cache loads no volume again: each scene's loaded volume is windowed once, for all its conditions."""
    from renderer import render, stimulus
    from study.design import stimuli as study_stimuli

    path = write_protocol(tmp_path)
    for scene in (tmp_path / "scenes").glob("*.toml"):  # Eq. 2 needs more than a step of these small phantoms
        scene.write_text(scene.read_text() + "\n[thaumatrope]\npenetration = 0.5\n")
    protocol = load_protocol(path)
    loads = Counter()
    loader = study_stimuli.load_scene_volume
    monkeypatch.setattr(study_stimuli, "load_scene_volume", lambda scene: loads.update([scene.name]) or loader(scene))
    prepared = StudyStimuli(protocol, stand_in=False, brightness_override=True)
    assert sum(loads.values()) == 2  # two datasets, each shown by two scenes
    windowed = Counter()
    window = render.prepare_volume

    def counted(scene, volume=None):
        windowed.update([(scene.source, volume is not None)])
        return window(scene, volume)

    monkeypatch.setattr(render, "prepare_volume", counted)
    monkeypatch.setattr(stimulus, "prepare_volume", lambda scene: pytest.fail(f"{scene.name}: volume loaded again"))
    monkeypatch.setattr(render, "load_scene_volume", lambda scene: pytest.fail(f"{scene.name}: volume loaded again"))
    cache = tmp_path / "cache"
    cache.mkdir()
    folders = study_stimuli.prepare_stimuli(prepared, protocol.conditions, cache)
    assert len(folders) == len(protocol.scenes) * len(protocol.conditions) >= 2 * len(protocol.scenes)
    assert windowed == {(scene.scene.source, True): 1 for scene in protocol.scenes}


def test_experiment1_dry_run_puts_red_nearer_in_half_the_scenes():
    stimuli = StudyStimuli(load_protocol(PROTOCOLS / "experiment1.toml"), stand_in=True)
    assert stimuli.stand_in_datasets() == ["Frog", "Chest"]
    nearer = {name: p.nearer_probe for name, p in stimuli.scenes.items()}
    assert Counter(nearer.values()) == {"red": 6, "green": 6} and stimuli.red_nearer_warning() is None
    assert nearer["frog_A"] == nearer["chest_A"] == "red" and nearer["frog_B"] == nearer["chest_B"] == "green"


def test_a_model_file_states_the_parameters(tmp_path):
    model = tmp_path / "sure.toml"
    model.write_text(
        'name = "sure"\n[p_correct]\ntraditional = 1.0\nthaumatrope = 1.0\n'
        "[rating]\ntraditional = [0, 0, 0, 0, 0, 1]\nthaumatrope = [1, 0, 0, 0, 0, 0]\n"
        "[rt]\nrating_median_s = 2.0\nrating_sigma = 0.1\njudgment_median_s = 1.0\njudgment_sigma = 0.1\n"
    )
    path = write_protocol(tmp_path)
    assert run_cli("run", path, "--participant", "p1", "--simulate", model, "--data", tmp_path / "s.db")[0] == 0
    store = StudyStore.open(tmp_path / "s.db")
    rows = store.trial_rows()
    store.close()
    assert all(r["correct"] for r in rows) and all(
        r["rating"] == (5 if r["condition"] == "traditional" else 0) for r in rows
    )
    assert all(1.0 < r["rating_rt_s"] < 3.0 for r in rows) and {r["observer_model"] for r in rows} == {"sure (seed 0)"}


@pytest.mark.parametrize(
    "text, message",
    [
        ("[p_correct]\ntraditional = 1.5\n", "p_correct.traditional: must be a probability"),
        (
            (
                'name = "m"\n[p_correct]\ntraditional = 0.5\nthaumatrope = 0.5\n'
                "[rating]\ntraditional = [0.5, 0.5, 0, 0, 0, 0.5]\n"
            ),
            "probabilities must sum to 1",
        ),
        (
            (
                "[p_correct]\nstatic = 0.5\n[rating]\nstatic = [1, 0, 0, 0, 0, 0]\n"
                "[rt]\nrating_median_s = 1\nrating_sigma = 1\njudgment_median_s = 1\njudgment_sigma = 1\n"
            ),
            "states nothing for condition 'traditional'",
        ),
        ("mood = 1\n", "unknown field(s) mood"),
    ],
)
def test_bad_model_file(tmp_path, text, message):
    model = tmp_path / "m.toml"
    model.write_text(text)
    code, _, err = run_cli(
        "run", write_protocol(tmp_path), "--participant", "p1", "--simulate", model, "--data", tmp_path / "s.db"
    )
    assert_one_line_error(code, err)
    assert message in err and not (tmp_path / "s.db").exists()


def test_unknown_model_and_person_without_presenter(tmp_path):
    path = write_protocol(tmp_path)
    code, _, err = run_cli("run", path, "--participant", "p1", "--simulate", "optimist", "--data", tmp_path / "s.db")
    assert_one_line_error(code, err)
    assert "neither a preset (paper, null)" in err
    code, _, err = run_cli("run", path, "--participant", "p1", "--data", tmp_path / "s.db")
    assert_one_line_error(code, err)
    assert "window presenter" in err


def test_simulation_seed_changes_answers_and_nothing_else(tmp_path):
    path = write_protocol(tmp_path, participants=2)
    results = []
    for seed in (0, 0, 1):
        db = tmp_path / f"s{len(results)}.db"
        assert run_cli("run", path, "--simulate-study", "--simulate-seed", seed, "--data", db)[0] == 0
        store = StudyStore.open(db)
        results.append(store.trial_rows())
        store.close()
    answers = [[(r["rating"], r["rating_rt_s"], r["answer"]) for r in rows] for rows in results]
    design = [[(r["scene"], r["condition"], r["order_position"]) for r in rows] for rows in results]
    assert answers[0] == answers[1] != answers[2] and design[0] == design[1] == design[2]


def test_a_person_responder_fills_the_display_columns(tmp_path):
    protocol = load_protocol(write_protocol(tmp_path))
    stimuli = StudyStimuli(protocol, stand_in=False)
    store = StudyStore.create(tmp_path / "people.db", protocol, simulated=False, software_version="test")
    run_participant(protocol, store, stimuli, "P01", Person(), "test")
    rows = store.trial_rows()
    assert [r["rating"] for r in rows] == [3] * 4 and {r["answer"] for r in rows} == {"green"}
    assert [r["correct"] for r in rows] == [r["nearer_probe"] == "green" for r in rows]
    assert all(not r["simulated"] and r["observer_model"] is None and r["refresh_hz"] == 119.8 for r in rows)
    assert {r["display_check"] for r in rows} == {"PASSED (refresh overridden at 4.9 Hz)"}
    with pytest.raises(InputError, match="simulated participants and people never share"):
        run_participant(protocol, store, stimuli, "P02", SimulatedObserver(load_model("paper"), protocol), "test")
    with pytest.raises(InputError, match="judgment key 'x' is neither 'r' nor 'g'"):
        run_participant(protocol, store, stimuli, "P03", Person(judgment_key="x"), "test")
    assert len(store.trial_rows()) == 4
    store.close()
