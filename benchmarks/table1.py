"""Table 1 of the paper on this machine: rendering and processing time per scene (A/B).

For each shared scan's two example scenes (``protocols/scenes/<dataset>_A.toml``, ``_B``) at
the paper's 1024x768, after one warm-up, the median over repeats of:

- rendering: the content's march inputs (classification table, empty space, in shaded scenes
  its light volume) and two eye images, as the traditional condition renders them;
- content + cue: the same, with the two eyes marched once under both classifications (the
  cue's opacities scaled by Eq. 2's beta), as the thaumatrope condition renders them;
- processing: feature masking, luminance mapping and fusion, both eyes (``renderer.stimulus``);
- Eq. 2: the opacity scale and the cue's march inputs (with shading, its light volume).

Targets: processing at most 0.1x the rendering time; the thaumatrope stimulus far
below twice the traditional one. Run: ``python -m benchmarks.table1 [--quick]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from pathlib import Path

from benchmarks.timing import RESULTS, write_rows
from renderer.raycast import GpuRayCaster
from renderer.render import prepare_volume
from renderer.scene import load_scene
from renderer.stimulus import build_stimulus

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "protocols" / "scenes"
DATASETS = ("engine", "head", "brain", "bonsai")


def time_scene(path: Path, caster: GpuRayCaster, repeats: int, size: tuple[int, int] | None) -> dict[str, float]:
    """Median seconds per stage of the thaumatrope stimulus, and of the traditional one."""
    scene = load_scene(path)
    if size is not None:
        scene = dataclasses.replace(
            scene, camera=dataclasses.replace(scene.camera, width_px=size[0], height_px=size[1])
        )
    prepared = prepare_volume(scene)
    runs: dict[str, list[dict]] = {"traditional": [], "thaumatrope": []}
    for condition, records in runs.items():
        build_stimulus(scene, condition, caster, prepared)  # warm-up: shaders, textures
        for _ in range(repeats):
            start = time.perf_counter()
            timings = build_stimulus(scene, condition, caster, prepared).record["timings_s"]
            records.append({**timings, "total_s": time.perf_counter() - start})

    def median(condition: str, key: str) -> float:
        return statistics.median(run[key] for run in runs[condition])

    return {
        "rendering_s": median("traditional", "render_s"),
        "content_and_cue_s": median("thaumatrope", "render_s"),
        "processing_s": median("thaumatrope", "masking_s") + median("thaumatrope", "mapping_and_fusion_s"),
        "eq2_s": median("thaumatrope", "opacity_scale_s"),
        "traditional_total_s": median("traditional", "total_s"),
        "thaumatrope_total_s": median("thaumatrope", "total_s"),
    }


def main(argv: list[str] | None = None) -> int:
    """Print the table and write results/table1.csv."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.table1", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="256x192 images and one repeat (default: each scene's 1024x768, 3)"
    )
    args = parser.parse_args(argv)
    size, repeats = ((256, 192), 1) if args.quick else (None, 3)
    caster = GpuRayCaster()
    rows = []
    for dataset in DATASETS:
        for setting in ("A", "B"):
            row = {
                "scene": f"{dataset}_{setting}",
                **time_scene(SCENES / f"{dataset}_{setting}.toml", caster, repeats, size),
            }
            row["processing_over_rendering"] = row["processing_s"] / row["rendering_s"]
            row["thaumatrope_over_traditional"] = (row["content_and_cue_s"] + row["processing_s"] + row["eq2_s"]) / row[
                "rendering_s"
            ]
            rows.append(row)
            print(f"{row['scene']}: " + ", ".join(f"{k} {v:.3f}" for k, v in row.items() if k != "scene"), flush=True)
    print(f"\nTable 1 layout (seconds, median of {repeats}; rendering = content, both eyes):")
    print(
        "| dataset | rendering (A/B) | content + cue (A/B) | processing (A/B) | Eq. 2 (A/B) | processing / rendering "
        "(A/B) | thaumatrope / traditional (A/B) |"
    )
    print("|---|---|---|---|---|---|---|")
    for a, b in zip(rows[::2], rows[1::2]):
        pair = lambda key, digits=2: f"{a[key]:.{digits}f}/{b[key]:.{digits}f}"
        print(
            f"| {a['scene'][:-2]} | {pair('rendering_s')} | {pair('content_and_cue_s')} | {pair('processing_s')} | "
            f"{pair('eq2_s')} | {pair('processing_over_rendering')} | {pair('thaumatrope_over_traditional')} |"
        )
    print(f"wrote {write_rows(RESULTS / 'table1.csv', rows)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
