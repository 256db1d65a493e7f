"""Fuse the fr3/cabinet depth into one cloud and draw the ground-truth boxes over it and over the frames.

    python benchmarks/ground_truth/tum_fr3_cabinet/inspect_cloud.py ../shared/data/tum_fr3_cabinet /tmp/cab

Writes to the output folder: ``top.png`` (points above the floor, seen from above, boxes outlined),
``front.png`` (the points near the drawer fronts in the cabinet frame, coloured by how far they stand
out of the front plane), ``frame_NNNN.png`` (oracle masks over a few RGB frames) and prints the fused
points inside each box. Nothing is written into the repository.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from fslam.sources.oracle import OracleProjector, load_functional_gt, node_point_counts
from fslam.sources.tum import open_tum

HERE = Path(__file__).resolve().parent
COLOURS = [(0, 0, 255), (0, 255, 0), (255, 0, 0), (0, 255, 255), (255, 0, 255), (255, 255, 0)]


def fuse(seq, step: int = 4) -> np.ndarray:
    """World points of every ``step``-th pixel of every frame (ground-truth poses)."""
    cam = seq.camera
    out = []
    for i in range(len(seq)):
        f = seq.frame(i)
        d = f.depth_m()
        v, u = np.nonzero(d > 0)
        keep = (v % step == 0) & (u % step == 0)
        v, u = v[keep], u[keep]
        z = d[v, u].astype(np.float64)
        pc = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], axis=1)
        T = f.T_world_cam_gt
        out.append(pc @ T[:3, :3].T + T[:3, 3])
    return np.concatenate(out)


def main(data: Path, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    gt = load_functional_gt(HERE / "functional_gt.json")
    seq = open_tum(data)
    pts = fuse(seq)
    for k, v in node_point_counts(gt, pts, margin_m=0.01).items():
        print(f"{k:10s} {v:7d} fused points within 1 cm of the box")
    cab = gt.node("cabinet")
    # top view, 200 px/m around the cabinet
    c = np.asarray(cab.center_m[:2])
    img = np.zeros((500, 500, 3), np.uint8)
    sel = pts[:, 2] > 0.04
    uv = ((pts[sel, :2] - c) * 200 + 250).astype(int)
    ok = (uv >= 0).all(1) & (uv < 500).all(1)
    g = np.clip(pts[sel][ok, 2] / 0.6 * 255, 0, 255).astype(np.uint8)
    img[499 - uv[ok, 1], uv[ok, 0]] = np.stack([g, g, g], 1)
    for j, n in enumerate(gt.nodes):
        q = ((n.corners_m()[[0, 2, 6, 4], :2] - c) * 200 + 250).astype(int)
        q[:, 1] = 499 - q[:, 1]
        cv2.polylines(img, [q.reshape(-1, 1, 2)], True, COLOURS[j % len(COLOURS)], 1)
    cv2.imwrite(str(out / "top.png"), img)
    # front elevation in the cabinet frame: u = -y, v = -z, colour = how far x stands out
    local = cab.to_local(pts)
    half = np.asarray(cab.size_m) / 2
    front = (local[:, 0] > half[0] - 0.03) & (local[:, 0] < half[0] + 0.08) & (np.abs(local[:, 1]) < 0.32)
    q = local[front]
    uv = np.stack([(0.32 - q[:, 1]) * 1000, (0.35 - q[:, 2]) * 1000], 1).astype(int)
    ok = (uv >= 0).all(1) & (uv[:, 0] < 640) & (uv[:, 1] < 700)
    depth = np.full((700, 640), -1.0)
    np.maximum.at(depth, (uv[ok, 1], uv[ok, 0]), q[ok, 0] - half[0])
    vis = cv2.applyColorMap(np.clip((depth + 0.01) / 0.06 * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_JET)
    vis[depth < -0.5] = 0
    for j, n in enumerate(gt.nodes[1:], start=1):
        lc = cab.to_local(n.corners_m())
        p0 = (int((0.32 - lc[:, 1].max()) * 1000), int((0.35 - lc[:, 2].max()) * 1000))
        p1 = (int((0.32 - lc[:, 1].min()) * 1000), int((0.35 - lc[:, 2].min()) * 1000))
        cv2.rectangle(vis, p0, p1, (255, 255, 255), 1)
    cv2.imwrite(str(out / "front.png"), vis)
    proj = OracleProjector(gt.to_scene(), seq.camera)
    for i in (0, 10, 18, 24, 30, 45):
        f = seq.frame(i)
        inst, _ = proj.project(f.T_world_cam_gt, f.depth_m())
        box_z, box_inst = proj.box_depth(f.T_world_cam_gt)
        bgr = f.rgb[..., ::-1].copy()
        for nid in range(1, len(gt.nodes) + 1):
            m = inst == nid
            bgr[m] = (0.5 * bgr[m] + 0.5 * np.array(COLOURS[(nid - 1) % len(COLOURS)])).astype(np.uint8)
            edge = cv2.morphologyEx((box_inst == nid).astype(np.uint8), cv2.MORPH_GRADIENT, np.ones((3, 3)))
            bgr[edge > 0] = (255, 255, 255)
        cv2.imwrite(str(out / f"frame_{i:04d}.png"), bgr)


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
