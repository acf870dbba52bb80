"""``thaumatrope tune`` (renderer/tune.py): the final frames it judges, the choice, its error estimate, the record
and the warnings.

References are independent of the caster: a homogeneous slab's closed form, and the float64
NumPy march (``renderer.reference``) on the Marschner-Lobb phantom; the frames tune makes on
patches are checked against the frames ``renderer.stimulus`` shows.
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
from renderer.camera import EYES
from renderer.reference import ray_intervals, render_reference_pixels
from renderer.render import prepare_volume
from renderer.scene import load_scene, scene_from_dict
from renderer.stimulus import FOREGROUND_OPACITY, build_stimulus, cue_opacity_scale
from renderer.thaumatrope import dimming_factor, dimming_sums, feature_row_pattern, log_average, luminance
from renderer.tune import (
    DEFAULT_ERROR,
    REFERENCE_STEP,
    STEPS,
    Estimate,
    Levels,
    Patches,
    Sampling,
    caster_images,
    choose,
    displayed_frames,
    masks_of,
    measure,
    object_regions,
    part_inputs,
    patch_errors,
    patches_for,
    place_patches,
    pooled,
    reference_patches,
    reference_sampling,
    sampling_warning,
    stimulus_levels,
    truth_of,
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


def test_patches_lie_in_the_image_over_the_object_one_per_cell():
    region = (slice(10, 40), slice(20, 90))
    patches = place_patches(region, 100, 60, 12, 16, 4, seed=3)
    count = len(patches.tops)
    assert patches.rows == patches.columns == 24 and 12 <= count <= 16  # whole grid rows: at least as asked
    assert patches.tops.min() >= 10 - 4 and patches.tops.max() + 24 <= 40 + 4
    assert patches.lefts.min() >= 20 - 4 and patches.lefts.max() + 24 <= 90 + 4
    corners = set(zip(patches.tops.tolist(), patches.lefts.tolist()))
    assert len(corners) == count  # one per cell: no two alike
    pixels = patches.pixels(100).reshape(count, 24, 24)
    assert pixels[0, 0, 0] == patches.tops[0] * 100 + patches.lefts[0] and pixels[0, 1, 2] == pixels[0, 0, 0] + 102
    image = np.arange(6000.0).reshape(60, 100, 1)
    np.testing.assert_array_equal(patches.cut(image).ravel(), pixels.ravel())
    edge = place_patches((slice(0, 60), slice(0, 100)), 100, 60, 40, 16, 4, seed=1)
    assert edge.tops.max() <= 60 - 24 and edge.lefts.max() <= 100 - 24


def test_estimate_interval_covers_the_true_rmse_at_its_confidence():
    """Patches whose pixels share an error level (correlated within a patch), and whose
    scored pixels vary: the ratio estimator's interval covers the population's RMSE."""
    rng = np.random.default_rng(1)
    population_levels = rng.exponential(2.0, 20000)
    population_counts = rng.integers(0, 257, 20000)
    true_mse = (population_levels * population_counts).sum() / population_counts.sum()
    hits = 0
    for _ in range(400):
        chosen = rng.integers(0, 20000, 32)
        counts = population_counts[chosen]
        sums = rng.gamma(np.maximum(counts, 1), population_levels[chosen]) * (counts > 0)  # n exponential draws
        e = Estimate.of(sums, counts)
        hits += e.low <= np.sqrt(true_mse) <= e.high
    assert 0.91 <= hits / 400 <= 0.985


@pytest.fixture(scope="module")
def lobb():
    """The shipped Marschner-Lobb scene A at 96x72 without probes, the paper's levels, and its volume."""
    scene = small(load_scene(SCENES / "marschner_lobb_A.toml"), 96, 72)
    scene = dataclasses.replace(scene, probes=None)
    scene = dataclasses.replace(scene, pipeline=dataclasses.replace(scene.pipeline, brightness="paper"))
    return scene, prepare_volume(scene)


def full_image_levels(content: dict, cue: dict, scene, brightness: dict) -> Levels:
    """The levels the stimulus takes from whole images of both eyes: Eq. 3's log-average over the
    foreground, the dimming factor of the masks (``renderer.thaumatrope``, whole images)."""
    settings = scene.pipeline
    rgb = {eye: np.clip(content[eye][..., :3], 0, 1) for eye in EYES}
    cue_rgb = {eye: np.clip(cue[eye][..., :3], 0, 1) for eye in EYES}
    sums = [
        dimming_sums(masks_of(cue_rgb[eye][None], settings)[0], luminance(cue_rgb[eye]), luminance(rgb[eye]))
        for eye in EYES
    ]
    pixels = np.concatenate([rgb[eye].reshape(-1, 3) for eye in EYES])[:, None]
    region = np.concatenate([(content[eye][..., 3] > FOREGROUND_OPACITY).ravel() for eye in EYES])[:, None]
    key = log_average(pixels, region, settings.log_delta)
    return Levels(key, dimming_factor(sum(s[0] for s in sums), sum(s[1] for s in sums)), **brightness)


def whole(image: np.ndarray) -> Patches:
    """The whole image as one patch with no margin."""
    return Patches(np.array([0]), np.array([0]), image.shape[0], image.shape[1], 0)


def test_patch_frames_are_the_stimulus_frames(lobb, caster):
    """tune's frames on patches (mask from the patch and its margin, levels given) equal the
    frames ``build_stimulus`` shows, pixel for pixel, static and both thaumatrope frames."""
    scene, prepared = lobb
    brightness = stimulus_levels(scene, caster, prepared)
    stimuli = {c: build_stimulus(scene, c, caster, prepared) for c in ("static", "thaumatrope")}
    inputs = part_inputs(scene, prepared)
    images = {eye: caster_images(scene, inputs, caster, eye) for eye in EYES}
    levels = full_image_levels({e: images[e]["content"] for e in EYES}, {e: images[e]["cue"] for e in EYES}, scene,
                               brightness)
    height = scene.camera.height_px
    pattern = feature_row_pattern(height, scene.pipeline.period, scene.pipeline.feature_rows)
    for eye in EYES:
        patches = place_patches((slice(0, height), slice(0, scene.camera.width_px)), scene.camera.width_px, height,
                                6, 16, 4, seed=4)
        content, cue = (patches.cut(images[eye][part]).astype(np.float64) for part in ("content", "cue"))
        shown = displayed_frames(content, cue, levels, scene.pipeline, patches.inner)
        for number, (top, left) in enumerate(zip(patches.tops + 4, patches.lefts + 4)):
            window = (slice(top, top + 16), slice(left, left + 16))
            static = 255 * stimuli["static"].frames[eye][0][window]
            np.testing.assert_allclose(shown["static"][number], static, atol=0.05)
            first, second = (255 * frame[window] for frame in stimuli["thaumatrope"].frames[eye])
            feature_first = pattern[window[0]][:, None, None]
            np.testing.assert_allclose(shown["thaumatrope"][number, ..., 1], np.where(feature_first, first, second),
                                       atol=0.05)
            np.testing.assert_allclose(shown["thaumatrope"][number, ..., 0], np.where(feature_first, second, first),
                                       atol=0.05)
        assert shown["static"].std() > 10  # frames with structure: the mask is not trivial here


def full_image_errors(scene, prepared, caster, sampling: Sampling, exact: dict, scored: dict, levels: Levels):
    """A sampling's displayed error per part over every object pixel of both whole images."""
    applied = sampling.applied(scene)
    inputs = part_inputs(applied, prepared)
    per_eye = []
    for eye in EYES:
        images = caster_images(applied, inputs, caster, eye)
        patch = whole(images["content"])
        shown = displayed_frames(*(images[p][None].astype(np.float64) for p in ("content", "cue")), levels,
                                 scene.pipeline, patch.inner)
        per_eye.append(patch_errors(shown, exact[eye], scored[eye]))
    return {part: e.rmse for part, e in pooled(per_eye, 0.95).items()}


def test_marschner_lobb_choice_meets_the_target_on_the_whole_frames_and_the_next_cheaper_does_not(lobb, caster):
    """Chosen on patches of the float64 reference; checked on every object pixel of both
    whole images, every part, against the float64 reference of the whole images."""
    scene, prepared = lobb
    brightness = stimulus_levels(scene, caster, prepared)
    width, height = scene.camera.width_px, scene.camera.height_px
    regions = {eye: (slice(0, height), slice(0, width)) for eye in EYES}
    truth, levels = truth_of(scene, prepared, patches_for(scene, regions, 1024, 0), brightness)
    target = 5.0  # the 41^3 lattice aliases: at this size only 1/8 voxel meets 2 codes in the masked parts
    line = [Sampling(step, True, 256, 0.99) for step in STEPS]  # post-classified, no step meets 5 here
    chosen, cheaper = choose(by_step(measure(scene, prepared, caster, line, truth, levels, rounds=0)), target)
    assert chosen is not None and cheaper is not None
    fine = reference_sampling().applied(scene)
    exact, scored = {}, {}
    for eye in EYES:
        rays = {part: render_reference_pixels(march, scene.camera, eye, None)[0].reshape(height, width, 4)[None]
                for part, march in part_inputs(fine, prepared).items()}
        patch = whole(rays["content"][0])
        exact[eye] = displayed_frames(rays["content"], rays["cue"], levels, scene.pipeline, patch.inner)
        scored[eye] = (rays["content"][..., 3] > FOREGROUND_OPACITY) | (rays["cue"][..., 3] > FOREGROUND_OPACITY)
    assert max(full_image_errors(scene, prepared, caster, chosen.sampling, exact, scored, levels).values()) <= target
    assert max(full_image_errors(scene, prepared, caster, cheaper.sampling, exact, scored, levels).values()) > target
    for m in (chosen, cheaper):  # the masked parts are where sampling shows: more than the traditional's error
        assert m.errors["static"].rmse > 1.5 * m.errors["traditional"].rmse


def test_reference_is_converged_in_every_displayed_part_where_post_classification_is_not():
    """The reference tune judges by is converged: on the Shepp-Logan phantom (value steps of up
    to 1 between voxels, a cue dense in a thin band of values) its frames lie within half a code
    of the same reference at a quarter of the step, in every part. A post-classified reference
    is tens of codes off in the masked parts, at its step and at half of it: the cue meets the
    thin layers or misses them from pixel to pixel, which the mask amplifies."""
    scene = small(load_scene(SCENES / "shepp_logan_A.toml"), 96, 72)
    scene = dataclasses.replace(scene, probes=None)
    prepared = prepare_volume(scene)
    regions = {eye: (slice(0, 72), slice(0, 96)) for eye in EYES}
    patches = patches_for(scene, regions, 512, 3)
    brightness = {"key": scene.pipeline.key, "fill": 0.0, "gain": 1.0, "feature_weight": 1.0}
    finest, levels = truth_of(scene, prepared, patches, brightness, None, reference_sampling(REFERENCE_STEP / 4))
    errors = {
        label: truth_of(scene, prepared, patches, brightness, levels, sampling)[0].rmse_from(finest)
        for label, sampling in (
            ("reference", reference_sampling()),
            ("post", reference_sampling(REFERENCE_STEP, preintegrated=False)),
            ("post, half the step", reference_sampling(REFERENCE_STEP / 2, preintegrated=False)),
        )
    }
    assert max(errors["reference"].values()) < 0.5, errors
    assert errors["post"]["static"] > max(DEFAULT_ERROR, 8 * errors["reference"]["static"]), errors
    assert errors["post, half the step"]["static"] > 8 * DEFAULT_ERROR, errors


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
        "thaumatrope": {"penetration": 0.1, "brightness": "paper"},
    }
    return scene_from_dict(document, source=tmp_path / "slab.toml")


def slab_closed_form(scene, prepared, eye: str) -> dict[str, np.ndarray]:
    """Content and cue of the slab in closed form, whole image (H, W, 4): over a chord of length
    L, transmittance (1 - a)^(L / d0) and colour c (1 - transmittance); the cue with a scaled by
    Eq. 2's beta."""
    inputs = part_inputs(scene, prepared)
    beta = cue_opacity_scale(scene, prepared).beta
    origin, directions = scene.camera.pixel_rays(eye)
    directions = directions.reshape(-1, 3)
    _, _, t_box, _, t_exit, _, _ = ray_intervals(inputs["content"], origin, directions)
    chord = np.where(np.isfinite(t_box) & (t_exit > t_box), t_exit - t_box, 0.0)
    voxel_mm = inputs["content"].step_mm / scene.step
    out = {}
    for part, alpha in (("content", SLAB_ALPHA), ("cue", min(1.0, beta * SLAB_ALPHA))):
        transmittance = (1.0 - alpha) ** (chord / (scene.opacity_unit_distance * voxel_mm))
        out[part] = np.concatenate(
            [SLAB_COLOUR * (1.0 - transmittance)[:, None], (1.0 - transmittance)[:, None]], axis=1
        ).reshape(scene.camera.height_px, scene.camera.width_px, 4)
    return out


def test_slab_closed_form_agrees_with_the_float64_reference(tmp_path):
    scene = slab_scene(tmp_path, 32, 24)
    prepared = prepare_volume(scene)
    patch = Patches(np.array([0]), np.array([0]), 24, 32, 0)
    fine = reference_patches(scene, prepared, {"left": patch})["left"]
    exact = slab_closed_form(scene, prepared, "left")
    assert exact["content"][..., 3].max() > 0.3  # the slab is seen, at a range of chord lengths
    for part in exact:  # rays that graze an edge, shorter than a few reference steps, may miss a sample
        difference = np.abs(fine[part][0] - exact[part])
        assert np.quantile(difference, 0.98) < 0.01 and difference.mean() < 0.003


def test_slab_choice_meets_the_target_on_the_closed_form_frames_and_the_next_cheaper_does_not(tmp_path, caster):
    scene = slab_scene(tmp_path)
    prepared = prepare_volume(scene)
    brightness = stimulus_levels(scene, caster, prepared)
    regions = {eye: (slice(0, 48), slice(0, 64)) for eye in EYES}
    truth, levels = truth_of(scene, prepared, patches_for(scene, regions, 768, 5), brightness)
    chosen, cheaper = choose(by_step(measure(scene, prepared, caster, LINE, truth, levels, rounds=0)), DEFAULT_ERROR)
    assert chosen is not None and cheaper is not None
    closed = {eye: slab_closed_form(scene, prepared, eye) for eye in EYES}
    exact = {eye: displayed_frames(closed[eye]["content"][None], closed[eye]["cue"][None], levels, scene.pipeline,
                                   whole(closed[eye]["content"]).inner) for eye in EYES}
    scored = {eye: (closed[eye]["cue"][..., 3] > FOREGROUND_OPACITY)[None] for eye in EYES}
    assert max(full_image_errors(scene, prepared, caster, chosen.sampling, exact, scored, levels).values()) <= 2.0
    assert max(full_image_errors(scene, prepared, caster, cheaper.sampling, exact, scored, levels).values()) > 2.0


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


def test_finer_candidates_are_measured_only_when_no_candidate_holds(tuned_slab, caster):
    """Without the slab's choice among the candidates nothing holds, and the finer ones are
    measured and chosen from; while a candidate holds, they are not measured at all."""
    path, result = tuned_slab
    scene = load_scene(path)
    best = result.chosen.sampling
    coarser = [s for s in LINE if s.step > best.step]
    finer = [s for s in LINE if s.step <= best.step]
    assert coarser and finer
    extended = tune(scene, caster, rays=512, samplings=coarser, rounds=1, finer=finer)
    assert extended.chosen is not None and extended.chosen.sampling.step == best.step
    assert Sampling.of(scene) == best  # the fixture wrote the choice into the scene
    assert {m.sampling for m in extended.measurements} == {*coarser, *finer}
    held = tune(scene, caster, rays=512, samplings=LINE, rounds=1, finer=[Sampling(0.0625, False, 4096, 0.99)])
    assert Sampling(0.0625, False, 4096, 0.99) not in {m.sampling for m in held.measurements}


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


def test_untuned_scene_warns_when_its_estimated_displayed_error_misses_the_target(tmp_path, caster, capsys):
    scene = slab_scene(tmp_path)
    assert scene.tuning is None
    coarse = Sampling(4.0, False, 4096, 0.99).applied(scene)
    note = sampling_warning(coarse, lambda: caster)
    assert "untuned sampling step 4" in note and "over the target 2" in note and "tune" in note
    assert sampling_warning(Sampling(0.25, False, 4096, 0.99).applied(scene), lambda: caster) is None
    assert sampling_warning(coarse) is None  # without a caster (prepare): nothing is measured
    scene_file = tmp_path / "coarse.toml"
    scene_file.write_text(
        '[volume]\npath = "slab.npz"\n[window]\nmode = "fixed"\nlow = 0.0\nhigh = 1.0\n'
        "[transfer_function]\npoints = [[0.0, 1.0, 0.7, 0.4, 0.03], [1.0, 1.0, 0.7, 0.4, 0.03]]\n"
        "[render]\nwidth = 64\nheight = 48\nstep = 4.0\n[view]\nazimuth = 35\nelevation = 50\n"
        '[thaumatrope]\npenetration = 0.1\nbrightness = "paper"\n'
    )
    out = tmp_path / "out"
    out.mkdir()
    code = main(["stimulus", str(scene_file), "--condition", "traditional", "--out", str(out),
                 "--cache", str(tmp_path / "cache")])
    assert code == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if "untuned sampling" in line]
    assert len(warnings) == 1 and warnings[0].startswith("thaumatrope: warning: coarse: untuned sampling step 4")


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
    """Every tuned scene takes its record's choice, which met the target on the tuning's
    patches and on the fresh ones of its check. The phantoms, measured again on fresh patches
    (another seed than the tuning's two) at the tuned size and the recorded levels: in every
    displayed part the re-measurement is consistent with the target (its 95% interval reaches
    down to it). A few patches can land on an object's worst part, so their point estimate
    alone may not: Shells B's static frames at its choice, 3.27 [0.00, 4.86] codes on 4
    patches per eye, 1.45 [upper 1.81] on 64. (The scans' re-measurement is
    ``benchmarks.tuning``: a few patches of a scan cost tens of seconds here.)"""
    scene = load_scene(path)
    text = path.read_text()
    if scene.tuning is None:
        assert "keeps the renderer's defaults" in text or "Sampling is not tuned:" in text  # only with its reason
        return
    record = json.loads(scene.tuning.read_text())
    assert record["chosen"] == dataclasses.asdict(Sampling.of(scene))
    chosen = next(row for row in record["candidates"] if all(row[k] == v for k, v in record["chosen"].items()))
    assert chosen["meets_target"] and max(record["check_fresh_patches"].values()) <= record["target_rmse"]
    if "phantom" not in scene.volume:
        return
    scene = small(scene, *record["size"])
    prepared = prepare_volume(scene)
    levels = Levels(**record["levels"])
    brightness = {k: v for k, v in record["levels"].items() if k not in ("log_average", "dimming")}
    truth, _ = truth_of(scene, prepared, patches_for(scene, object_regions(scene, prepared, caster), 1024, 7),
                        brightness, levels)
    (measurement,) = measure(scene, prepared, caster, [Sampling.of(scene)], truth, levels, rounds=0)
    for part, estimate in measurement.errors.items():
        assert estimate.low <= record["target_rmse"], (part, estimate)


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
