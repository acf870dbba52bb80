"""Probes that always have a correct answer: the probe rules as render, stimulus and plan apply
them, and the systematic search of place-probes."""

from __future__ import annotations

import dataclasses
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
from helpers import build

from renderer.probe_rules import MAX_SEPARATION, probe_problems, probe_view
from renderer.probes import suggest_probes
from thaumatrope.cli import main

ROOT = Path(__file__).resolve().parents[1]
#: Only the steel insert of the machined part is visible: a sparse, "bone only" setting.
SPARSE_TRANSFER = {
    "preintegrated": True,
    "points": [[0, 1, 1, 1, 0], [0.8, 1, 1, 1, 0], [0.9, 1, 1, 0.9, 0.3], [1, 1, 1, 0.9, 0.3]],
}


def phantom_document(name: str = "shepp_logan_A", resolution: int = 48) -> dict:
    """A shipped phantom scene at a small resolution (the display's 1024x768, as shipped)."""
    text = (
        (ROOT / "protocols" / "scenes" / f"{name}.toml")
        .read_text()
        .replace("resolution = 128", f"resolution = {resolution}")
    )
    return tomllib.loads(text)


def with_probes(document: dict, red_world: np.ndarray, green_world: np.ndarray) -> dict:
    """The document with probes at these world points (converted to volume coordinates)."""
    _, _, inputs = build(document)
    w2t = inputs.world_to_texture
    to_volume = lambda p: (w2t[:3, :3] @ p + w2t[:3, 3]).tolist()
    return {**document, "probes": {"red": to_volume(red_world), "green": to_volume(green_world), "radius": 0.012}}


def problems_of(document: dict) -> list[str]:
    scene, prepared, _ = build(document)
    return probe_problems(probe_view(scene, prepared))


@pytest.fixture(scope="module")
def base():
    """The small Shepp-Logan scene, its camera and its (valid) shipped probe centres in world space."""
    document = phantom_document()
    scene, prepared, inputs = build(document)
    assert probe_problems(probe_view(scene, prepared)) == []  # the shipped placement passes
    return document, scene.camera, inputs.probes[:, :3].copy(), inputs.texture_to_world


def at_volume(t2w: np.ndarray, point) -> np.ndarray:
    """World position of a point in volume coordinates."""
    return t2w[:3, :3] @ np.asarray(point, dtype=np.float64) + t2w[:3, 3]


def test_tied_probes_are_refused(base):
    document, _, (red, _), _ = base
    problems = problems_of(with_probes(document, red, red + [0.0, 8.0, 0.0]))  # straight above: the same depth
    assert len(problems) == 1 and problems[0].startswith("red and green probes: tied on screen: "), problems
    assert " px, " in problems[0] and "arcmin" in problems[0] and "move one along the viewing axis" in problems[0]


def test_probes_in_empty_space_are_refused(base):
    document, _, (_, green), t2w = base
    # air in a corner of the box
    problems = problems_of(with_probes(document, at_volume(t2w, [0.03, 0.03, 0.03]), green))
    assert any(p.startswith("red probe: embedded: ") for p in problems)
    assert not any(p.startswith("green probe: embedded") for p in problems)


def test_probes_behind_opaque_material_are_refused(base):
    """Painted at full colour over what lies in front, they would contradict occlusion."""
    document = base[0]
    opaque = {**document, "transfer_function": {"points": [[0, 1, 1, 1, 0], [0.05, 1, 1, 1, 1], [1, 1, 1, 1, 1]]}}
    problems = problems_of(opaque)
    for name in ("red", "green"):
        for eye in ("left", "right"):
            assert any(p.startswith(f"{name} probe: occlusion: in the {eye} eye") for p in problems), problems


def test_overlapping_probes_are_refused(base):
    document, _, (red, _), _ = base
    problems = problems_of(with_probes(document, red, red - [0.0, 0.0, 9.0]))  # 9 mm straight behind
    assert {p.split(" their")[0] for p in problems if "apart on screen" in p} == {
        f"red and green probes: apart on screen: in the {eye} eye" for eye in ("left", "right")
    }


@pytest.mark.parametrize("command", ["render", "stimulus"])
def test_render_and_stimulus_refuse_with_every_problem_in_one_line(base, tmp_path, capsys, command):
    """Both probes in air at the same depth: one error, exit 2, naming each problem; nothing written."""
    document, _, _, t2w = base
    text = (
        (ROOT / "protocols" / "scenes" / "shepp_logan_A.toml")
        .read_text()
        .replace("resolution = 128", "resolution = 48")
    )
    red = at_volume(t2w, [0.03, 0.03, 0.03])
    moved = with_probes(document, red, red + [0.0, 8.0, 0.0])
    fmt = lambda v: "[" + ", ".join(f"{x:.4f}" for x in v) + "]"
    text = (
        text.split("[probes]")[0]
        + f"[probes]\nred = {fmt(moved['probes']['red'])}\ngreen = {fmt(moved['probes']['green'])}\nradius = 0.012\n"
    )
    scene = tmp_path / "scene.toml"
    scene.write_text(text)
    args = [command, str(scene), "--out", str(tmp_path / "out")]
    code = main(args + (["--condition", "static", "--cache", str(tmp_path / "cache")] if command == "stimulus" else []))
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        code == 2 and len(err) == 1 and err[0].startswith(f"thaumatrope: error: {scene}: [probes]: 3 probe problems: ")
    ), err
    for part in ("tied on screen", "red probe: embedded: ", "green probe: embedded: ", "place-probes"):
        assert part in err[0]
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()


def test_plan_refuses_a_protocol_with_a_tied_scene(tmp_path, capsys):
    """Every scene is checked; the error names the scene file and the problem."""
    (tmp_path / "scenes").mkdir()
    for name in ("shells_A", "shells_B", "machined_part_A", "machined_part_B"):
        text = (
            (ROOT / "protocols" / "scenes" / f"{name}.toml").read_text().replace("resolution = 128", "resolution = 48")
        )
        (tmp_path / "scenes" / f"{name}.toml").write_text(text)
    shutil.copy(ROOT / "protocols" / "demo.toml", tmp_path / "demo.toml")
    assert main(["plan", str(tmp_path / "demo.toml")]) == 0
    capsys.readouterr()
    broken = tmp_path / "scenes" / "shells_B.toml"
    probes = tomllib.loads(broken.read_text())["probes"]
    red = probes["red"]
    broken.write_text(
        broken.read_text().split("[probes]")[0] + f"[probes]\nred = {red}\ngreen = {[red[0], red[1] + 0.04, red[2]]}\n"
    )
    code = main(["plan", str(tmp_path / "demo.toml")])
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert code == 2 and len(err) == 1 and f"{broken}: red and green probes" in err[0], err
    assert captured.out == ""  # refused before the design is printed


@pytest.fixture(scope="module")
def sparse():
    """The machined part with only its steel insert visible: a thin skin of it is the only place a
    probe is both embedded and seen (the coarse lattice finds no pair at seed 0), and the
    search's placements in either depth order."""
    document = {**phantom_document("machined_part_A"), "transfer_function": SPARSE_TRANSFER}
    document.pop("shading", None)
    scene, prepared, _ = build(document)
    view = probe_view(scene, prepared)
    return scene, view, {order: suggest_probes(view, order) for order in (True, False)}


@pytest.mark.parametrize("red_nearer", [True, False])
def test_place_probes_succeeds_on_a_sparse_setting(sparse, red_nearer):
    scene, view, found = sparse
    found = found[red_nearer]
    t2w = view.texture_to_world
    centres = np.array([t2w[:3, :3] @ p + t2w[:3, 3] for p in (found.red, found.green)])
    placed = dataclasses.replace(view, probes=np.column_stack([centres, np.full(2, 0.012 * scene.volume_width_mm)]))
    assert probe_problems(placed) == []
    assert np.linalg.norm(centres[0] - centres[1]) < MAX_SEPARATION * scene.volume_width_mm
    eye_z = scene.camera.eye_position("cyclopean")[2]
    assert (eye_z - centres[0, 2] < eye_z - centres[1, 2]) == red_nearer
    report = "\n".join(found.report())
    assert "valid pairs" in report and "rejected:" in report and "not embedded in material" in report


def test_place_probes_gives_different_scans_different_answers(sparse):
    """Seed 0 on two unrelated volumes of the same lattice: two placements."""
    other_scene, other, _ = build(phantom_document("shepp_logan_A"))
    b = suggest_probes(probe_view(other_scene, other), True, seed=0)
    assert np.abs(sparse[2][True].red - b.red).max() > 0.02


def test_place_probes_cli_reports_the_search(tmp_path, capsys):
    text = (
        (ROOT / "protocols" / "scenes" / "machined_part_A.toml")
        .read_text()
        .replace("resolution = 128", "resolution = 48")
    )
    scene = tmp_path / "part.toml"
    scene.write_text(text)
    assert main(["place-probes", str(scene), "--green-nearer"]) == 0
    out = capsys.readouterr().out
    printed = tomllib.loads(out)
    assert set(printed) == {"probes"} and len(printed["probes"]["red"]) == 3
    assert "# searched" in out and "# rejected:" in out and "# chosen: on-screen disparity difference" in out
