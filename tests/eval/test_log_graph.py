"""The evaluated / exported graph: anchored node boxes follow the latest optimised pose of their anchor keyframe."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fslam import msgs
from fslam.eval.log_eval import keyframe_poses, log_predicted_graph, log_trajectories
from fslam.geom.se3 import exp_se3, inv_T
from fslam.log import LogWriter, open_log
from tests.conftest import CliResult
from tests.log.helpers import run_info

NAN3 = (math.nan, math.nan, math.nan)
ANCHOR_MIN = (-0.2, 0.1, 1.5)
ANCHOR_MAX = (0.3, 0.4, 2.25)
LOGGED_MIN = (1.0, 2.0, 3.0)
LOGGED_MAX = (1.5, 2.5, 3.25)
STAMP = 1_000_000


def _kf_poses() -> list[np.ndarray]:
    """Tracking-time world poses of keyframes 0..3."""
    rng = np.random.default_rng(4)
    out = [np.eye(4)]
    for _ in range(3):
        out.append(out[-1] @ exp_se3(np.concatenate([rng.normal(0, 0.3, 3), rng.normal(0, 0.2, 3)])))
    return out


def _track(frame: int, kf_id: int, new_kf: int, T_kf_cam: np.ndarray, T_world_cam: np.ndarray) -> Any:
    return msgs.TrackingResult(
        frame,
        frame * STAMP,
        kf_id,
        new_kf,
        new_kf >= 0,
        T_kf_cam,
        T_world_cam,
        msgs.TrackStatus.OK,
        10,
        10,
        1.0,
        -1,
        "",
    )


def _tracks() -> list[Any]:
    """Frames 0..7; keyframe k is made at frame 2k, measured against keyframe k-1."""
    T = _kf_poses()
    out = []
    for f in range(8):
        k, odd = divmod(f, 2)
        if odd:
            off = exp_se3(np.array([0.01, 0.0, 0.02, 0.0, 0.01, 0.0]))
            out.append(_track(f, k, -1, off, T[k] @ off))
        elif k == 0:
            out.append(_track(f, 0, 0, np.eye(4), T[0]))
        else:
            out.append(_track(f, k - 1, k, inv_T(T[k - 1]) @ T[k], T[k]))
    return out


def _corners(lo: Sequence[float], hi: Sequence[float]) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _world_box(T: np.ndarray, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    pts = scale * _corners(ANCHOR_MIN, ANCHOR_MAX) @ T[:3, :3].T + T[:3, 3]
    return pts.min(axis=0), pts.max(axis=0)


def _node(node_id: str, role: msgs.Role, anchor_kf: int, T: np.ndarray | None) -> msgs.SnapshotNode:
    """A node anchored at ``anchor_kf`` (world box under ``T``), or unanchored with the logged box."""
    if anchor_kf >= 0:
        assert T is not None
        lo, hi = _world_box(T)
        anchor = ((0.05, 0.25, 1.875), ANCHOR_MIN, ANCHOR_MAX)
        world = (tuple(0.5 * (lo + hi)), tuple(lo), tuple(hi))
        source = msgs.GeomSource.STABLE_ANCHOR
    elif T is None:  # no geometry at all
        anchor, world, source = (NAN3, NAN3, NAN3), (NAN3, NAN3, NAN3), msgs.GeomSource.NONE
    else:
        anchor = (NAN3, NAN3, NAN3)
        world = ((1.25, 2.25, 3.125), LOGGED_MIN, LOGGED_MAX)
        source = msgs.GeomSource.WORLD_BBOX
    return msgs.SnapshotNode(
        node_id, node_id.split("-")[0], role, anchor_kf, source, *anchor, *world, 3, anchor_kf >= 0, 0, 6
    )  # type: ignore[arg-type]


def _edge(src: str, dst: str) -> msgs.SnapshotEdge:
    return msgs.SnapshotEdge(
        f"E-{src}",
        src,
        dst,
        msgs.EdgeType.OU,
        msgs.EdgeStatus.COMMITTED,
        msgs.EdgeRetention.UNTIL_CONTRADICTED,
        2.0,
        1.0,
        "pull to open",
        3,
        2,
        6,
        "",
    )


def _snapshot(frame: int, *, final: bool) -> msgs.GraphSnapshot:
    T3 = _kf_poses()[3]
    nodes = (
        _node("drawer-A", msgs.Role.O, 3, T3),  # anchored at keyframe 3
        _node("handle-B", msgs.Role.U, -1, np.eye(4)),  # unanchored: keeps its logged world box
        _node("knob-C", msgs.Role.U, -1, None),  # no geometry: left out, with its edge
    )
    edges = (_edge("handle-B", "drawer-A"), _edge("knob-C", "drawer-A"))
    return msgs.GraphSnapshot(frame, frame * STAMP, 3, final, nodes, edges)


def _update(frame: int, kf_ids: Sequence[int], T_world_kf: Sequence[np.ndarray], scale: float = 1.0) -> Any:
    k = len(kf_ids)
    return msgs.PoseUpdate(
        frame,
        frame * STAMP,
        frame + 1,
        tuple(kf_ids),
        np.stack(T_world_kf),
        np.full(k, scale),
        1,
        np.array([[3, 0]], dtype=np.int64),
        np.ones(1),
        5,
        1.0,
        0.1,
    )


CORRECTION = exp_se3(np.array([0.3, -0.2, 0.1, 0.05, -0.1, 0.2]))


def _write(path: Path, updates: Sequence[Any], snapshots: Sequence[Any]) -> Path:
    items: list[tuple[str, Any]] = [("/track/result", t) for t in _tracks()]
    items += [("/optimize/poses", u) for u in updates]
    items += [("/map/graph", s) for s in snapshots]
    items.sort(key=lambda it: it[1].frame)
    w = LogWriter(path, run_info())
    for topic, m in items:
        w.write(topic, m, stage=topic.split("/")[1])
    w.close()
    return path


def _boxes(graph: Any) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    return {n.node_id: (np.array(n.box.min_xyz), np.array(n.box.max_xyz)) for n in graph.nodes}


def _check(
    boxes: dict[str, tuple[np.ndarray, np.ndarray]], expected_A: tuple[np.ndarray, np.ndarray]
) -> None:
    assert set(boxes) == {"drawer-A", "handle-B"}
    np.testing.assert_allclose(boxes["drawer-A"][0], expected_A[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(boxes["drawer-A"][1], expected_A[1], rtol=0, atol=1e-9)
    assert tuple(boxes["handle-B"][0]) == LOGGED_MIN and tuple(boxes["handle-B"][1]) == LOGGED_MAX


def test_anchored_box_follows_a_later_pose_update(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """Keyframe 3 moved by a known correction after the snapshot: the box moves by exactly that pose."""
    T = _kf_poses()
    new = [CORRECTION @ t for t in T]
    path = _write(tmp_path / "run.mcap", [_update(7, range(4), new)], [_snapshot(6, final=False)])
    log = open_log(path)
    expected = _world_box(new[3])
    # the snapshot's own world box is the tracking-time one, so the update really changes it
    logged = log.read_topic("/map/graph")[-1].nodes[0]
    assert np.abs(np.array(logged.box_min_world) - expected[0]).max() > 0.05
    g = log_predicted_graph(log)
    assert g is not None
    _check(_boxes(g), expected)
    assert g.meta["nodes_without_geometry"] == 1 and [(e.src, e.dst) for e in g.edges] == [
        ("handle-B", "drawer-A")
    ]
    assert g.node("drawer-A").extra == {"anchor_kf": 3, "geom_source": "stable_anchor", "world_box": "anchor"}
    # the export writes the same boxes
    out = tmp_path / "graph.json"
    r = cli("export", "graph", path, "-o", out)
    assert r.exit_code == 0, r.stderr
    assert "1 placed from their anchor keyframe" in r.stdout
    doc = json.loads(out.read_text())
    recs = {rec["node_id"]: rec for rec in doc["objects"] + doc["parts"]}
    exported = {k: (np.array(v["bbox_min"]), np.array(v["bbox_max"])) for k, v in recs.items()}
    _check(exported, expected)
    # and the trajectory uses the same keyframe poses (one composition for both)
    traj = log_trajectories(log)
    np.testing.assert_allclose(traj.optimized.T_world_cam[3], new[3], rtol=0, atol=1e-12)


def test_keyframe_missing_from_the_update_follows_its_reference(tmp_path: Path) -> None:
    """An update without keyframe 3: its pose is keyframe 2's optimised pose composed with T_kf_cam."""
    T = _kf_poses()
    new = [CORRECTION @ t for t in T[:3]]
    path = _write(tmp_path / "run.mcap", [_update(7, range(3), new)], [_snapshot(6, final=False)])
    g = log_predicted_graph(open_log(path))
    assert g is not None
    _check(_boxes(g), _world_box(CORRECTION @ T[3]))


def test_the_last_update_holding_the_keyframe_wins_and_sim3_scale_applies(tmp_path: Path) -> None:
    """A later update without keyframe 3 leaves it at the earlier update's pose; its Sim(3) scale applies."""
    T = _kf_poses()
    first = [CORRECTION @ t for t in T]
    second = [exp_se3(np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])) @ t for t in T[:2]]
    updates = [_update(5, range(4), first, scale=2.0), _update(7, range(2), second)]
    path = _write(tmp_path / "run.mcap", updates, [_snapshot(6, final=False)])
    log = open_log(path)
    g = log_predicted_graph(log)
    assert g is not None
    _check(_boxes(g), _world_box(first[3], scale=2.0))
    poses = keyframe_poses(log.read_topic("/track/result"), log.read_topic("/optimize/poses"))
    assert poses[3].scale == 2.0 and np.array_equal(poses[3].rigid(), first[3])
    np.testing.assert_allclose(poses[1].rigid(), second[1], rtol=0, atol=1e-12)


@pytest.mark.parametrize("final_first", [True, False])
def test_final_snapshot_is_used_when_present(tmp_path: Path, final_first: bool) -> None:
    """The snapshot marked final is evaluated even when another comes after it; else the last one."""
    T = _kf_poses()
    final = _snapshot(6, final=final_first)
    other = msgs.GraphSnapshot(7, 7 * STAMP, 3, False, final.nodes[:1], ())
    path = _write(tmp_path / "run.mcap", [], [final, other])
    g = log_predicted_graph(open_log(path))
    assert g is not None
    if final_first:
        _check(_boxes(g), _world_box(T[3]))
        assert g.meta["final"] is True and g.meta["frame"] == 6
    else:
        assert set(_boxes(g)) == {"drawer-A"} and g.meta["frame"] == 7
