"""A scene's sampling chosen from its measured error (the library behind ``thaumatrope tune``).

For the content and, separately, the additional cue (the same march with opacities scaled by
Eq. 2's ``beta``), every candidate :class:`Sampling` (step 1/4 to 4 voxels, post-classified or
pre-integrated, two table sizes each, early termination 0.99 or 0.999) is rendered on the
caster and compared with the float64 reference (``renderer.reference``: post-classified,
4096-entry table, 1/8-voxel step, termination 0.9999, as ``benchmarks.accuracy``) on a
stratified sample of the image's rays. The choice is the cheapest candidate, by its time on
the caster, whose error meets the target for both: the content and the cue come from one march
that shares every sample (``GpuRayCaster.render_with_cue``), so they take one sampling, and
the time of a candidate is that march's.

What is compared is what the participant sees. Each image (candidate and reference, content
and cue) is luminance-mapped (Eq. 3-4, ``thaumatrope.tone_map``) with the reference content's
key (the log-average over the foreground rays of the sample; the cue too, as the pipeline maps
the feature with the content's key; see :func:`squared_errors` for why one key), clamped and
scaled to 8-bit units; the candidate is rounded to
8 bits as a display shows it, the reference is not. The error is the RMSE over the sample's
rays and the three channels. Background rays count (they are part of the image and often
exact). The cue stands in for the selected feature, dimmed as the feature is but with a mask of
ones: the feature's mask, at most 1, only lowers its error.

Default target: ``DEFAULT_ERROR`` = 2.0 codes RMSE of the displayed stimulus. No 8-bit image
comes nearer the reference than the reference itself rounded to 8 bits: its *8-bit floor*,
1/sqrt(12) = 0.29 codes for an image whose values spread evenly and 0.10-0.21 on the shipped
scenes (their black background rounds exactly), printed with every tuning. On an 8-bit sRGB
display one code is about one just-noticeable difference at mid-grey in a uniform field, and
in an image the content masks more; an error spread over the image at twice the display's own
step stays at the edge of what a participant can see, and the floor takes little of it (the
rendering's own share is at least sqrt(4 - 0.29^2) = 1.98 codes). One code would be out of
reach for most cues: a nearly opaque cue takes its colour from its first sample inside the
material, and every step (the reference's 1/8 voxel
too) puts that sample elsewhere, so its error falls slowly with the step (above 1.2 codes at
every step on the Engine; 8 codes on Shepp-Logan A, where no candidate meets 2). A target
below the floor asks for the impossible; the command says so.

Uncertainty: the mean of the per-ray squared errors has the CLT interval
``m +- z s / sqrt(n)`` (``confidence`` 0.95); the RMSE's is its square root. A candidate meets
the target when the interval's upper end does (content and cue), so the choice holds at that
confidence. With ``DEFAULT_RAYS`` = 4096 rays the interval's half-width is about 5% of the
estimate (10% with 1024, 25% with 256; Engine A, ``docs/benchmarks.md``, with the command).

Every ray is a point of the image; an image's RMSE is the mean over its area of the squared
error, so a ray sample from a small image estimates the same number as one from the full-size
image, and ``--size`` lets the tuning run small. Times are measured at that size, on
:func:`march_clock`; the warning of ``stimulus`` compares times as ratios, which the size
changes little.

The command itself checks its choice on the other eye with a fresh sample of rays; a choice
that fails there is dropped for the next cheapest.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from data_schema import validate
from renderer.march import CuePass, MarchInputs
from renderer.reference import render_reference_pixels
from renderer.render import PreparedVolume, march_inputs, prepare_volume, scene_light_occlusion
from renderer.scene import Scene
from renderer.stimulus import FOREGROUND_OPACITY, cue_opacity_scale
from renderer.thaumatrope import dimming_factor, dimming_sums, log_average, luminance, tone_map
from renderer.transfer import POST_TABLE_SIZE
from thaumatrope.errors import InputError
from thaumatrope.output import write_atomically

DEFAULT_ERROR = 2.0
DEFAULT_RAYS = 4096
DEFAULT_CONFIDENCE = 0.95
#: The reference march (as ``benchmarks.accuracy``'s): fine step, post-classified, full table,
#: no early stop to speak of.
REFERENCE_STEP = 0.125
REFERENCE_TABLE_SIZE = 4096
REFERENCE_TERMINATION = 0.9999
STEPS = (0.25, 0.5, 1.0, 2.0, 4.0)
POST_TABLE_SIZES = (1024, 4096)
PRE_TABLE_SIZES = (128, 256)
TERMINATIONS = (0.99, 0.999)
#: Timed marches per candidate, one per round, after the warm-up (the least kept).
TIMING_ROUNDS = 3
#: ``stimulus`` warns when the scene's sampling costs more than this times the tuned choice.
COST_RATIO_WARNING = 2.0


@dataclass(frozen=True)
class Sampling:
    """One candidate: sample step (voxels), classification, table size, early termination."""

    step: float
    preintegrated: bool
    table_size: int
    termination: float

    @classmethod
    def of(cls, scene: Scene) -> Sampling:
        """The sampling a scene uses now."""
        return cls(
            float(scene.step), bool(scene.preintegrated), int(scene.classification_size), float(scene.early_termination)
        )

    def applied(self, scene: Scene) -> Scene:
        """``scene`` with this sampling."""
        return dataclasses.replace(
            scene,
            step_voxels=self.step,
            preintegrated=self.preintegrated,
            table_size=self.table_size,
            early_termination=self.termination,
        )

    @property
    def label(self) -> str:
        """``step 1 pre-integrated 256, stop 0.99``."""
        mode = "pre-integrated" if self.preintegrated else "post-classified"
        return f"step {self.step:g} {mode} {self.table_size}, stop {self.termination:g}"


def candidates() -> list[Sampling]:
    """Every candidate sampling."""
    out = []
    for step in STEPS:
        for preintegrated, sizes in ((False, POST_TABLE_SIZES), (True, PRE_TABLE_SIZES)):
            out += [Sampling(step, preintegrated, size, stop) for size in sizes for stop in TERMINATIONS]
    return out


@dataclass(frozen=True)
class Estimate:
    """RMSE (8-bit units) from a ray sample, with its interval."""

    rmse: float
    low: float
    high: float
    rays: int

    @classmethod
    def of(cls, squared: np.ndarray, confidence: float = DEFAULT_CONFIDENCE) -> Estimate:
        """From per-ray squared errors: the CLT interval of their mean, square-rooted.

        >>> e = Estimate.of(np.array([1.0, 1.0, 1.0, 1.0]))
        >>> e.rmse, e.low, e.high
        (1.0, 1.0, 1.0)
        """
        from scipy.stats import norm  # here, not at the top: scipy.stats alone is 2 s of every `thaumatrope --help`

        squared = np.asarray(squared, dtype=np.float64)
        n = squared.size
        mean = float(squared.mean())
        half = float(norm.ppf(0.5 + confidence / 2) * squared.std(ddof=1) / np.sqrt(n)) if n > 1 else float("inf")
        return cls(float(np.sqrt(mean)), float(np.sqrt(max(mean - half, 0.0))), float(np.sqrt(mean + half)), n)


def ray_sample(width: int, height: int, count: int, seed: int = 0) -> np.ndarray:
    """Flat pixel indices of a stratified sample: one pixel drawn at random in each cell of a grid.

    The grid has about ``count`` cells of the image's aspect, so the sample covers the image;
    every pixel when ``count`` is at least the image's.

    >>> ray_sample(4, 3, 100).tolist()
    [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11]
    """
    if count >= width * height:
        return np.arange(width * height)
    columns = max(1, min(width, int(round(np.sqrt(count * width / height)))))
    rows = max(1, min(height, int(round(count / columns))))
    rng = np.random.default_rng(seed)
    x_edges = np.linspace(0, width, columns + 1).astype(int)
    y_edges = np.linspace(0, height, rows + 1).astype(int)
    xs = x_edges[:-1, None] + (rng.random((columns, rows)) * np.diff(x_edges)[:, None]).astype(int)
    ys = y_edges[None, :-1] + (rng.random((columns, rows)) * np.diff(y_edges)[None, :]).astype(int)
    return np.unique((ys * width + xs).ravel())


def displayed_8bit(rgba: np.ndarray, key_log_average: float, scene: Scene, rounded: bool) -> np.ndarray:
    """Rays (k, 4) as displayed: Eq. 3-4 with this key, clamped, in 8-bit units (rounded if asked)."""
    settings = scene.pipeline
    mapped = tone_map(np.clip(rgba[:, :3], 0.0, 1.0), key_log_average, settings.key, settings.white, settings.gain)
    values = 255.0 * np.asarray(mapped, dtype=np.float64)
    return np.rint(values) if rounded else values


def content_key(rgba: np.ndarray, scene: Scene) -> float:
    """Eq. 3's log-average over the foreground rays of a sample (every ray if none is)."""
    foreground = rgba[:, 3] > FOREGROUND_OPACITY
    return log_average(
        np.clip(rgba[:, None, :3], 0.0, 1.0),
        foreground[:, None] if foreground.any() else None,
        scene.pipeline.log_delta,
    )


def displayed_parts(rays: dict[str, np.ndarray], scene: Scene, rounded: bool, key: float) -> dict[str, np.ndarray]:
    """Content and cue rays (k, 4 each) as displayed, in 8-bit units: both mapped with ``key`` (a
    content's log-average); the cue first dimmed to the content's luminance
    (``thaumatrope.dimming_factor`` with a mask of ones: the feature's mask, at most 1, only
    lowers its error)."""
    out = {"content": displayed_8bit(rays["content"], key, scene, rounded)}
    if "cue" in rays:
        cue = np.clip(rays["cue"], 0.0, 1.0)
        ones = np.ones(len(cue))
        factor = dimming_factor(
            *dimming_sums(ones, luminance(cue[:, :3]), luminance(np.clip(rays["content"][:, :3], 0.0, 1.0)))
        )
        out["cue"] = displayed_8bit(cue * np.array([factor, factor, factor, 1.0]), key, scene, rounded)
    return out


def squared_errors(
    image: dict[str, np.ndarray], reference: dict[str, np.ndarray], scene: Scene
) -> dict[str, np.ndarray]:
    """Per ray and part (``content``, ``cue``): the mean over channels of the squared displayed error.

    Both are mapped with the reference content's key: Eq. 3's log-average over a foreground cut
    at an opacity (``FOREGROUND_OPACITY``) jumps when a few faint rays cross the cut, which is a
    property of the foreground's definition, not of the sampling.
    """
    key = content_key(reference["content"], scene)
    shown, exact = displayed_parts(image, scene, True, key), displayed_parts(reference, scene, False, key)
    return {part: ((shown[part] - exact[part]) ** 2).mean(axis=1) for part in shown}


def floor_of(reference: dict[str, np.ndarray], scene: Scene) -> dict[str, float]:
    """The 8-bit floor per part: RMSE of the displayed reference rounded to 8 bits, against itself."""
    exact = displayed_parts(reference, scene, False, content_key(reference["content"], scene))
    return {part: float(np.sqrt(np.mean((np.rint(values) - values) ** 2))) for part, values in exact.items()}


def part_inputs(scene: Scene, prepared: PreparedVolume, lights: dict | None = None) -> dict[str, MarchInputs]:
    """The march inputs of the content and of the cue (Eq. 2's ``beta``), without probes; the
    content's carry the cue's classification and light volume as their cue pass (one march).

    ``lights`` keeps the light volumes between samplings that share them (their classification
    table size: ``scene_light_occlusion`` reads a post-classification table), so that each is
    computed and uploaded once.
    """
    scale = cue_opacity_scale(scene, prepared)
    transfers = {"content": scene.transfer, "cue": scene.transfer.scaled_opacity(scale.beta)}
    unlit = dataclasses.replace(scene, shading=dataclasses.replace(scene.shading, enabled=False))
    out = {}
    for part, transfer in transfers.items():
        inputs = dataclasses.replace(march_inputs(unlit, prepared, transfer), probes=np.zeros((0, 4)))
        if scene.shading.enabled:
            key = (part, POST_TABLE_SIZE if scene.preintegrated else scene.classification_size)
            if lights is None or key not in lights:
                light = scene_light_occlusion(scene, prepared, transfer, inputs.texture_to_world)
                if lights is None:
                    lights = {}
                lights[key] = light
            inputs = dataclasses.replace(inputs, light_occlusion=lights[key])
        out[part] = inputs
    cue = CuePass(out["cue"].classification, out["cue"].light_occlusion)
    out["content"] = dataclasses.replace(out["content"], cue=cue)
    return out


def reference_rays(scene: Scene, prepared: PreparedVolume, pixels: np.ndarray, eye: str) -> dict[str, np.ndarray]:
    """The float64 reference of content and cue at the sampled pixels, RGBA (k, 4) each."""
    fine = Sampling(REFERENCE_STEP, False, REFERENCE_TABLE_SIZE, REFERENCE_TERMINATION).applied(scene)
    return {
        part: render_reference_pixels(inputs, fine.camera, eye, pixels)[0]
        for part, inputs in part_inputs(fine, prepared).items()
    }


def caster_images(scene: Scene, inputs: dict[str, MarchInputs], caster, eye: str) -> dict[str, np.ndarray]:
    """Content and cue of one eye from the caster (one march), full images."""
    content, _, cue = caster.render_with_cue(inputs["content"], scene.camera, eye)
    return {"content": content, "cue": cue}


def march_clock(caster) -> tuple[str, object]:
    """The clock a march is timed with: process CPU time on a software GL (llvmpipe: the march is
    this process's threads' work, which other load on a shared machine does not add to), wall
    time on a GPU."""
    software = "llvmpipe" in str(caster.ctx.info.get("GL_RENDERER", "")).lower()
    return ("cpu", time.process_time) if software else ("wall", time.perf_counter)


def march_ms(scene: Scene, inputs: dict[str, MarchInputs], caster, eye: str, clock=time.perf_counter) -> float:
    """ms of one content-and-cue march of one eye (read-back included), its textures already uploaded.

    One untimed march first: the caster keeps a few textures, and a round over every candidate
    evicts the others' tables and light volumes, which a stimulus uploads once for both eyes.
    """
    caster.render_with_cue(inputs["content"], scene.camera, eye)
    start = clock()
    caster.render_with_cue(inputs["content"], scene.camera, eye)
    return 1000.0 * (clock() - start)


@dataclass
class Measurement:
    """One candidate on one scene: its time on the caster and its errors."""

    sampling: Sampling
    ms: float
    errors: dict[str, Estimate]

    def meets(self, target: float) -> bool:
        """Whether the upper end of every part's interval is within ``target``."""
        return all(e.high <= target for e in self.errors.values())

    def as_dict(self, target: float) -> dict:
        """JSON-ready (``data_schema/tune.schema.json``, ``candidates`` items)."""
        return {
            **dataclasses.asdict(self.sampling),
            "ms": round(self.ms, 3),
            "meets_target": self.meets(target),
            **{
                part: {k: round(v, 4) if isinstance(v, float) else v for k, v in dataclasses.asdict(e).items()}
                for part, e in self.errors.items()
            },
        }


def measure(scene: Scene, prepared: PreparedVolume, caster, samplings: list[Sampling], pixels: np.ndarray,
            reference: dict[str, np.ndarray], eye: str = "left", confidence: float = DEFAULT_CONFIDENCE,
            rounds: int = TIMING_ROUNDS, progress=None) -> list[Measurement]:
    """Each sampling's errors at ``pixels`` against ``reference``, and its time on the caster.

    The error render is each sampling's warm-up; then ``rounds`` timed marches of every
    sampling (:func:`march_ms`, on :func:`march_clock`), taken in turn so that swings in the
    machine's load hit all alike, and the least of each kept: other work only ever adds time.
    """
    lights: dict = {}
    _, clock = march_clock(caster)
    prepared_inputs = []
    out = []
    for sampling in samplings:
        candidate = sampling.applied(scene)
        inputs = part_inputs(candidate, prepared, lights)
        images = caster_images(candidate, inputs, caster, eye)
        flat = {part: image.reshape(-1, 4)[pixels].astype(np.float64) for part, image in images.items()}
        errors = {part: Estimate.of(sq, confidence) for part, sq in squared_errors(flat, reference, scene).items()}
        prepared_inputs.append((candidate, inputs))
        out.append(Measurement(sampling, float("inf"), errors))
    for _ in range(rounds):
        for measurement, (candidate, inputs) in zip(out, prepared_inputs):
            measurement.ms = min(measurement.ms, march_ms(candidate, inputs, caster, eye, clock))
    if progress is not None:
        for measurement in out:
            progress(measurement)
    return out


def choose(measurements: list[Measurement], target: float) -> tuple[Measurement | None, Measurement | None]:
    """The cheapest measurement meeting ``target``, and the next cheaper one (which fails)."""
    by_time = sorted(measurements, key=lambda m: m.ms)
    chosen = next((m for m in by_time if m.meets(target)), None)
    if chosen is None:
        return None, None
    cheaper = [m for m in by_time if m.ms < chosen.ms]
    return chosen, (cheaper[-1] if cheaper else None)


def fingerprint(scene: Scene) -> str:
    """What a tuning depends on besides the sampling: every setting but the sampling, size, name,
    probes and the traditional stimulus's gain; the volume by its file's name, not where this
    checkout finds it."""
    settings = scene.settings()
    for key in ("name", "probes"):
        settings.pop(key)
    if "path" in settings["volume"]:
        settings["volume"] = {**settings["volume"], "path": Path(settings["volume"]["path"]).name}
    settings["render"] = {"jitter_seed": settings["render"]["jitter_seed"]}
    for key in ("preintegrated", "table_size"):
        settings["transfer_function"].pop(key)
    settings["thaumatrope"].pop("traditional_gain")  # the traditional's brightness, not the sampling's error
    return hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()[:16]


@dataclass
class TuneResult:
    """What ``tune`` measured on one scene and what it chose."""

    scene: Scene
    target: float
    confidence: float
    size: tuple[int, int]
    rays: int
    seed: int
    floors: dict[str, float]
    measurements: list[Measurement]
    chosen: Measurement | None
    next_cheaper: Measurement | None
    check: dict[str, Estimate] | None  # the chosen sampling on the other eye, a fresh sample
    dropped: list[Measurement]  # cheaper choices that failed the check
    clock: str = "wall"  # what ``ms`` counts: "cpu" (process, software GL) or "wall"

    def record(self) -> dict:
        """JSON-ready (``data_schema/tune.schema.json``)."""
        current = Sampling.of(self.scene)
        return {
            "scene": self.scene.name,
            "fingerprint": fingerprint(self.scene),
            "target_rmse": self.target,
            "confidence": self.confidence,
            "size": list(self.size),
            "rays": self.rays,
            "seed": self.seed,
            "clock": self.clock,
            "floor": {part: round(v, 4) for part, v in self.floors.items()},
            "scene_sampling": dataclasses.asdict(current),
            "chosen": None if self.chosen is None else dataclasses.asdict(self.chosen.sampling),
            "next_cheaper": None if self.next_cheaper is None else dataclasses.asdict(self.next_cheaper.sampling),
            "check_other_eye": None
            if self.check is None
            else {part: round(e.high, 4) for part, e in self.check.items()},
            "candidates": [m.as_dict(self.target) for m in self.measurements],
        }


def tune(
    scene: Scene,
    caster,
    target: float = DEFAULT_ERROR,
    rays: int = DEFAULT_RAYS,
    seed: int = 0,
    confidence: float = DEFAULT_CONFIDENCE,
    samplings: list[Sampling] | None = None,
    prepared: PreparedVolume | None = None,
    rounds: int = TIMING_ROUNDS,
    progress=None,
) -> TuneResult:
    """Measure every candidate on ``scene`` (at its camera's size), choose, and check the choice on the right eye."""
    prepared = prepared or prepare_volume(scene)
    camera = scene.camera
    samplings = list(samplings or candidates())
    if Sampling.of(scene) not in samplings:
        samplings.append(Sampling.of(scene))  # the scene's own sampling is always measured
    pixels = ray_sample(camera.width_px, camera.height_px, rays, seed)
    reference = reference_rays(scene, prepared, pixels, "left")
    measurements = measure(scene, prepared, caster, samplings, pixels, reference, "left", confidence, rounds, progress)
    floors = floor_of(reference, scene)
    passing = [m for m in measurements if m.meets(target)]
    dropped = []
    chosen = check = None
    if passing:
        check_pixels = ray_sample(camera.width_px, camera.height_px, rays, seed + 1)
        check_reference = reference_rays(scene, prepared, check_pixels, "right")
        for candidate in sorted(passing, key=lambda m: m.ms):
            applied = candidate.sampling.applied(scene)
            images = caster_images(applied, part_inputs(applied, prepared), caster, "right")
            flat = {part: image.reshape(-1, 4)[check_pixels].astype(np.float64) for part, image in images.items()}
            estimates = {
                part: Estimate.of(sq, confidence) for part, sq in squared_errors(flat, check_reference, scene).items()
            }
            if all(e.high <= target for e in estimates.values()):
                chosen, check = candidate, estimates
                break
            dropped.append(candidate)
    next_cheaper = None
    if chosen is not None:
        cheaper = sorted((m for m in measurements if m.ms < chosen.ms), key=lambda m: m.ms)
        next_cheaper = cheaper[-1] if cheaper else None
    return TuneResult(scene, target, confidence, (camera.width_px, camera.height_px), len(pixels), seed, floors,
                      measurements, chosen, next_cheaper, check, dropped, march_clock(caster)[0])


def chart(result: TuneResult, path: Path) -> Path:
    """Speed against accuracy, content and cue: every candidate with its interval, target and
    floor, the choice marked."""
    import matplotlib.ticker
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    plain = matplotlib.ticker.FuncFormatter(lambda value, _: f"{value:g}")
    figure = Figure(figsize=(11, 4.4))  # no pyplot: nothing process-wide is chosen
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, 2, sharey=True)
    series = sorted(
        {(m.sampling.preintegrated, m.sampling.table_size, m.sampling.termination) for m in result.measurements}
    )
    for axis, part in zip(axes, ("content", "cue")):
        for preintegrated, size, stop in series:
            points = sorted(
                (
                    m
                    for m in result.measurements
                    if (m.sampling.preintegrated, m.sampling.table_size, m.sampling.termination)
                    == (preintegrated, size, stop)
                ),
                key=lambda m: m.sampling.step,
            )
            x = [m.ms for m in points]
            y = [max(m.errors[part].rmse, 1e-2) for m in points]
            low = [max(y_i - max(m.errors[part].low, 1e-2), 0) for y_i, m in zip(y, points)]
            high = [m.errors[part].high - y_i for y_i, m in zip(y, points)]
            label = f"{'pre-integrated' if preintegrated else 'post-classified'} {size}, stop {stop:g}"
            axis.errorbar(x, y, yerr=[low, high], marker="o", markersize=3, capsize=2, linewidth=1, label=label)
            for m, x_i, y_i in zip(points, x, y):
                axis.annotate(f"{m.sampling.step:g}", (x_i, y_i), textcoords="offset points", xytext=(3, 3), fontsize=6)
        axis.axhline(result.target, color="black", linewidth=1, label=f"target {result.target:g}")
        axis.axhline(result.floors[part], color="grey", linestyle="--", linewidth=1, label="8-bit floor")
        for marked, style, name in (
            (result.chosen, {"marker": "*", "s": 220, "color": "gold", "edgecolors": "black"}, "chosen"),
            (
                result.next_cheaper,
                {"marker": "X", "s": 120, "color": "red", "edgecolors": "black"},
                "next cheaper (fails)",
            ),
        ):
            if marked is not None:
                axis.scatter([marked.ms], [max(marked.errors[part].rmse, 1e-2)], zorder=5, label=name, **style)
        axis.set_xscale("log")
        axis.set_yscale("log")
        axis.xaxis.set_major_formatter(plain)
        axis.xaxis.set_minor_formatter(plain)
        axis.yaxis.set_major_formatter(plain)
        axis.set_xlabel(f"ms per eye ({result.clock}), content and cue in one march (least of the rounds)")
        axis.set_title(part)
        axis.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("RMSE of the displayed 8-bit image (codes)")
    axes[1].legend(fontsize=6, loc="upper right")
    width, height = result.size
    figure.suptitle(
        f"{result.scene.name}, {width}x{height}, {result.rays} rays: speed against accuracy (labels: step in voxels)"
    )
    figure.tight_layout()
    write_atomically(path, lambda partial: figure.savefig(partial, dpi=100, format="png"))
    return path


def write_choice(scene_path: Path, sampling: Sampling, record_name: str, target: float) -> None:
    """Write the sampling into the scene file, keeping its comments and order; name the record.

    ``[render] step``, ``early_termination`` and ``tuning``; ``[transfer_function] preintegrated``
    and ``table_size``. Missing tables are added at the end. The scene file is changed in place
    (:func:`~thaumatrope.output.write_in_place`): its mode, owner and hard links stay; a link, a
    read-only file or one that is not a regular file is refused (``tune --write`` checks it
    before measuring, with :func:`~thaumatrope.output.check_in_place`).
    """
    import tomlkit  # here: tomlkit is 10 ms of --help, and only --write needs it

    from renderer.inputs import read_text
    from thaumatrope.output import write_in_place

    document = tomlkit.parse(read_text(scene_path, "scene file"))
    note = f"chosen by `thaumatrope tune` (target RMSE {target:g})"
    transfer = document.setdefault("transfer_function", tomlkit.table())
    render = document.setdefault("render", tomlkit.table())
    for table, key, value in (
        (transfer, "preintegrated", sampling.preintegrated),
        (transfer, "table_size", sampling.table_size),
        (render, "step", sampling.step),
        (render, "early_termination", sampling.termination),
    ):
        item = tomlkit.item(value)
        item.comment(note)
        item.trivia.comment_ws = "  "
        table[key] = item
    render["tuning"] = record_name
    write_in_place(scene_path, tomlkit.dumps(document))


def read_record(path: Path) -> dict:
    """A tune record, validated."""
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: tune record not found (run `thaumatrope tune SCENE --write`)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputError(f"{path}: cannot read tune record ({error})") from None
    validate(record, "tune", str(path))
    return record


def sampling_warning(scene: Scene) -> str | None:
    """One line when the scene's sampling misses its tuned target or costs over 2x the tuned choice.

    Cheap: reads the tune record the scene names (``[render] tuning``) and measures nothing.
    None when the scene names no record, or its sampling is within target and cost. ``stimulus``
    and ``prepare`` print it.
    """
    if scene.tuning is None:
        return None
    fix = f"run `thaumatrope tune {scene.source or scene.name} --write`"
    try:
        record = read_record(scene.tuning)
    except InputError as error:
        return f"{error}; {fix}"
    if record["fingerprint"] != fingerprint(scene):
        return f"the scene changed since its sampling was tuned ({scene.tuning.name}); {fix}"
    current = dataclasses.asdict(Sampling.of(scene))
    same = lambda row: all(row[key] == value for key, value in current.items())
    row = next((row for row in record["candidates"] if same(row)), None)
    if row is None:
        return f"sampling {Sampling(**current).label} was not measured by the tune record {scene.tuning.name}; {fix}"
    target = record["target_rmse"]
    if not row["meets_target"]:
        worst = max(row["content"]["high"], row["cue"]["high"])
        return (
            f"sampling {Sampling(**current).label} misses the target RMSE {target:g} (up to {worst:.2f} codes); {fix}"
        )
    chosen = record["chosen"]
    chosen_row = (
        None
        if chosen is None
        else next((r for r in record["candidates"] if all(r[k] == v for k, v in chosen.items())), None)
    )
    if chosen_row is not None and row["ms"] > COST_RATIO_WARNING * chosen_row["ms"]:
        return (f"sampling {Sampling(**current).label} costs {row['ms'] / chosen_row['ms']:.1f}x the tuned choice "
                f"({Sampling(**chosen).label}); {fix}")
    return None
