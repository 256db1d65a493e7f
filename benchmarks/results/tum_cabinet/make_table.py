"""Evaluate the six TUM cabinet logs of run.sh into results.json and the tables of README.md.

    python benchmarks/results/tum_cabinet/make_table.py /tmp/fslam_tum_cabinet

Two label / relation vocabularies are used:
* ``scene``: what ``fslam eval`` uses without a dataset vocabulary, the ground truth's own labels
  (cabinet, drawer, handle) and relation text. With three labels, every label is in the top 3, so node
  R@3 / R@10 and the triplets' endpoint gates only test the boxes.
* ``world``: the synthetic world's whole label vocabulary (``fslam.sources.synthetic.vocab.LABELS``,
  42 labels) and relation texts (``Text``, 17), so that the label gate can fail.

A third evaluation, ``hierarchy``, scores the mapper's O-C-U graph as it is (``eval.readout = ocu``)
against the ground truth with the hierarchy relations too (handle -> drawer, drawer -> cabinet, besides
handle -> cabinet; ``source.oracle.hierarchy_relations``), with the world vocabulary: HH then gives the
drawers their C role. ``box_iou`` is the largest IoU of each ground-truth box with a predicted box of its
label, after the same alignment.
"""

from __future__ import annotations

import json
import math
import platform
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from fslam import __version__
from fslam.eval.log_eval import (
    GraphReadout,
    LogEvalConfig,
    PoseSetting,
    evaluate_log,
    log_ground_truth_graph,
    log_predicted_graph,
)
from fslam.eval.protocol import GraphEvaluator
from fslam.eval.retrieval import Vocabulary
from fslam.graph.annotations import load_ground_truth
from fslam.graph.model import EdgeStatus, EdgeType
from fslam.log import open_log
from fslam.sources.oracle import OFG_DATASET, export_openfungraph, load_functional_gt
from fslam.sources.synthetic.vocab import LABELS, Text

HERE = Path(__file__).resolve().parent
GT_FILE = HERE.parents[1] / "ground_truth" / "tum_fr3_cabinet" / "functional_gt.json"
SEEDS = (0, 1, 2)
VARIANTS = {
    "gt": ("GT pose", "replay from track with track.backbone = ground_truth", PoseSetting.GT),
    "rgbd": (
        "Estimated pose",
        "the recording: RGB-D tracker + loop closure, Sim(3)-aligned",
        PoseSetting.ESTIMATED,
    ),
}


def _recall(block: dict[str, Any]) -> float | None:
    return block["recall"]


def _summary(result: dict[str, Any]) -> dict[str, float | None]:
    """The table's numbers of one SceneResult dict."""
    out: dict[str, float | None] = {}
    for nb in result["nodes"]:
        for cat, block in nb["categories"].items():
            out[f"node R@{nb['k']} {cat}"] = _recall(block)
    for tb in result["triplets"]:
        for part in ("node_assoc", "edge_pred", "overall"):
            out[f"triplet R@{tb['k']} {part}"] = _recall(tb[part])
    return out


def _structure(log: Any, T: np.ndarray | None, scale: float) -> dict[str, Any]:
    """What the final graph holds: nodes per label, committed edges per type, handles near the true ones."""
    graph = log_predicted_graph(log, GraphReadout.OCU)
    assert graph is not None
    if T is not None:
        graph = graph.transformed(T, scale)
    gt = load_functional_gt(GT_FILE)
    labels: dict[str, int] = {}
    for n in graph.nodes:
        labels[n.label] = labels.get(n.label, 0) + 1
    committed = [e for e in graph.edges if e.status is EdgeStatus.COMMITTED]
    types: dict[str, int] = {}
    for e in committed:
        types[e.edge_type.value] = types.get(e.edge_type.value, 0) + 1
    cu = {e.src: e.dst for e in committed if e.edge_type is EdgeType.CU}
    oc = {e.src: e.dst for e in committed if e.edge_type is EdgeType.OC}

    def centre(nid: str) -> np.ndarray:
        b = graph.node(nid).box
        return (np.asarray(b.min_xyz) + np.asarray(b.max_xyz)) / 2

    handles = 0
    chains = 0
    for h in (n for n in gt.nodes if n.label == "handle"):
        near = [u for u in cu if math.dist(centre(u), h.center_m) < 0.06]
        handles += bool(near)
        chains += any(cu[u] in oc for u in near)
    sizes = {
        lab: np.median(
            [np.asarray(n.box.max_xyz) - np.asarray(n.box.min_xyz) for n in graph.nodes if n.label == lab],
            axis=0,
        )
        .round(3)
        .tolist()
        for lab in sorted(labels)
    }
    return {
        "nodes_by_label": dict(sorted(labels.items())),
        "committed_edges_by_type": dict(sorted(types.items())),
        "gt_handles_with_a_committed_handle_node_within_6cm": handles,
        "of_which_on_a_drawer_committed_to_an_object": chains,
        "median_box_size_m_by_label": sizes,
    }


def _hierarchy_gt() -> Any:
    """The ground truth with hierarchy relations, as ``source.oracle.hierarchy_relations`` attaches it."""
    gt = load_functional_gt(GT_FILE)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        export_openfungraph(gt, root, 0.01, hierarchy=True)
        return load_ground_truth(
            root / f"{OFG_DATASET}.annotations.json",
            root / f"{OFG_DATASET}.relations.json",
            gt.scene_id,
            root / "scans" / f"{gt.scene_id}.ply",
            frame="world",
        )


def _box_iou(log: Any, T: np.ndarray | None, scale: float) -> dict[str, float]:
    """Per ground-truth node, the largest axis-aligned IoU with a predicted node of the same label."""
    graph = log_predicted_graph(log, GraphReadout.OCU)
    assert graph is not None
    if T is not None:
        graph = graph.transformed(T, scale)
    out = {}
    for n in load_functional_gt(GT_FILE).nodes:
        c = n.corners_m()
        lo, hi = c.min(axis=0), c.max(axis=0)
        best = 0.0
        for p in graph.nodes:
            if p.label != n.label:
                continue
            plo, phi = np.asarray(p.box.min_xyz), np.asarray(p.box.max_xyz)
            inter = float(np.prod(np.clip(np.minimum(hi, phi) - np.maximum(lo, plo), 0.0, None)))
            union = float(np.prod(hi - lo) + np.prod(phi - plo)) - inter
            best = max(best, inter / union if union > 0 else 0.0)
        out[n.node_id] = round(best, 3)
    return out


def main(work: Path) -> None:
    world_vocab = Vocabulary(
        tuple(LABELS), tuple(v for k, v in vars(Text).items() if not k.startswith("_") and isinstance(v, str))
    )
    runs = []
    evaluator = None
    hierarchy_gt = _hierarchy_gt()
    for seed in SEEDS:
        for variant, (_, _, pose) in VARIANTS.items():
            path = work / f"s{seed}.{variant}.mcap"
            log = open_log(path)
            cfg = LogEvalConfig(pose_setting=pose)
            ev = evaluate_log(log, cfg)
            T, scale = None, 1.0
            if pose is PoseSetting.ESTIMATED:
                S = ev.ate["optimized"].alignment
                T, scale = S.rigid(), float(S.scale)
            if evaluator is None:
                evaluator = GraphEvaluator(cfg.graph)
            gt = log_ground_truth_graph(log)
            pred = log_predicted_graph(log, cfg.readout)
            world = evaluator.evaluate_scene_profiles(
                gt, pred, vocabulary=world_vocab, T_gt_pred=T, scale=scale
            )
            ocu = log_predicted_graph(log, GraphReadout.OCU)
            hier = evaluator.evaluate_scene_profiles(
                hierarchy_gt, ocu, vocabulary=world_vocab, T_gt_pred=T, scale=scale
            )
            runs.append(
                {
                    "seed": seed,
                    "variant": variant,
                    "log": path.name,
                    "ate_rmse_mm": {k: r.rmse_mm for k, r in ev.ate.items()},
                    "graph": {
                        "scene": {r.profile: _summary(r.to_dict()) for r in ev.graph},
                        "world": {r.profile: _summary(r.to_dict()) for r in world},
                        "hierarchy": {r.profile: _summary(r.to_dict()) for r in hier},
                    },
                    "box_iou": _box_iou(log, T, scale),
                    "encoders": sorted({f"{r.label_encoder} / {r.relation_encoder}" for r in ev.graph}),
                    "structure": _structure(log, T, scale),
                }
            )
    doc = {
        "fslam_version": __version__,
        "python": platform.python_version(),
        "sequence": "TUM RGB-D fr3/cabinet, 58 keyframes (CubeSLAM sample), shared/data/tum_fr3_cabinet",
        "ground_truth": "benchmarks/ground_truth/tum_fr3_cabinet/functional_gt.json (9 nodes, 4 relations)",
        "perception": "oracle: GT boxes projected with a depth test + the simulated tagger / LLM / segmenter noise",
        "seeds": list(SEEDS),
        "variants": {k: {"pose_setting": v[0], "how": v[1]} for k, v in VARIANTS.items()},
        "runs": runs,
    }
    (HERE / "results.json").write_text(json.dumps(doc, indent=1) + "\n")
    (HERE / "README.md").write_text(_readme(runs, doc))


def _means(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean and per-seed values of every number, per variant, vocabulary and profile."""
    out: dict[str, Any] = {}
    for variant in VARIANTS:
        rs = [r for r in runs if r["variant"] == variant]
        block: dict[str, Any] = {"ate_rmse_mm": [round(r["ate_rmse_mm"]["optimized"], 1) for r in rs]}
        for vocab in ("scene", "world", "hierarchy"):
            for profile, vals in rs[0]["graph"][vocab].items():
                for key in vals:
                    xs = [r["graph"][vocab][profile][key] for r in rs]
                    block[f"{vocab} {profile} {key}"] = xs
        out[variant] = block
    return out


def _pct(xs: list[float | None]) -> str:
    """``mean (s0 / s1 / s2)`` in percent; n/a when undefined."""
    if any(x is None for x in xs):
        return (
            "n/a"
            if all(x is None for x in xs)
            else " / ".join("n/a" if x is None else f"{100 * x:.1f}" for x in xs)
        )
    vals = [100 * float(x) for x in xs]  # type: ignore[arg-type]
    return f"{np.mean(vals):.1f} ({' / '.join(f'{v:.1f}' for v in vals)})"


_LABELS = {
    "node_assoc": "Node Assoc.",
    "edge_pred": "Edge Pred.",
    "overall": "Overall",
}


def _metric_name(key: str) -> str:
    parts = key.split(" ")
    if parts[0] == "triplet":
        return f"triplet {parts[1]} {_LABELS.get(parts[2], parts[2])}"
    return key


def _graph_table(means: dict[str, Any], vocab: str, profile: str) -> list[str]:
    keys = [k for k in means["gt"] if k.startswith(f"{vocab} {profile} ")]
    lines = ["| metric | GT pose | Estimated pose |", "|---|---|---|"]
    for k in keys:
        name = _metric_name(k[len(f"{vocab} {profile} ") :])
        lines.append(f"| {name} | {_pct(means['gt'][k])} | {_pct(means['rgbd'][k])} |")
    return lines


def _readme(runs: list[dict[str, Any]], doc: dict[str, Any]) -> str:
    means = _means(runs)
    enc = runs[0]["encoders"][0]
    out = [
        "# TUM fr3/cabinet with oracle perception",
        "",
        f"Measured with fslam {doc['fslam_version']}, Python {doc['python']}. Written by `make_table.py` from the "
        "logs of `run.sh`; every number per seed is in `results.json`.",
        "",
        "**What this measures.** The 58 real RGB-D keyframes of TUM fr3/cabinet (real depth noise, real "
        "images for the tracker), the RGB-D tracker with loop closure and pose graph (estimated pose) or the "
        "mocap poses (GT pose), the lift stage and the functional mapper, scored against the hand-made "
        "ground truth of `benchmarks/ground_truth/tum_fr3_cabinet` (cabinet, 4 drawers, 4 handles, 4 "
        "relations). Perception is an **oracle**: the ground-truth boxes projected into each frame with a "
        "depth test, then the simulated tagger, LLM and segmenter noise models (misses, confusions, mask "
        "noise, bleeding, false positives). So the Recall@K below measures the mapper on real geometry and "
        "real tracking, **not real perception**.",
        "",
        f"Text encoders (labels / relations): `{enc}` (the offline substitute: the numbers are not comparable "
        "with published ones). Seeds: `run.seed` = 0, 1, 2 changes the perception noise (the RGB-D tracker "
        "does not depend on it: its ATE is the same for the three seeds). Each cell is the mean "
        "over the seeds, then the three seeds in brackets, in percent.",
        "",
        "## Commands",
        "",
        "```bash",
        "bash benchmarks/results/tum_cabinet/run.sh /tmp/fslam_tum_cabinet   # all of the below",
        "# per seed s in 0 1 2:",
        "fslam record benchmarks/results/tum_cabinet/record.toml -o s$s.rgbd.mcap --set run.seed=$s",
        "fslam replay s$s.rgbd.mcap --from track --set track.backbone=ground_truth -o s$s.gt.mcap",
        "fslam eval s$s.rgbd.mcap                        # estimated pose: Sim(3) alignment from the ATE",
        "fslam eval s$s.gt.mcap --set pose_setting=gt    # GT pose: no alignment",
        "python benchmarks/results/tum_cabinet/make_table.py /tmp/fslam_tum_cabinet",
        "```",
        "",
        "The GT-pose replay keeps the recording's perception (same cassette) and recomputes track, lift, map, "
        "loop and optimize, so the two columns differ only in the poses.",
        "",
        "## Localization (ATE RMSE, keyframes, Sim(3)-aligned)",
        "",
        "| | loop-closed (mm) | odometry (mm) |",
        "|---|---|---|",
    ]
    for variant, (name, _, _) in VARIANTS.items():
        rs = [r for r in runs if r["variant"] == variant]
        lc = " / ".join(f"{r['ate_rmse_mm']['optimized']:.1f}" for r in rs)
        od = " / ".join(f"{r['ate_rmse_mm']['odometry']:.1f}" for r in rs)
        out.append(f"| {name} | {lc} | {od} |")
    sections = [
        (
            "scene",
            "## Functional graph: `fslam eval` (the ground truth's own vocabulary)",
            "What `fslam eval` prints: the label vocabulary is the scene's three labels, so every label is in "
            "the top 3 and the node gates test only the boxes (IoU > 0).",
        ),
        (
            "world",
            "## Functional graph: the synthetic world's vocabulary (42 labels, 17 relation texts)",
            "The same graphs ranked against `LABELS` and `Text` of `fslam.sources.synthetic.vocab`, so a wrong "
            "label can fail the gate.",
        ),
        (
            "hierarchy",
            "## Functional graph: with the hierarchy relations, O-C-U readout",
            "Ground truth with handle → drawer and drawer → cabinet relations as well "
            "(`source.oracle.hierarchy_relations = true`), the mapper's O-C-U graph as it is "
            "(`eval.readout = ocu`), world vocabulary. HH's topology roles then make the drawers C.",
        ),
    ]
    for vocab, title, text in sections:
        out += ["", title, "", text, ""]
        for profile, pname in (("openfungraph", "OpenFunGraph profile (primary)"), ("hhofg", "HH profile")):
            out += [f"{pname}:", ""] + _graph_table(means, vocab, profile) + [""]
    out += [
        "## What the graphs hold",
        "",
        "Final graph per run (O-C-U readout): nodes by label, committed edges by type, how many of the 4 "
        "ground-truth handles have a committed handle node within 6 cm of their centre (after the "
        "alignment) and, of those, how many hang on a drawer committed to an object; then the largest IoU of "
        "each ground-truth box with a predicted box of its label.",
        "",
        "| run | nodes | committed edges | handles found | on a drawer | IoU cabinet | IoU drawers (median) | "
        "IoU handles (median) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        st, iou = r["structure"], r["box_iou"]
        nodes = ", ".join(f"{k} {v}" for k, v in st["nodes_by_label"].items())
        edges = ", ".join(f"{k} {v}" for k, v in st["committed_edges_by_type"].items())
        dr = np.median([v for k, v in iou.items() if k.startswith("drawer")])
        ha = np.median([v for k, v in iou.items() if k.startswith("handle")])
        out.append(
            f"| s{r['seed']} {VARIANTS[r['variant']][0]} | {nodes} | {edges} | "
            f"{st['gt_handles_with_a_committed_handle_node_within_6cm']} / 4 | "
            f"{st['of_which_on_a_drawer_committed_to_an_object']} | {iou['cabinet']:.3f} | {dr:.3f} | {ha:.3f} |"
        )
    sizes = runs[0]["structure"]["median_box_size_m_by_label"]
    out += [
        "",
        "Median predicted box size (world AABB, m, run s0 GT pose): "
        + "; ".join(f"{k} {' × '.join(f'{x:.2f}' for x in v)}" for k, v in sizes.items())
        + " (true: cabinet 0.79 × 0.46 × 0.56, drawer fronts 0.02 × 0.45 × 0.05–0.19, handles 0.04 × 0.16 × "
        "0.03).",
        "",
        FINDINGS,
    ]
    return "\n".join(out) + "\n"


FINDINGS = """## Findings

* **The hierarchy is right.** In every run the graph has one cabinet, four drawers each committed to it
  (O-C), and handles committed to drawers (C-U): 4 of 4 ground-truth handles found with GT pose in seeds 0
  and 1, 3 of 4 in seed 2. No handle is committed directly to the cabinet.
* **Recall@K is at its ceiling and says little here.** With IoU > 0 as the geometric gate (both
  profiles), a scene of nine nodes, and oversized predicted boxes, almost any overlap passes: the
  OpenFunGraph profile gives 100 % everywhere, also with the 42-label vocabulary. The one-to-one HH
  profile is the only one below 100 % (a missed or unmatched handle).
* **The mapper's boxes are far too large on this scene** (IoU of the drawer boxes with the true fronts
  0.001–0.09). Not tuned; the cause: a node's geometry is an axis-aligned box in its anchor keyframe's
  camera frame, and its world box is the axis-aligned box of that box's 8 corners. The camera looks at the
  cabinet from about 40° above and from every side, so a thin drawer front (0.45 × 0.14 × 0.02 m) already
  spans about 0.3 × 0.3 × 0.3 m in the camera frame, and 0.5–0.7 m in the world; the cabinet becomes
  ~1.5 m. A diagnostic run (GT pose, seed 0, not in the tables) with the simulated segmenter's mask noise
  off (`bleed_prob = 0`, `mask_noise_prob = 0`, `mask_jitter_max_px = 0`) gives drawer boxes of
  0.20–0.34 × 0.34–0.39 × 0.33–0.42 m in their anchor frames and 0.42–0.64 m in the world (with the noise:
  0.21–0.42 × 0.37–0.49 × 0.36–0.49 and 0.48–0.75 m): the noise adds a little, the two axis-aligned
  boxings make most of it. Whether the synthetic rooms hide this was not measured.
* **Estimated pose** lowers the box overlaps (cabinet IoU by 2–6×) and the handle matches within 6 cm
  (1–3 of 4); the tracker's ATE is 31 mm after loop closure (43 mm odometry), the same for the three seeds.
* **HH roles from flat relations.** With element → object relations only (the default, as on the
  synthetic world), HH's topology rule makes the drawers U, so its C column is empty; the hierarchy
  evaluation above gives them C.
* **Perception on this scene.** The cabinet is detected only in frames with a unit detection too (24 of
  58 frames in seed 0: 9–31, where the handles are visible, and 2 and 35, with a false-positive or
  confused unit): elsewhere the reference's 2D rule r2 drops it (an O or C without a unit child), as it
  would drop a real detection. The simulated LLM never locks a scene type on this one-object
  scene (it stays `unknown`); its prompts are the cabinet's drawers and doors with handles and knobs, so a
  door and knobs appear as confusions.
* Frame 0's ground-truth pose is about 5 cm off the depth (the oracle keeps 50 % of the box pixels there,
  against a median of 93 % per frame); the depth test removes the misregistered pixels.
"""


if __name__ == "__main__":
    main(Path(sys.argv[1]))
