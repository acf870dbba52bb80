"""The stimuli of a study, prepared before its first trial: volumes, stand-ins, hashes, probe truth.

Each distinct volume is loaded once per process. A trial's stimulus is named by its cache key
(:func:`renderer.cache.stimulus_key`: the volume's bytes, the scene's settings, the condition
and the renderer's code), which is what the window presenter looks up in the stimulus cache;
which probe is nearer comes from the geometry alone (:func:`renderer.camera.probe_depth_truth`
on the probes placed as the ray march places them).

A missing volume file is reported, with what to supply, before anything is written. Under
``--stand-in`` it is replaced by the procedural phantom ``[datasets.<name>]`` names, of the
size it states, and every trial row says so; the probes keep their volume coordinates, so the
truth is that of the stand-in's geometry.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

from renderer.cache import stimulus_key
from renderer.camera import probe_depth_truth
from renderer.errors import InputError
from renderer.march import placement, rotation_matrix
from renderer.render import load_scene_volume, probe_world_centre, volume_file_present
from renderer.scene import Scene
from renderer.volume import Volume
from study.protocol import Protocol, StudyScene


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
            "supply them there or set THAUMATROPE_VOLUMES to the folder that holds them, or run with --stand-in for a dry run"
        )
    for scenes in missing.values():
        dataset = scenes[0].dataset
        if protocol.dataset_info(dataset).stand_in_shape is None:
            raise InputError(
                f"{protocol.path}: --stand-in: dataset {dataset!r} states no size for its stand-in; "
                f"add [datasets.{dataset}] stand_in_shape = [nx, ny, nz]"
            )
    return missing


def probe_truth(scene: Scene, volume: Volume) -> dict:
    """Which probe is nearer, placed as :func:`renderer.render.march_inputs` places them."""
    rotation = rotation_matrix(scene.azimuth, scene.elevation, scene.roll)
    texture_to_world, _ = placement(volume.affine, volume.shape_xyz, rotation, scene.volume_width_mm)
    red = probe_world_centre(texture_to_world, scene.probes.red)
    green = probe_world_centre(texture_to_world, scene.probes.green)
    return probe_depth_truth(scene.camera, red, green)


class StudyStimuli:
    """Every scene of a protocol, prepared; stimulus hashes computed once per (scene, condition)."""

    def __init__(self, protocol: Protocol, stand_in: bool, brightness_override: bool = False) -> None:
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
                source = f"stand-in: {info.stand_in_phantom} phantom {'x'.join(map(str, info.stand_in_shape))} for the missing {study_scene.scene.volume['path']}"
            else:
                source = scene.volume.get("path") or f"phantom: {scene.volume['phantom']}"
            spec = json.dumps(scene.volume, sort_keys=True)
            if spec not in volumes:
                volumes[spec] = load_scene_volume(scene)
            volume = volumes[spec]
            truth = probe_truth(scene, volume)
            if truth["nearer"] == "tie":
                raise InputError(
                    f"{study_scene.path}: the red and green probes are at the same depth: the depth judgment has no answer"
                )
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
        return f"the red probe is the nearer one in {red} of {len(nearer)} scenes: answering always red would score {red / len(nearer):.0%}"
