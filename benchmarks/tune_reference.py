"""Is ``thaumatrope tune``'s reference converged in every displayed part?

``python -m benchmarks.tune_reference [--scenes a,b] [--size WxH] [--rays N]``. For each
scene, on one set of ``tune``'s patches (``renderer.tune.patches_for``, seed 0), the displayed
frames of every part (traditional, static, thaumatrope, fused; ``renderer.tune.truth_of``,
the levels of the first reference for all) from float64 references of several samplings,
each against the finest: pre-integrated at 1/32 voxel with a 1024-entry table. Printed: RMSE
in 8-bit codes over the finest's scored pixels, both eyes.

What it answers: a reference must sit well inside the target (2 codes) from the converged
frames, or ``tune`` measures the reference's own error. The masked parts amplify the cue's
sampling error (``S_en`` times its gradient): a post-classified cue steps in and out of thin
layers of its dense classification from pixel to pixel, so its error falls only as the step
(linearly), where pre-integration integrates each segment's values and has no such aliasing.

Writes ``results/bench_tune_reference.csv``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from benchmarks import peers
from benchmarks.timing import RESULTS, write_rows
from renderer.figures import resized
from renderer.render import prepare_volume
from renderer.scene import load_scene
from renderer.tune import PARTS, Sampling, object_regions, patches_for, reference_sampling, truth_of

ROOT = Path(__file__).resolve().parent.parent
SCENES = ("shepp_logan_A", "engine_A", "bonsai_B", "marschner_lobb_A")
#: The samplings compared (step in voxels, pre-integrated); the last is the finest, compared with none.
SAMPLINGS = (
    (0.125, False),
    (0.03125, False),
    (0.125, True),
    (0.0625, True),
)
FINEST = Sampling(0.03125, True, 1024, 0.9999)


def label(sampling: Sampling) -> str:
    mode = "pre-integrated" if sampling.preintegrated else "post-classified"
    return f"step 1/{round(1 / sampling.step)} {mode} {sampling.table_size}"


def measure_scene(name: str, width: int, height: int, rays: int, caster) -> list[dict]:
    """One row per compared sampling."""
    scene = load_scene(ROOT / "protocols" / "scenes" / f"{name}.toml")
    scene = resized(scene, width, height)
    prepared = prepare_volume(scene)
    with caster.ctx:
        regions = object_regions(scene, prepared, caster)
    patches = patches_for(scene, regions, rays, 0)
    brightness = {"key": scene.pipeline.key, "fill": 0.0, "gain": 1.0, "feature_weight": 1.0}
    samplings = [reference_sampling(step, pre) for step, pre in SAMPLINGS]
    truths, levels, seconds = [], None, []
    for sampling in [*samplings, FINEST]:
        start = time.perf_counter()
        truth, found = truth_of(scene, prepared, patches, brightness, levels, sampling)
        levels = levels or found
        truths.append(truth)
        seconds.append(time.perf_counter() - start)
    rows = []
    for sampling, truth, took in zip(samplings, truths, seconds):
        errors = truth.rmse_from(truths[-1])
        rows.append({
            "scene": name, "width": width, "height": height, "rays": rays, "sampling": label(sampling),
            "tune_reference": sampling == reference_sampling(), "seconds": round(took, 2),
            **{f"{part}_rmse": round(value, 3) for part, value in errors.items()},
        })
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.tune_reference", description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=lambda text: tuple(text.split(",")), default=SCENES,
                        help=f"shipped scenes, comma-separated (default {','.join(SCENES)})")
    parser.add_argument("--size", default="384x288", help="image size, WxH (default 384x288)")
    parser.add_argument("--rays", type=int, default=1024, help="scored pixels per eye (default 1024)")
    args = parser.parse_args(argv)
    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        parser.error(f"--size must be WxH, got {args.size!r}")
    for name in args.scenes:
        if not (ROOT / "protocols" / "scenes" / f"{name}.toml").is_file():
            parser.error(f"unknown scene {name!r} (a file of protocols/scenes/)")
    caster = peers.our_caster()
    print(f"RMSE in codes against {label(FINEST)}, {width}x{height}, {args.rays} pixels per eye:")
    rows = []
    for name in args.scenes:
        for row in measure_scene(name, width, height, args.rays, caster):
            rows.append(row)
            mark = "  (tune's reference)" if row["tune_reference"] else ""
            parts = ", ".join(f"{part} {row[f'{part}_rmse']:.2f}" for part in PARTS)
            print(f"  {name:17} {row['sampling']:34} {parts}; {row['seconds']:.1f} s{mark}", flush=True)
    print(f"wrote {write_rows(RESULTS / 'bench_tune_reference.csv', rows)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
