"""Does each tuned scene's choice hold on patches ``tune`` never saw, at the size it was tuned at?

``python -m benchmarks.tune_check [--scenes a,b] [--rays N] [--seed S]``. For each shipped scene
with a tune record: at the record's size and levels, the scene's sampling (the record's
choice) measured as ``renderer.tune`` measures a candidate, on a fresh set of patches (``--seed``,
default 23: neither the tuning's seed 0 nor its check's seed 1) with ``--rays`` scored pixels per
eye (default 8192, twice the tuning's): RMSE [95% interval] of every displayed part against the
float64 reference. Printed with whether the upper ends meet the record's target.

Writes ``results/bench_tune_check.csv``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from benchmarks import peers
from benchmarks.timing import RESULTS, write_rows
from benchmarks.tuning import recorded_truth
from renderer.figures import resized
from renderer.render import prepare_volume
from renderer.scene import load_scene
from renderer.tune import Sampling, measure

SCENES = Path(__file__).resolve().parent.parent / "protocols" / "scenes"


def check_scene(path: Path, rays: int, seed: int, caster) -> dict:
    """One row: the scene's sampling on fresh patches at its record's size and levels."""
    scene = load_scene(path)
    record = json.loads(scene.tuning.read_text())
    width, height = record["size"]
    scene = resized(scene, width, height)
    prepared = prepare_volume(scene)
    start = time.perf_counter()
    with caster.ctx:
        truth, levels = recorded_truth(scene, prepared, record, rays, seed, caster)
        (measured,) = measure(scene, prepared, caster, [Sampling.of(scene)], truth, levels, rounds=0)
    target = record["target_rmse"]
    return {
        "scene": path.stem, "width": width, "height": height, "rays": rays, "seed": seed,
        "sampling": Sampling.of(scene).label, "target": target,
        **{
            f"{part}_{k}": round(getattr(e, k), 3)
            for part, e in measured.errors.items()
            for k in ("rmse", "low", "high")
        },
        "meets_target": measured.meets(target), "seconds": round(time.perf_counter() - start, 1),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.tune_check", description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=lambda text: tuple(text.split(",")),
                        help="shipped scenes, comma-separated (default every one with a tune record)")
    parser.add_argument("--rays", type=int, default=8192, help="scored pixels per eye (default 8192)")
    parser.add_argument("--seed", type=int, default=23, help="seed of the fresh patches (default 23)")
    args = parser.parse_args(argv)
    tuned = [p for p in sorted(SCENES.glob("*.toml")) if load_scene(p).tuning is not None]
    if args.scenes:
        unknown = [name for name in args.scenes if name not in {p.stem for p in tuned}]
        if unknown:
            parser.error(f"no tuned shipped scene {unknown[0]!r}")
        tuned = [p for p in tuned if p.stem in args.scenes]
    caster = peers.our_caster()
    rows = []
    for path in tuned:
        row = check_scene(path, args.rays, args.seed, caster)
        rows.append(row)
        parts = ", ".join(
            f"{part} {row[f'{part}_rmse']:.2f} [{row[f'{part}_low']:.2f}, {row[f'{part}_high']:.2f}]"
            for part in ("traditional", "static", "thaumatrope", "fused")
        )
        verdict = "meets" if row["meets_target"] else "MISSES"
        print(f"  {row['scene']:17} {row['sampling']:40} {parts}: {verdict} {row['target']:g}; {row['seconds']:.0f} s",
              flush=True)
    print(f"wrote {write_rows(RESULTS / 'bench_tune_check.csv', rows)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
