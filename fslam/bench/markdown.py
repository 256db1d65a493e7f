"""The README.md of a benchmark run: its tables, rendered from the ``results`` dict."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from fslam.bench.suite_file import SuiteSpec

__all__: list[str] = []


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{100.0 * v:.2f}"


def _mm(v: float | None) -> str:
    return "–" if v is None else f"{v:.1f}"


_NODE_CATS = {
    "openfungraph": (("object", "Objects"), ("element", "Inter. Elements"), ("overall", "Overall Nodes")),
    "hhofg": (("O", "O"), ("C", "C"), ("U", "U"), ("overall", "Overall Nodes")),
}


_TRIP = (("node_assoc", "Node Assoc."), ("edge_pred", "Edge Pred."), ("overall", "Overall Triplets"))


_AGG_NAME = {
    "per_scene": "per-sequence recall averaged over the sequences, the OpenFunGraph profile's aggregation",
    "micro": "hits and totals pooled over the sequences (micro), the HH profile's aggregation",
}


def _ks(aggs: Sequence[dict[str, Any] | None], what: str) -> list[str]:
    for a in aggs:
        if a:
            return sorted(a[what], key=int)
    return []


def _graph_tables(
    rows: Sequence[tuple[str, str, dict[str, Any] | None]],
    profile: str,
    first_col: str,
    default_ks: tuple[list[str], list[str]],
    second_col: str = "Method",
) -> list[str]:
    """Node and triplet tables (paper layout) for one profile; rows are (group, name, aggregate or None)."""
    aggs = [a for _g, _n, a in rows]
    nks = _ks(aggs, "nodes") or default_ks[0]
    tks = _ks(aggs, "triplets") or default_ks[1]
    cats = _NODE_CATS.get(profile, _NODE_CATS["openfungraph"])
    lines = [
        f"| {first_col} | {second_col} | "
        + " | ".join(f"{label} R@{k}" for _c, label in cats for k in nks)
        + " |",
        "|---|---|" + "---|" * (len(cats) * len(nks)),
    ]
    for group, name, a in rows:
        cells = [("n/a" if a is None else _pct(a["nodes"].get(k, {}).get(c))) for c, _l in cats for k in nks]
        lines.append(f"| {group} | {name} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"| {first_col} | {second_col} | "
        + " | ".join(f"{label} R@{k}" for _m, label in _TRIP for k in tks)
        + " |",
        "|---|---|" + "---|" * (len(_TRIP) * len(tks)),
    ]
    for group, name, a in rows:
        cells = [
            ("n/a" if a is None else _pct(a["triplets"].get(k, {}).get(m))) for m, _l in _TRIP for k in tks
        ]
        lines.append(f"| {group} | {name} | " + " | ".join(cells) + " |")
    return lines


def _num(v: float | None) -> str:
    return "–" if v is None else f"{v:.1f}"


def _graph_rows(
    spec: SuiteSpec, profiles: Mapping[str, Mapping[str, Any]], profile: str
) -> list[tuple[str, str, dict[str, Any] | None]]:
    """Graph table rows (group, variant, aggregate): GT-pose variants first, then estimated-pose ones."""
    rows = []
    for pose in ("gt", "estimated"):
        for v in spec.variants:
            if v.pose_setting == pose:
                rows.append((v.group_label(), v.name, profiles.get(v.name, {}).get(profile)))
    return rows


def _encoder_line(results: dict[str, Any]) -> str:
    enc = results.get("encoders") or {}
    if not enc:
        return "Text encoders: none loaded (no graph was evaluated)."
    return (
        f"Text encoders: labels `{enc['labels']}`, relations `{enc['relations']}`"
        + (
            ""
            if "clip" in enc["labels"].lower()
            else " (the offline substitute: numbers are not comparable with published ones)"
        )
        + "."
    )


def _markdown(spec: SuiteSpec, r: dict[str, Any]) -> str:
    L: list[str] = []
    seqs = r["sequences"]
    L += [spec.description.strip(), ""] if spec.description else []
    c = r["cache"]
    L += [
        f"Suite `{spec.path and Path(spec.path).name}`{' (quick)' if spec.quick else ''}: {len(spec.presets)} presets × "
        f"{len(spec.seeds)} seeds = {len(seqs)} sequences, {len(spec.variants)} variants; {r['workers']} worker processes; "
        f"wall time {r['wall_s']:.0f} s (recordings made / reused: {c['recordings_made']} / {c['recordings_reused']}, "
        f"replays {c['replays_made']} / {c['replays_reused']}, evaluations {c['evals_made']} / {c['evals_reused']}).",
        "",
        _encoder_line(r),
        "",
    ]
    if spec.sets:
        L += [
            "Settings applied to every recording: "
            + ", ".join(f"`{s}`" for s in spec.sets)
            + "; each seed sets "
            + ", ".join(f"`{k}`" for k in spec.seed_keys)
            + ".",
            "",
        ]
    L += [
        "## Sequences",
        "",
        "| sequence | preset | scene | frames | size | GT nodes | GT relations | status |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in seqs:
        src = s.get("source") or {}
        size = "×".join(str(x) for x in src.get("size", [])) or "–"
        status = (
            "ok" + (" (cached)" if s["cached"] else "") if s["status"] == "ok" else f"failed: {s['error']}"
        )
        L.append(
            f"| {s['id']} | {s['recorder']} | {src.get('scene_id', '–')} | {s.get('frames') or src.get('frames', '–')} | "
            f"{size} | {src.get('nodes', '–')} | {src.get('relations', '–')} | {status} |"
        )
    L += ["", "## Variants", "", "| variant | pose setting | how | description |", "|---|---|---|---|"]
    for v in spec.variants:
        if not v.replay:
            how = "the recording itself"
        else:
            parts = [f"replay from `{v.from_stage}`" if v.from_stage else "replay (default start)"]
            parts += [f"recipe `{x}`" for x in v.recipes] + [f"`{x}`" for x in v.sets]
            how = ", ".join(parts) if (v.recipes or v.sets) else parts[0] + ", nothing changed"
        L.append(f"| {v.name} | {v.group_label()} | {how} | {v.label} |")

    if "ate" in spec.evaluations:
        ate = r["summary"]["ate"]
        L += [
            "",
            "## Localization (ATE RMSE)",
            "",
            "Keyframe trajectory, Sim(3)-aligned to the ground truth (evaluation.md §4). Loop-closed = the "
            "optimised keyframe poses; odometry = the same keyframes composed from tracking alone. AUC is the area "
            "under the success curve over 0–60 mm, normalised to 1; a failed run counts as a failure at every threshold.",
            "",
            "| Method | valid / sequences | ATE RMSE mean (mm) | median (mm) | odometry mean (mm) | AUC 0–60 mm |",
            "|---|---|---|---|---|---|",
        ]
        for v in spec.variants:
            a = ate[v.name]
            L.append(
                f"| {v.name} | {a['valid']} / {a['sequences']} | {_mm(a['mean_mm'])} | {_mm(a['median_mm'])} | "
                f"{_mm(a['odometry_mean_mm'])} | {a['auc_60mm']:.3f} |"
            )
        L += [
            "",
            "Per sequence, loop-closed / odometry ATE RMSE (mm):",
            "",
            "| sequence | " + " | ".join(v.name for v in spec.variants) + " |",
            "|---|" + "---|" * len(spec.variants),
        ]
        for s in seqs:
            cells = []
            for v in spec.variants:
                run = next(x for x in r["runs"] if x["sequence"] == s["id"] and x["variant"] == v.name)
                if run["status"] != "ok":
                    cells.append("failed")
                elif "optimized" not in run["ate"]:
                    cells.append("no GT")
                else:
                    cells.append(
                        f"{run['ate']['optimized']['rmse_mm']:.1f} / {run['ate']['odometry']['rmse_mm']:.1f}"
                    )
            L.append(f"| {s['id']} | " + " | ".join(cells) + " |")
        for name, title in (
            ("ate_success.png", "Cumulative ATE success"),
            ("trajectories.png", "Trajectories (top-down)"),
        ):
            if name in r.get("plots", []):
                L += ["", f"![{title}]({name})"]

    if "graph" in spec.evaluations:
        g = r["summary"]["graph"]
        L += ["", "## Functional scene graph", "", _encoder_line(r), ""]
        notes = sorted({n for v in spec.variants for n in g[v.name]["notes"]})
        if notes:
            L += ["n/a: " + "; ".join(notes) + ".", ""]
        for profile in ("openfungraph", "hhofg"):
            rows = _graph_rows(spec, {v.name: g[v.name]["profiles"] for v in spec.variants}, profile)
            agg = next(
                (a["aggregation"] for _g, _n, a in rows if a),
                "per_scene" if profile == "openfungraph" else "micro",
            )
            L += [
                f"### Profile `{profile}`: nodes and triplets",
                "",
                f"Aggregation: {_AGG_NAME.get(agg, agg)}.",
                "",
            ]
            dks = (["3", "10"], ["5", "10"]) if profile == "openfungraph" else (["3"], ["5"])
            L += [*_graph_tables(rows, profile, "Pose setting", dks), ""]
        if "graph_by_preset" in r["summary"]:
            L += [
                "### Per preset",
                "",
                "The same tables for each preset, over its seeds (each profile's own aggregation).",
                "",
            ]
            for preset, per_variant in r["summary"]["graph_by_preset"].items():
                for profile in ("openfungraph", "hhofg"):
                    rows = _graph_rows(spec, per_variant, profile)
                    dks = (["3", "10"], ["5", "10"]) if profile == "openfungraph" else (["3"], ["5"])
                    L += [
                        f"<details><summary>{preset}: profile <code>{profile}</code></summary>",
                        "",
                        *_graph_tables(rows, profile, "Pose setting", dks),
                        "",
                        "</details>",
                        "",
                    ]
        L += [
            "### Ablation (rows = variants; profile `openfungraph`)",
            "",
            "| Method | ATE RMSE (mm) | Overall Nodes R@3 | Overall Nodes R@10 | Overall Triplets R@5 | Overall Triplets R@10 |",
            "|---|---|---|---|---|---|",
        ]
        for v in spec.variants:
            a = g[v.name]["profiles"].get("openfungraph")
            mean = r["summary"]["ate"].get(v.name, {}).get("mean_mm") if "ate" in spec.evaluations else None

            def cell(what: str, k: str, m: str, a: dict[str, Any] | None = a) -> str:
                return "n/a" if a is None else _pct(a[what].get(k, {}).get(m))

            L.append(
                f"| {v.name} | {_mm(mean)} | {cell('nodes', '3', 'overall')} | {cell('nodes', '10', 'overall')} | "
                f"{cell('triplets', '5', 'overall')} | {cell('triplets', '10', 'overall')} |"
            )

    if "mapper" in spec.evaluations and "mapper" in r["summary"]:
        m = r["summary"]["mapper"]
        roles = sorted({role for v in spec.variants for role in m[v.name]["roles"]})
        L += [
            "",
            "## Final graph size",
            "",
            "Nodes and committed edges of the final `/map/graph` snapshot, mean over runs.",
            "",
            "| Method | runs | nodes | " + " | ".join(f"{x} nodes" for x in roles) + " | committed edges |",
            "|---|---|---|" + "---|" * len(roles) + "---|",
        ]
        for v in spec.variants:
            x = m[v.name]
            cells = [
                str(x["runs"]),
                _num(x["nodes"]),
                *[_num(x["roles"].get(role)) for role in roles],
                _num(x["committed_edges"]),
            ]
            L.append(f"| {v.name} | " + " | ".join(cells) + " |")

    if "correction" in spec.evaluations and "correction" in r["summary"]:
        c = r["summary"]["correction"]
        L += [
            "",
            "## Keyframe correction by loop closure",
            "",
            "Per keyframe, the distance between its tracking-time position and its final optimised position "
            "(`fslam.bench.harness.keyframe_correction`); max over all keyframes of all runs, keyframe-weighted "
            "mean, and the smallest / mean per-run maximum.",
            "",
            "| Method | runs | keyframes | max (mm) | mean (mm) | per-run max: min / mean (mm) | max rotation (°) "
            "| keyframes moved ≥ 5 cm |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for v in spec.variants:
            x = c[v.name]
            if not x["runs"]:
                L.append(f"| {v.name} | 0 | – | – | – | – | – | – |")
                continue
            L.append(
                f"| {v.name} | {x['runs']} | {x['keyframes']} | {_mm(x['max_mm'])} | {_mm(x['mean_mm'])} | "
                f"{_mm(x['min_run_max_mm'])} / {_mm(x['mean_run_max_mm'])} | {x['max_deg']:.2f} | "
                f"{x['moved_5cm']} |"
            )
        by = r["summary"].get("correction_by_preset", {})
        if len(by) > 1:
            L += [
                "",
                "Per preset, max / mean (mm) over its runs' keyframes:",
                "",
                "| Method | " + " | ".join(by) + " |",
                "|---|" + "---|" * len(by),
            ]
            for v in spec.variants:
                cells = [
                    "–"
                    if not by[pr][v.name]["runs"]
                    else f"{_mm(by[pr][v.name]['max_mm'])} / {_mm(by[pr][v.name]['mean_mm'])}"
                    for pr in by
                ]
                L.append(f"| {v.name} | " + " | ".join(cells) + " |")

    p = r.get("perturbation")
    if p:
        cfg = p["config"]
        L += [
            "",
            "## GT perturbation study",
            "",
            f"The ground-truth graph of each recording ({len(p['scenes'])} scenes) is the prediction (the oracle), "
            f"perturbed at levels {', '.join(f'{100 * x:g} %' for x in cfg['levels'])} of the eligible nodes (edges "
            "for reassign_edges); the perturbed sets are nested, seeded (seed "
            f"{cfg['seed']}). move: boxes shifted along an axis by {cfg['move_box_fraction']:g}× their extent"
            + (f" (or {cfg['move_m']:g} m)" if cfg["move_m"] else "")
            + " to where they overlap no GT box; relabel_synonym: a synonym from the knowledge table; "
            "relabel_unrelated: an unrelated word; drop: node and its edges removed; reassign_edges: the object "
            "end moves to the nearest other node of the same role."
            + (
                " Nodes without an edge keep an empty self-loop so that they stay in the candidate pool "
                "(the protocol scores only edge-incident predictions)."
                if cfg["attach_isolated"]
                else ""
            ),
            "",
            _encoder_line(r),
            "",
            "Recall is non-increasing with the level for every kind: "
            + ", ".join(f"{k} {'yes' if ok else '**no**'}" for k, ok in p["monotone"].items())
            + " (Edge Pred. is a conditional ratio and is not expected to fall).",
            "",
        ]
        for profile in ("openfungraph", "hhofg"):
            rows = []
            for kind, levels in p["table"].items():
                for lv, entry in levels.items():
                    rows.append(
                        (
                            kind,
                            f"{100 * float(lv):g} % ({entry['n_perturbed']}/{entry['n_eligible']})",
                            entry["profiles"].get(profile),
                        )
                    )
            agg = next((a["aggregation"] for _g, _n, a in rows if a), "")
            L += [f"### Profile `{profile}`", "", f"Aggregation: {_AGG_NAME.get(agg, agg)}.", ""]
            dks = (["3", "10"], ["5", "10"]) if profile == "openfungraph" else (["3"], ["5"])
            L += [*_graph_tables(rows, profile, "Perturbation", dks, "Level (perturbed / eligible)"), ""]
        if "perturbation.png" in r.get("plots", []):
            L += ["![GT perturbation](perturbation.png)", ""]
        if p["failed"]:
            L += ["Not studied: " + "; ".join(f"{f['sequence']} ({f['error']})" for f in p["failed"]), ""]

    if "runtime" in spec.evaluations:
        rt = r["summary"]["runtime"]
        stages = sorted(
            {st for v in spec.variants for st in rt[v.name]["ms_per_frame"]},
            key=lambda s: (
                ["track", "perceive", "lift", "map", "loop", "optimize"].index(s)
                if s in ("track", "perceive", "lift", "map", "loop", "optimize")
                else 99
            ),
        )
        L += [
            "",
            "## Runtime per module (mean ms/frame)",
            "",
            f"Wall-clock stage time from the `/<stage>/timing` channels, mean over runs, measured with {r['workers']} "
            "runs in parallel on this machine (absolute times are noisy).",
            "",
            "| Method | " + " | ".join(stages) + " | total | FPS |",
            "|---|" + "---|" * (len(stages) + 2),
        ]
        for v in spec.variants:
            t = rt[v.name]
            if not t["runs"]:
                L.append(f"| {v.name} | " + " | ".join("–" for _ in stages) + " | – | – |")
                continue
            cells = [f"{t['ms_per_frame'][st]:.1f}" if st in t["ms_per_frame"] else "–" for st in stages]
            fps = f"{t['fps']:.1f}" if t["fps"] else "–"
            L.append(f"| {v.name} | " + " | ".join(cells) + f" | {t['total_ms_per_frame']:.1f} | {fps} |")
        if "runtime.png" in r.get("plots", []):
            L += ["", "![Runtime per module](runtime.png)"]

    failed = [x for x in r["runs"] if x["status"] != "ok"]
    if failed:
        L += ["", "## Failures", "", "| sequence | variant | step | error |", "|---|---|---|---|"]
        for x in failed:
            err = str(x.get("error", "")).replace("|", "\\|").replace("\n", " ")
            L.append(f"| {x['sequence']} | {x['variant']} | {x.get('step', '')} | {err} |")
    L.append("")
    return "\n".join(L)
