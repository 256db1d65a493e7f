"""``fslam bench geometry`` and ``fslam bench world``: backbone speed, pose-graph cost, renderer speed.

* geometry: tracking ms/frame at 640×480 on one core (TUM fr3/cabinet when ``../shared/data`` is there,
  and the synthetic kitchen), and pose-graph optimisation ms per keyframe at 100 / 1,000 / 5,000 keyframes
  with LM and ISAM2.
* world: synthetic rendering frames/s at 320×240 and 640×480 on one core, and the wall time of a
  300-frame synthetic-kitchen recording with the full pipeline.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fslam.bench.suites import write_results

__all__ = ["run_geometry", "run_world"]


def _shared_cabinet() -> Path | None:
    p = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "tum_fr3_cabinet"
    return p if (p / "frames.txt").is_file() else None


def run_geometry(out_dir: Path, *, quick: bool = False, say: Callable[[str], None] = lambda _s: None) -> Path:
    """Tracking and pose-graph benchmarks."""
    from fslam.optimize.bench import bench_pose_graph
    from fslam.optimize.pose_graph import PoseGraphConfig, Solver
    from fslam.sources.synthetic import SyntheticSequence, preset
    from fslam.sources.tum import open_tum
    from fslam.track.bench import bench_tracking

    results: dict[str, Any] = {"tracking": [], "pose_graph": []}
    repeats = 1 if quick else 3
    cab = _shared_cabinet()
    if cab is not None:
        frames = list(open_tum(cab))
        tb = bench_tracking(
            [(f.rgb, f.depth_m()) for f in frames],
            frames[0].camera,
            repeats=repeats,
            source="TUM fr3/cabinet",
        )
        results["tracking"].append(tb.__dict__)
        say(f"tracking TUM cabinet: median {tb.ms_median:.1f} ms/frame")
    seq = SyntheticSequence(preset("kitchen"))
    n = 20 if quick else 60
    pairs = [(f.image.rgb, f.image.depth_m) for f in (seq.frame(i) for i in range(n))]
    tb = bench_tracking(pairs, seq.camera, repeats=repeats, source="synthetic kitchen")
    results["tracking"].append(tb.__dict__)
    say(f"tracking synthetic kitchen: median {tb.ms_median:.1f} ms/frame")
    sizes = (100, 1000) if quick else (100, 1000, 5000)
    for solver in (Solver.LM, Solver.ISAM2):
        for b in bench_pose_graph(sizes, config=PoseGraphConfig(solver=solver)):
            row = {"solver": solver.value, **b.__dict__}
            results["pose_graph"].append(row)
            say(f"pose graph {solver.value} {b.n_keyframes} KF: {b.ms_per_keyframe:.2f} ms/keyframe")
    config = {
        "quick": quick,
        "repeats": repeats,
        "synthetic_frames": n,
        "pose_graph_sizes": list(sizes),
        "solvers": [Solver.LM.value, Solver.ISAM2.value],
    }
    return write_results(out_dir, "geometry", results, _geometry_md(results), config=config)


def _geometry_md(r: dict[str, Any]) -> str:
    lines = [
        "## Tracking (CPU RGB-D tracker, 640×480, one OpenCV thread)",
        "",
        "| sequence | frames | median ms/frame | mean | p90 | keyframes | lost |",
        "|---|---|---|---|---|---|---|",
    ]
    for t in r["tracking"]:
        lines.append(
            f"| {t['source']} | {t['n_frames']} | {t['ms_median']:.1f} | {t['ms_mean']:.1f} | {t['ms_p90']:.1f} | "
            f"{t['n_keyframes']} | {t['n_lost']} |"
        )
    lines += [
        "",
        "Target: ≤ 30 ms/frame.",
        "",
        "## Pose graph (gtsam; synthetic trajectories, 2 loops per 100 keyframes)",
        "",
        "| solver | keyframes | loops | amortised ms/keyframe | ms per loop (median / max) | cold batch ms | ATE before → after (m) |",
        "|---|---|---|---|---|---|---|",
    ]
    for p in r["pose_graph"]:
        lines.append(
            f"| {p['solver']} | {p['n_keyframes']} | {p['n_loops']} | {p['ms_per_keyframe']:.2f} | "
            f"{p['ms_loop_median']:.1f} / {p['ms_loop_max']:.1f} | {p['ms_batch_cold']:.0f} | "
            f"{p['ate_before_m']:.3f} → {p['ate_after_m']:.3f} |"
        )
    lines += ["", "Target: ≤ 20 ms per keyframe at 1,000 keyframes.", ""]
    return "\n".join(lines)


def _render_fps(width: int, height: int, n: int) -> float:
    from dataclasses import replace

    from fslam.sources.synthetic import Renderer, generate_scene, make_trajectory, preset

    cfg = preset("kitchen")
    render = replace(cfg.render, width=width, height=height)
    scene = generate_scene(cfg.scene, cfg.seed)
    traj = make_trajectory(scene, cfg.trajectory, cfg.seed)
    renderer = Renderer(scene, render)
    idx = np.linspace(0, len(traj) - 1, n).astype(int)
    old = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        best = 0.0
        for _ in range(2):
            t0 = time.perf_counter()
            for i in idx:
                renderer.render(traj[i][1], np.random.default_rng(int(i)))
            best = max(best, n / (time.perf_counter() - t0))
    finally:
        cv2.setNumThreads(old)
    return best


def run_world(out_dir: Path, *, quick: bool = False, say: Callable[[str], None] = lambda _s: None) -> Path:
    """Renderer speed and a 300-frame synthetic-kitchen recording."""
    from fslam.pipeline import find_preset, load_recipe, record

    n = 10 if quick else 40
    results: dict[str, Any] = {"render": []}
    for w, h in ((320, 240), (640, 480)):
        fps = _render_fps(w, h, n)
        results["render"].append({"width": w, "height": h, "frames": n, "fps": fps})
        say(f"render {w}×{h}: {fps:.1f} frames/s")
    frames = 30 if quick else 300
    preset = find_preset("synthetic-kitchen")
    recipes = [load_recipe(preset)] if preset is not None else []
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        r = record(
            pipeline_name="functional-slam",
            source_name="synthetic",
            recipes=recipes,
            sets=[f"run.max_frames={frames}"],
            out=Path(tmp) / "kitchen.mcap",
        )
        wall = time.perf_counter() - t0
        size_mb = (Path(tmp) / "kitchen.mcap").stat().st_size / 1e6
    results["recording"] = {
        "frames": r.frames,
        "wall_s": wall,
        "size_mb": size_mb,
        "stage_ms_per_frame": {k: 1000 * v / max(r.frames, 1) for k, v in r.stage_wall_s.items()},
    }
    say(f"recording {r.frames} kitchen frames: {wall:.1f} s")
    config = {"quick": quick, "render_frames": n, "recording_frames": frames, "preset": "synthetic-kitchen"}
    return write_results(out_dir, "world", results, _world_md(results), config=config)


def _world_md(r: dict[str, Any]) -> str:
    lines = [
        "## Synthetic renderer (kitchen preset, one OpenCV thread, full shading + depth noise + masks)",
        "",
        "| resolution | frames | frames/s | target |",
        "|---|---|---|---|",
    ]
    for x in r["render"]:
        target = "≥ 10" if x["width"] == 320 else "≥ 3"
        lines.append(f"| {x['width']}×{x['height']} | {x['frames']} | {x['fps']:.1f} | {target} |")
    rec = r["recording"]
    stages = ", ".join(f"{k} {v:.1f}" for k, v in rec["stage_ms_per_frame"].items())
    lines += [
        "",
        "## Recording the synthetic kitchen (640×480, full pipeline: rgbd tracker, perception, loops, pose graph)",
        "",
        f"{rec['frames']} frames in **{rec['wall_s']:.1f} s** ({rec['size_mb']:.0f} MB log); "
        f"stage time per frame (ms): {stages}. The rest is rendering and writing.",
        "",
    ]
    return "\n".join(lines)
