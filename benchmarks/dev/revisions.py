"""Our renderer at two or more git revisions, side by side: CPU ms per image and the ratio.

``python -m benchmarks.dev.revisions REV_A REV_B [...] [--scans engine,bonsai] [--size 1024x768]
[--repeats 5] [--rounds 2]``. Each revision is checked out into a temporary git worktree and
timed in its own process, the revisions taking turns for ``--rounds`` rounds, so that load
swings hit them alike; per scan the least CPU time over all its renders (after a warm-up) is
reported, with the samples taken (the caster's counting variant) and each revision's ratio to
the first. This is how a change to the caster is shown no slower (``docs/benchmarks-dev.md``).

The timed code is the child below, run with ``python -c`` inside each worktree: it uses only
``benchmarks.scenes.bench_scene``, ``renderer.render.march_inputs``/``prepare_volume`` and
``renderer.raycast.GpuRayCaster``, which every revision since the benchmarks began has, so a
revision older than this file can be timed too (its counting variant is the caster's
``sample_counts`` where a revision has it, else the probe image of ``count_samples=True``). The scans come
from ``THAUMATROPE_VOLUMES`` (else ``../shared/volumes`` from the working folder), passed on to every worktree.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.scenes import SCANS
from renderer.scene import volumes_root
from thaumatrope.arguments import parse_size

ROOT = Path(__file__).resolve().parents[2]

#: Times the scans at one revision (its own modules on the path) and prints JSON per scan.
CHILD = """
import json, sys, time
from benchmarks.scenes import bench_scene
from renderer.raycast import GpuRayCaster
from renderer.render import march_inputs, prepare_volume
scans, width, height, repeats = sys.argv[1].split(","), int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
timing = GpuRayCaster()
if hasattr(GpuRayCaster, "sample_counts"):
    counting = GpuRayCaster(timing.ctx)
    count = lambda inputs, camera: counting.sample_counts(inputs, camera, "left")
else:
    counting = GpuRayCaster(timing.ctx, count_samples=True)
    count = lambda inputs, camera: counting.render(inputs, camera, "left")[1]
out = {}
for name in scans:
    scene = bench_scene(name, width, height)
    inputs = march_inputs(scene, prepare_volume(scene))
    taken = float(count(inputs, scene.camera)[..., 0].sum())
    timing.render(inputs, scene.camera, "left")
    cpu = []
    for _ in range(repeats):
        start = time.process_time()
        timing.render(inputs, scene.camera, "left")
        cpu.append(1000.0 * (time.process_time() - start))
    out[name] = {"cpu_ms": cpu, "samples": taken}
print("RESULT " + json.dumps(out))
"""


def run_child(tree: Path, scans: list[str], size: tuple[int, int], repeats: int) -> dict:
    """One round at one revision: ``{scan: {"cpu_ms": [...], "samples": n}}``."""
    environment = {**os.environ, "PYTHONPATH": str(tree), "THAUMATROPE_VOLUMES": str(volumes_root().resolve())}
    done = subprocess.run(
        [sys.executable, "-c", CHILD, ",".join(scans), str(size[0]), str(size[1]), str(repeats)],
        cwd=tree,
        env=environment,
        capture_output=True,
        text=True,
        check=False,
    )
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    if done.returncode != 0 or not lines:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"revision in {tree} failed: {tail}")
    return json.loads(lines[-1][len("RESULT ") :])


def merge(rounds: list[dict]) -> dict:
    """Per scan, the least CPU ms over every round's renders and the samples taken."""
    return {
        scan: {
            "cpu_ms": min(ms for result in rounds for ms in result[scan]["cpu_ms"]),
            "samples": rounds[0][scan]["samples"],
        }
        for scan in rounds[0]
    }


def table(revisions: list[str], results: list[dict]) -> list[str]:
    """Lines: per scan, each revision's least CPU ms, samples taken and ratio to the first."""
    lines = ["scan     " + "  ".join(f"{rev[:12]:>28}" for rev in revisions)]
    for scan in results[0]:
        first = results[0][scan]["cpu_ms"]
        cells = [
            f"{r[scan]['cpu_ms']:7.0f} ms {r[scan]['samples'] / 1e6:5.1f}M ({r[scan]['cpu_ms'] / first:5.3f})"
            for r in results
        ]
        lines.append(f"{scan:8} " + "  ".join(f"{cell:>28}" for cell in cells))
    return lines


def main(argv: list[str] | None = None) -> int:
    """Check the revisions out, time them in turns, print the table."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.dev.revisions", description=__doc__.splitlines()[0])
    parser.add_argument("revisions", nargs="+", help="git revisions (the first is the baseline)")
    parser.add_argument(
        "--scans", default=",".join(SCANS), help=f"comma-separated, of {', '.join(SCANS)} (default all)"
    )
    parser.add_argument("--size", type=parse_size, default=(1024, 768), help="image size (default 1024x768)")
    parser.add_argument("--repeats", type=int, default=5, help="timed renders per scan and round (default 5)")
    parser.add_argument("--rounds", type=int, default=2, help="turns each revision takes (default 2)")
    args = parser.parse_args(argv)
    scans = args.scans.split(",")
    unknown = [scan for scan in scans if scan not in SCANS]
    if unknown or args.repeats < 1 or args.rounds < 1:
        parser.error(f"unknown scans {unknown}" if unknown else "--repeats and --rounds must be at least 1")
    commits = []
    for revision in args.revisions:
        found = subprocess.run(
            ["git", "rev-parse", "--verify", "--quiet", f"{revision}^{{commit}}"],
            cwd=ROOT,
            capture_output=True,
            text=True,
        )
        if found.returncode != 0:
            parser.error(f"not a git revision here: {revision}")
        commits.append(found.stdout.strip())
    with tempfile.TemporaryDirectory(prefix="thaumatrope-revisions-") as scratch:
        trees = [Path(scratch) / f"{index}-{commit[:12]}" for index, commit in enumerate(commits)]
        try:
            for tree, commit in zip(trees, commits):
                subprocess.run(
                    ["git", "worktree", "add", "--detach", "--quiet", str(tree), commit], cwd=ROOT, check=True
                )
            rounds: list[list[dict]] = [[] for _ in commits]
            for turn in range(args.rounds):
                for index, tree in enumerate(trees):
                    print(f"round {turn + 1}/{args.rounds}: {args.revisions[index]} ...", flush=True)
                    rounds[index].append(run_child(tree, scans, args.size, args.repeats))
        except RuntimeError as error:
            print(f"error: {error}", file=sys.stderr)
            return 1
        finally:
            for tree in trees:
                subprocess.run(
                    ["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, capture_output=True, check=False
                )
    print(
        f"\n{args.size[0]}x{args.size[1]}, least CPU ms of {args.rounds} x {args.repeats} renders per scan, samples "
        f"taken, ratio to {args.revisions[0]}:"
    )
    for line in table(args.revisions, [merge(result) for result in rounds]):
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
