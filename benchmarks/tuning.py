"""Tuned sampling against the sampling every shipped scene had before tuning, on every tuned shipped scene.

``python -m benchmarks.tuning [--quick]``. For each shipped scene that names a tune record
(``thaumatrope tune SCENE --write``), ``UNTUNED`` (one voxel, pre-integrated with 256 entries,
termination at 0.99: the one choice every shipped scene took before it was tuned) and the
sampling it has now (the tuned choice) are measured side by side in one run, as ``renderer.tune`` measures:
the RMSE of every displayed part (traditional, static, thaumatrope frames, fused) against the same
frames from the float64 reference on fresh patches of both eyes (another seed than the tuning's),
at the levels the tune record holds, with its 95% interval; the time on the caster of the
content-and-cue march of one eye and of the content's march alone (the traditional condition's),
round-robin, least of the rounds, on the clock ``renderer.tune.march_clock`` picks (process CPU
time on llvmpipe).

The study's cost: every protocol under ``protocols/`` (every scene, every condition, both eyes)
renders one march per eye and stimulus, the content's alone for the traditional condition and
content with cue for the others; summed with each scene's times, before and after. Scenes
without a record (their volume is not on this machine) are left out of the sums and listed.

How many pixels: on ``RAY_STUDY_SCENE`` at its tuned sampling, the estimate and its interval from
patches of ``RAY_COUNTS`` scored pixels per eye (each drawn afresh).

Writes ``results/bench_tuning.csv`` and ``bench_tuning_rays.csv`` and prints the Markdown tables
of ``docs/benchmarks.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tomllib
from pathlib import Path

from benchmarks.timing import RESULTS, command_line, write_rows
from renderer.raycast import GpuRayCaster
from renderer.render import prepare_volume
from renderer.scene import load_scene
from renderer.tune import (
    PARTS,
    Levels,
    Sampling,
    caster_patches,
    march_clock,
    measure,
    object_regions,
    part_inputs,
    patches_for,
    truth_of,
)

ROOT = Path(__file__).resolve().parent.parent
PROTOCOLS = ROOT / "protocols"
FULL = (256, 192, 2048, 3)
QUICK = (128, 96, 1024, 2)
#: The sampling every shipped scene had before it was tuned.
UNTUNED = Sampling(1.0, True, 256, 0.99)
SEED = 101
RAY_STUDY_SCENE = "shells_A.toml"
RAY_COUNTS = (256, 1024, 4096, 16384)


def content_ms(scene, inputs, caster, clock) -> float:
    """ms of the content's march alone, one eye, its textures uploaded (one untimed march first)."""
    caster.render(inputs["content"], scene.camera, "left")
    start = clock()
    caster.render(inputs["content"], scene.camera, "left")
    return 1000.0 * (clock() - start)


def with_cue_ms(scene, inputs, caster, clock) -> float:
    """ms of the content-and-cue march, one eye (one untimed march first)."""
    caster.render_with_cue(inputs["content"], scene.camera, "left")
    start = clock()
    caster.render_with_cue(inputs["content"], scene.camera, "left")
    return 1000.0 * (clock() - start)


def recorded_truth(scene, prepared, record: dict, rays: int, seed: int, caster):
    """The reference's frames on fresh patches, at the levels the tune record holds."""
    levels = Levels(**record["levels"])
    brightness = {k: v for k, v in record["levels"].items() if k not in ("log_average", "dimming")}
    patches = patches_for(scene, object_regions(scene, prepared, caster), rays, seed)
    return truth_of(scene, prepared, patches, brightness, levels)[0], levels


def measure_scene(path: Path, width: int, height: int, rays: int, rounds: int, caster) -> list[dict]:
    """Before and after on one scene: errors and both march times."""
    scene = load_scene(path)
    record = json.loads(scene.tuning.read_text())
    scene = dataclasses.replace(scene, camera=dataclasses.replace(scene.camera, width_px=width, height_px=height))
    prepared = prepare_volume(scene)
    truth, levels = recorded_truth(scene, prepared, record, rays, SEED, caster)
    samplings = {"before": UNTUNED, "tuned": Sampling.of(scene)}
    measured = measure(scene, prepared, caster, list(samplings.values()), truth, levels, rounds=rounds)
    _, clock = march_clock(caster)
    rows = []
    for (which, sampling), m in zip(samplings.items(), measured):
        applied = sampling.applied(scene)
        inputs = part_inputs(applied, prepared)
        rows.append(
            {
                "scene": path.stem,
                "which": which,
                "sampling": sampling.label,
                "target": record["target_rmse"],
                **{
                    f"{part}_{k}": round(getattr(e, k), 3)
                    for part, e in m.errors.items()
                    for k in ("rmse", "low", "high")
                },
                "with_cue_ms": round(m.ms, 2),
                "content_ms": round(min(content_ms(applied, inputs, caster, clock) for _ in range(rounds)), 2),
            }
        )
    return rows


def ray_study(path: Path, width: int, height: int, counts: tuple[int, ...], caster) -> list[dict]:
    """The tuned sampling's estimate and interval at each pixel count (each its own patches): how many make it
    stable."""
    scene = load_scene(path)
    record = json.loads(scene.tuning.read_text())
    scene = dataclasses.replace(scene, camera=dataclasses.replace(scene.camera, width_px=width, height_px=height))
    prepared = prepare_volume(scene)
    inputs = part_inputs(scene, prepared)
    rows = []
    for count in counts:
        truth, levels = recorded_truth(scene, prepared, record, count, SEED + count, caster)
        images = caster_patches(scene, inputs, caster, truth.patches)
        for part, e in truth.errors(images, levels, scene.pipeline, 0.95).items():
            rows.append(
                {
                    "scene": path.stem,
                    "rays": e.rays,
                    "part": part,
                    "rmse": round(e.rmse, 3),
                    "low": round(e.low, 3),
                    "high": round(e.high, 3),
                    "half_width_percent": round(50 * (e.high - e.low) / e.rmse, 1) if e.rmse else 0.0,
                }
            )
    return rows


def study_cost(rows: list[dict]) -> tuple[dict[str, dict[str, float]], list[str]]:
    """Per protocol: ms before and after for every stimulus (scene x condition x eye); untuned scenes."""
    times = {(row["scene"], row["which"]): row for row in rows}
    out, untuned = {}, set()
    for protocol in sorted(PROTOCOLS.glob("*.toml")):
        document = tomllib.loads(protocol.read_text())
        total = {"before": 0.0, "tuned": 0.0}
        for scene_file in document["scenes"]:
            stem = Path(scene_file).stem
            for condition in document["conditions"]:
                column = "content_ms" if condition == "traditional" else "with_cue_ms"
                for which in total:
                    if (stem, which) in times:
                        total[which] += 2 * times[(stem, which)][column]
                    else:
                        untuned.add(stem)
        out[protocol.stem] = total
    return out, sorted(untuned)


def main(argv: list[str] | None = None) -> int:
    """Measure every tuned shipped scene; write the CSV; print the table and the study's cost."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.tuning", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"{QUICK[0]}x{QUICK[1]}, {QUICK[2]} rays (default {FULL[0]}x{FULL[1]}, {FULL[2]})",
    )
    args = parser.parse_args(argv)
    width, height, rays, rounds = QUICK if args.quick else FULL
    caster = GpuRayCaster()
    clock_name, _ = march_clock(caster)
    print(
        f"command: {command_line('benchmarks.tuning', argv)}; {width}x{height}, {rays} rays, clock {clock_name}",
        flush=True,
    )
    rows = []
    for path in sorted((PROTOCOLS / "scenes").glob("*.toml")):
        if load_scene(path).tuning is None:
            continue
        rows += measure_scene(path, width, height, rays, rounds, caster)
        print(
            f"  {path.stem}: "
            + "; ".join(f"{r['which']} {r['sampling']} {r['with_cue_ms']:.1f} ms" for r in rows[-2:]),
            flush=True,
        )
    write_rows(RESULTS / "bench_tuning.csv", rows)
    study = ray_study(PROTOCOLS / "scenes" / RAY_STUDY_SCENE, width, height, RAY_COUNTS, caster)
    write_rows(RESULTS / "bench_tuning_rays.csv", study)
    print(
        f"\nscored pixels against the estimate, {RAY_STUDY_SCENE} at its tuned sampling:\n\n"
        "| pixels | part | RMSE | 95% interval | half-width |\n|---|---|---|---|---|"
    )
    for row in study:
        print(
            f"| {row['rays']} | {row['part']} | {row['rmse']:.2f} | [{row['low']:.2f}, {row['high']:.2f}] | "
            f"{row['half_width_percent']:.0f}% |"
        )
    print("\n| scene | sampling | | " + " | ".join(f"{part} RMSE [95%]" for part in PARTS)
          + " | ms content + cue | ms content |")
    print("|---|---|---|" + "---|" * len(PARTS) + "---|---|")
    for row in rows:
        errors = " | ".join(
            f"{row[f'{part}_rmse']:.2f} [{row[f'{part}_low']:.2f}, {row[f'{part}_high']:.2f}]" for part in PARTS
        )
        print(f"| {row['scene']} | {row['which']} | {row['sampling']} | {errors} | {row['with_cue_ms']:.1f} | "
              f"{row['content_ms']:.1f} |")
    costs, untuned = study_cost(rows)
    print("\n| protocol | ms before | ms tuned | saved |")
    print("|---|---|---|---|")
    for name, total in costs.items():
        saved = 1 - total["tuned"] / total["before"] if total["before"] else 0.0
        print(f"| {name} | {total['before']:.0f} | {total['tuned']:.0f} | {100 * saved:.0f}% |")
    if untuned:
        print(f"\nnot tuned (no record; left out of the sums): {', '.join(untuned)}")
    print(f"wrote {RESULTS / 'bench_tuning.csv'} and bench_tuning_rays.csv")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
