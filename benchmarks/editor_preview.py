"""The editor's preview frame while a transfer-function point is dragged, against the peers' plain
stereo pair at the same size.

``python -m benchmarks.editor_preview [--quick]``. For the shipped scenes of the four shared
scans (``protocols/scenes/*_A.toml``) and the shells phantom, in one process, round-robin after
a warm-up, the median wall time of:

- ours: one drag step as ``thaumatrope edit`` does it: move a control point
  (``SceneEditor.move_point``, validation included), then ``EditorSession.render_view``: the
  march inputs (classification table, occupancy, light) and both eyes at 512x384;
- each installed peer (``benchmarks.peers``): two renders of the benchmark view of that scan at
  512x384, with its transfer function unchanged (so the peer is not charged for reclassifying:
  a lower bound of its drag step).

Target: ours under 100 ms on this machine. ``--quick``: one scene, three repeats.
Writes ``results/bench_editor_preview.csv``.
"""

from __future__ import annotations

import argparse
import statistics

from benchmarks import peers
from benchmarks.scenes import bench_scene
from benchmarks.timing import RESULTS, time_round_robin, write_rows
from renderer.editor.model import SceneEditor
from renderer.editor.session import PREVIEW_SIZE, EditorSession
from renderer.inputs import read_text
from renderer.render import march_inputs, prepare_volume
from renderer.scene import load_scene

SCENES = {"engine": "engine_A", "bonsai": "bonsai_A", "head": "head_A", "brain": "brain_A", "shells": "shells_A"}
SCENE_DIR = RESULTS.parent / "protocols" / "scenes"
TARGET_MS = 100.0


def measure(scan: str, scene_name: str, repeats: int, caster) -> dict:
    """Median ms of our drag step and of each peer's pair, at the preview size."""
    path = SCENE_DIR / f"{scene_name}.toml"
    editor = SceneEditor(read_text(path, "scene file"), path)
    session = EditorSession(editor)
    session.caster = caster
    index = len(editor.points()) - 2
    value, alpha = editor.points()[index][0], editor.points()[index][4]
    step = [0]

    def ours() -> None:
        step[0] += 1
        editor.move_point(index, value, alpha * (0.9 + 0.2 * (step[0] % 2)))
        with caster.ctx:
            session.render_view(full=False, layout="mono")

    running = {}
    if scan in ("engine", "bonsai", "head", "brain"):
        bench = bench_scene(scan, *PREVIEW_SIZE)
        bench_inputs = march_inputs(bench, prepare_volume(bench))
        running = {key: factory(bench, bench_inputs) for key, factory in peers.factories().items()}

    def pair(peer) -> None:
        peer.render()
        peer.render()

    jobs = {"ours": ours, **{key: (lambda peer=peer: pair(peer)) for key, peer in running.items()}}
    try:
        _, samples, _ = time_round_robin(jobs, repeats)
    finally:
        for peer in running.values():
            peer.close()
        with caster.ctx:
            caster.forget()
    row = {"scene": scene_name, "size": f"{PREVIEW_SIZE[0]}x{PREVIEW_SIZE[1]}", "repeats": repeats}
    row.update({f"{key}_ms": statistics.median(values) for key, values in samples.items()})
    if running:
        fastest = min(running, key=lambda key: row[f"{key}_ms"])
        row["fastest_peer"], row["ratio"] = fastest, row["ours_ms"] / row[f"{fastest}_ms"]
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.editor_preview", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the shells phantom only, three repeats (default 9)")
    args = parser.parse_args(argv)
    caster = peers.our_caster()
    chosen = {"shells": SCENES["shells"]} if args.quick else SCENES
    repeats = 3 if args.quick else 9
    print(f"ms, median of {repeats}: one drag step of the editor (edit, march inputs, both eyes at "
          f"{PREVIEW_SIZE[0]}x{PREVIEW_SIZE[1]}) / the fastest peer's two plain renders")
    rows = []
    for scan, scene_name in chosen.items():
        load_scene(SCENE_DIR / f"{scene_name}.toml")  # a missing scan is one line here, before any timing
        row = measure(scan, scene_name, repeats, caster)
        rows.append(row)
        peer_cells = ", ".join(f"{peers.LABELS[k]} {row[f'{k}_ms']:.0f}" for k in peers.factories() if f"{k}_ms" in row)
        ratio = f"; ratio {row['ratio']:.2f}" if "ratio" in row else ""
        print(f"  {scene_name:9} ours {row['ours_ms']:.0f}{'; ' + peer_cells if peer_cells else ''}{ratio}", flush=True)
    worst = max(row["ours_ms"] for row in rows)
    print(f"target (under {TARGET_MS:.0f} ms): {'met' if worst < TARGET_MS else 'not met'} (slowest {worst:.0f} ms)")
    print(f"wrote {write_rows(RESULTS / 'bench_editor_preview.csv', rows)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
