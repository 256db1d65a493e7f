"""TUM fr3/cabinet with its hand-made functional ground truth: the boxes fit the real frames, and the
full pipeline with oracle perception builds the cabinet, its drawers and their handles."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from fslam.eval.log_eval import GraphReadout, log_predicted_graph
from fslam.graph.model import EdgeStatus, EdgeType, FunctionalGraph
from fslam.log import open_log
from fslam.log.runinfo import BackendKind
from fslam.msgs.base import Role
from fslam.pipeline import load_recipe, record
from fslam.sources.oracle import (
    FunctionalGroundTruth,
    OracleProjector,
    export_openfungraph,
    load_functional_gt,
)
from fslam.sources.tum import TumSequence, open_tum
from tests.conftest import REPO, shared_data

GT_DIR = REPO / "benchmarks" / "ground_truth" / "tum_fr3_cabinet"
PRESET = REPO / "benchmarks" / "results" / "tum_cabinet" / "record.toml"


@pytest.fixture(scope="module")
def gt() -> FunctionalGroundTruth:
    """The committed functional ground truth."""
    return load_functional_gt(GT_DIR / "functional_gt.json")


@pytest.fixture(scope="module")
def seq() -> TumSequence:
    """The shared fr3/cabinet sequence ($FSLAM_SHARED_DATA or ../shared/data), or skip."""
    return open_tum(shared_data("tum_fr3_cabinet"))


def _fused_points(seq: TumSequence, step: int = 8) -> np.ndarray:
    """World points of every ``step``-th pixel of every frame under the ground-truth poses."""
    cam = seq.camera
    out = []
    for f in seq:
        d = f.depth_m()[::step, ::step].astype(np.float64)
        v, u = np.nonzero(d > 0)
        z = d[v, u]
        u, v = u * step, v * step
        pc = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], axis=1)
        T = f.T_world_cam_gt
        assert T is not None
        out.append(pc @ T[:3, :3].T + T[:3, 3])
    return np.concatenate(out)


def _cabinet_frame(gt: FunctionalGroundTruth, node_id: str) -> np.ndarray:
    """(min, max) rows of a node's box in the cabinet's frame (x towards the fronts)."""
    local = gt.node("cabinet").to_local(gt.node(node_id).corners_m())
    return np.stack([local.min(axis=0), local.max(axis=0)])


def test_hierarchy_and_handles_on_their_drawer_fronts(gt: FunctionalGroundTruth) -> None:
    """Every handle lies on its own drawer's front face; drawer fronts sit on the cabinet's front, apart."""
    cab = _cabinet_frame(gt, "cabinet")
    drawers = [n for n in gt.nodes if n.label == "drawer"]
    handles = [n for n in gt.nodes if n.label == "handle"]
    assert len(drawers) == 4 and len(handles) == 4
    assert all(d.parent == "cabinet" and d.role is Role.C for d in drawers)
    z_ranges = []
    for d in drawers:
        box = _cabinet_frame(gt, d.node_id)
        assert box[0, 0] == pytest.approx(cab[1, 0], abs=1e-3), f"{d.node_id} is not on the cabinet's front"
        assert (
            cab[0, 1] <= box[0, 1]
            and box[1, 1] <= cab[1, 1]
            and cab[0, 2] <= box[0, 2] <= box[1, 2] <= cab[1, 2]
        )
        z_ranges.append((box[0, 2], box[1, 2]))
    z_ranges.sort()
    assert all(a[1] < b[0] for a, b in itertools.pairwise(z_ranges)), "drawer fronts overlap"
    for h in handles:
        assert h.role is Role.U and h.parent is not None
        front = _cabinet_frame(gt, h.parent)
        box = _cabinet_frame(gt, h.node_id)
        assert front[0, 1] < box[0, 1] and box[1, 1] < front[1, 1], f"{h.node_id} sticks out sideways"
        assert front[0, 2] < box[0, 2] and box[1, 2] < front[1, 2], (
            f"{h.node_id} is not within its drawer's height"
        )
        assert front[0, 0] < box[0, 0] < front[1, 0] < box[1, 0], (
            f"{h.node_id} does not stand on the front face"
        )
    assert {(r.element, r.carrier, r.object) for r in gt.relations} == {
        (h.node_id, h.parent, "cabinet") for h in handles
    }


def test_committed_openfungraph_files_are_the_export_of_the_file(
    gt: FunctionalGroundTruth, tmp_path: Path
) -> None:
    export_openfungraph(gt, tmp_path, 0.01)
    made = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    committed = GT_DIR / "openfungraph"
    assert made == sorted(p.relative_to(committed) for p in committed.rglob("*") if p.is_file())
    for rel in made:
        assert (tmp_path / rel).read_bytes() == (committed / rel).read_bytes(), f"{rel} is stale"


def test_fused_depth_fills_every_box_and_the_handles_stand_out(
    gt: FunctionalGroundTruth, seq: TumSequence
) -> None:
    """Each box holds many fused points; each handle's proud part holds several times more points than
    the same slab moved beside the handle on the same drawer front (measured: 55-64 points on, 0-2
    beside; the same boxes moved 3-4 cm up or down hold at most 6)."""
    pts = _fused_points(seq)
    minimum = {"cabinet": 20000, "drawer": 800, "handle": 150}
    for n in gt.nodes:
        inside = int(np.count_nonzero(n.contains(pts, margin_m=0.01)))
        assert inside >= minimum[n.label], f"{n.node_id}: only {inside} fused points in its box"
    for h in (n for n in gt.nodes if n.label == "handle"):
        local = h.to_local(pts)
        half = np.asarray(h.size_m) / 2
        # the part of the box more than 1.5 cm in front of the drawer face (measured face: x = 0.394)
        proud = (local[:, 0] > half[0] - 0.019) & (local[:, 0] < half[0]) & (np.abs(local[:, 2]) < half[2])
        on = int(np.count_nonzero(proud & (np.abs(local[:, 1]) < half[1])))
        beside = int(np.count_nonzero(proud & (np.abs(local[:, 1] + 2 * half[1]) < half[1])))
        assert on >= 3 * max(beside, 1), (
            f"{h.node_id}: {on} points stand out of the front, {beside} beside it"
        )


def test_oracle_masks_match_the_depth_in_several_frames(gt: FunctionalGroundTruth, seq: TumSequence) -> None:
    """Where a box is the nearest box surface, the measured depth agrees with it in most pixels, for
    every box in several frames (a box placed off the real surface fails the depth test)."""
    proj = OracleProjector(gt.to_scene(), seq.camera)
    good = dict.fromkeys(range(1, len(gt.nodes) + 1), 0)
    for i in range(0, len(seq), 2):
        f = seq.frame(i)
        assert f.T_world_cam_gt is not None
        _, nearest = proj.box_depth(f.T_world_cam_gt)
        kept, _ = proj.project(f.T_world_cam_gt, f.depth_m())
        for nid in good:
            n_box = int(np.count_nonzero(nearest == nid))
            if n_box >= 30 and np.count_nonzero(kept == nid) >= 0.6 * n_box:
                good[nid] += 1
    for nid, frames in good.items():
        assert frames >= 4, f"{gt.nodes[nid - 1].node_id}: the depth agrees in only {frames} frames"


def _centre(graph: FunctionalGraph, node_id: str) -> np.ndarray:
    b = graph.node(node_id).box
    return (np.asarray(b.min_xyz) + np.asarray(b.max_xyz)) / 2


def _contains(graph: FunctionalGraph, node_id: str, p: np.ndarray, margin: float = 0.0) -> bool:
    b = graph.node(node_id).box
    return bool(np.all(np.asarray(b.min_xyz) - margin <= p) and np.all(p <= np.asarray(b.max_xyz) + margin))


def test_pipeline_builds_cabinet_drawers_and_handles_with_the_right_parents(
    gt: FunctionalGroundTruth, tmp_path: Path
) -> None:
    """The full pipeline on the 58 real frames (ground-truth backbone, oracle perception, mapper, loops)."""
    data = shared_data("tum_fr3_cabinet")
    out = tmp_path / "cabinet.mcap"
    record(
        pipeline_name="functional-slam",
        source_name="tum",
        recipes=[load_recipe(PRESET)],
        sets=[
            f"source.path={data}",
            f"source.functional_gt={GT_DIR / 'functional_gt.json'}",
            "track.backbone=ground_truth",
        ],
        out=out,
    )
    log = open_log(out)
    perceive = next(s for s in log.run_info.stages if s.name == "perceive")
    assert dict(perceive.backends) == {
        "tagger": BackendKind.ORACLE,
        "LLM": BackendKind.SIMULATED,
        "segmenter": BackendKind.ORACLE,
    }
    assert log.run_info.source["functional_gt"]["nodes"] == 9
    graph = log_predicted_graph(log, GraphReadout.OCU)
    assert graph is not None
    committed = [e for e in graph.edges if e.status is EdgeStatus.COMMITTED]
    cab_centre = np.asarray(gt.node("cabinet").center_m)
    cabinets = [
        n.node_id for n in graph.nodes if n.label == "cabinet" and _contains(graph, n.node_id, cab_centre)
    ]
    assert len(cabinets) == 1, f"cabinet nodes around the cabinet: {cabinets}"
    drawers = {e.src for e in committed if e.edge_type is EdgeType.OC and e.dst == cabinets[0]}
    assert len(drawers) >= 3 and all(graph.node(d).label == "drawer" for d in drawers)
    for d in drawers:
        assert gt.node("cabinet").contains(_centre(graph, d)[None], margin_m=0.15)[0], (
            f"{d} is off the cabinet"
        )
    parent_of = {e.src: e.dst for e in committed if e.edge_type is EdgeType.CU and e.dst in drawers}
    found = {}
    for h in (n for n in gt.nodes if n.label == "handle"):
        near = [u for u in parent_of if math.dist(_centre(graph, u), h.center_m) < 0.06]
        if near:
            found[h.node_id] = near[0]
    assert len(found) >= 3, f"handles found near the true ones: {found}"
    for gt_handle, u in found.items():
        assert graph.node(u).label == "handle"
        drawer_centre = np.asarray(gt.node(gt.node(gt_handle).parent or "").center_m)
        assert _contains(graph, parent_of[u], drawer_centre), f"{u} ({gt_handle}) hangs on the wrong drawer"
        assert not any(e.src == u and e.dst == cabinets[0] for e in committed), f"{u} skips its drawer"
