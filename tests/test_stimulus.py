"""The three conditions end to end on small scenes: frames, probes, brightness, files, cache."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import save_volume
from PIL import Image

from data_schema import validate
from renderer.scene import scene_from_dict
from renderer.stimulus import build_stimulus, render_intermediates
from renderer.thaumatrope import feature_row_pattern
from thaumatrope.cli import main
from thaumatrope.errors import InputError

ROOT = Path(__file__).resolve().parent.parent

SCENE = {
    "volume": {"phantom": "shells", "resolution": 100},
    "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
    "transfer_function": {
        "points": [[0, 0, 0, 0, 0], [0.2, 0.3, 0.5, 1, 0], [0.5, 0.3, 0.6, 1, 0.04], [1, 1, 0.8, 0.4, 0.1]]
    },
    "render": {"width": 64, "height": 50},
    "probes": {"red": [0.42, 0.55, 0.5], "green": [0.45, 0.53, 0.52], "radius": 0.04},
}


@pytest.fixture(scope="module")
def stimuli(caster):
    scene = scene_from_dict(SCENE)
    return {
        condition: build_stimulus(scene, condition, caster) for condition in ("traditional", "static", "thaumatrope")
    }


def test_frame_counts(stimuli):
    assert [len(stimuli[c].frames["left"]) for c in ("traditional", "static", "thaumatrope")] == [1, 1, 2]


@pytest.mark.parametrize("condition", ["traditional", "static", "thaumatrope"])
def test_probe_pixels_stay_pure_in_every_frame(caster, stimuli, condition):
    scene = scene_from_dict(SCENE)
    parts = render_intermediates(scene, caster, with_feature=False)
    for eye in ("left", "right"):
        ids = parts.probe_ids[eye]
        assert (ids == 1).sum() > 2 and (ids == 2).sum() > 2
        for frame in stimuli[condition].frames[eye]:
            np.testing.assert_array_equal(frame[ids == 1], np.tile([1.0, 0, 0], ((ids == 1).sum(), 1)))
            np.testing.assert_array_equal(frame[ids == 2], np.tile([0, 1.0, 0], ((ids == 2).sum(), 1)))


def test_thaumatrope_frames_interleave_mapped_content_and_feature(caster):
    paper = scene_from_dict({**SCENE, "thaumatrope": {"brightness": "paper"}})  # no fill in the feature rows
    first, second = build_stimulus(paper, "thaumatrope", caster).frames["left"]
    rows = feature_row_pattern(first.shape[0])
    # Rows that frame 1 takes from the feature, frame 2 takes from the content, and vice versa:
    # the feature is darker (masked), so frame 1's feature rows are darker than frame 2's there.
    assert luminance_of(first[rows]) < luminance_of(second[rows])
    assert luminance_of(second[~rows]) < luminance_of(first[~rows])


def test_stages_on_the_support_region_equal_the_stages_on_the_whole_image(caster):
    """The stimulus runs masking, mapping and fusion on the crop where content or cue is
    visible; the stages on the whole images, composed here directly, give the same frames."""
    from renderer.stimulus import content_key, thaumatrope_frames
    from renderer.thaumatrope import feature_mask, interleave, log_average, paint_probes, select_feature, tone_map

    scene = scene_from_dict(SCENE)
    parts = render_intermediates(scene, caster)
    settings = scene.pipeline
    eyes = ("left", "right")
    masks = {}
    for eye in eyes:
        rows, columns = parts.region[eye]
        assert 0 < rows.stop - rows.start < 50 and 0 < columns.stop - columns.start < 64, "the crop must be a true part"
        masks[eye] = feature_mask(parts.cue[eye], settings.enhancement, settings.mask_sigma, settings.mask_kernel)
        assert masks[eye].max() > 0.5
        np.testing.assert_allclose(parts.mask[eye], masks[eye], atol=1e-6)
    pair = select_feature(*(np.stack([images[e] for e in eyes]) for images in (parts.cue, masks, parts.content)))[0]
    features = dict(zip(eyes, pair))
    for eye in eyes:
        np.testing.assert_allclose(parts.feature[eye], features[eye], atol=1e-6)
    key = log_average(
        np.stack([parts.content[e] for e in eyes]), np.stack([parts.foreground[e] for e in eyes]), settings.log_delta
    )
    assert content_key(parts, settings) == pytest.approx(key, rel=1e-6)
    frames = thaumatrope_frames(parts, settings, settings.key, key)
    for eye in eyes:
        mapped = [
            tone_map(image, key, settings.key, settings.white, settings.gain)
            for image in (parts.content[eye], features[eye])
        ]
        expected = [
            paint_probes(frame, parts.probe_ids[eye])
            for frame in interleave(*mapped, settings.period, settings.feature_rows)
        ]
        for got, want in zip(frames[eye], expected):
            np.testing.assert_allclose(got, want, atol=1e-6)


def test_one_dimming_factor_serves_both_eyes(caster):
    """The feature is dimmed by one factor for the pair, from both eyes' sums: factors of
    their own would differ (the scene's eyes see different amounts of the feature) and dim
    the eyes unequally."""
    from renderer.thaumatrope import dimming_factor, dimming_sums, luminance

    dim_content = {"points": [[0, 0, 0, 0, 0], [0.2, 0.3, 0.5, 1, 0], [0.5, 0.6, 0.8, 1, 0.01], [1, 1, 0.9, 0.6, 0.02]]}
    scene = scene_from_dict({**SCENE, "transfer_function": dim_content, "view": {"azimuth": 25}})  # the cue is brighter
    parts = render_intermediates(scene, caster)
    eyes = ("left", "right")
    sums = {
        eye: dimming_sums(parts.mask[eye], luminance(parts.cue[eye]), luminance(parts.content[eye])) for eye in eyes
    }
    own = [dimming_factor(*sums[eye]) for eye in eyes]
    pooled = dimming_factor(*(sum(values) for values in zip(*sums.values())))
    assert max(own) < 1 and abs(own[0] - own[1]) > 1e-4 * pooled, (
        "the eyes' own factors must differ for this test to tell"
    )
    for eye in eyes:
        seen = parts.mask[eye][parts.region[eye]] > 0.1
        np.testing.assert_allclose(
            parts.feature_gain[eye][seen] / parts.mask[eye][parts.region[eye]][seen], pooled, rtol=1e-5
        )


def luminance_of(pixels: np.ndarray) -> float:
    return float((pixels[..., :3] @ np.array([0.2126, 0.7152, 0.0722])).mean())


def test_records_are_valid_and_report_brightness(stimuli):
    for condition, stimulus in stimuli.items():
        record = {**stimulus.record, "cache_key": "0" * 32, "software_version": "test", "scene_file": "x"}
        validate(json.loads(json.dumps(record)), "stimulus", condition)
        lum = record["luminance"]
        assert lum["traditional"] > 0
        # as displayed: the PNG's 8-bit codes, sRGB-decoded
        shown = [np.rint(np.asarray(f, np.float64) * 255) / 255 for e in ("left", "right") for f in stimulus.frames[e]]
        linear = [np.where(f <= 0.04045, f / 12.92, ((f + 0.055) / 1.055) ** 2.4) for f in shown]
        assert lum["time_average"] == pytest.approx(
            np.mean([(f @ [0.2126, 0.7152, 0.0722]).mean() for f in linear]), rel=1e-6
        )
    assert stimuli["traditional"].record["luminance"]["relative_to_traditional"] == pytest.approx(1.0)
    # matched by default
    assert stimuli["static"].record["luminance"]["relative_to_traditional"] == pytest.approx(1.0, abs=0.05)
    scale = stimuli["thaumatrope"].record["opacity_scale"]
    assert scale["beta"] > 1 and scale["samples"] == 2  # floor(0.02 * 100 voxels)


def test_empty_volume_is_a_black_traditional_image_and_a_clear_error_for_the_cue(caster, tmp_path):
    path = save_volume(tmp_path / "empty.npz", np.zeros((6, 6, 6), np.float32))
    document = {
        "volume": {"path": str(path)},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "render": {"width": 9, "height": 7},
        "thaumatrope": {"penetration": 0.5},
    }
    scene = scene_from_dict(document)
    traditional = build_stimulus(scene, "traditional", caster)
    assert traditional.frames["left"][0].max() == 0.0
    for condition in ("static", "thaumatrope"):
        with pytest.raises(InputError, match="alpha_bar = 0"):
            build_stimulus(scene, condition, caster)


def test_probe_covering_the_whole_view(caster):
    scene = scene_from_dict({**SCENE, "probes": {"red": [0.5, 0.5, 0.9], "green": [0.5, 0.5, 0.1], "radius": 3.0}})
    stimulus = build_stimulus(scene, "thaumatrope", caster)
    for frame in stimulus.frames["left"]:
        pure = np.all(frame == [1.0, 0, 0], axis=-1) | np.all(frame == [0, 1.0, 0], axis=-1)
        assert pure.all()


def test_stimulus_command_writes_files_and_uses_the_cache(tmp_path, capsys):
    scene_path = tmp_path / "scene.toml"
    scene_path.write_text(
        '[volume]\nphantom = "shells"\nresolution = 100\n[render]\nwidth = 30\nheight = 24\n'
        "[probes]\nred = [0.45, 0.315, 0.873]\ngreen = [0.422, 0.287, 0.845]\n"  # passes the probe rules
    )
    cache_dir = tmp_path / "cache"
    out = tmp_path / "out"
    assert (
        main(["stimulus", str(scene_path), "--condition", "thaumatrope", "--out", str(out), "--cache", str(cache_dir)])
        == 0
    )
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "anaglyph.png",
        "left_1.png",
        "left_2.png",
        "preview.png",
        "right_1.png",
        "right_2.png",
        "stimulus.json",
    ]
    record = json.loads((out / "stimulus.json").read_text())
    validate(record, "stimulus", "stimulus.json")
    preview = Image.open(out / "preview.png")
    assert getattr(preview, "n_frames", 1) == 2 and preview.size == (60, 24)
    capsys.readouterr()
    assert (
        main(
            [
                "stimulus",
                str(scene_path),
                "--condition",
                "thaumatrope",
                "--out",
                str(tmp_path / "again"),
                "--cache",
                str(cache_dir),
            ]
        )
        == 0
    )
    assert "from the cache" in capsys.readouterr().err
    assert (tmp_path / "again" / "left_1.png").read_bytes() == (out / "left_1.png").read_bytes()
    # A changed setting is a different stimulus: never a stale hit.
    scene_path.write_text(scene_path.read_text().replace("width = 30", "width = 31"))
    assert (
        main(
            [
                "stimulus",
                str(scene_path),
                "--condition",
                "thaumatrope",
                "--out",
                str(tmp_path / "third"),
                "--cache",
                str(cache_dir),
            ]
        )
        == 0
    )
    assert "from the cache" not in capsys.readouterr().err
    assert len([p for p in cache_dir.iterdir() if not p.name.startswith(".")]) == 2


def test_cache_key_covers_the_volume_bytes(tmp_path):
    from renderer.cache import stimulus_key
    from renderer.volume import Volume

    a = Volume(np.zeros((2, 2, 2), np.uint8), np.eye(4))
    b = Volume(np.array(a.data), np.eye(4))
    b.data[0, 0, 0] = 1
    settings = scene_from_dict(SCENE).settings()
    assert stimulus_key(a, settings, "static") != stimulus_key(b, settings, "static")
    assert stimulus_key(a, settings, "static") != stimulus_key(a, settings, "thaumatrope")
    assert stimulus_key(a, settings, "static") == stimulus_key(Volume(a.data.copy(), np.eye(4)), settings, "static")
    spacing = np.diag([1.0, 1.0, 2.0, 1.0])  # same bytes, another voxel geometry
    assert stimulus_key(a, settings, "static") != stimulus_key(Volume(a.data.copy(), spacing), settings, "static")
    as_float = Volume(a.data.astype(np.float32), np.eye(4))  # same values, another type
    assert stimulus_key(a, settings, "static") != stimulus_key(as_float, settings, "static")


def test_cache_key_covers_the_sources_that_shape_a_stimulus(tmp_path, monkeypatch):
    """An edit of a source that shapes a stimulus (Python or GLSL, also a reader or shader piece
    added in a folder) is another key: never a stale stimulus; an edited error message is not."""
    import shutil

    from renderer import cache
    from renderer.volume import Volume

    volume = Volume(np.zeros((2, 2, 2), np.uint8), np.eye(4))
    settings = scene_from_dict(SCENE).settings()
    copy = tmp_path / "renderer"
    for package in ("renderer", "thaumatrope"):
        shutil.copytree(cache.SOURCE_ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(cache, "SOURCE_ROOT", tmp_path)
    before = cache.stimulus_key(volume, settings, "static")
    (copy / "readers").mkdir(exist_ok=True)
    (copy / "shaders").mkdir(exist_ok=True)
    for name in ("raycast.frag.glsl", "thaumatrope.py", "readers/npz.py", "shaders/march.glsl"):
        path = copy / name
        path.write_text((path.read_text() if path.exists() else "") + "\n")
        after = cache.stimulus_key(volume, settings, "static")
        assert after != before, name
        before = after
    errors = tmp_path / "thaumatrope" / "errors.py"
    errors.write_text(errors.read_text() + "\n")
    assert cache.stimulus_key(volume, settings, "static") == before


def renderer_imports(module: str) -> set[str]:
    """The project modules ``module`` imports, at its top or inside a function (read with ``ast``)."""
    import ast
    import importlib.util

    found = set()
    tree = ast.parse(Path(importlib.util.find_spec(module).origin).read_text())
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
        for name in names:
            try:
                spec = importlib.util.find_spec(name)
            except ModuleNotFoundError:  # a name imported from a module, not a module
                continue
            origin = Path(spec.origin) if spec is not None and spec.origin else None
            project = origin is not None and origin.is_file() and origin.resolve().is_relative_to(ROOT)
            if project and ".venv" not in origin.parts:
                found.add(name)
    return found


def test_cache_key_sources_hold_every_module_a_stimulus_imports():
    """Every project module the stimulus and the caster import, directly or not, is hashed
    (``STIMULUS_SOURCES``) or named as shaping nothing (``NOT_SHAPING``), and so is every shader."""
    import importlib.util

    from renderer import cache

    listed = set(cache.stimulus_source_files())
    skipped = {path for pattern in cache.NOT_SHAPING for path in cache.SOURCE_ROOT.glob(pattern)}
    seen, todo = set(), ["renderer.stimulus", "renderer.raycast"]
    while todo:
        module = todo.pop()
        if module not in seen:
            seen.add(module)
            todo += sorted(renderer_imports(module))
    files = {Path(importlib.util.find_spec(module).origin).resolve() for module in seen}
    assert {
        ROOT / "renderer" / "stimulus.py",
        ROOT / "renderer" / "volume.py",
        ROOT / "thaumatrope" / "errors.py",
    } <= files
    assert not files & listed & skipped
    assert sorted(str(path.relative_to(ROOT)) for path in files - listed - skipped) == []
    assert set((ROOT / "renderer").rglob("*.glsl")) <= listed


def test_storing_a_stimulus_twice_keeps_the_whole_entry_and_replaces_a_damaged_one(tmp_path):
    """Two processes may build the same stimulus: each stages its own copy; the cache keeps one."""
    from renderer import cache

    source = tmp_path / "built"
    source.mkdir()
    (source / "stimulus.json").write_text("{}")
    (source / "left_1.png").write_bytes(b"frame")
    cache_dir = tmp_path / "cache"
    first = cache.store(cache_dir, "k", source)
    listed = (first / cache.MANIFEST).read_text()
    assert cache.store(cache_dir, "k", source) == first and (first / cache.MANIFEST).read_text() == listed
    (first / "left_1.png").write_bytes(b"damaged")
    assert cache.lookup(cache_dir, "k") is None
    cache.store(cache_dir, "k", source)
    assert cache.lookup(cache_dir, "k") == first and (first / "left_1.png").read_bytes() == b"frame"
    assert sorted(p.name for p in cache_dir.iterdir()) == ["k"]  # no staging copy left behind


def test_display_rgb_is_the_clamped_colour_whatever_the_path():
    from renderer.render import to_display_rgb

    rgba = np.random.default_rng(3).uniform(-0.3, 1.4, (6, 9, 4))
    for image in (rgba.astype(np.float32), rgba, rgba.astype(np.float32)[:, ::2]):  # OpenCV's; float64; strided
        got = to_display_rgb(image)
        assert got.dtype == np.float32 and got.flags.c_contiguous
        np.testing.assert_allclose(got, np.clip(np.asarray(image, np.float64)[..., :3], 0.0, 1.0), atol=1e-7)
