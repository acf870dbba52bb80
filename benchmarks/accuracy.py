"""Speed against accuracy: ms per image against error to a float64 reference, ours and peers.

``python -m benchmarks.accuracy [--quick]``. For the Engine scan and the Marschner-Lobb
phantom, one cyclopean image (512x384; ``--quick`` 192x144) is rendered at sample steps of
1/4, 1/2, 1, 2 and 4 voxels by

- ours, post-classified and pre-integrated (``renderer.raycast``), at the peers' early
  termination (1 - 1/255, VTK GPU's), and post-classified at a stricter one as well
  (``FINE_TERMINATION``, 0.999: transmittance 0.1%), because termination is the other knob
  our renderer offers a user who wants accuracy (the peers' thresholds are fixed in their code),
- each installed peer (``benchmarks.peers``: VTK's FixedPoint and GPU mappers, vispy's
  ``Volume``) at its own sample distance set to the same step,

and compared with ``renderer.reference`` (float64 NumPy, trilinear, post-classified with
opacity correction) at a 1/8-voxel step and no early termination worth the name (opacity
0.9999), which stands in for the exact integral over the same trilinear field of the transfer
function as our post-classification table holds it: 4096 entries read at the nearest one,
within ``max |slope| / 8192`` of the exact function per sample. The peers sample their own
tables of the exact function (vispy: a LUT filled from ours), so their error includes that
small difference and ours does not. Error: RMSE and maximum over all pixels and channels, in 8-bit units,
of the image as displayed (ours rounded to 8 bits like the peers' RGBA8).

The same volume, transfer function, camera and size for all (the benchmark scenes of
``benchmarks.scenes``); termination as above, the peers at their own thresholds. Both
volumes are padded with two voxels of air on every side, so that the renderers' box
conventions (VTK's box ends at the outer voxel centres, ours and vispy's half a voxel further
out) do not decide the error: beyond the outer centres every renderer now sees air.

Timing as in ``benchmarks.run``: one warm-up per renderer, then repeats round-robin, median of
wall and process CPU time; a render includes the read-back.

The target: at every time budget our error at most half the best peer's. For each
budget ``b`` among the measured times, ``ours(b)`` is the least error of our points with time
at most ``b`` and ``peer(b)`` the least of all peers' points; the ratio ``ours(b) / peer(b)``
is reported wherever both exist, in wall and in CPU time.

No image of 8-bit values can come nearer the float reference than the reference itself
rounded to 8 bits: that RMSE (:func:`quantization_floor`, about 0.12 to 0.18 here) is
printed and drawn as a floor. Where half the best peer's error lies below it, the target
asks for the impossible, and the summary says at how many budgets that is so.

Writes ``results/bench_accuracy.csv`` and ``results/bench_accuracy_<scene>.png``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import itertools
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from benchmarks import peers
from benchmarks.compare import displayed_uint8, error_8bit
from benchmarks.scenes import SCANS, TERMINATION_OPACITY
from benchmarks.timing import RESULTS, time_round_robin
from renderer.march import brick_value_ranges
from renderer.raycast import GpuRayCaster
from renderer.reference import render_reference
from renderer.render import PreparedVolume, march_inputs, prepare_volume
from renderer.scene import Scene, scene_from_dict
from renderer.volume import Volume

STEPS = (0.25, 0.5, 1.0, 2.0, 4.0)
REFERENCE_STEP = 0.125
REFERENCE_TERMINATION = 0.9999
PAD_VOXELS = 2
FULL = (512, 384, 3)
QUICK = (192, 144, 1)
#: Early termination of the "ours, termination 0.999" series: the residue a ray leaves behind is
#: at most 0.1% of full scale (0.26 in 8-bit units) instead of 1/255 (1.0).
FINE_TERMINATION = 0.999
OURS = ("ours_post", "ours_preint", "ours_post_fine")
LABELS = {
    "ours_post": "ours",
    "ours_preint": "ours, pre-integrated",
    "ours_post_fine": f"ours, termination {FINE_TERMINATION:g}",
    **peers.LABELS,
}

#: The Marschner-Lobb signal on its 41^3 lattice with one translucent iso-band (as the shipped scene).
MARSCHNER_LOBB = {
    "dataset": "Marschner-Lobb",
    "volume": {"phantom": "marschner_lobb", "resolution": 41},
    "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
    "points": [
        [0.00, 0.0, 0.0, 0.0, 0.0],
        [0.40, 0.3, 0.6, 1.0, 0.0],
        [0.50, 1.0, 0.9, 0.6, 0.25],
        [0.60, 0.3, 0.6, 1.0, 0.0],
        [1.00, 0.0, 0.0, 0.0, 0.0],
    ],
}
SCENES = {"engine": SCANS["engine"], "marschner_lobb": MARSCHNER_LOBB}


@dataclasses.dataclass
class Point:
    """One renderer at one step: time and error against the reference."""

    scene: str
    renderer: str
    step: float
    width: int
    height: int
    median_ms: float
    median_cpu_ms: float
    rmse: float
    max_error: float


def accuracy_scene(
    name: str,
    width: int,
    height: int,
    step: float,
    preintegrated: bool = False,
    termination: float = TERMINATION_OPACITY,
) -> Scene:
    """The benchmark scene ``name`` at ``step`` voxels (cyclopean eye, no probes, no shading)."""
    spec = SCENES[name]
    return scene_from_dict(
        {
            "name": name,
            "dataset": spec["dataset"],
            "volume": spec["volume"],
            "window": spec["window"],
            "transfer_function": {"points": spec["points"], "preintegrated": preintegrated},
            "render": {"width": width, "height": height, "step": step, "early_termination": termination},
            "stereo": {"interocular_mm": 0.0},
        },
        source=Path(__file__).resolve().parent / f"{name}.toml",
    )


def padded(prepared: PreparedVolume, voxels: int = PAD_VOXELS) -> PreparedVolume:
    """The prepared volume with ``voxels`` of air (windowed value 0) on every side."""
    volume = prepared.volume
    low = prepared.window[0]
    data = np.pad(volume.data, voxels, constant_values=np.asarray(low, dtype=volume.data.dtype))
    affine = volume.affine.copy()
    affine[:3, 3] -= affine[:3, :3] @ np.full(3, float(voxels))
    values = np.pad(prepared.values, voxels)
    lows, highs = brick_value_ranges(values)
    return PreparedVolume(Volume(data, affine, volume.name), values, lows, highs, prepared.window, prepared.seconds)


def reference_image(scene: Scene, prepared: PreparedVolume) -> np.ndarray:
    """The float64 reference in 8-bit units (H, W, 3), cached under results/ by its inputs."""
    camera = scene.camera
    reference_scene = accuracy_scene(
        scene.name, camera.width_px, camera.height_px, REFERENCE_STEP, termination=REFERENCE_TERMINATION
    )
    inputs = march_inputs(reference_scene, prepared)
    digest = hashlib.sha256()
    for part in (
        inputs.values,
        inputs.classification,
        inputs.texture_to_world,
        np.array([inputs.step_mm, inputs.termination_opacity]),
    ):
        digest.update(np.ascontiguousarray(part).tobytes())
    digest.update(f"{camera}".encode())
    path = RESULTS / f"reference_{scene.name}_{camera.width_px}x{camera.height_px}_{digest.hexdigest()[:12]}.npy"
    if path.exists():
        return np.load(path)
    print(
        f"  float64 reference of {scene.name} at {camera.width_px}x{camera.height_px}, step {REFERENCE_STEP} voxel ...",
        flush=True,
    )
    start = time.perf_counter()
    rgba = render_reference(inputs, reference_scene.camera, "left")[0]
    image = 255.0 * np.clip(rgba[..., :3], 0.0, 1.0)
    print(f"  ... {time.perf_counter() - start:.0f} s", flush=True)
    RESULTS.mkdir(exist_ok=True)
    np.save(path, image)
    return image


def quantization_floor(reference: np.ndarray) -> float:
    """The least RMSE an 8-bit image can have against ``reference``: the reference rounded."""
    return error_8bit(np.rint(np.clip(reference, 0.0, 255.0)), reference)[0]


def measure_scene(name: str, width: int, height: int, repeats: int, caster: GpuRayCaster) -> tuple[list[Point], float]:
    """Every renderer at every step on one scene, and the scene's 8-bit floor."""
    base = accuracy_scene(name, width, height, STEPS[0])
    prepared = padded(prepare_volume(base))
    reference = reference_image(base, prepared)
    floor = quantization_floor(reference)
    print(f"  8-bit floor (the reference rounded to 8 bits): RMSE {floor:.3f}", flush=True)
    points = []
    for step in STEPS:
        scenes = {
            "ours_post": accuracy_scene(name, width, height, step),
            "ours_preint": accuracy_scene(name, width, height, step, preintegrated=True),
            "ours_post_fine": accuracy_scene(name, width, height, step, termination=FINE_TERMINATION),
        }
        inputs = {key: march_inputs(scene, prepared) for key, scene in scenes.items()}

        def ours(key: str) -> Callable[[], np.ndarray]:
            def render() -> np.ndarray:
                with caster.ctx:
                    rgba = caster.render(inputs[key], scenes[key].camera, "left")[0]
                return displayed_uint8(rgba)

            return render

        renderers = {key: ours(key) for key in OURS}
        running = {key: factory(scenes["ours_post"], inputs["ours_post"]) for key, factory in peers.factories().items()}
        renderers.update({key: peer.render for key, peer in running.items()})
        try:
            images, wall, cpu = time_round_robin(renderers, repeats)
        finally:
            for peer in running.values():
                peer.close()
            with caster.ctx:
                caster.forget()
        for key, image in images.items():
            rmse, worst = error_8bit(image, reference)
            points.append(
                Point(
                    name,
                    key,
                    step,
                    width,
                    height,
                    statistics.median(wall[key]),
                    statistics.median(cpu[key]),
                    rmse,
                    worst,
                )
            )
        print(
            f"  step {step:g}: "
            + ", ".join(
                f"{LABELS[p.renderer]} {p.median_ms:.0f} ms / RMSE {p.rmse:.2f}" for p in points if p.step == step
            ),
            flush=True,
        )
    return points, floor


def budget_ratios(
    points: list[Point], time_key: str = "median_ms", ours_keys: tuple[str, ...] = OURS
) -> list[tuple[float, float, float]]:
    """``(budget, our least RMSE within it, the peers' least)`` at each measured time where both exist.

    ``ours_keys``: which of our series count (all by default; the summary also reports them
    without the stricter termination, which the peers cannot be set to).
    """
    ours = [p for p in points if p.renderer in ours_keys]
    others = [p for p in points if p.renderer not in OURS]
    out = []
    for budget in sorted({getattr(p, time_key) for p in points}):
        mine = [p.rmse for p in ours if getattr(p, time_key) <= budget]
        theirs = [p.rmse for p in others if getattr(p, time_key) <= budget]
        if mine and theirs:
            out.append((budget, min(mine), min(theirs)))
    return out


def chart(points: list[Point], path: Path, floor: float | None = None) -> None:
    """RMSE and maximum error against ms per image, log-log, one line per renderer (and the 8-bit floor)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    figure, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for renderer in dict.fromkeys(p.renderer for p in points):
        mine = sorted((p for p in points if p.renderer == renderer), key=lambda p: p.step)
        times = [p.median_ms for p in mine]
        for axis, metric in zip(axes, ("rmse", "max_error")):
            values = [max(getattr(p, metric), 1e-3) for p in mine]
            axis.plot(times, values, marker="o", label=LABELS[renderer])
            for p, x, y in zip(mine, times, values):
                axis.annotate(f"{p.step:g}", (x, y), textcoords="offset points", xytext=(3, 3), fontsize=7)
    if floor is not None:
        axes[0].axhline(floor, color="grey", linestyle="--", linewidth=1, label="8-bit floor")
    first = points[0]
    for axis, title in zip(axes, ("RMSE", "maximum error")):
        axis.set_xscale("log")
        axis.set_yscale("log")
        plain = matplotlib.ticker.FuncFormatter(lambda value, _: f"{value:g}")
        axis.xaxis.set_major_formatter(plain)
        axis.xaxis.set_minor_formatter(
            matplotlib.ticker.FuncFormatter(lambda value, _: f"{value:g}" if str(value)[0] in "25" else "")
        )
        axis.set_xlabel("ms per image (wall, median)")
        axis.set_ylabel(f"{title} to the float64 reference (8-bit units)")
        axis.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    figure.suptitle(f"{first.scene}, {first.width}x{first.height}: speed against accuracy (labels: step in voxels)")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def print_budget_summary(points: list[Point], floors: dict[str, float]) -> None:
    """Per scene, clock and choice of our series: the range of budget ratios and the verdict."""
    print("\nAt each time budget: our least RMSE / the peers' least RMSE (target: at most 0.5)")
    choices = {
        "all of ours": OURS,
        "ours at the peers' termination": tuple(key for key in OURS if key != "ours_post_fine"),
    }
    for name in dict.fromkeys(p.scene for p in points):
        for (choice, keys), (time_key, clock) in itertools.product(
            choices.items(), (("median_ms", "wall"), ("median_cpu_ms", "CPU"))
        ):
            budgets = budget_ratios([p for p in points if p.scene == name], time_key, keys)
            heading = f"  {name:15} {clock:4} {choice:31}"
            if not budgets:
                print(f"{heading}: no budget where both have a point (no peers installed?)")
                continue
            ratios = [ours / theirs if theirs > 0 else float("inf") for _, ours, theirs in budgets]
            failing = [theirs for (_, _, theirs), ratio in zip(budgets, ratios) if ratio > 0.5]
            impossible = sum(theirs / 2 < floors[name] for theirs in failing)
            floor_note = (
                f" ({impossible} of the {len(failing)} failing ask for less than the 8-bit floor {floors[name]:.3f})"
                if failing
                else ""
            )
            print(
                f"{heading}: ratio {min(ratios):.2f} to {max(ratios):.2f} over {len(ratios)} budgets: "
                f"{'met' if not failing else 'not met'}{floor_note}"
            )


def main(argv: list[str] | None = None) -> int:
    """Run both scenes; print the points and the budget ratios; write CSV and charts."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.accuracy", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"{QUICK[0]}x{QUICK[1]}, one repeat (default {FULL[0]}x{FULL[1]}, {FULL[2]})",
    )
    args = parser.parse_args(argv)
    width, height, repeats = QUICK if args.quick else FULL
    caster = peers.our_caster()
    RESULTS.mkdir(exist_ok=True)
    points: list[Point] = []
    floors: dict[str, float] = {}
    for name in SCENES:
        print(f"{name}:", flush=True)
        scene_points, floors[name] = measure_scene(name, width, height, repeats, caster)
        chart(scene_points, RESULTS / f"bench_accuracy_{name}.png", floors[name])
        points += scene_points
    with (RESULTS / "bench_accuracy.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=[f.name for f in dataclasses.fields(Point)])
        writer.writeheader()
        writer.writerows(
            {k: round(v, 4) if isinstance(v, float) else v for k, v in dataclasses.asdict(p).items()} for p in points
        )
    print_budget_summary(points, floors)
    print(f"wrote {RESULTS / 'bench_accuracy.csv'} and bench_accuracy_<scene>.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
