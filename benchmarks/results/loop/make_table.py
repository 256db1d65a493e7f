"""Issue 10's loop benchmark: functional-topology loops against visual retrieval alone, and retrieval speed.

Usage (from the repository root)::

    python benchmarks/results/loop/make_table.py quality LOG [LOG ...]   # recorded logs, any preset
    python benchmarks/results/loop/make_table.py speed [functional] [visual]
    python benchmarks/results/loop/make_table.py merge PART.json [...]   # quality parts run in parallel
    python benchmarks/results/loop/make_table.py table                   # the markdown tables

``quality`` replays each recorded log from ``loop`` twice, with ``replays/functional-loop.toml`` and with
``replays/wo-functional-loop.toml`` (loop and optimize recomputed by the current code), and measures for
each: the keyframe ATE RMSE (Sim(3)-aligned, as ``fslam eval``), the loops the gate added and, on the
functional-loop replay, which stream found the true revisits (:func:`fslam.loop.bench.loop_recall`: a
pair ≥ 10 keyframes apart where ≥ 30 % of the query's 3D features, placed by the ground-truth poses,
fall inside the candidate's view). ``speed`` times functional-topology retrieval at 100, 1,000 and
10,000 past keyframes and the visual index's per-keyframe time through its retrainings.
Results go to ``results.json`` beside this file (merged by key); ``quality`` with ``--part FILE`` writes
FILE instead, for runs in parallel that ``merge`` then adds. README.md is written by hand from it.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]


def _ate(path: Path) -> dict[str, float]:
    from fslam.eval.ate import AteConfig, compute_ate
    from fslam.eval.log_eval import log_trajectories
    from fslam.log import open_log

    t = log_trajectories(open_log(path))
    assert t.ground_truth is not None, f"{path}: no ground truth"
    cfg = AteConfig()
    return {
        "optimized_mm": compute_ate(t.optimized, t.ground_truth, cfg).rmse_mm,
        "odometry_mm": compute_ate(t.odometry, t.ground_truth, cfg).rmse_mm,
    }


def quality(logs: list[str]) -> dict[str, object]:
    from fslam.loop.bench import loop_recall
    from fslam.pipeline import load_recipe, replay

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=REPO, check=True).stdout.strip()  # fmt: skip
    dirty = bool(subprocess.run(["git", "status", "--porcelain", "fslam"], capture_output=True, text=True,
                                cwd=REPO, check=True).stdout.strip())  # fmt: skip
    out: dict[str, object] = {}
    for log in map(Path, logs):
        row: dict[str, object] = {"commit": commit + ("+uncommitted" if dirty else "")}
        for name in ("functional-loop", "wo-functional-loop"):
            dst = log.with_name(f"{log.stem}.{name}.mcap")
            if dst.exists():
                dst.unlink()
            replay(log, recipes=[load_recipe(REPO / "replays" / f"{name}.toml")], out=dst, from_stage="loop")
            r = loop_recall(str(dst))
            row[name] = {
                **_ate(dst),
                "revisit_queries": r.n_revisit_queries,
                "keyframes": r.n_keyframes,
                "found": r.found,
                "found_only": r.found_only,
                "proposed": r.proposed,
                "proposed_wrong": r.proposed_wrong,
                "verified_wrong": r.verified_wrong,
                "gate_added_true": r.gate_added[0],
                "gate_added_wrong": r.gate_added[1],
            }
            print(log.name, name, json.dumps(row[name]), flush=True)
        out[log.stem] = row
    return out


def speed(parts: list[str], old: dict[str, object]) -> dict[str, object]:
    from fslam.loop.bench import retrieval_timing, visual_timing

    if "functional" in parts:
        ft = [t.__dict__ for t in retrieval_timing((100, 1000, 10000), n_queries=50)]
    else:
        ft = old.get("functional_topology", [])
    if "visual" not in parts:
        return {"functional_topology": ft, "visual": old.get("visual", [])}
    vis = []
    for v in visual_timing(400):
        vis.append({
            "budget": v.budget, "n_keyframes": v.n_keyframes, "trainings": v.trainings,
            "training_ends": list(v.training_ends), "max_ms": v.max_ms, "p50_ms": v.percentile_ms(50),
            "p99_ms": v.percentile_ms(99), "max_cpu_ms": v.max_cpu_ms,
            "p50_cpu_ms": v.percentile_ms(50, cpu=True), "p99_cpu_ms": v.percentile_ms(99, cpu=True),
            "over_50ms_cpu": sum(1 for x in v.step_cpu_ms if x > 50.0),
            "over_50ms_wall": sum(1 for x in v.step_ms if x > 50.0),
        })  # fmt: skip
        print(json.dumps(vis[-1]), flush=True)
    for t in ft:
        print(json.dumps(t), flush=True)
    return {"functional_topology": ft, "visual": vis}


def table(data: dict[str, object]) -> str:
    """The quality results as markdown tables (per sequence, then the mean over a preset's sequences)."""
    q = data.get("quality", {})
    assert isinstance(q, dict)
    rows = [
        "| sequence | keyframes | revisit queries | visual found | FT found | FT only | OT only | "
        "FT proposed / wrong / wrong verified | ATE wo-functional-loop (mm) | ATE functional-loop (mm) | "
        "change | odometry (mm) | gate added true / wrong: wo, with |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in sorted(k for k in q if isinstance(q[k], dict)):
        r = q[name]
        f, w = r["functional-loop"], r["wo-functional-loop"]
        ch = (f["optimized_mm"] - w["optimized_mm"]) / w["optimized_mm"] * 100 if w["optimized_mm"] else 0.0
        rows.append(
            f"| {name} | {f['keyframes']} | {f['revisit_queries']} | {f['found']['visual']} | "
            f"{f['found']['functional_topology']} | {f['found_only']['functional_topology']} | "
            f"{f['found_only']['object_topology']} | {f['proposed']['functional_topology']} / "
            f"{f['proposed_wrong']['functional_topology']} / {f['verified_wrong']['functional_topology']} | "
            f"{w['optimized_mm']:.1f} | {f['optimized_mm']:.1f} | {ch:+.1f} % | {f['odometry_mm']:.1f} | "
            f"{w['gate_added_true']} / {w['gate_added_wrong']}, {f['gate_added_true']} / {f['gate_added_wrong']} |"
        )
    return "\n".join(rows) + "\n"


def main(argv: list[str]) -> None:
    path = HERE / "results.json"
    data = json.loads(path.read_text()) if path.exists() else {}
    if argv[0] == "quality" and len(argv) > 2 and argv[1] == "--part":
        Path(argv[2]).write_text(json.dumps(quality(argv[3:]), indent=1, sort_keys=True) + "\n")
        return
    if argv[0] == "quality":
        data["quality"] = {**data.get("quality", {}), **quality(argv[1:])}
    elif argv[0] == "merge":
        for part in argv[1:]:
            data["quality"] = {**data.get("quality", {}), **json.loads(Path(part).read_text())}
    elif argv[0] == "speed":
        data["speed"] = speed(argv[1:] or ["functional", "visual"], data.get("speed", {}))
    elif argv[0] == "table":
        print(table(data))
        return
    else:
        raise SystemExit(__doc__)
    path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
