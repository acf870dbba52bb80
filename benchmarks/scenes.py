"""The four shared scans as benchmark scenes: one cyclopean eye, no probes, shading or cuts.

Each scene keeps the renderer's defaults for sampling (step 0.5 voxel, opacity unit distance
1 voxel) and stereo geometry (600 mm viewing distance, 345 mm screen, volume 200 mm wide);
``interocular_mm = 0`` puts both eyes at the cyclopean one, so the frustum is symmetric and
any perspective camera (VTK's) can reproduce it. Rays stop at VTK's GPU mapper's opacity
threshold, ``1 - 1/255``, the later of VTK's two (its fixed-point mapper stops at about
0.992), rather than at our default 0.99, so that early termination never flatters ours.
"""

from __future__ import annotations

from pathlib import Path

from renderer.scene import Scene, scene_from_dict

BENCH_DIR = Path(__file__).resolve().parent
#: ``g_opacityThreshold`` of VTK's GPU ray caster.
TERMINATION_OPACITY = 1.0 - 1.0 / 255.0

#: Volume, value window and transfer function (value, r, g, b, alpha per reference step) per scan.
SCANS: dict[str, dict] = {
    "engine": {
        "dataset": "Engine",
        "volume": {"path": "{volumes}/engine_256x256x128_uint8.raw.gz"},
        "window": {"mode": "fixed", "low": 0, "high": 255},
        "points": [  # air clear, cast body translucent, dense inserts more opaque
            [0.00, 0.0, 0.0, 0.0, 0.0],
            [0.30, 0.8, 0.5, 0.3, 0.0],
            [0.50, 0.9, 0.7, 0.5, 0.03],
            [0.65, 0.9, 0.8, 0.6, 0.06],
            [0.80, 1.0, 1.0, 0.9, 0.3],
            [1.00, 1.0, 1.0, 1.0, 0.5],
        ],
    },
    "bonsai": {
        "dataset": "Bonsai",
        "volume": {"path": "{volumes}/bonsai.nrrd"},
        "window": {"mode": "fixed", "low": 0, "high": 255},
        "points": [  # air clear, foliage and trunk translucent, pot denser
            [0.00, 0.0, 0.0, 0.0, 0.0],
            [0.15, 0.2, 0.6, 0.2, 0.0],
            [0.30, 0.3, 0.7, 0.2, 0.02],
            [0.60, 0.6, 0.5, 0.3, 0.1],
            [1.00, 1.0, 1.0, 1.0, 0.4],
        ],
    },
    "cthead": {
        "dataset": "CThead",
        "volume": {
            "path": "{volumes}/CThead",
            "format": "slices",
            "slice_shape": [256, 256],
            "dtype": "uint16",
            "byte_order": "big",
            "spacing": [1.0, 1.0, 2.0],
        },
        "window": {"mode": "fixed", "low": 0, "high": 3272},
        "points": [  # air clear, skin and soft tissue faint, bone opaque
            [0.00, 0.0, 0.0, 0.0, 0.0],
            [0.28, 0.9, 0.6, 0.5, 0.0],
            [0.35, 0.9, 0.6, 0.5, 0.02],
            [0.45, 0.9, 0.6, 0.5, 0.02],
            [0.55, 1.0, 1.0, 0.9, 0.2],
            [1.00, 1.0, 1.0, 1.0, 0.5],
        ],
    },
    "mni": {
        "dataset": "MNI",
        "volume": {"path": "{volumes}/mni_icbm152_t1_tal_nlin_sym_09a_converted.nii.gz"},
        "window": {"mode": "fixed", "low": 0, "high": 255},
        "points": [  # background clear, grey matter faint, white matter denser
            [0.00, 0.0, 0.0, 0.0, 0.0],
            [0.30, 0.8, 0.5, 0.4, 0.0],
            [0.50, 0.8, 0.5, 0.4, 0.02],
            [0.75, 1.0, 0.9, 0.8, 0.08],
            [1.00, 1.0, 1.0, 1.0, 0.2],
        ],
    },
}


def bench_scene(name: str, width: int, height: int) -> Scene:
    """The benchmark scene for scan ``name`` at ``width`` x ``height`` pixels."""
    spec = SCANS[name]
    document = {
        "name": name,
        "dataset": spec["dataset"],
        "volume": spec["volume"],
        "window": spec["window"],
        "transfer_function": {"points": spec["points"]},
        "render": {"width": width, "height": height, "early_termination": TERMINATION_OPACITY},
        "stereo": {"interocular_mm": 0.0},
    }
    return scene_from_dict(document, source=BENCH_DIR / f"{name}.toml")
