"""``fslam view``: the .rrd, read back with rerun's RrdReader, holds what the log holds.

Expected values are computed from the log independently (``fslam.log`` readers and ``fslam.eval``'s
recomposition), never from the viewer's own helpers.
"""

from __future__ import annotations

import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from fslam.eval.ate import compute_ate
from fslam.eval.log_eval import final_snapshot, keyframe_poses, log_trajectories, node_world_box
from fslam.log import open_log
from fslam.msgs.mapper import AssocGate
from fslam.viz.launch import serve_command, spawn_command, web_url
from tests.conftest import CliResult, rerun_cli
from tests.viz.conftest import TINY_FRAMES


def _column(store: Any, entity: str, component: str, *, static: bool = False) -> list[tuple[int, Any]]:
    """(frame, value) of every row of ``entity`` with a value for ``component`` (static: frame -1)."""
    t = store.reader(index=None if static else "frame", contents=entity).to_arrow_table()
    name = f"{entity}:{component}"
    if name not in t.column_names:
        return []
    values = t.column(name).to_pylist()
    frames = [-1] * len(values) if static else t.column("frame").to_pylist()
    return [(f, v) for f, v in zip(frames, values, strict=True) if v is not None]


def _at(store: Any, entity: str, component: str) -> dict[int, Any]:
    return dict(_column(store, entity, component))


def _alignment(path: Path) -> Any:
    traj = log_trajectories(open_log(path))
    assert traj.ground_truth is not None
    return compute_ate(traj.optimized, traj.ground_truth).alignment


def _verify(rrd: Path) -> None:
    r = subprocess.run([rerun_cli(), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


def test_view_writes_a_verified_recording(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """One camera pose per frame, JPEG RGB every 2nd frame, PNG depth, static trajectories.

    The toy run has a single keyframe: too few for the eval's Sim(3) alignment, so the estimate is
    shown unaligned (and the output says so).
    """
    demo = tmp_path / "demo.mcap"
    r = cli(
        "record",
        "builtin",
        "-o",
        demo,
        "--set",
        "source.frames=15",
        "--set",
        "source.width=40",
        "--set",
        "source.height=30",
    )
    assert r.exit_code == 0
    rrd = tmp_path / "demo.rrd"
    r = cli("view", demo, "-o", rrd, "--every", "2")
    assert r.exit_code == 0, r.stderr
    assert "15 frames, 8 images" in r.stdout
    assert "not aligned" in r.stdout
    _verify(rrd)
    from rerun.chunk import RrdReader

    store = RrdReader(rrd).stream().collect()
    cam = _column(store, "/world/camera", "Transform3D:translation")
    assert [f for f, _ in cam] == list(range(15))
    tracked = np.array([m.T_world_cam[:3, 3] for m in open_log(demo).read_topic("/track/result")])
    np.testing.assert_allclose(np.array([v[0] for _, v in cam]), tracked, atol=1e-6)
    rgb = _column(store, "/world/camera/image/rgb", "EncodedImage:blob")
    assert [f for f, _ in rgb] == list(range(0, 15, 2))
    assert next(m for _, m in _column(store, "/world/camera/image/rgb", "EncodedImage:media_type")) == [
        "image/jpeg"
    ]
    assert _column(store, "/world/camera/image/depth", "EncodedDepthImage:blob")
    gt = _column(store, "/world/trajectory/ground_truth", "LineStrips3D:strips", static=True)
    assert len(gt) == 1 and len(gt[0][1][0]) == 15
    assert cli("view", demo, "-o", rrd).exit_code == 1  # refuses to overwrite


def test_rrd_verifies_and_is_smaller_than_its_log(tiny_run: Path, tiny_rrd: Path) -> None:
    """`rerun rrd verify` passes; images are compressed, so the .rrd is smaller than the log."""
    _verify(tiny_rrd)
    assert tiny_rrd.stat().st_size < tiny_run.stat().st_size


def test_trajectories_are_logged_once(tiny_run: Path, tiny_store: Any) -> None:
    """The camera has one row per frame and each whole trajectory one static row (linear in frames)."""
    cam = _column(tiny_store, "/world/camera", "Transform3D:translation")
    assert [f for f, _ in cam] == list(range(TINY_FRAMES))
    tracked = np.array([t.T_world_cam[:3, 3] for t in open_log(tiny_run).read_topic("/track/result")])
    np.testing.assert_allclose(
        np.array([v[0] for _, v in cam]), _alignment(tiny_run).apply(tracked), atol=1e-5
    )
    assert not _column(
        tiny_store, "/world/camera", "Transform3D:scale"
    )  # rerun draws a pinhole only if isometric
    for name in ("ground_truth", "estimate"):
        rows = _column(tiny_store, f"/world/trajectory/{name}", "LineStrips3D:strips", static=True)
        assert len(rows) == 1 and len(rows[0][1][0]) == TINY_FRAMES
        assert not _column(tiny_store, f"/world/trajectory/{name}", "LineStrips3D:strips")
    gt_now = _column(tiny_store, "/world/trajectory/ground_truth/now", "Points3D:positions")
    assert len(gt_now) == TINY_FRAMES and all(len(v) == 1 for _, v in gt_now)
    gt = np.array([s.T_world_cam_gt[:3, 3] for s in open_log(tiny_run).read_topic("/sensor")])
    np.testing.assert_allclose(np.array([v[0] for _, v in gt_now]), gt, atol=1e-9)


def test_keyframe_markers_carry_ids(tiny_run: Path, tiny_store: Any) -> None:
    """Every keyframe has a marker labelled with its id at its final (eval) pose, aligned."""
    log = open_log(tiny_run)
    poses = keyframe_poses(log.read_topic("/track/result"), log.read_topic("/optimize/poses"))
    S = _alignment(tiny_run)
    ((_, labels),) = _column(tiny_store, "/world/keyframes", "Points3D:labels", static=True)
    ((_, pos),) = _column(tiny_store, "/world/keyframes", "Points3D:positions", static=True)
    ks = sorted(poses)
    assert labels == [f"kf {k}" for k in ks]
    np.testing.assert_allclose(np.array(pos), S.apply(np.stack([poses[k].t for k in ks])), atol=1e-5)


def test_association_row_holds_the_logged_terms(tiny_run: Path, tiny_store: Any) -> None:
    """The association row of a frame holds every candidate's terms and gate as /map/association has them."""
    sets = [
        a for a in open_log(tiny_run).read_topic("/map/association") if any(b.score.size for b in a.blocks)
    ]
    assert sets
    terms = {
        "O": "overlap",
        "d": "dist_m",
        "tau": "tau_m",
        "D": "dist_term",
        "L": "label_term",
        "T": "subtype_term",
        "C_par": "parent_term",
        "P": "penalty",
        "S": "score",
    }
    got = {k: _at(tiny_store, "/decisions/association/pairs", k) for k in terms}
    nodes = _at(tiny_store, "/decisions/association/pairs", "node")
    gates = _at(tiny_store, "/decisions/association/pairs", "gate")
    results = _at(tiny_store, "/decisions/association/pairs", "result")
    docs = _at(tiny_store, "/decisions/association", "TextDocument:text")
    for a in (sets[0], sets[len(sets) // 2], sets[-1]):
        want: dict[str, list[float]] = {k: [] for k in terms}
        want_node, want_gate, want_won = [], [], []
        for b in a.blocks:
            n, m = b.score.shape
            for i in range(n):
                for j in range(m):
                    for k, attr in terms.items():
                        want[k].append(float(getattr(b, attr)[i, j]))
                    want_node.append(b.node_ids[j])
                    want_gate.append(AssocGate(int(b.gate[i, j])).name.lower())
                    want_won.append(int(b.assigned[i]) == j)
        for k in terms:
            np.testing.assert_allclose(got[k][a.frame], want[k], rtol=1e-6, equal_nan=True, err_msg=k)
        assert nodes[a.frame] == want_node
        assert gates[a.frame] == want_gate
        assert [r == "winner" for r in results[a.frame]] == want_won
        doc = docs[a.frame][0]
        for r in a.records:
            assert f"`{r.node_id}`" in doc
        winners = sum(int(x >= 0) for b in a.blocks for x in b.assigned)
        assert doc.count("**winner**") == winners


def test_node_boxes_equal_the_eval_world_boxes(tiny_run: Path, tiny_store: Any) -> None:
    """The last node boxes are the eval's recomposed world boxes (final snapshot, latest poses), aligned."""
    log = open_log(tiny_run)
    snap = final_snapshot(log.read_topic("/map/graph"))
    assert snap is not None
    poses = keyframe_poses(log.read_topic("/track/result"), log.read_topic("/optimize/poses"))
    S = _alignment(tiny_run)
    want = {}
    for n in snap.nodes:
        placed = node_world_box(n, poses)
        if placed is not None:
            want[n.node_id] = (placed[0].transformed(S.rigid(), S.scale), n)
    assert want
    frame = max(_at(tiny_store, "/world/nodes", "Boxes3D:centers"))
    assert frame == snap.frame
    got = _boxes_at(tiny_store, frame)
    assert set(got) == set(want)
    for node_id, (box, n) in want.items():
        center, half, label, cls = got[node_id]
        np.testing.assert_allclose(center, box.center, atol=1e-5)
        np.testing.assert_allclose(half, np.asarray(box.extent) / 2, atol=1e-5)
        assert label == f"{n.label} {node_id}"
        assert cls == {"O": 1, "C": 2, "U": 3}[n.role.value]
    ctx = _column(tiny_store, "/world/nodes", "AnnotationContext:context", static=True)[0][1][0]
    assert sorted(c["class_description"]["info"]["label"] for c in ctx)[0].startswith("functional carrier")


def _boxes_at(store: Any, frame: int) -> dict[str, tuple[Any, Any, str, int]]:
    centers = _at(store, "/world/nodes", "Boxes3D:centers")[frame]
    half = _at(store, "/world/nodes", "Boxes3D:half_sizes")[frame]
    labels = _at(store, "/world/nodes", "Boxes3D:labels")[frame]
    cls = _at(store, "/world/nodes", "Boxes3D:class_ids")[frame]
    return {
        lab.rsplit(" ", 1)[1]: (c, h, lab, k) for c, h, lab, k in zip(centers, half, labels, cls, strict=True)
    }


def test_a_pose_update_reposes_the_node_boxes(tmp_path: Path, tiny_run: Path) -> None:
    """At a pose update the boxes follow the updated keyframe poses, even on a frame without a snapshot.

    The run's updates fall on keyframes, which also have a snapshot; the log is read with the snapshots of
    the update frames dropped, so only the update can re-pose the boxes there.
    """
    from rerun.chunk import RrdReader

    from fslam.viz import write_rrd

    log = open_log(tiny_run)
    updates = log.read_topic("/optimize/poses")
    assert updates
    u = updates[0]
    update_frames = {x.frame for x in updates}
    read = log.iter_frames

    def without_update_snapshots(topics: Any, **kwargs: Any) -> Any:
        for bundle in read(topics, **kwargs):
            if bundle.frame in update_frames:
                bundle.messages.pop("/map/graph", None)
            yield bundle

    log.iter_frames = without_update_snapshots  # type: ignore[method-assign]
    rrd = tmp_path / "repose.rrd"
    write_rrd(log, rrd)
    store = RrdReader(rrd).stream().collect()
    tracks = [t for t in log.read_topic("/track/result") if t.frame <= u.frame]
    snaps = open_log(tiny_run).read_topic("/map/graph")
    snap = [s for s in snaps if s.frame < u.frame][-1]
    after = keyframe_poses(tracks, [x for x in updates if x.frame <= u.frame])
    before = keyframe_poses(tracks, [x for x in updates if x.frame < u.frame])
    S = _alignment(tiny_run)
    got = _boxes_at(store, u.frame)
    moved = 0
    for n in snap.nodes:
        a, b = node_world_box(n, after), node_world_box(n, before)
        if a is None:
            continue
        center = np.asarray(a[0].transformed(S.rigid(), S.scale).center)
        np.testing.assert_allclose(got[n.node_id][0], center, atol=1e-5)
        assert b is not None
        moved += bool(np.linalg.norm(np.asarray(a[0].center) - np.asarray(b[0].center)) > 1e-6)
    assert moved > 0
    corrections = _at(store, "/world/keyframes/corrections", "Arrows3D:vectors")
    assert 0 < len(corrections[u.frame]) <= len(u.kf_ids)


def test_edges_anchor_lines_and_graph_view(tiny_run: Path, tiny_store: Any) -> None:
    """Committed and tentative edges as arrows, one anchor line per anchored node, the graph view's nodes."""
    snap = final_snapshot(open_log(tiny_run).read_topic("/map/graph"))
    assert snap is not None
    f = snap.frame
    ids = _at(tiny_store, "/graph", "GraphNodes:node_ids")[f]
    assert ids == [n.node_id for n in snap.nodes]
    edges = _at(tiny_store, "/graph", "GraphEdges:edges")[f]
    live = [(e.src, e.dst) for e in snap.edges if e.status.value != "removed"]
    assert [(e["first"], e["second"]) for e in edges] == live
    for status in ("committed", "tentative"):
        n = sum(e.status.value == status for e in snap.edges)
        rows = _at(tiny_store, f"/world/edges/{status}", "Arrows3D:vectors")
        assert len(rows.get(f, [])) == n
    anchors = _at(tiny_store, "/world/nodes/anchors", "LineStrips3D:strips")[f]
    assert len(anchors) == sum(n.anchor_kf >= 0 for n in snap.nodes)


def test_edge_posteriors_are_series(tiny_run: Path, tiny_store: Any) -> None:
    """r_t of a (child, parent) pair over time equals the log's /map/edge_posterior values."""
    series: dict[tuple[str, str], list[tuple[int, float]]] = {}
    for p in open_log(tiny_run).read_topic("/map/edge_posterior"):
        for u in p.updates:
            for parent, r in zip(u.parents, u.r, strict=True):
                series.setdefault((u.child, parent), []).append((p.frame, float(r)))
    assert series
    (child, parent), want = max(series.items(), key=lambda kv: len(kv[1]))
    got = _column(tiny_store, f"/plots/posterior/r/{child}/{parent}", "Scalars:scalars")
    assert [f for f, _ in got] == [f for f, _ in want]
    np.testing.assert_allclose([v[0] for _, v in got], [r for _, r in want], rtol=1e-12)


def test_loop_panel_draws_every_verification(tiny_run: Path, tiny_store: Any) -> None:
    """Accepted and rejected pairs are lines in their own entities, labelled with stream and reason;
    the loops the gate added stay drawn."""
    log = open_log(tiny_run)
    gate = {(d.kf_query, d.kf_match): d for g in log.read_topic("/optimize/loops") for d in g.decisions}
    acc = _at(tiny_store, "/world/loops/candidates/accepted", "LineStrips3D:labels")
    rej = _at(tiny_store, "/world/loops/candidates/rejected", "LineStrips3D:labels")
    n_rejected = 0
    for ver in log.read_topic("/loop/verification"):
        for v in ver.results:
            d = gate.get((v.kf_query, v.kf_match))
            ok = v.accepted and (d is None or d.added)
            labels = (acc if ok else rej).get(ver.frame, [])
            reason = v.reason if d is None or ok else d.reason
            assert any(reason in lab for lab in labels), (ver.frame, reason, labels)
            n_rejected += not ok
    assert n_rejected > 0
    closures = _column(tiny_store, "/world/loops/closures", "LineStrips3D:strips")
    assert len(closures[-1][1]) == sum(d.added for d in gate.values()) > 0
    docs = _at(tiny_store, "/decisions/loop", "TextDocument:text")
    assert all(f in docs for f in (v.frame for v in log.read_topic("/loop/verification")))


def test_masks_detections_and_separate_logs(tiny_run: Path, tiny_store: Any) -> None:
    """Masks as one segmentation image by label (with the label legend), a 2D box per detection, and
    each stage's decisions on its own text log."""
    log = open_log(tiny_run)
    dets = [d for d in log.read_topic("/perceive/detections") if d.detections]
    assert dets
    boxes = _at(tiny_store, "/world/camera/image/detections", "Boxes2D:half_sizes")
    assert all(len(boxes[d.frame]) == len(d.detections) for d in dets)
    ctx = _column(tiny_store, "/world/camera/image/masks", "AnnotationContext:context", static=True)[0][1][0]
    legend = {c["class_description"]["info"]["label"]: c["class_id"] for c in ctx}
    assert legend.keys() == {x.label for d in dets for x in d.detections}
    segs = _at(tiny_store, "/world/camera/image/masks", "SegmentationImage:buffer")
    d = dets[len(dets) // 2]
    seg = np.frombuffer(bytes(segs[d.frame][0]), dtype=np.uint8).reshape(d.image_height, d.image_width)
    union = np.zeros_like(seg, dtype=bool)
    for x in d.detections:
        m = x.mask.to_bool()
        union |= m
        assert np.isin(seg[m], [legend[y.label] for y in d.detections]).all()
    np.testing.assert_array_equal(seg > 0, union)
    logs = tiny_store.reader(index="frame", contents="/logs/**").to_arrow_table().column_names
    for entity in (
        "/logs/loop/verification",
        "/logs/loop/candidates",
        "/logs/optimize/loop_gate",
        "/logs/optimize/poses",
        "/logs/perceive/tags",
        "/logs/perceive/relations",
        "/logs/map/nodes",
        "/logs/map/edges",
        "/logs/map/association",
        "/logs/track",
    ):
        assert f"{entity}:TextLog:text" in logs, entity
    inliers = _column(tiny_store, "/plots/track/inliers", "Scalars:scalars")
    frac = _column(tiny_store, "/plots/track/match_frac", "Scalars:scalars")
    assert len(inliers) == len(frac) == TINY_FRAMES
    llm = [v for _, v in _column(tiny_store, "/llm/exchanges", "TextDocument:text")]
    assert llm and "scene_classify" in llm[0][0]


def test_two_runs_side_by_side(
    tmp_path: Path, tiny_run: Path, toy_log: Path, cli: Callable[..., CliResult]
) -> None:
    """Two logs go under /a and /b of one recording on the shared frame timeline, with one blueprint."""
    from rerun.chunk import RrdReader

    rrd = tmp_path / "ab.rrd"
    r = cli("view", tiny_run, toy_log, "-o", rrd, "--every", "10")
    assert r.exit_code == 0, r.stderr
    assert "as /a/" in r.stdout and "as /b/" in r.stdout
    _verify(rrd)
    rd = RrdReader(rrd)
    assert len(rd.recordings()) == 1 and len(rd.blueprints()) == 1
    store = rd.stream().collect()
    a = _column(store, "/a/world/camera", "Transform3D:translation")
    b = _column(store, "/b/world/camera", "Transform3D:translation")
    assert len(a) == TINY_FRAMES and len(b) == len(open_log(toy_log).read_topic("/source/frame"))
    assert _column(store, "/a/world/nodes", "Boxes3D:centers") and not _column(
        store, "/world/camera", "Transform3D:translation"
    )
    assert len(_column(store, "/a/world/camera/image/rgb", "EncodedImage:blob")) == TINY_FRAMES // 10
    assert cli("view", tiny_run, toy_log, toy_log, "-o", tmp_path / "x.rrd").exit_code == 2


def test_serve_binds_to_localhost_only() -> None:
    """--serve runs the web viewer with both servers bound to 127.0.0.1; --spawn opens the file natively."""
    cmd = serve_command(Path("x.rrd"), web_port=9191, grpc_port=9292)
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1"
    assert "0.0.0.0" not in " ".join(cmd)
    assert cmd[-1] == "x.rrd" and "--serve-web" in cmd
    assert web_url(web_port=9191, grpc_port=9292).startswith("http://127.0.0.1:9191/")
    assert spawn_command(Path("x.rrd"))[1:] == ["x.rrd"]
