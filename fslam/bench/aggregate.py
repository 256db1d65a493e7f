"""Aggregation of a benchmark run's job results into the ``results`` dict of ``results.json``."""

from __future__ import annotations

import itertools
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fslam.bench.suite_file import PresetSpec, SuiteSpec

__all__ = ["ATE_THRESHOLDS_MM", "success_curve"]


@dataclass
class _Seq:
    preset: PresetSpec
    seed: int
    id: str
    sets: list[str]
    dir: Path | None = None
    key: str = ""
    record: dict[str, Any] = field(default_factory=dict)
    runs: dict[str, dict[str, Any]] = field(default_factory=dict)
    perturbation: dict[str, Any] = field(default_factory=dict)


def _mean(values: Sequence[float]) -> float | None:
    return float(statistics.fmean(values)) if values else None


#: Thresholds of the cumulative ATE success curve (mm).
ATE_THRESHOLDS_MM = tuple(float(t) for t in np.arange(0.0, 60.0 + 1e-9, 0.5))


def success_curve(
    rmse_mm: Sequence[float | None], thresholds: Sequence[float] = ATE_THRESHOLDS_MM
) -> list[float]:
    """Fraction of sequences whose ATE RMSE is ≤ each threshold (a failed run, None, never succeeds)."""
    n = len(rmse_mm)
    if n == 0:
        return [0.0 for _ in thresholds]
    vals = np.array([np.inf if v is None else v for v in rmse_mm])
    return [float(np.count_nonzero(vals <= t)) / n for t in thresholds]


def _aggregate_profile(scene_dicts: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """The profile's primary aggregate of slim scene results: nodes / triplets per K."""
    from fslam.eval.protocol import aggregate
    from fslam.eval.results import TRIPLET_METRICS, SceneResult

    if not scene_dicts:
        return None
    ds = aggregate([SceneResult.from_dict(d) for d in scene_dicts])
    micro = ds.primary_aggregation == "micro"
    nodes: dict[str, dict[str, float | None]] = {}
    trips: dict[str, dict[str, float | None]] = {}
    if micro:
        for n in ds.micro_nodes:
            nodes[str(n.k)] = {c: r.value for c, r in n.categories.items()}
        for t in ds.micro_triplets:
            trips[str(t.k)] = {m: t.metric(m).value for m in TRIPLET_METRICS}
    else:
        for m in ds.macro_nodes:
            nodes[str(m.k)] = dict(m.values)
        for m in ds.macro_triplets:
            trips[str(m.k)] = dict(m.values)
    return {
        "profile": ds.profile,
        "aggregation": ds.primary_aggregation,
        "label_encoder": ds.label_encoder,
        "relation_encoder": ds.relation_encoder,
        "scenes": len(scene_dicts),
        "nodes": nodes,
        "triplets": trips,
    }


def _results(
    spec: SuiteSpec, seqs: Sequence[_Seq], counters: dict[str, int], wall: float, workers: int, cache: Path
) -> dict[str, Any]:
    sequences = []
    runs = []
    for s in seqs:
        rec = s.record
        src = {}
        for r in s.runs.values():
            if r.get("status") == "ok":
                src = r["eval"].get("source", {})
                break
        sequences.append(
            {
                "id": s.id,
                "preset": s.preset.name,
                "recorder": s.preset.recorder,
                "seed": s.seed,
                "sets": s.sets,
                "key": s.key,
                "status": rec.get("status", "failed"),
                "error": rec.get("error", ""),
                "cached": bool(rec.get("cached", False)),
                "record_s": rec.get("wall_s"),
                "frames": rec.get("frames"),
                "source": src,
            }
        )
        for v in spec.variants:
            r = s.runs.get(v.name, {"status": "failed", "error": "not run"})
            row: dict[str, Any] = {"sequence": s.id, "variant": v.name, "status": r.get("status")}
            if r.get("status") == "ok":
                ev = r["eval"]
                row.update(
                    {
                        "cached": bool(r.get("cached", False)),
                        "ate": ev["ate"],
                        "graph": ev["graph"],
                        "timing": ev["timing"],
                        "frames": ev["frames"],
                        "keyframes": ev["keyframes"],
                        "pose_updates": ev["pose_updates"],
                        "wall_s": r.get("wall_s"),
                        **{k: ev[k] for k in ("correction", "mapper") if k in ev},
                    }
                )
            else:
                row.update({"step": r.get("step", ""), "error": r.get("error", "")})
            runs.append(row)

    summary: dict[str, Any] = {"ate": {}, "graph": {}, "runtime": {}}
    encoders: dict[str, str] = {}
    for v in spec.variants:
        vr = [r for r in runs if r["variant"] == v.name]
        ok = [r for r in vr if r["status"] == "ok"]
        opt = [
            r["ate"]["optimized"]["rmse_mm"] if r["status"] == "ok" and "optimized" in r["ate"] else None
            for r in vr
        ]
        odo = [
            r["ate"]["odometry"]["rmse_mm"] if r["status"] == "ok" and "odometry" in r["ate"] else None
            for r in vr
        ]
        valid = [x for x in opt if x is not None]
        curve = success_curve(opt)
        summary["ate"][v.name] = {
            "sequences": len(vr),
            "valid": len(valid),
            "rmse_mm": opt,
            "odometry_rmse_mm": odo,
            "mean_mm": _mean(valid),
            "median_mm": float(np.median(valid)) if valid else None,
            "odometry_mean_mm": _mean([x for x in odo if x is not None]),
            "auc_60mm": float(np.trapezoid(curve, ATE_THRESHOLDS_MM) / 60.0) if valid else 0.0,
            "success_curve": curve,
            "odometry_success_curve": success_curve(odo),
        }
        profiles: dict[str, list[dict[str, Any]]] = {}
        notes = sorted({r["graph"]["note"] for r in ok if not r["graph"]["available"] and r["graph"]["note"]})
        for r in ok:
            for p, d in r["graph"]["profiles"].items():
                profiles.setdefault(p, []).append(d)
        agg = {p: _aggregate_profile(ds) for p, ds in profiles.items()}
        for a in agg.values():
            if a:
                encoders = {"labels": a["label_encoder"], "relations": a["relation_encoder"]}
        summary["graph"][v.name] = {
            "profiles": agg,
            "runs_with_graph": max((len(d) for d in profiles.values()), default=0),
            "notes": notes,
        }
        stages: dict[str, list[float]] = {}
        for r in ok:
            for st, t in r["timing"].items():
                stages.setdefault(st, []).append(t["ms_per_frame"])
        per_stage = {st: float(np.mean(ms)) for st, ms in stages.items()}
        total_ms = sum(per_stage.values())
        summary["runtime"][v.name] = {
            "ms_per_frame": per_stage,
            "total_ms_per_frame": total_ms,
            "fps": 1000.0 / total_ms if total_ms > 0 else None,
            "runs": len(ok),
        }
        if "correction" in spec.evaluations:
            summary.setdefault("correction", {})[v.name] = _correction_summary(
                [r["correction"] for r in ok if "correction" in r]
            )
        if "mapper" in spec.evaluations:
            sizes = [r["mapper"] for r in ok if r.get("mapper", {}).get("available")]
            summary.setdefault("mapper", {})[v.name] = {
                "runs": len(sizes),
                "nodes": _mean([x["nodes"] for x in sizes]),
                "committed_edges": _mean([x["committed_edges"] for x in sizes]),
                "roles": {
                    role: _mean([x["roles"].get(role, 0) for x in sizes])
                    for role in sorted({k for x in sizes for k in x["roles"]})
                },
            }
    preset_of = {s.id: s.preset.name for s in seqs}
    if "correction" in spec.evaluations:
        summary["correction_by_preset"] = {
            pr.name: {
                v.name: _correction_summary(
                    [
                        r["correction"]
                        for r in runs
                        if r["variant"] == v.name
                        and r["status"] == "ok"
                        and "correction" in r
                        and preset_of[r["sequence"]] == pr.name
                    ]
                )
                for v in spec.variants
            }
            for pr in spec.presets
        }
    if spec.graph_per_preset:
        by_preset: dict[str, Any] = {}
        for pr in spec.presets:
            by_preset[pr.name] = {}
            for v in spec.variants:
                profiles = {}
                for r in runs:
                    if r["variant"] == v.name and r["status"] == "ok" and preset_of[r["sequence"]] == pr.name:
                        for p, d in r["graph"]["profiles"].items():
                            profiles.setdefault(p, []).append(d)
                by_preset[pr.name][v.name] = {p: _aggregate_profile(ds) for p, ds in profiles.items()}
        summary["graph_by_preset"] = by_preset

    perturbation: dict[str, Any] | None = None
    if spec.perturbation is not None and "perturbation" in spec.evaluations:
        studies = [s.perturbation["study"] for s in seqs if s.perturbation.get("status") == "ok"]
        table: dict[str, Any] = {}
        for kind in spec.perturbation.kinds:
            for level in spec.perturbation.levels:
                rows = [
                    r for st in studies for r in st["rows"] if r["kind"] == kind.value and r["level"] == level
                ]
                by_profile: dict[str, list[dict[str, Any]]] = {}
                for r in rows:
                    for sc in r["results"]:
                        by_profile.setdefault(sc["profile"], []).append(sc)
                entry = {
                    "n_eligible": sum(r["n_eligible"] for r in rows),
                    "n_perturbed": sum(r["n_perturbed"] for r in rows),
                    "profiles": {p: _aggregate_profile(ds) for p, ds in by_profile.items()},
                }
                for a in entry["profiles"].values():
                    if a and not encoders:
                        encoders = {"labels": a["label_encoder"], "relations": a["relation_encoder"]}
                table.setdefault(kind.value, {})[f"{level:g}"] = entry
        perturbation = {
            "config": spec.perturbation.to_dict(),
            "scenes": [
                {
                    "sequence": s.id,
                    "scene_id": s.perturbation["study"]["scene_id"],
                    "n_gt_nodes": s.perturbation["study"]["n_gt_nodes"],
                    "n_gt_relations": s.perturbation["study"]["n_gt_relations"],
                }
                for s in seqs
                if s.perturbation.get("status") == "ok"
            ],
            "failed": [
                {"sequence": s.id, "error": s.perturbation.get("error", s.perturbation.get("note", ""))}
                for s in seqs
                if s.perturbation.get("status") != "ok"
            ],
            "table": table,
            "monotone": _monotone(table),
        }
    return {
        "suite": spec.to_dict(),
        "wall_s": wall,
        "workers": workers,
        "cache_dir": str(cache),
        "cache": dict(counters),
        "encoders": encoders,
        "sequences": sequences,
        "runs": runs,
        "summary": summary,
        "perturbation": perturbation,
    }


def _correction_summary(items: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Keyframe correction over runs: the max over all keyframes, the keyframe-weighted mean, per-run maxima."""
    n = sum(x["keyframes"] for x in items)
    return {
        "runs": len(items),
        "keyframes": n,
        "max_mm": max((x["max_mm"] for x in items), default=None),
        "mean_mm": sum(x["mean_mm"] * x["keyframes"] for x in items) / n if n else None,
        "mean_run_max_mm": _mean([x["max_mm"] for x in items]),
        "min_run_max_mm": min((x["max_mm"] for x in items), default=None),
        "max_deg": max((x["max_deg"] for x in items), default=None),
        "moved_5cm": sum(x["moved_5cm"] for x in items),
    }


def _monotone(table: Mapping[str, Mapping[str, Any]]) -> dict[str, bool]:
    """Per kind: is every recall (Edge Pred., a conditional ratio, excluded) non-increasing with the level?"""
    out: dict[str, bool] = {}
    for kind, levels in table.items():
        series: dict[tuple[str, ...], list[float]] = {}
        for lv in sorted(levels, key=float):
            for p, a in levels[lv]["profiles"].items():
                if not a:
                    continue
                for k, cats in a["nodes"].items():
                    for c, val in cats.items():
                        if val is not None:
                            series.setdefault((p, "node", k, c), []).append(val)
                for k, mets in a["triplets"].items():
                    for m, val in mets.items():
                        if val is not None and m != "edge_pred":
                            series.setdefault((p, "triplet", k, m), []).append(val)
        out[kind] = all(all(b <= a + 1e-12 for a, b in itertools.pairwise(xs)) for xs in series.values())
    return out


def _trajectories(spec: SuiteSpec, seqs: Sequence[_Seq]) -> list[dict[str, Any]]:
    out = []
    for s in seqs:
        est: dict[str, list[list[float]]] = {}
        gt: list[list[float]] = []
        for v in spec.variants:
            r = s.runs.get(v.name, {})
            if r.get("status") != "ok":
                continue
            tr = r["eval"].get("trajectory", {})
            if "optimized" in tr:
                est[v.name] = tr["optimized"]
                if len(tr.get("ground_truth", [])) > len(gt):
                    gt = tr["ground_truth"]
        if gt:
            out.append({"title": s.id, "ground_truth": gt, "estimates": est})
    return out
