"""The editor's preview frame while a transfer-function point is dragged, against the peers' plain
render of the same view at the same size.

``python -m benchmarks.editor_preview [--quick]``. For the shipped scenes of the four shared
scans (``protocols/scenes/*_A.toml``) and the shells phantom, in one process, round-robin after
a warm-up, the median wall time of:

- ours: one drag step as ``thaumatrope edit`` does it in mono: move a control point
  (``SceneEditor.move_point``, validation included), then ``EditorSession.render_view``: the
  march inputs (classification table, occupancy; the light volume of the last full render kept)
  and the left eye at 512x384 sampled at most every voxel (``PREVIEW_STEP``), read back; and
  the same step without the march (what a GPU would not speed up);
- each installed peer (``benchmarks.peers``): one render of the benchmark view of that scan
  (``benchmarks.scenes``: the same volume and transfer-function shape, unshaded) at 512x384, its
  transfer function unchanged (the peer is not charged for reclassifying: a lower bound of its
  drag step).

Target: ours under 100 ms on this machine. ``--quick``: the shells phantom, three repeats.
Writes ``results/bench_editor_preview.csv``.
"""

from __future__ import annotations

import argparse
import statistics

from benchmarks import peers
from benchmarks.scenes import SCANS, bench_scene
from benchmarks.timing import RESULTS, time_round_robin, write_rows
from renderer.editor.model import SceneEditor
from renderer.editor.session import PREVIEW_SIZE, EditorSession, preview_scene, unshaded
from renderer.inputs import read_text
from renderer.render import light_receiver_offset, march_inputs, prepare_volume
from renderer.scene import load_scene

#: The benchmark scan (``benchmarks.scenes.SCANS``, the peers' view) and the shipped scene of it the editor opens.
SCENES = {"engine": "engine_A", "bonsai": "bonsai_A", "cthead": "head_A", "mni": "brain_A", "shells": "shells_A"}
SCENE_DIR = RESULTS.parent / "protocols" / "scenes"
TARGET_MS = 100.0


def measure(scan: str, scene_name: str, repeats: int, caster) -> dict:
    """Median ms of our drag step and of each peer's render, at the preview size."""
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

    def inputs_only() -> None:  # the same step without the march: the part a GPU does not speed up
        step[0] += 1
        editor.move_point(index, value, alpha * (0.9 + 0.2 * (step[0] % 2)))
        scene = preview_scene(editor.scene())
        inputs = march_inputs(unshaded(scene), session.prepared())
        if scene.shading.enabled:
            light_receiver_offset(scene, session.prepared(), inputs.texture_to_world, inputs.step_mm)

    running = {}
    if scan in SCANS:
        bench = bench_scene(scan, *PREVIEW_SIZE)
        bench_inputs = march_inputs(bench, prepare_volume(bench))
        running = {key: factory(bench, bench_inputs) for key, factory in peers.factories().items()}

    jobs = {"ours": ours, "ours_without_march": inputs_only, **{key: peer.render for key, peer in running.items()}}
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
    print(f"ms, median of {repeats}: one drag step of the editor in mono (edit, march inputs, the left eye at "
          f"{PREVIEW_SIZE[0]}x{PREVIEW_SIZE[1]}) / the fastest peer's plain render of the view")
    rows = []
    for scan, scene_name in chosen.items():
        load_scene(SCENE_DIR / f"{scene_name}.toml")  # a missing scan is one line here, before any timing
        row = measure(scan, scene_name, repeats, caster)
        rows.append(row)
        peer_cells = ", ".join(f"{peers.LABELS[k]} {row[f'{k}_ms']:.0f}" for k in peers.factories() if f"{k}_ms" in row)
        ratio = f"; ratio {row['ratio']:.2f}" if "ratio" in row else ""
        print(f"  {scene_name:9} ours {row['ours_ms']:.0f} (without the march {row['ours_without_march_ms']:.1f})"
              f"{'; ' + peer_cells if peer_cells else ''}{ratio}", flush=True)
    worst = max(row["ours_ms"] for row in rows)
    print(f"target (under {TARGET_MS:.0f} ms): {'met' if worst < TARGET_MS else 'not met'} (slowest {worst:.0f} ms)")
    print(f"wrote {write_rows(RESULTS / 'bench_editor_preview.csv', rows)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
