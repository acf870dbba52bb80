"""Brightness matching: the statistics against an independent routine, the modes, the tolerance,
and what a study does with a stimulus out of tolerance."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from helpers import Person, save_volume, write_protocol

from data_schema import validate
from renderer.brightness import CLIPPING_TOLERANCE, LUMINANCE_TOLERANCE, brightness_statistics, displayed
from renderer.scene import load_scene, scene_from_dict
from renderer.stimulus import build_stimulus, render_intermediates
from thaumatrope.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
SCENE = {
    "volume": {"phantom": "shells", "resolution": 64},
    "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
    "transfer_function": {
        "points": [[0, 0, 0, 0, 0], [0.2, 0.3, 0.5, 1, 0], [0.5, 0.3, 0.6, 1, 0.04], [1, 1, 0.8, 0.4, 0.1]]
    },
    "render": {"width": 64, "height": 50},
    "probes": {"red": [0.308, 0.173, 0.674], "green": [0.336, 0.145, 0.646], "radius": 0.012},  # by place-probes
}
WEIGHTS = (0.2126, 0.7152, 0.0722)


def independent_statistics(frames: dict, traditional: dict, foreground: dict, mask: dict | None = None) -> dict:
    """Luminance ratio, L* ratio, clipped share, modulation per eye and pooled, and the feature's
    contrast, from scratch in float64: each frame rounded to 8 bits as its PNG, decoded pixel by
    pixel with the sRGB formula, averaged over the frames, compared over the foreground; clipped
    where any frame has a channel at 255; the feature's image per row the frame that shows it
    (rows 2, 5, 8, ... in frame 1: the paper's 3-row pattern)."""

    def decode(values: np.ndarray) -> np.ndarray:
        v = np.rint(np.asarray(values, dtype=np.float64) * 255) / 255
        return np.piecewise(v, [v <= 0.04045], [lambda x: x / 12.92, lambda x: ((x + 0.055) / 1.055) ** 2.4])

    def star(y: np.ndarray) -> np.ndarray:
        return np.array([116 * t ** (1 / 3) - 16 if t > 216 / 24389 else t * 24389 / 27 for t in y])

    light, plain, clipped, swing, mean, inside, outside = [], [], [], {}, {}, [], []
    for eye in ("left", "right"):
        fg = foreground[eye]
        lights = [decode(frame) @ np.array(WEIGHTS) for frame in frames[eye]]
        y = sum(lights) / len(lights)
        light.append(y[fg])
        plain.append((decode(traditional[eye][0]) @ np.array(WEIGHTS))[fg])
        whites = [(np.rint(frame * 255) >= 255).any(axis=-1) for frame in frames[eye]]
        clipped.append(np.logical_or.reduce(whites)[fg])
        swing[eye], mean[eye] = np.abs(lights[0] - lights[-1])[fg].sum(), y[fg].sum()
        if mask is not None:
            feature_rows = (np.arange(fg.shape[0]) % 3) == 2
            shows = np.where(feature_rows[:, None], lights[0], lights[-1])
            inside.append(shows[fg & (mask[eye] >= 0.5)])
            outside.append(shows[fg & (mask[eye] < 0.5)])
    light, plain, clipped = (np.concatenate(v) for v in (light, plain, clipped))
    out = {
        "luminance_ratio": light.sum() / plain.sum(),
        "lightness_ratio": star(light).mean() / star(plain).mean(),
        "clipped_share": clipped.mean(),
        "modulation": {
            **{eye: swing[eye] / mean[eye] for eye in swing},
            "both": sum(swing.values()) / sum(mean.values()),
        },
    }
    if mask is not None:
        a, b = np.concatenate(inside).mean(), np.concatenate(outside).mean()
        out["feature_contrast"] = (a - b) / (a + b)
    return out


def test_statistics_of_uniform_frames_have_a_closed_form():
    grey, black = np.full((3, 4, 3), 128 / 255, np.float32), np.zeros((3, 4, 3), np.float32)
    everywhere = np.ones((3, 4), bool)
    shown = [[displayed(grey), displayed(black)]]
    stats = brightness_statistics(shown, [displayed(grey)], [everywhere], names=("one",))
    y = ((128 / 255 + 0.055) / 1.055) ** 2.4
    assert stats.luminance_ratio == pytest.approx(0.5, rel=1e-6)
    assert stats.lightness_ratio == pytest.approx(
        (116 * (y / 2) ** (1 / 3) - 16) / (116 * y ** (1 / 3) - 16), rel=1e-6
    )
    assert stats.clipped_share == 0.0 and stats.foreground_pixels == 12
    assert stats.modulation == pytest.approx({"one": 2.0, "both": 2.0})  # one frame black
    white = grey.copy()
    white[0, :2] = 1.0
    assert brightness_statistics(
        [[displayed(white)]], [displayed(grey)], [everywhere], names=("one",)
    ).clipped_share == pytest.approx(2 / 12)
    # the feature's contrast: 4 feature pixels at y against 8 at y / 4
    half = np.full((3, 4, 3), 128 / 255, np.float32)
    mask = np.zeros((3, 4), np.float32)
    mask[1] = 1.0
    shown = displayed(half)
    feature_light = np.where(mask >= 0.5, shown.light, shown.light / 4)
    stats = brightness_statistics([[shown]], [shown], [everywhere], [feature_light], [mask], names=("one",))
    assert stats.feature_contrast["both"] == pytest.approx((1 - 0.25) / (1 + 0.25), rel=1e-6)
    assert stats.modulation == {"one": 0.0, "both": 0.0}


@pytest.fixture(scope="module")
def stimuli(caster):
    out = {}
    for mode in ("paper", "linear", "perceptual"):
        scene = scene_from_dict({**SCENE, "thaumatrope": {"brightness": mode}})
        out[mode] = {
            condition: build_stimulus(scene, condition, caster)
            for condition in ("traditional", "static", "thaumatrope")
        }
    return out


@pytest.mark.parametrize("mode", ["paper", "linear", "perceptual"])
@pytest.mark.parametrize("condition", ["static", "thaumatrope"])
def test_recorded_ratio_and_clipping_equal_an_independent_routine(caster, stimuli, mode, condition):
    parts = render_intermediates(scene_from_dict(SCENE), caster)
    stimulus = stimuli[mode][condition]
    record = {**stimulus.record, "cache_key": "0" * 32, "software_version": "test", "scene_file": "x"}
    validate(json.loads(json.dumps(record)), "stimulus", f"{mode} {condition}")
    brightness = record["brightness"]
    expected = independent_statistics(
        stimulus.frames,
        stimuli[mode]["traditional"].frames,
        parts.object_foreground,
        parts.mask if condition == "thaumatrope" else None,
    )
    assert brightness["mode"] == mode and brightness["foreground_pixels"] == sum(
        m.sum() for m in parts.object_foreground.values()
    )
    assert brightness["luminance_ratio"] == pytest.approx(expected["luminance_ratio"], rel=1e-5)
    assert brightness["lightness_ratio"] == pytest.approx(expected["lightness_ratio"], rel=1e-5)
    assert brightness["lightness_gap"] == pytest.approx(expected["lightness_ratio"] - 1, abs=1e-5)
    assert brightness["clipped_share"] == pytest.approx(expected["clipped_share"], abs=1e-12)
    assert brightness["modulation"] == pytest.approx(expected["modulation"], rel=1e-5, abs=1e-9)
    if condition == "thaumatrope":
        assert brightness["modulation"]["both"] > 0.3  # the frames differ: this can fail
        assert brightness["feature_contrast"]["both"] == pytest.approx(expected["feature_contrast"], rel=1e-5)


def test_paper_mode_keeps_the_fixed_key_and_the_plain_sum(stimuli):
    paper = stimuli["paper"]
    assert paper["thaumatrope"].record["brightness"]["level"] == {"key": 0.25, "fill": 0.0}
    assert paper["static"].record["brightness"]["level"] == {"gain": 1.0, "feature_weight": 1.0}
    assert paper["static"].record["brightness"]["luminance_ratio"] > 1 + LUMINANCE_TOLERANCE  # the feature adds light
    assert not paper["static"].record["brightness"]["within_tolerance"]
    assert any("out of brightness tolerance" in w for w in paper["static"].record["warnings"])


def test_linear_mode_matches_and_perceptual_mode_matches_lightness(stimuli):
    for condition in ("static", "thaumatrope"):
        linear = stimuli["linear"][condition].record["brightness"]
        assert abs(linear["luminance_ratio"] - 1) <= 0.01 and linear["clipped_share"] <= CLIPPING_TOLERANCE
        assert linear["within_tolerance"] and not any(
            "tolerance" in w for w in stimuli["linear"][condition].record["warnings"]
        )
        perceptual = stimuli["perceptual"][condition].record["brightness"]
        assert abs(perceptual["lightness_ratio"] - 1) <= 0.01
    assert stimuli["linear"]["traditional"].record["brightness"]["luminance_ratio"] == 1.0


SHIPPED_PHANTOMS = sorted(
    p
    for p in (ROOT / "protocols" / "scenes").glob("*.toml")
    if "phantom" in p.read_text() and "path =" not in p.read_text()
)


@pytest.mark.parametrize("path", SHIPPED_PHANTOMS, ids=lambda p: p.stem)
def test_default_mode_is_within_tolerance_on_the_shipped_phantom_scenes(caster, path):
    scene = load_scene(path)
    assert scene.pipeline.brightness == "linear"  # the default: the scene does not ask otherwise
    scene = dataclasses.replace(scene, camera=dataclasses.replace(scene.camera, width_px=256, height_px=192))
    for condition in ("static", "thaumatrope"):
        brightness = build_stimulus(scene, condition, caster).record["brightness"]
        assert brightness["within_tolerance"], (condition, brightness)
        assert (
            abs(brightness["luminance_ratio"] - 1) <= LUMINANCE_TOLERANCE
            and brightness["clipped_share"] <= CLIPPING_TOLERANCE
        )


def test_a_content_no_level_can_match_is_out_of_tolerance_and_says_why(caster, tmp_path):
    """White and fully opaque, with Eq. 4's gain C_B at 0.2: even the highest key maps white
    to about half of it, fill or not."""
    document = {
        "volume": {"path": str(save_volume(tmp_path / "white.npz", np.ones((8, 8, 8), np.float32)))},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "transfer_function": {"points": [[0, 1, 1, 1, 1.0], [1, 1, 1, 1, 1.0]]},
        "render": {"width": 16, "height": 12},
        "view": {"volume_width_mm": 2000},  # the volume fills the view
        "thaumatrope": {"penetration": 0.5, "gain": 0.2},
    }
    stimulus = build_stimulus(scene_from_dict(document), "thaumatrope", caster)
    brightness = stimulus.record["brightness"]
    assert not brightness["within_tolerance"] and brightness["note"].startswith("cannot match")
    assert brightness["luminance_ratio"] < 1 - LUMINANCE_TOLERANCE
    assert any("out of brightness tolerance" in w for w in stimulus.record["warnings"])


def paper_protocol(folder: Path) -> Path:
    """A tiny protocol whose scenes all ask for the paper's fixed key."""
    path = write_protocol(folder)
    for scene in (folder / "scenes").glob("*.toml"):
        scene.write_text(scene.read_text() + '\n[thaumatrope]\nbrightness = "paper"\npenetration = 0.5\n')
    return path


def test_preparing_a_study_refuses_stimuli_out_of_tolerance_unless_overridden(tmp_path):
    from study.data.store import StudyStore
    from study.design.protocol import load_protocol
    from study.design.stimuli import StudyStimuli, prepare_stimuli
    from study.session.run import run_participant

    protocol = load_protocol(paper_protocol(tmp_path))
    cache = tmp_path / "cache"
    cache.mkdir()
    for attempt in ("built", "cached"):  # a cache hit is checked as well as a new build
        with pytest.raises(InputError, match="out of brightness tolerance") as refused:
            prepare_stimuli(StudyStimuli(protocol, stand_in=False), protocol.conditions, cache)
        assert "thaumatrope" in str(refused.value) and "--override-brightness" in str(refused.value), attempt
    stimuli = StudyStimuli(protocol, stand_in=False, brightness_override=True)
    folders = prepare_stimuli(stimuli, protocol.conditions, cache)
    assert len(folders) == len(protocol.scenes) * 2
    store = StudyStore.create(tmp_path / "s.db", protocol, simulated=False, software_version="test")
    run_participant(protocol, store, stimuli, "P01", Person(), "test")
    rows = store.trial_rows()
    store.close()
    assert len(rows) == len(protocol.scenes) and all(row["brightness_override"] is True for row in rows)
    for row in rows:
        validate(row, "trial", "row")


def test_rows_without_the_override_say_so(tmp_path):
    from study.data.store import StudyStore
    from study.design.protocol import load_protocol
    from study.design.stimuli import StudyStimuli
    from study.session.run import run_participant

    protocol = load_protocol(write_protocol(tmp_path))
    store = StudyStore.create(tmp_path / "s.db", protocol, simulated=False, software_version="test")
    run_participant(protocol, store, StudyStimuli(protocol, stand_in=False), "P01", Person(), "test")
    assert [row["brightness_override"] for row in store.trial_rows()] == [False] * len(protocol.scenes)
    store.close()


def test_stimulus_warns_on_stderr_when_out_of_tolerance(tmp_path):
    from helpers import run_cli, to_toml

    scene = tmp_path / "paper.toml"
    scene.write_text(to_toml({**SCENE, "render": {"width": 32, "height": 24}, "thaumatrope": {"brightness": "paper"}}))
    (tmp_path / "cache").mkdir()
    for attempt in ("built", "cached"):
        code, _out, err = run_cli(
            "stimulus", scene, "--condition", "static", "--out", tmp_path / "out", "--cache", tmp_path / "cache"
        )
        assert code == 0 and "warning" in err and "static stimulus out of brightness tolerance (paper mode)" in err, (
            attempt
        )
    assert json.loads((tmp_path / "out" / "stimulus.json").read_text())["brightness"]["within_tolerance"] is False


def test_fill_adds_the_mapped_content_where_the_mask_leaves_the_feature_rows_dark(caster):
    """thaumatrope_frames with a fill against the whole-image stages composed here (the held
    channels matter: some pixels differ from the plain sum)."""
    from renderer.stimulus import content_key, thaumatrope_frames
    from renderer.thaumatrope import feature_row_pattern, paint_probes, tone_map

    scene = scene_from_dict(SCENE)
    parts = render_intermediates(scene, caster)
    settings, key, fill = scene.pipeline, 0.4, 0.6
    log_avg = content_key(parts, settings)
    frames = thaumatrope_frames(parts, settings, key, log_avg, fill)
    for eye in ("left", "right"):
        content = tone_map(parts.content[eye], log_avg, key, settings.white, settings.gain).astype(np.float64)
        mapped = parts.content[eye].astype(np.float64)
        lum = mapped @ np.array(WEIGHTS)
        scale = key / log_avg
        factor = settings.gain * scale * (1 + scale * lum / settings.white**2) / (1 + scale * lum)  # Eq. 3-4 over I
        feature_lum = parts.feature[eye].astype(np.float64) @ np.array(WEIGHTS)
        feature_factor = (
            settings.gain * scale * (1 + scale * feature_lum / settings.white**2) / (1 + scale * feature_lum)
        )
        mapped_feature, mapped_content = parts.feature[eye] * feature_factor[..., None], mapped * factor[..., None]
        filled = np.minimum(  # the fill takes no channel past the larger of feature and content
            mapped_feature + fill * (1 - parts.mask[eye])[..., None] * mapped_content,
            np.maximum(mapped_feature, mapped_content),
        )
        rows = feature_row_pattern(content.shape[0], settings.period, settings.feature_rows)
        expected_first = np.where(rows[:, None, None], np.clip(filled, 0, 1), content)
        expected_second = np.where(rows[:, None, None], content, np.clip(filled, 0, 1))
        for got, want in zip(frames[eye], (expected_first, expected_second)):
            np.testing.assert_allclose(got, paint_probes(want, parts.probe_ids[eye]), atol=2e-6)


def dense_luminance_ratios(parts, settings, key: float, fills: np.ndarray, log_avg: float) -> np.ndarray:
    """The linear match's objective from scratch in float64 over every compared pixel of both
    eyes (no samples, no tables): the thaumatrope's time-averaged luminance over the
    traditional's, at ``key`` and each fill; Eq. 3-4 over luminance, the fill held at the larger
    of feature and content per channel, the sRGB formula."""

    def decode(v: np.ndarray) -> np.ndarray:
        v = np.clip(v, 0, 1)
        return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)

    weights, s = np.array(WEIGHTS), key / log_avg
    factor = lambda y: settings.gain * s * (1 + s * y / settings.white**2) / (1 + s * y)
    shown, reference = np.zeros(len(fills)), 0.0
    for eye in ("left", "right"):
        fg = parts.object_foreground[eye]
        content, feature = (np.asarray(a[fg], np.float64) for a in (parts.content[eye], parts.feature[eye]))
        mask = np.asarray(parts.mask[eye][fg], np.float64)[:, None]
        content_mapped = content * factor(content @ weights)[:, None]
        feature_mapped = feature * factor(feature @ weights)[:, None]
        content_light = decode(content_mapped) @ weights
        reference += (decode(content * settings.traditional_gain) @ weights).sum()
        for index, fill in enumerate(fills):
            filled = np.minimum(
                feature_mapped + fill * (1 - mask) * content_mapped, np.maximum(feature_mapped, content_mapped)
            )
            shown[index] += (0.5 * (content_light + decode(filled) @ weights)).sum()
    return shown / reference


def test_matched_key_is_the_root_of_a_dense_float64_objective(caster):
    """Every compared pixel is a sample on this small scene: the key found by Brent's method on
    table-decoded float32 samples equals the dense float64 search's root. (Colours at 0.3 of the
    scene's: the key alone matches.)"""
    from renderer.stimulus import content_key

    points = [[v, 0.3 * r, 0.3 * g, 0.3 * b, a] for v, r, g, b, a in SCENE["transfer_function"]["points"]]
    scene = scene_from_dict({**SCENE, "transfer_function": {"points": points}})
    parts = render_intermediates(scene, caster)
    brightness = build_stimulus(scene, "thaumatrope", caster).record["brightness"]
    assert brightness["strategy"] == "level" and brightness["level"]["fill"] == 0.0
    log_avg = content_key(parts, scene.pipeline)
    keys = brightness["level"]["key"] * np.exp(np.linspace(-0.05, 0.05, 201))
    ratios = np.array([dense_luminance_ratios(parts, scene.pipeline, k, np.zeros(1), log_avg)[0] for k in keys])
    assert np.all(np.diff(ratios) > 0)
    root = float(np.exp(np.interp(1.0, ratios, np.log(keys))))
    assert brightness["level"]["key"] == pytest.approx(root, rel=2e-3)


def test_level_search_is_continuous_and_its_fill_is_a_dense_float64_root(caster):
    """The value window's top moved by 1e-4 (every voxel's value and the foreground change a
    little): the key and the fill move by under 1e-3, the 8-bit frames by at most one code, on
    under 1% of the pixels; the fill (with samples: more compared pixels than MATCH_SAMPLES)
    is the root of the dense float64 objective to within the samples' error."""
    from renderer.brightness import MATCH_SAMPLES
    from renderer.stimulus import content_key

    base = load_scene(ROOT / "protocols" / "scenes" / "shells_A.toml")
    base = dataclasses.replace(
        base,
        camera=dataclasses.replace(base.camera, width_px=160, height_px=120),
        pipeline=dataclasses.replace(base.pipeline, traditional_gain=0.8),
    )
    stimuli, parts = [], []
    for factor in (1.0, 1.0 + 1e-4):
        scene = dataclasses.replace(base, window={**base.window, "high": base.window["high"] * factor})
        stimuli.append(build_stimulus(scene, "thaumatrope", caster))
        parts.append(render_intermediates(scene, caster))
    first, second = (s.record["brightness"] for s in stimuli)
    assert first["strategy"] == second["strategy"] == "fill" and first["foreground_pixels"] > 2 * MATCH_SAMPLES
    assert first["level"]["key"] == pytest.approx(second["level"]["key"], rel=1e-3)
    assert first["level"]["fill"] == pytest.approx(second["level"]["fill"], abs=1e-3)
    for eye in ("left", "right"):
        for one, other in zip(*(s.frames[eye] for s in stimuli)):
            codes = np.abs(np.rint(one * 255) - np.rint(other * 255))
            assert codes.max() <= 1 and (codes > 0).mean() < 0.01
    settings = base.pipeline
    fills = np.linspace(0.0, 1.0, 1001)
    ratios = dense_luminance_ratios(parts[0], settings, first["level"]["key"], fills, content_key(parts[0], settings))
    assert np.all(np.diff(ratios) > 0) and ratios[0] < 1 < ratios[-1]
    assert first["level"]["fill"] == pytest.approx(float(np.interp(1.0, ratios, fills)), abs=0.02)


def test_a_match_that_would_hollow_the_thaumatrope_is_out_of_tolerance_and_its_remedy_keeps_both(caster):
    """Shells A at 160x120, undimmed: the fill that matches would cut the modulation under half
    the paper stimulus's, so it is held, the stimulus misses the luminance and says which
    traditional_gain keeps both; at that gain both hold. The paper stimulus's modulation, from
    the samples, is the paper-mode stimulus's own on its whole frames."""
    import re

    from renderer.brightness import MODULATION_FLOOR

    base = load_scene(ROOT / "protocols" / "scenes" / "shells_A.toml")
    base = dataclasses.replace(base, camera=dataclasses.replace(base.camera, width_px=160, height_px=120))

    def built(**changes):
        scene = dataclasses.replace(base, pipeline=dataclasses.replace(base.pipeline, **changes))
        return build_stimulus(scene, "thaumatrope", caster)

    held = built(traditional_gain=1.0)
    record = held.record["brightness"]
    assert record["strategy"] == "fill held at the modulation floor" and not record["within_tolerance"]
    assert record["luminance_ratio"] < 1 - LUMINANCE_TOLERANCE and record["modulation_share"] >= MODULATION_FLOOR
    warning = next(w for w in held.record["warnings"] if "out of brightness tolerance" in w)
    gain = float(re.search(r"traditional_gain = ([0-9.]+)", warning).group(1))
    assert 0.5 < gain < 1
    remedied = built(traditional_gain=gain).record["brightness"]
    assert remedied["within_tolerance"] and remedied["traditional_gain"] == gain
    assert abs(remedied["luminance_ratio"] - 1) <= LUMINANCE_TOLERANCE
    assert remedied["modulation_share"] >= MODULATION_FLOOR
    paper = built(brightness="paper").record["brightness"]
    assert paper["strategy"] == "paper" and paper["level"] == {"key": base.pipeline.key, "fill": 0.0}
    assert record["paper_modulation"] == pytest.approx(paper["modulation"]["both"], rel=0.05)
    assert paper["modulation_share"] == pytest.approx(1.0, abs=0.05)
    assert record["modulation"]["both"] < 0.8 * paper["modulation"]["both"]  # the fill did even the frames out


def test_lightness_gap_is_recorded_in_every_mode_and_warned_past_ten_percent(stimuli):
    warned = []
    for mode, by_condition in stimuli.items():
        for condition in ("static", "thaumatrope"):
            record = by_condition[condition].record
            gap = record["brightness"]["lightness_gap"]
            assert gap == pytest.approx(record["brightness"]["lightness_ratio"] - 1)
            says = any("mean L*" in w and "warned past 10%" in w for w in record["warnings"])
            assert says == (abs(gap) > 0.10), (mode, condition, gap)
            warned.append(says)
    assert any(warned) and not all(warned)


def test_the_schema_names_every_lever_the_match_records():
    from renderer.brightness import STRATEGIES

    schema = json.loads((ROOT / "data_schema" / "stimulus.schema.json").read_text())
    assert schema["properties"]["brightness"]["properties"]["strategy"]["enum"] == [*STRATEGIES, None]


def test_a_thaumatrope_under_half_the_paper_modulation_is_out_of_tolerance_however_bright():
    from renderer.brightness import BrightnessStatistics, Match, brightness_record, tolerance_warning
    from renderer.scene import PipelineSettings

    def record(modulation: float) -> dict:
        stats = BrightnessStatistics(0.3, 0.3, 50.0, 50.0, 0.01, 0.0, 100, {"left": modulation, "right": modulation,
                                     "both": modulation}, {"left": 0.2, "right": 0.2, "both": 0.2})
        match = Match({"key": 0.4, "fill": 0.7}, "fill", None, paper_modulation=1.6)
        return brightness_record(PipelineSettings(), "thaumatrope", match, stats)

    hollow, kept = record(0.79), record(0.81)  # 0.49 and 0.51 of the paper stimulus's 1.6
    assert hollow["luminance_ratio"] == 1.0 and hollow["modulation_share"] == pytest.approx(0.79 / 1.6)
    assert not hollow["within_tolerance"] and kept["within_tolerance"]
    assert "temporal modulation 0.49x the paper stimulus's (at least 0.5x)" in tolerance_warning(hollow)
