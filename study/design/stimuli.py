"""The stimuli of a study, prepared before its first trial: volumes, stand-ins, hashes, probe truth.

Each distinct volume is loaded once per process. A trial's stimulus is named by its cache key
(:func:`renderer.cache.stimulus_key`: the volume's bytes, the scene's settings, the condition
and the sources that shape a stimulus), which is what the window presenter looks up in the stimulus cache;
which probe is nearer comes from the geometry alone (:func:`renderer.render.probe_truth`: the
probes placed by the function that places them for the ray march).

Before a session the stimuli are rendered into the stimulus cache (:func:`prepare_stimuli`,
also ``thaumatrope prepare``), so that a prepared study starts without rendering. A scene
larger than one eye's view of the display is fitted to it (:func:`fitted_protocol`): rendered
at the largest size of its aspect that fits, with the same physical geometry (screen width in
millimetres, viewing distance, eye separation), so only the pixel count changes.

A missing volume file is reported, with what to supply, before anything is written. Under
``--stand-in`` it is replaced by the procedural phantom ``[datasets.<name>]`` names, of the
size it states, and every trial row says so; the probes keep their volume coordinates, so the
truth is that of the stand-in's geometry.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

from renderer import cache
from renderer.cache import stimulus_key
from renderer.probe_rules import problems_summary, scene_probe_problems
from renderer.raycast import GpuRayCaster
from renderer.render import load_scene_volume, prepare_volume, probe_truth, volume_file_present
from renderer.scene import Scene
from renderer.stimulus import cached_stimulus
from renderer.volume import Volume
from study.design.protocol import Protocol, StudyScene
from thaumatrope.errors import InputError
from thaumatrope.gl import offscreen_rendering
from thaumatrope.version import package_version


@dataclass(frozen=True)
class PreparedScene:
    """A study scene ready to show: the scene (a stand-in's where one replaced it), its volume and truth."""

    study_scene: StudyScene
    scene: Scene
    volume: Volume
    nearer_probe: str
    depth_difference_mm: float
    stand_in: bool
    volume_source: str


def missing_volume_files(protocol: Protocol) -> dict[str, list[StudyScene]]:
    """Missing volume file -> the scenes that need it."""
    missing: dict[str, list[StudyScene]] = {}
    for study_scene in protocol.scenes:
        if not volume_file_present(study_scene.scene):
            missing.setdefault(study_scene.scene.volume["path"], []).append(study_scene)
    return missing


def require_volumes(protocol: Protocol, stand_in: bool) -> dict[str, list[StudyScene]]:
    """The missing files (see :func:`missing_volume_files`); raise unless ``stand_in`` can replace them all."""
    missing = missing_volume_files(protocol)
    if missing and not stand_in:
        parts = []
        for path, scenes in missing.items():
            info = protocol.dataset_info(scenes[0].dataset)
            what = f"the {scenes[0].dataset} volume" + (f" ({info.description})" if info.description else "")
            parts.append(f"scene {', '.join(s.name for s in scenes)} needs {what} at {path}")
        raise InputError(
            f"{protocol.path}: {len(missing)} volume file(s) missing: {'; '.join(parts)}; "
            "supply them there or set THAUMATROPE_VOLUMES to the folder that holds them, "
            "or run with --stand-in for a dry run"
        )
    for scenes in missing.values():
        dataset = scenes[0].dataset
        if protocol.dataset_info(dataset).stand_in_shape is None:
            raise InputError(
                f"{protocol.path}: --stand-in: dataset {dataset!r} states no size for its stand-in; "
                f"add [datasets.{dataset}] stand_in_shape = [nx, ny, nz]"
            )
    return missing


def protocol_probe_problems(protocol: Protocol) -> list[str]:
    """Every broken probe rule (:func:`renderer.probe_rules.scene_probe_problems`) of the protocol's
    scenes whose volume is present, each line prefixed with the scene file. A missing volume is
    reported elsewhere (:func:`missing_volume_files`); a stand-in's material is not the scan's,
    so its probes are checked only when the scan is there."""
    problems = []
    for study_scene in protocol.scenes:
        if volume_file_present(study_scene.scene):
            where = str(study_scene.path)
            problems += [
                f"{where}: {line}"
                for line in scene_probe_problems(study_scene.scene, prepare_volume(study_scene.scene))
            ]
    return problems


class StudyStimuli:
    """Every scene of a protocol, prepared; stimulus hashes computed once per (scene, condition)."""

    def __init__(
        self, protocol: Protocol, stand_in: bool, brightness_override: bool = False, seen: bool = True
    ) -> None:
        """The probe rules (:mod:`renderer.probe_rules`) apply to every scene as shown. ``seen``: people
        will see the stimuli (``prepare``, a person's ``run``), so every rule applies; a simulated run's
        observers answer from the geometry, so only its rules apply (in view, separation, tied on screen,
        apart on screen). A stand-in (a dry run) has its own shape and material, not the scan's: it is
        refused only where its probes are at one depth."""
        #: Stimuli out of brightness tolerance are shown anyway (``run --override-brightness``);
        #: every trial row records it.
        self.brightness_override = brightness_override
        missing = require_volumes(protocol, stand_in)
        volumes: dict[str, Volume] = {}
        self.scenes: dict[str, PreparedScene] = {}
        self._hashes: dict[tuple[str, str], str] = {}
        for study_scene in protocol.scenes:
            scene = study_scene.scene
            replaced = "path" in scene.volume and scene.volume["path"] in missing
            if replaced:
                info = protocol.dataset_info(study_scene.dataset)
                scene = dataclasses.replace(
                    scene, volume={"phantom": info.stand_in_phantom, "resolution": list(info.stand_in_shape)}
                )
                source = (
                    f"stand-in: {info.stand_in_phantom} phantom {'x'.join(map(str, info.stand_in_shape))} "
                    f"for the missing {study_scene.scene.volume['path']}"
                )
            else:
                source = scene.volume.get("path") or f"phantom: {scene.volume['phantom']}"
            spec = json.dumps(scene.volume, sort_keys=True)
            if spec not in volumes:
                volumes[spec] = load_scene_volume(scene)
            volume = volumes[spec]
            truth = probe_truth(scene, volume)
            if replaced and truth["nearer"] == "tie":  # a dry run's stand-in has its own shape: no rules but this
                raise InputError(
                    f"{study_scene.path}: the red and green probes are at the same depth: "
                    "the depth judgment has no answer"
                )
            if not replaced and (problems := scene_probe_problems(scene, prepare_volume(scene, volume), material=seen)):
                raise InputError(f"{study_scene.path}: [probes]: {problems_summary(problems)}")
            self.scenes[study_scene.name] = PreparedScene(
                study_scene, scene, volume, truth["nearer"], truth["depth_difference_mm"], replaced, source
            )

    def stimulus_hash(self, scene_name: str, condition: str) -> str:
        """The stimulus cache key of ``scene_name`` shown in ``condition``."""
        key = (scene_name, condition)
        if key not in self._hashes:
            prepared = self.scenes[scene_name]
            self._hashes[key] = stimulus_key(prepared.volume, prepared.scene.settings(), condition)
        return self._hashes[key]

    def stand_in_datasets(self) -> list[str]:
        """Datasets shown by a stand-in phantom."""
        return list(dict.fromkeys(p.study_scene.dataset for p in self.scenes.values() if p.stand_in))

    def red_nearer_warning(self) -> str | None:
        """A warning when the red probe is not the nearer one in about half the scenes."""
        nearer = [p.nearer_probe for p in self.scenes.values()]
        red = nearer.count("red")
        if abs(red - len(nearer) / 2) <= 1:
            return None
        return (
            f"the red probe is the nearer one in {red} of {len(nearer)} scenes: "
            f"answering always red would score {red / len(nearer):.0%}"
        )


def fit_size(size: tuple[int, int], view: tuple[int, int]) -> tuple[int, int]:
    """The largest ``(width, height)`` of ``size``'s aspect within ``view`` ``(rows, columns)``; ``size`` if it fits.

    >>> fit_size((1024, 768), (1080, 960))
    (960, 720)
    >>> fit_size((640, 480), (1080, 960))
    (640, 480)
    """
    width, height = size
    rows, columns = view
    if width <= columns and height <= rows:
        return size
    fitted_width = max(1, min(columns, rows * width // height))  # the largest whose exact height fits (integers)
    fitted_height = max(1, min(rows, round(fitted_width * height / width)))
    return fitted_width, fitted_height


def fitted_protocol(
    protocol: Protocol, view: tuple[int, int]
) -> tuple[Protocol, dict[str, tuple[tuple[int, int], tuple[int, int]]]]:
    """``protocol`` with every scene larger than ``view`` (one eye's ``(rows, columns)``) fitted to it.

    Only the camera's pixel count changes (:func:`fit_size`); its physical screen width, viewing
    distance and eye separation stay, so the stimulus shows the same geometry at a coarser pixel
    pitch, and the stimulus hash names the fitted size. Returns the protocol and, per fitted
    scene, ``(scene size, fitted size)`` as ``(width, height)`` pairs.
    """
    fits = {}
    scenes = []
    for study_scene in protocol.scenes:
        camera = study_scene.scene.camera
        size = (camera.width_px, camera.height_px)
        fitted = fit_size(size, view)
        if fitted != size:
            fits[study_scene.name] = (size, fitted)
            camera = dataclasses.replace(camera, width_px=fitted[0], height_px=fitted[1])
            study_scene = dataclasses.replace(study_scene, scene=dataclasses.replace(study_scene.scene, camera=camera))
        scenes.append(study_scene)
    return dataclasses.replace(protocol, scenes=tuple(scenes)), fits


def describe_fits(fits: dict[str, tuple[tuple[int, int], tuple[int, int]]]) -> str:
    """``"frog_A 1024x768 -> 960x720, ..."`` (what a session records of its fitted stimuli)."""
    return ", ".join(
        f"{name} {'x'.join(map(str, size))} -> {'x'.join(map(str, fitted))}" for name, (size, fitted) in fits.items()
    )


#: ``(done, total, elapsed_s)`` before each stimulus is rendered and once after the last.
Progress = Callable[[int, int, float], None]


def stimuli_to_render(stimuli: StudyStimuli, conditions: tuple[str, ...], cache_dir: Path) -> list[tuple[str, str]]:
    """The ``(scene, condition)`` stimuli not (whole) in the stimulus cache."""
    return [
        (name, condition)
        for name in stimuli.scenes
        for condition in conditions
        if cache.lookup(Path(cache_dir), stimuli.stimulus_hash(name, condition)) is None
    ]


def prepare_stimuli(
    stimuli: StudyStimuli, conditions: tuple[str, ...], cache_dir: Path, progress: Progress | None = None
) -> dict[tuple[str, str], Path]:
    """Every ``(scene, condition)`` stimulus in the stimulus cache, rendered where missing; its folder.

    Each scene is rendered from the volume ``stimuli`` loaded for it (once per distinct
    volume), windowed and bricked once for all of its conditions.

    ``progress`` is told how far the rendering is (only the stimuli that must be rendered count).
    A stimulus out of brightness tolerance (its stimulus.json ``brightness.within_tolerance``)
    is refused, all of them named in one line, unless ``stimuli.brightness_override``; the
    stimuli stay cached either way.
    """
    # here, not the top's name: looked up at each call, where a test counts the windowings
    from renderer.render import prepare_volume

    casters: list[GpuRayCaster] = []

    def caster() -> GpuRayCaster:  # one caster, made only if something must be rendered
        if not casters:
            casters.append(GpuRayCaster())
        return casters[0]

    missing = set(stimuli_to_render(stimuli, conditions, cache_dir))
    started, done = time.monotonic(), 0
    folders = {}
    outside = []
    for name, prepared in stimuli.scenes.items():
        windowed = None  # the scene's loaded volume windowed and bricked, once for all its conditions
        for condition in conditions:
            if progress is not None and (name, condition) in missing:
                progress(done, len(missing), time.monotonic() - started)
            record = {"software_version": package_version(), "scene_file": str(prepared.scene.source)}
            key = stimuli.stimulus_hash(name, condition)
            if (name, condition) in missing and windowed is None:
                windowed = prepare_volume(prepared.scene, prepared.volume)
            # a window's context stays reachable
            with offscreen_rendering() if (name, condition) in missing else nullcontext():
                folder, built = cached_stimulus(prepared.scene, condition, key, cache_dir, caster, windowed, record)
            folders[(name, condition)] = folder
            written = built.record if built is not None else json.loads((folder / "stimulus.json").read_text())
            if not written["brightness"]["within_tolerance"]:
                outside.append(f"{name} {condition}: {brightness_miss(written['brightness'])}")
            done += (name, condition) in missing
    if progress is not None and missing:
        progress(done, len(missing), time.monotonic() - started)
    if outside and not stimuli.brightness_override:
        raise InputError(
            f"{len(outside)} stimuli out of brightness tolerance: "
            f"{'; '.join(outside)}; a scene in mode paper can ask for "
            '[thaumatrope] brightness = "linear", a small --stimulus-size matches worse; or run with '
            "--override-brightness (recorded in every trial row)"
        )
    return folders


def brightness_miss(brightness: dict) -> str:
    """How a stimulus.json ``brightness`` misses its tolerance, in a few words."""
    ratio, tolerance = brightness["luminance_ratio"], brightness["tolerance"]
    shown = "n/a" if ratio is None else f"{ratio:.3f}"
    share = brightness.get("modulation_share")
    modulation = "" if share is None else (
        f"modulation {share:.2f} of the paper stimulus's (at least {tolerance['modulation_share']:g}), "
    )
    return (
        f"luminance {shown} of the traditional (within {tolerance['luminance']:.0%}), "
        f"{brightness['clipped_share']:.1%} clipped (at most {tolerance['clipped_share']:.0%}), "
        f"{modulation}mode {brightness['mode']}"
    )


def time_left(done: int, total: int, elapsed_s: float) -> str:
    """``"about 40 s left"`` from the mean time per stimulus so far (``"estimating"`` before the first).

    >>> time_left(2, 6, 20.0)
    'about 40 s left'
    """
    if done == 0:
        return "estimating the time"
    left = elapsed_s / done * (total - done)
    return f"about {left:.0f} s left" if left < 120 else f"about {left / 60:.0f} min left"
