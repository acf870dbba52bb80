"""Brightness, modulation and L* gap on volumes from outside ``../shared/volumes``.

``python -m benchmarks.brightness_outside --out DIR [--figures DIR] [--width W --height H]``:
the shipped phantom scenes and two volumes built from the test data files the readers'
libraries ship, each under the three brightness modes (``renderer.figures.brightness_rows``,
as ``thaumatrope brightness`` runs them), printed as a table, written to
``results/bench_brightness_outside.csv`` (``data_schema/brightness.schema.json``) and, with
``--figures``, one figure per scene (brightness against modulation):

- ``ct_small``: pydicom's ``CT_small.dcm`` (a 128 x 128 CT slice, 0.66 mm pixels) as a series
  of 24 slices 2.5 mm apart, each cut to the disc an ellipsoid leaves of it (air outside), so
  the volume is a solid of CT texture; a bone-bright transfer function;
- ``anatomical``: nibabel's ``anatomical.nii`` (a 33 x 41 x 25 MRI, 2 mm voxels) as it is,
  percentile window, a bright tissue transfer function.

The two scenes and the DICOM series are written under ``--out``. Where a scene's linear
thaumatrope is held at the modulation floor, its note's ``traditional_gain`` is taken and
the scene measured again (``<scene>_gain<value>``).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import re
import sys
from pathlib import Path

import numpy as np

from benchmarks.timing import RESULTS
from renderer.figures import BRIGHTNESS_COLUMNS, brightness_rows, markdown_table, resized, write_csv

ROOT = Path(__file__).resolve().parent.parent
PHANTOM_SCENES = ("machined_part", "shells", "shepp_logan", "marschner_lobb")
SLICES, SLICE_STEP_MM = 24, 2.5
#: Transfer functions: value, r, g, b, alpha per reference step.
CT_POINTS = [[0.0, 0, 0, 0, 0], [0.35, 0.7, 0.5, 0.4, 0.0], [0.6, 0.9, 0.8, 0.7, 0.04], [1.0, 1, 1, 1, 0.4]]
MRI_POINTS = [[0.0, 0, 0, 0, 0], [0.3, 0.6, 0.5, 0.5, 0.0], [0.6, 0.9, 0.8, 0.75, 0.03], [1.0, 1, 1, 1, 0.2]]


def ct_series(folder: Path) -> Path:
    """pydicom's CT_small slice as a 24-slice series, cut to an ellipsoid (see the module docstring)."""
    import pydicom
    from pydicom.data import get_testdata_file

    source = pydicom.dcmread(get_testdata_file("CT_small.dcm", download=False))
    pixels = source.pixel_array
    air = int(round((-1024 - float(source.RescaleIntercept)) / float(source.RescaleSlope)))
    rows, cols = np.mgrid[: pixels.shape[0], : pixels.shape[1]]
    radius = np.hypot(rows - pixels.shape[0] / 2, cols - pixels.shape[1] / 2) / (pixels.shape[0] / 2)
    folder.mkdir(parents=True, exist_ok=True)
    for index in range(SLICES):
        height = (index + 0.5) / SLICES * 2 - 1  # -1 .. 1 through the ellipsoid
        kept = radius <= np.sqrt(max(0.0, 1 - height * height))
        ds = copy.deepcopy(source)
        ds.PixelData = np.where(kept, pixels, max(air, int(pixels.min()))).astype(pixels.dtype).tobytes()
        position = [float(v) for v in source.ImagePositionPatient]
        ds.ImagePositionPatient = [position[0], position[1], position[2] + index * SLICE_STEP_MM]
        ds.SliceThickness = SLICE_STEP_MM
        ds.InstanceNumber = index + 1
        ds.SOPInstanceUID = f"{source.SOPInstanceUID}.{index + 1}"
        ds.save_as(folder / f"slice_{index:03d}.dcm")
    return folder


def scene_text(name: str, volume: Path, points: list, penetration: float = 0.02) -> str:
    """A scene file for ``volume``: percentile window, ``points``, Eq. 2's ``penetration``, the
    defaults otherwise."""
    rows = ",\n  ".join(str(row) for row in points)
    return (
        f'name = "{name}"\n\n[volume]\npath = "{volume}"\n\n[window]\nmode = "percentile"\nlow = 0.5\nhigh = 99.5\n\n'
        f"[transfer_function]\npoints = [\n  {rows},\n]\n\n[view]\nazimuth = 30\nelevation = 20\n\n"
        f"[thaumatrope]\npenetration = {penetration}\n"
    )


def outside_scenes(out: Path) -> list[Path]:
    """The shipped phantom scenes and the two test-data scenes (written under ``out``)."""
    import nibabel

    out.mkdir(parents=True, exist_ok=True)
    ct = out / "ct_small.toml"
    ct.write_text(scene_text("ct_small", ct_series(out / "ct_small_series"), CT_POINTS))
    mri = out / "anatomical.toml"
    nifti = Path(nibabel.__file__).parent / "tests" / "data" / "anatomical.nii"
    mri.write_text(scene_text("anatomical", nifti, MRI_POINTS, penetration=0.05))  # 2% of 82 mm: under a voxel
    shipped = sorted(p for name in PHANTOM_SCENES for p in (ROOT / "protocols" / "scenes").glob(f"{name}_*.toml"))
    return shipped + [ct, mri]


def main(argv: list[str] | None = None) -> int:
    """Print the table, write the CSV (and the figures)."""
    from renderer.figures import scene_brightness_figures
    from renderer.raycast import GpuRayCaster
    from renderer.scene import load_scene

    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.brightness_outside", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--out", type=Path, required=True, help="folder for the built volumes and their scenes")
    parser.add_argument("--figures", type=Path, help="folder for one figure per scene")
    parser.add_argument("--width", type=int, help="image width (default each scene's)")
    parser.add_argument("--height", type=int, help="image height (default each scene's)")
    args = parser.parse_args(argv)
    caster = GpuRayCaster()
    rows = []
    modes = ("paper", "linear", "perceptual")

    class Quiet:
        def set_postfix_str(self, text: str) -> None:
            print(f"  {text}", file=sys.stderr, flush=True)

        def update(self) -> None:
            pass

    for path in outside_scenes(args.out):
        scene = resized(load_scene(path), args.width, args.height)
        mine = brightness_rows(scene, caster, modes, Quiet())
        rows += mine
        suggested = re.search(r"traditional_gain = ([0-9.]+)", next(r["note"] for r in mine if r["mode"] == "linear"))
        if suggested:  # the remedy the note names, taken: every mode again at that gain
            gain = float(suggested.group(1))
            dimmed = dataclasses.replace(
                scene,
                name=f"{scene.name}_gain{gain:g}",
                pipeline=dataclasses.replace(scene.pipeline, traditional_gain=gain),
            )
            rows += brightness_rows(dimmed, caster, modes, Quiet())
        caster.forget()
    print(markdown_table(rows, BRIGHTNESS_COLUMNS))
    write_csv(RESULTS / "bench_brightness_outside.csv", rows, BRIGHTNESS_COLUMNS)
    if args.figures is not None:
        scene_brightness_figures(args.figures, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
