"""Write functional_gt.json (and its OpenFunGraph-format export, openfungraph/) from the hand measurements below (run from the repository root).

The cabinet frame: origin CENTER_XY on the floor plane (z = 0 of the mocap world), x axis towards the
drawer fronts, rotated by YAW_RAD about world z. Every number was read off the fused point cloud of
the 58 frames (see inspect_cloud.py and README.md); the script only turns cabinet-frame extents into
world-frame box centres.

    python benchmarks/ground_truth/tum_fr3_cabinet/place_boxes.py
"""

from __future__ import annotations

import json
import math
from pathlib import Path

HERE = Path(__file__).resolve().parent
CENTER_XY = (-1.513, 0.451)  # minimum-area rectangle of the cabinet's top and side points (5 mm grid)
YAW_RAD = math.radians(-3.5)  # rotation that makes the 1st-99th percentile footprint tightest

FRONT_X = 0.379  # carcass front; drawer fronts 20 mm in front of it (measured face at x = 0.394)
FRONT_Y = (-0.222, 0.230)  # drawer fronts: the carcass sides (-0.226, 0.234) less 4 mm
HANDLE_Y = (-0.075, 0.080)  # grip lips seen as 3 cm protrusions in the front depth elevation
HANDLE_X = (0.389, 0.429)  # 1 cm recessed into the front, 3 cm proud of it (95th percentile 0.430)
HANDLE_H = 0.032

# (id, label, role, parent, (x0, x1), (y0, y1), (z0, z1)) in the cabinet frame, metres.
BOXES = [
    ("cabinet", "cabinet", "O", None, (-0.412, FRONT_X), (-0.226, 0.234), (0.0, 0.563)),
    # drawer fronts between the brightness minima of the front face (gaps at z = 0.500, 0.354, 0.208)
    ("drawer_1", "drawer", "C", "cabinet", (FRONT_X, FRONT_X + 0.02), FRONT_Y, (0.502, 0.548)),
    ("drawer_2", "drawer", "C", "cabinet", (FRONT_X, FRONT_X + 0.02), FRONT_Y, (0.356, 0.498)),
    ("drawer_3", "drawer", "C", "cabinet", (FRONT_X, FRONT_X + 0.02), FRONT_Y, (0.210, 0.352)),
    ("drawer_4", "drawer", "C", "cabinet", (FRONT_X, FRONT_X + 0.02), FRONT_Y, (0.015, 0.206)),
]
# handle centres: medians of the protruding points of each grip (z = 0.519, 0.447, 0.296, 0.146)
for k, zc in enumerate((0.519, 0.447, 0.296, 0.146), start=1):
    BOXES.append(
        (
            f"handle_{k}",
            "handle",
            "U",
            f"drawer_{k}",
            HANDLE_X,
            HANDLE_Y,
            (zc - HANDLE_H / 2, zc + HANDLE_H / 2),
        )
    )


def world_box(x: tuple[float, float], y: tuple[float, float], z: tuple[float, float]) -> dict:
    """Centre (world), size and yaw of a cabinet-frame box."""
    lx, ly = (x[0] + x[1]) / 2, (y[0] + y[1]) / 2
    c, s = math.cos(YAW_RAD), math.sin(YAW_RAD)
    wx = CENTER_XY[0] + c * lx - s * ly
    wy = CENTER_XY[1] + s * lx + c * ly
    return {
        "center_m": [round(wx, 4), round(wy, 4), round((z[0] + z[1]) / 2, 4)],
        "size_m": [round(x[1] - x[0], 4), round(y[1] - y[0], 4), round(z[1] - z[0], 4)],
        "yaw_rad": round(YAW_RAD, 5),
    }


def main() -> None:
    nodes = []
    for node_id, label, role, parent, x, y, z in BOXES:
        nodes.append({"id": node_id, "label": label, "role": role, "parent": parent, **world_box(x, y, z)})
    relations = [
        {
            "element": f"handle_{k}",
            "object": "cabinet",
            "carrier": f"drawer_{k}",
            "description": "pull to open or close",
        }
        for k in range(1, 5)
    ]
    doc = {
        "format": "fslam.functional_gt",
        "version": 1,
        "scene_id": "tum_fr3_cabinet",
        "scene_type": "livingroom",
        "frame": "TUM RGB-D mocap world (the frame of groundtruth.txt), metres, z up; boxes yawed about z",
        "nodes": nodes,
        "relations": relations,
    }
    # one node / relation per line, so that the file reads as the table it is
    head = {k: v for k, v in doc.items() if k not in ("nodes", "relations")}
    lines = ["{"] + [f" {json.dumps(k)}: {json.dumps(v)}," for k, v in head.items()]
    for key in ("nodes", "relations"):
        items = [f"  {json.dumps(x)}" for x in doc[key]]
        lines += [f' "{key}": [', ",\n".join(items), " ]" + ("," if key == "nodes" else "")]
    lines.append("}")
    (HERE / "functional_gt.json").write_text("\n".join(lines) + "\n")
    # the OpenFunGraph-format files the evaluator reads, exactly as the TUM source attaches them
    from fslam.sources.oracle import export_openfungraph, load_functional_gt

    export_openfungraph(load_functional_gt(HERE / "functional_gt.json"), HERE / "openfungraph", 0.01)


if __name__ == "__main__":
    main()
