"""Scene files: TOML, validated against ``data_schema/scene.schema.json`` on load.

A scene says which volume to show and how: value window, transfer function, sampling, view,
stereo geometry, shading, cutting planes and the two depth probes. Every field but
``[volume]`` has a default; ``docs/scene-format.md`` describes them all.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from data_schema import validate
from renderer.camera import StereoCamera
from renderer.inputs import load_toml, path_problem
from renderer.transfer import POST_TABLE_SIZE, PRE_TABLE_SIZE, TransferFunction
from thaumatrope.errors import InputError

DEFAULT_POINTS = [
    [0.0, 0.0, 0.0, 0.0, 0.0],
    [0.3, 0.9, 0.6, 0.3, 0.0],
    [0.6, 1.0, 0.9, 0.7, 0.08],
    [1.0, 1.0, 1.0, 1.0, 0.4],
]


@dataclass(frozen=True)
class Cut:
    """A cutting plane: ``point`` in volume coordinates, ``normal`` in the volume's physical frame."""

    point: tuple[float, float, float]
    normal: tuple[float, float, float]


@dataclass(frozen=True)
class Probes:
    """Red and green probe centres (volume coordinates) and radius (fraction of the largest extent)."""

    red: tuple[float, float, float]
    green: tuple[float, float, float]
    radius: float = 0.012


@dataclass(frozen=True)
class Shading:
    """Gradient-free shading settings (``renderer.shading``)."""

    enabled: bool = False
    ambient: float = 0.35
    diffuse: float = 0.65
    blur_sigma: float = 1.0
    light_direction: tuple[float, float, float] = (0.4, -0.4, -1.0)


@dataclass(frozen=True)
class PipelineSettings:
    """The thaumatrope pipeline's parameters (``[thaumatrope]``); defaults are the paper's, but for ``brightness``."""

    penetration: float = 0.02
    epsilon: float = 1e-6
    alpha_bar_over: str = "visible"
    enhancement: float = 10.0
    mask_sigma: float = 1.5
    mask_kernel: int = 7
    key: float = 0.25
    white: float = 2.0
    gain: float = 1.5
    log_delta: float = 1e-4
    period: int = 3
    feature_rows: int = 1
    #: How static and thaumatrope are made as bright as the traditional (``renderer.stimulus``):
    #: "linear" (default), "perceptual", or "paper" (the fixed ``key``, for replication).
    brightness: str = "linear"
    #: The traditional stimulus's display values times this (at most 1); the static and the
    #: thaumatrope match the traditional so dimmed (``renderer.brightness``).
    traditional_gain: float = 1.0


@dataclass(frozen=True)
class Scene:
    """A loaded, validated scene with every default filled in."""

    name: str
    source: Path | None
    volume: dict
    dataset: str = ""
    setting: str = ""
    window: dict = field(default_factory=lambda: {"mode": "percentile", "low": 0.5, "high": 99.5})
    transfer: TransferFunction = field(default_factory=lambda: TransferFunction.from_points(DEFAULT_POINTS))
    opacity_unit_distance: float = 1.0
    preintegrated: bool = False
    table_size: int | None = None
    camera: StereoCamera = field(default_factory=StereoCamera)
    step_voxels: float | None = None
    early_termination: float = 0.99
    jitter_seed: int | None = None
    azimuth: float = 0.0
    elevation: float = 0.0
    roll: float = 0.0
    volume_width_mm: float = 200.0
    shading: Shading = field(default_factory=Shading)
    cuts: tuple[Cut, ...] = ()
    probes: Probes | None = None
    pipeline: PipelineSettings = field(default_factory=PipelineSettings)
    #: The tune record the scene names (``[render] tuning``, resolved); not a rendering setting,
    #: so not in :meth:`settings` (it does not change a stimulus's cache key).
    tuning: Path | None = None

    @property
    def classification_size(self) -> int:
        """Table entries (per axis when pre-integrated): as set, else the default of the mode."""
        if self.table_size is not None:
            return self.table_size
        return PRE_TABLE_SIZE if self.preintegrated else POST_TABLE_SIZE

    @property
    def step(self) -> float:
        """Sample distance in voxels: as set, else 0.5 (1.0 when pre-integrated)."""
        if self.step_voxels is not None:
            return self.step_voxels
        return 1.0 if self.preintegrated else 0.5

    def settings(self) -> dict:
        """Every setting as plain JSON-ready values (for render.json and cache keys)."""
        cam = self.camera
        return {
            "name": self.name,
            "dataset": self.dataset,
            "setting": self.setting,
            "volume": self.volume,
            "window": self.window,
            "transfer_function": {
                "points": self.transfer.points.tolist(),
                "opacity_unit_distance": self.opacity_unit_distance,
                "preintegrated": self.preintegrated,
                "table_size": self.classification_size,
            },
            "render": {
                "width": cam.width_px,
                "height": cam.height_px,
                "step": self.step,
                "early_termination": self.early_termination,
                "jitter_seed": self.jitter_seed,
            },
            "view": {
                "azimuth": self.azimuth,
                "elevation": self.elevation,
                "roll": self.roll,
                "volume_width_mm": self.volume_width_mm,
            },
            "stereo": {
                "interocular_mm": cam.interocular_mm,
                "viewing_distance_mm": cam.viewing_distance_mm,
                "screen_width_mm": cam.screen_width_mm,
                "screen_depth_mm": cam.screen_z_mm,
            },
            "shading": {**self.shading.__dict__, "light_direction": list(self.shading.light_direction)},
            "cuts": [{"point": list(c.point), "normal": list(c.normal)} for c in self.cuts],
            "thaumatrope": dict(self.pipeline.__dict__),
            "probes": None
            if self.probes is None
            else {"red": list(self.probes.red), "green": list(self.probes.green), "radius": self.probes.radius},
        }


def volumes_root() -> Path:
    """The folder ``{volumes}`` stands for: ``THAUMATROPE_VOLUMES``, else ``../shared/volumes`` from the folder the
    command runs in (a checkout's root: the scans beside the project), never from where the package is installed."""
    if (named := os.environ.get("THAUMATROPE_VOLUMES")) is not None:
        return Path(named)
    return Path.cwd().parent / "shared" / "volumes"


def resolve_volume_path(text: str, base: Path) -> Path:
    """Expand ``{volumes}`` and make relative paths relative to the scene's folder."""
    path = Path(text.replace("{volumes}", str(volumes_root())))
    return path if path.is_absolute() else (base / path)


def load_scene(path: str | Path) -> Scene:
    """Read, validate and fill in a scene file."""
    path = Path(path)
    return scene_from_dict(load_toml(path, "scene file"), source=path)


def scene_from_dict(document: dict, source: Path | None = None) -> Scene:
    """Validate a scene given as a dict (as parsed from TOML) and fill in the defaults."""
    label = str(source) if source else "scene"
    validate(document, "scene", label)
    volume = dict(document["volume"])
    if "path" in volume:
        if found := path_problem(volume["path"]):
            raise InputError(f"{label}: volume.path: {volume['path'][:60]!r}... {found}")
        base = source.parent if source else Path.cwd()
        volume["path"] = str(resolve_volume_path(volume["path"], base))
    tf = document.get("transfer_function", {})
    render = document.get("render", {})
    view = document.get("view", {})
    stereo = document.get("stereo", {})
    window = {"mode": "percentile", "low": 0.5, "high": 99.5, **document.get("window", {})}
    camera = StereoCamera(
        width_px=render.get("width", 1024),
        height_px=render.get("height", 768),
        interocular_mm=stereo.get("interocular_mm", 63.0),
        viewing_distance_mm=stereo.get("viewing_distance_mm", 600.0),
        screen_width_mm=stereo.get("screen_width_mm", 345.0),
        screen_z_mm=stereo.get("screen_depth_mm", 0.0),
    )
    shading = document.get("shading", {})
    probes = document.get("probes")
    for index, cut in enumerate(document.get("cuts", [])):
        if not any(cut["normal"]):
            raise InputError(f"{label}: cuts.{index}.normal: must not be zero")
    pipeline = document.get("thaumatrope", {})
    if not pipeline.get("feature_rows", 1) < pipeline.get("period", 3):
        raise InputError(f"{label}: thaumatrope.feature_rows: must be less than thaumatrope.period")
    if pipeline.get("mask_kernel", 7) % 2 == 0:
        raise InputError(f"{label}: thaumatrope.mask_kernel: must be odd")
    if not any(shading.get("light_direction", [1])):
        raise InputError(f"{label}: shading.light_direction: must not be zero")
    return Scene(
        name=document.get("name", source.stem if source else "scene"),
        source=source,
        volume=volume,
        dataset=document.get("dataset", ""),
        setting=document.get("setting", ""),
        window=window,
        transfer=TransferFunction.from_points(
            tf.get("points", DEFAULT_POINTS), where=f"{label}: transfer_function.points"
        ),
        opacity_unit_distance=tf.get("opacity_unit_distance", 1.0),
        preintegrated=tf.get("preintegrated", False),
        table_size=tf.get("table_size"),
        camera=camera,
        step_voxels=render.get("step"),
        early_termination=render.get("early_termination", 0.99),
        jitter_seed=render.get("jitter_seed"),
        azimuth=view.get("azimuth", 0.0),
        elevation=view.get("elevation", 0.0),
        roll=view.get("roll", 0.0),
        volume_width_mm=view.get("volume_width_mm", 200.0),
        shading=Shading(
            enabled=shading.get("enabled", False),
            ambient=shading.get("ambient", 0.35),
            diffuse=shading.get("diffuse", 0.65),
            blur_sigma=shading.get("blur_sigma", 1.0),
            light_direction=tuple(shading.get("light_direction", (0.4, -0.4, -1.0))),
        ),
        cuts=tuple(Cut(tuple(c["point"]), tuple(c["normal"])) for c in document.get("cuts", [])),
        probes=None
        if probes is None
        else Probes(tuple(probes["red"]), tuple(probes["green"]), probes.get("radius", 0.012)),
        pipeline=PipelineSettings(**document.get("thaumatrope", {})),
        tuning=(source.parent if source else Path.cwd()) / render["tuning"] if "tuning" in render else None,
    )

