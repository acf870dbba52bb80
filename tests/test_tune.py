"""``thaumatrope tune`` (renderer/tune.py): the choice, its error estimate, the record and the warning.

References are independent of the caster: a homogeneous slab's closed form, and the float64
NumPy march (``renderer.reference``) on the Marschner-Lobb phantom.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import warnings as warnings_module
from pathlib import Path

import numpy as np
import pytest
from helpers import save_volume

from data_schema import validate
from renderer.reference import ray_intervals
from renderer.render import prepare_volume
from renderer.scene import load_scene, scene_from_dict
from renderer.stimulus import cue_opacity_scale
from renderer.tune import (
    DEFAULT_ERROR,
    STEPS,
    Estimate,
    Sampling,
    caster_images,
    choose,
    measure,
    part_inputs,
    ray_sample,
    reference_rays,
    sampling_warning,
    squared_errors,
    tune,
    write_choice,
)
from thaumatrope.cli import build_parser, main
from thaumatrope.errors import InputError

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "protocols" / "scenes"
#: One line of candidates, along which each finer step costs more.
LINE = [Sampling(step, False, 4096, 0.99) for step in STEPS]


def by_step(measurements):
    """The measurements with the cost of their steps (samples per ray go as 1 / step) in place of
    their times: the tests check the choice and its errors, not this machine's timings."""
    for m in measurements:
        m.ms = 1.0 / m.sampling.step
    return measurements


def small(scene, width: int, height: int):
    """The scene at ``width`` x ``height`` pixels."""
    return dataclasses.replace(scene, camera=dataclasses.replace(scene.camera, width_px=width, height_px=height))


def test_ray_sample_puts_one_ray_in_every_cell():
    pixels = ray_sample(64, 48, 192, seed=3)
    assert len(pixels) == len(set(pixels.tolist())) == 16 * 12
    rows, columns = pixels // 64, pixels % 64
    cells = set(zip((rows // 4).tolist(), (columns // 4).tolist()))
    assert len(cells) == 192  # every 4x4 cell of the 16 x 12 grid holds one ray
    assert ray_sample(8, 6, 1000).tolist() == list(range(48))


def test_estimate_interval_covers_the_true_rmse_at_its_confidence():
    rng = np.random.default_rng(1)
    true_mse = 2.0  # squared errors drawn from an exponential of mean 2: skewed, as pixel errors are
    estimates = [Estimate.of(rng.exponential(true_mse, 800)) for _ in range(400)]
    hits = sum(e.low <= np.sqrt(true_mse) <= e.high for e in estimates)
    assert 0.92 <= hits / len(estimates) <= 0.98


# A homogeneous slab: every voxel 0.5, one colour and opacity per reference step, no shading.
SLAB_COLOUR = np.array([1.0, 0.7, 0.4])
SLAB_ALPHA = 0.03


def slab_scene(tmp_path: Path, width: int = 64, height: int = 48):
    path = save_volume(tmp_path / "slab.npz", np.full((12, 40, 40), 0.5, np.float32))
    document = {
        "volume": {"path": str(path)},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "transfer_function": {"points": [[0.0, *SLAB_COLOUR, SLAB_ALPHA], [1.0, *SLAB_COLOUR, SLAB_ALPHA]]},
        "render": {"width": width, "height": height},
        "view": {"azimuth": 35, "elevation": 50},
        "thaumatrope": {"penetration": 0.1},
    }
    return scene_from_dict(document, source=tmp_path / "slab.toml")


def slab_closed_form(scene, prepared, pixels: np.ndarray) -> dict[str, np.ndarray]:
    """Content and cue of the slab in closed form: over a chord of length L, transmittance
    (1 - a)^(L / d0) and colour c (1 - transmittance); the cue with a scaled by Eq. 2's beta."""
    inputs = part_inputs(scene, prepared)
    beta = cue_opacity_scale(scene, prepared).beta
    origin, directions = scene.camera.pixel_rays("left")
    directions = directions.reshape(-1, 3)[pixels]
    _, _, t_box, _, t_exit, _, _ = ray_intervals(inputs["content"], origin, directions)
    chord = np.where(np.isfinite(t_box) & (t_exit > t_box), t_exit - t_box, 0.0)
    voxel_mm = inputs["content"].step_mm / scene.step
    out = {}
    for part, alpha in (("content", SLAB_ALPHA), ("cue", min(1.0, beta * SLAB_ALPHA))):
        transmittance = (1.0 - alpha) ** (chord / (scene.opacity_unit_distance * voxel_mm))
        out[part] = np.concatenate(
            [SLAB_COLOUR * (1.0 - transmittance)[:, None], (1.0 - transmittance)[:, None]], axis=1
        )
    return out


def full_image_rmse(scene, prepared, caster, sampling: Sampling, reference: dict[str, np.ndarray]) -> dict[str, float]:
    """A sampling's displayed error over every pixel (the keys from the whole images)."""
    applied = sampling.applied(scene)
    images = caster_images(applied, part_inputs(applied, prepared), caster, "left")
    flat = {part: image.reshape(-1, 4).astype(np.float64) for part, image in images.items()}
    return {part: float(np.sqrt(sq.mean())) for part, sq in squared_errors(flat, reference, scene).items()}


def test_slab_closed_form_agrees_with_the_float64_reference(tmp_path):
    scene = slab_scene(tmp_path, 32, 24)
    prepared = prepare_volume(scene)
    pixels = ray_sample(32, 24, 10**6)
    exact = slab_closed_form(scene, prepared, pixels)
    fine = reference_rays(scene, prepared, pixels, "left")
    assert exact["content"][:, 3].max() > 0.3  # the slab is seen, at a range of chord lengths
    for part in exact:  # rays that graze an edge, shorter than a few reference steps, may miss a sample
        difference = np.abs(fine[part] - exact[part])
        assert np.quantile(difference, 0.98) < 0.01 and difference.mean() < 0.003


def test_slab_choice_meets_the_target_and_the_next_cheaper_does_not(tmp_path, caster):
    scene = slab_scene(tmp_path)
    prepared = prepare_volume(scene)
    every = np.arange(64 * 48)
    pixels = ray_sample(64, 48, 768, seed=5)
    measurements = measure(scene, prepared, caster, LINE, pixels, slab_closed_form(scene, prepared, pixels), rounds=1)
    chosen, cheaper = choose(by_step(measurements), DEFAULT_ERROR)
    assert chosen is not None and cheaper is not None
    full = slab_closed_form(scene, prepared, every)
    assert max(full_image_rmse(scene, prepared, caster, chosen.sampling, full).values()) <= DEFAULT_ERROR
    assert max(full_image_rmse(scene, prepared, caster, cheaper.sampling, full).values()) > DEFAULT_ERROR


@pytest.fixture(scope="module")
def lobb():
    """The shipped Marschner-Lobb scene A at 64x48, its volume and the float64 reference of every pixel."""
    scene = small(load_scene(SCENES / "marschner_lobb_A.toml"), 64, 48)
    prepared = prepare_volume(scene)
    return scene, prepared, reference_rays(scene, prepared, np.arange(64 * 48), "left")


def test_marschner_lobb_choice_meets_the_target_and_the_next_cheaper_does_not(lobb, caster):
    scene, prepared, full = lobb
    pixels = ray_sample(64, 48, 1024, seed=2)
    reference = {part: rays[pixels] for part, rays in full.items()}
    target = 6.0  # the 41^3 lattice aliases: at 64x48 no step of this line meets the default 2 codes for the cue
    chosen, cheaper = choose(by_step(measure(scene, prepared, caster, LINE, pixels, reference, rounds=1)), target)
    assert chosen is not None and cheaper is not None
    assert max(full_image_rmse(scene, prepared, caster, chosen.sampling, full).values()) <= target
    assert max(full_image_rmse(scene, prepared, caster, cheaper.sampling, full).values()) > target


@pytest.mark.parametrize("sampling", [Sampling(1.0, True, 256, 0.99), Sampling(0.5, False, 4096, 0.99)])
def test_ray_sample_estimate_agrees_with_the_full_image(lobb, caster, sampling):
    scene, prepared, full = lobb
    whole = full_image_rmse(scene, prepared, caster, sampling, full)
    pixels = ray_sample(64, 48, 768, seed=7)
    applied = sampling.applied(scene)
    images = caster_images(applied, part_inputs(applied, prepared), caster, "left")
    flat = {part: image.reshape(-1, 4)[pixels].astype(np.float64) for part, image in images.items()}
    reference = {part: rays[pixels] for part, rays in full.items()}
    for part, squared in squared_errors(flat, reference, scene).items():
        estimate = Estimate.of(squared)
        assert estimate.low <= whole[part] <= estimate.high, (part, estimate, whole[part])
        assert estimate.high - estimate.low < estimate.rmse  # an interval that says something


@pytest.fixture(scope="module")
def tuned_slab(tmp_path_factory, caster):
    """A slab scene file tuned with --write over one line of candidates: (scene path, result)."""
    folder = tmp_path_factory.mktemp("tuned")
    scene = slab_scene(folder)
    path = folder / "slab.toml"
    path.write_text(
        '# a slab\n[volume]\npath = "slab.npz"  # beside the scene\n\n[window]\nmode = "fixed"\nlow = 0.0\nhigh = '
        '1.0\n\n'
        "[transfer_function]\npoints = [[0.0, 1.0, 0.7, 0.4, 0.03], [1.0, 1.0, 0.7, 0.4, 0.03]]\n\n"
        "[render]\nwidth = 64\nheight = 48\n\n[view]\nazimuth = 35\nelevation = 50\n\n[thaumatrope]\npenetration = "
        "0.1\n"
    )
    scene = load_scene(path)
    result = tune(scene, caster, rays=512, samplings=LINE, rounds=1)
    record = result.record()
    validate(record, "tune", "tune record")
    (folder / "slab.tune.json").write_text(json.dumps(record))
    write_choice(path, result.chosen.sampling, "slab.tune.json", result.target)
    return path, result


def test_write_keeps_comments_and_order_and_names_the_record(tuned_slab):
    path, result = tuned_slab
    text = path.read_text()
    assert text.startswith('# a slab\n[volume]\npath = "slab.npz"  # beside the scene\n')
    assert text.index("[window]") < text.index("[transfer_function]") < text.index("[render]") < text.index("[view]")
    scene = load_scene(path)
    assert Sampling.of(scene) == result.chosen.sampling
    assert scene.tuning == path.with_name("slab.tune.json")
    assert sampling_warning(scene) is None


def test_sampling_warning_names_the_fix(tuned_slab):
    path, result = tuned_slab
    scene = load_scene(path)
    failing = next(m for m in result.measurements if not m.meets(result.target))
    note = sampling_warning(failing.sampling.applied(scene))
    assert "misses the target" in note and f"thaumatrope tune {path} --write" in note
    record = json.loads(scene.tuning.read_text())
    costly = next(
        row for row in record["candidates"] if row["meets_target"] and row["step"] != result.chosen.sampling.step
    )
    chosen_row = next(row for row in record["candidates"] if row["step"] == result.chosen.sampling.step)
    costly["ms"] = 3 * chosen_row["ms"]
    scene.tuning.write_text(json.dumps(record))
    expensive = Sampling(costly["step"], costly["preintegrated"], costly["table_size"], costly["termination"])
    assert "costs 3.0x the tuned choice" in sampling_warning(expensive.applied(scene))
    assert "was not measured" in sampling_warning(Sampling(0.3, False, 4096, 0.99).applied(scene))
    changed = dataclasses.replace(scene, azimuth=10.0)
    assert "changed since its sampling was tuned" in sampling_warning(changed)
    assert sampling_warning(dataclasses.replace(scene, tuning=None)) is None


def test_tune_refuses_bad_input_in_one_line(tmp_path, capsys):
    assert main(["tune", str(tmp_path / "none.toml"), "--out", str(tmp_path)]) == 2
    assert main(["tune", str(SCENES / "shells_A.toml"), "--size", "64by48"]) == 2
    assert main(["tune", str(SCENES / "shells_A.toml"), "--error", "0"]) == 2
    assert main(["tune", str(SCENES / "shells_A.toml"), "--seed", "-1"]) == 2
    assert main(["tune", str(SCENES / "shells_A.toml"), "--size", "100000x48"]) == 2  # over the GL's image sides
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 5 and all(line.startswith("thaumatrope: error: ") for line in lines)


SHIPPED = sorted(SCENES.glob("*.toml"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_every_tuned_study_scene_stays_within_its_target(path, caster):
    """Every ray of a small image (another size, so other rays, than the tuning's), the scene's
    own sampling: the displayed error of content and cue within the record's target."""
    scene = load_scene(path)
    if scene.tuning is None:
        assert "keeps the renderer's defaults" in path.read_text()  # untuned only with its reason
        return
    record = json.loads(scene.tuning.read_text())
    assert record["chosen"] == dataclasses.asdict(Sampling.of(scene))
    scene = small(scene, 64, 48)
    prepared = prepare_volume(scene)
    pixels = np.arange(64 * 48)
    reference = reference_rays(scene, prepared, pixels, "left")
    (measurement,) = measure(scene, prepared, caster, [Sampling.of(scene)], pixels, reference, rounds=0)
    for part, estimate in measurement.errors.items():
        assert estimate.rmse <= record["target_rmse"], (part, estimate)


def test_schema_and_shipped_records_agree():
    for record_path in SCENES.glob("*.tune.json"):
        validate(json.loads(record_path.read_text()), "tune", str(record_path))


def test_tune_command_prints_the_choice_and_writes_chart_record_and_scene(tmp_path, capsys):
    slab_scene(tmp_path)  # writes slab.npz
    path = tmp_path / "slab.toml"
    path.write_text(
        '# slab\n[volume]\npath = "slab.npz"\n\n[transfer_function]\n'
        "points = [[0.0, 1.0, 0.7, 0.4, 0.03], [1.0, 1.0, 0.7, 0.4, 0.03]]  # constant\n\n"
        '[window]\nmode = "fixed"\nlow = 0.0\nhigh = 1.0\n\n[view]\nazimuth = 35\nelevation = 50\n\n'
        "[thaumatrope]\npenetration = 0.1\n"
    )
    assert main(["tune", str(path), "--size", "48x36", "--rays", "256", "--out", str(tmp_path / "out"), "--write"]) == 0
    out = capsys.readouterr().out
    assert "chosen:" in out and "next cheaper:" in out and "8-bit floor:" in out
    assert (tmp_path / "out" / "tune_slab.png").stat().st_size > 0
    record = json.loads((tmp_path / "out" / "tune_slab.json").read_text())
    validate(record, "tune", "tune_slab.json")
    scene = load_scene(path)
    assert dataclasses.asdict(Sampling.of(scene)) == record["chosen"] and scene.tuning.exists()
    assert "points = [[0.0, 1.0, 0.7, 0.4, 0.03], [1.0, 1.0, 0.7, 0.4, 0.03]]  # constant" in path.read_text()


def test_stimulus_warns_when_the_scene_misses_its_tuned_target(tuned_slab, tmp_path, capsys):
    path, result = tuned_slab
    failing = next(m for m in result.measurements if not m.meets(result.target))
    copy = path.with_name("slab_coarse.toml")
    copy.write_text(path.read_text())
    write_choice(copy, failing.sampling, "slab.tune.json", result.target)
    (tmp_path / "out").mkdir()
    code = main(
        [
            "stimulus",
            str(copy),
            "--condition",
            "traditional",
            "--out",
            str(tmp_path / "out"),
            "--cache",
            str(tmp_path / "cache"),
        ]
    )
    assert code == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if "misses the target" in line]
    assert len(warnings) == 1 and f"thaumatrope tune {copy} --write" in warnings[0]


def test_prepare_warns_when_a_scene_misses_its_tuned_target(tmp_path, capsys, monkeypatch):
    """Two shipped scenes whose records say their sampling misses the target: prepare names both and the fix."""
    scenes = []
    for setting in ("A", "B"):
        name = f"shells_{setting}"
        shutil.copy(SCENES / f"{name}.toml", tmp_path)
        record = json.loads((SCENES / f"{name}.tune.json").read_text())
        for row in record["candidates"]:
            row["meets_target"] = False
        (tmp_path / f"{name}.tune.json").write_text(json.dumps(record))
        scenes.append(f'"{tmp_path / name}.toml"')
    protocol = tmp_path / "p.toml"
    protocol.write_text(
        f'name = "p"\ntitle = "Missed"\nseed = 1\nparticipants = 2\nconditions = ["traditional", "thaumatrope"]\n'
        f'scenes = [{", ".join(scenes)}]\ninstructions = "Look."\n'
        '[responses]\nrating_keys = ["0", "1", "2", "3", "4", "5"]\nred_key = "r"\ngreen_key = "g"\n'
        "[timing]\nfixation_s = 0.5\nmax_viewing_s = 10.0\n"
    )
    monkeypatch.setenv("THAUMATROPE_CACHE", str(tmp_path / "cache"))
    # small: brightness may then be refused, after the warnings (which the command line then drops
    # before its error line): the handler itself is run, its warnings caught
    args = build_parser().parse_args(["prepare", str(protocol), "--stimulus-size", "64x48"])
    with warnings_module.catch_warnings(record=True) as caught:
        warnings_module.simplefilter("always")
        try:
            args.handler(args)
        except InputError:
            pass
    warnings = [str(w.message) for w in caught if "misses the target" in str(w.message)]
    assert len(warnings) == 2 and all(f"thaumatrope tune {tmp_path}" in w and "--write" in w for w in warnings), (
        warnings
    )
