"""The functional mapper (lift → map) inside the recorded pipeline: no ground truth, byte-identical
replays, visible ablations, evaluation and export, lineage ids and the end-of-run snapshot.

Every test works on real recordings of the ``synthetic-tiny`` preset with the ground-truth backbone
(its drift model makes the loop at the end of the orbit close, so the map stage also receives an
optimised pose update); the recordings are made once per module.
"""

from __future__ import annotations

import copy
import json
import re
import tomllib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from fslam.config import config_to_dict, iter_settings, strip_redacted
from fslam.eval.log_eval import final_snapshot, keyframe_poses
from fslam.graph import read_openfungraph_json
from fslam.lift import LiftConfig
from fslam.log import open_log
from fslam.log.reader import Log
from fslam.map.config import MapConfig
from fslam.msgs import (
    AssociationOutcome,
    GeomSource,
    GraphSnapshot,
    NodeEventKind,
    PoseUpdate,
    SnapshotNode,
    codec_for,
)
from fslam.pipeline import (
    Recipe,
    find_preset,
    get_pipeline,
    get_source,
    load_recipe,
    record,
    replay,
    resolve_config,
)
from fslam.pipeline.cassette import Cassette, CassetteMode
from fslam.pipeline.config import run_config_type
from fslam.pipeline.runner import FRAME_TOPIC, derive_seed, resolve_record_config
from fslam.pipeline.stage import StageContext, StageEnv
from fslam.pipeline.stages.lift import LIFT
from fslam.pipeline.stages.map import MAP, POSES_TOPIC
from tests.conftest import REPO, CliResult

# The ground-truth backbone with drift, so that the end-of-orbit loop genuinely corrects the keyframes (an exact
# trajectory is left where it is by the loop, since the odometry information is then tight).
SETTINGS = [
    'track.backbone="ground_truth"',
    "track.ground_truth.drift_trans_per_m=0.02",
    "track.ground_truth.drift_rot_rad_per_m=0.01",
]
LIFT_TOPICS = ("/lift/observations",)
MAP_TOPICS = (
    "/map/association",
    "/map/events",
    "/map/edge_posterior",
    "/map/remote_posterior",
    "/map/graph",
    "/map/signature",
)
MAPPER_TOPICS = LIFT_TOPICS + MAP_TOPICS
ABLATIONS = ("wo-node-stabilization", "wo-temporal-edge-posterior", "paper-exact", "rt-variant")
NODE_ID = re.compile(r"^(?P<role>[OCU])-(?P<frame>\d{6,})-(?P<det>\d{2,})$")
ANCHOR_SOURCES = {
    GeomSource.STABLE_ANCHOR_FUSED,
    GeomSource.STABLE_ANCHOR,
    GeomSource.PROVISIONAL_ANCHOR,
    GeomSource.CANDIDATE_ANCHOR,
}

RawList = list[tuple[int, int, bytes]]


def _record(out: Path, sets: list[str]) -> Path:
    preset = find_preset("synthetic-tiny")
    assert preset is not None
    record(
        pipeline_name="functional-slam",
        source_name="synthetic",
        recipes=[load_recipe(preset)],
        sets=sets,
        out=out,
    )
    return out


@pytest.fixture(scope="module")
def main_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """synthetic-tiny with the drifting ground-truth backbone, 24 frames."""
    return _record(tmp_path_factory.mktemp("mapper") / "run.mcap", SETTINGS)


@pytest.fixture(scope="module")
def twin_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A second recording with exactly the same config."""
    return _record(tmp_path_factory.mktemp("mapper-twin") / "twin.mcap", SETTINGS)


@pytest.fixture(scope="module")
def late_log(tmp_path_factory: pytest.TempPathFactory, main_log: Path) -> Path:
    """The same run stopped right after the frame that produces its last pose update.

    The frames up to the cut are those of the full run, so the update is produced on the last frame
    and applies at the frame count: only the end-of-run step can apply it.
    """
    updates = open_log(main_log).read_topic(POSES_TOPIC)
    assert updates, "the ground-truth backbone's drift should make the end-of-orbit loop close"
    cut = updates[-1].frame + 1
    return _record(tmp_path_factory.mktemp("mapper-late") / "late.mcap", [*SETTINGS, f"run.max_frames={cut}"])


@pytest.fixture(scope="module")
def lift_replay(tmp_path_factory: pytest.TempPathFactory, main_log: Path) -> Path:
    """An unchanged replay of the main run from ``lift``."""
    out = tmp_path_factory.mktemp("mapper-replay") / "from-lift.mcap"
    replay(main_log, out=out, from_stage="lift")
    return out


def _own_raw(log: Log, topic: str) -> RawList:
    """(frame, log time, payload) of one physical channel, read from the opened file only."""
    return [(m.sequence, m.log_time, m.data) for m in log.files[0].iter_raw([topic])]


def _raw(log: Log, topic: str) -> RawList:
    return [(m.sequence, m.log_time, m.data) for m in log.iter_raw([topic])]


def _frame_count(log: Log) -> int:
    return next(c.count for c in log.channels() if c.topic == FRAME_TOPIC)


def _strip_ground_truth(src: Path, dst: Path) -> None:
    """Copy an MCAP file without its ``/gt/*`` channels and ``ground_truth/*`` attachments."""
    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        assert summary is not None
        writer = Writer(g)
        writer.start(profile=header.profile, library=header.library)
        schemas = {
            sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()
        }
        channels = {
            cid: writer.register_channel(
                c.topic, c.message_encoding, schemas.get(c.schema_id, 0), dict(c.metadata)
            )
            for cid, c in summary.channels.items()
            if not c.topic.startswith("/gt/")
        }
        for _schema, channel, msg in reader.iter_messages(log_time_order=True):
            if channel.id in channels:
                writer.add_message(
                    channels[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence
                )
        for a in reader.iter_attachments():
            if not a.name.startswith("ground_truth/"):
                writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for m in reader.iter_metadata():
            writer.add_metadata(m.name, dict(m.metadata))
        writer.finish()


# -- 1. no ground truth ------------------------------------------------------------------------------


def test_lift_and_map_declare_no_ground_truth_inputs() -> None:
    """Both stages declare their inputs (an empty tuple would hand them every topic) and none is /gt."""
    for spec in (LIFT, MAP):
        assert spec.inputs, spec.name
        assert not [t for t in (*spec.inputs, *spec.feedback) if t.startswith("/gt")], spec.name


def test_mapper_output_does_not_change_without_ground_truth(
    tmp_path: Path, main_log: Path, lift_replay: Path
) -> None:
    """A copy of the log without /gt channels (the sensor frames lose their GT pose too) and without
    ground-truth attachments replays from lift to the same /lift and /map bytes."""
    stripped = tmp_path / "no-gt.mcap"
    _strip_ground_truth(main_log, stripped)
    full, bare = open_log(main_log), open_log(stripped)
    assert any(t.startswith("/gt/") for t in full.logical_topics())
    assert not [t for t in bare.logical_topics() if t.startswith("/gt")]
    assert any(n.startswith("ground_truth/") for n in full.attachments())
    assert not [n for n in bare.attachments() if n.startswith("ground_truth/")]
    assert full.read_topic("/sensor")[0].T_world_cam_gt is not None
    assert all(f.T_world_cam_gt is None for f in bare.read_topic("/sensor"))
    out = tmp_path / "no-gt-from-lift.mcap"
    replay(stripped, out=out, from_stage="lift")
    with_gt, without_gt = open_log(lift_replay), open_log(out)
    for topic in MAPPER_TOPICS:
        a, b = _own_raw(with_gt, topic), _own_raw(without_gt, topic)
        assert a, topic
        assert len(a) == len(b), topic
        for x, y in zip(a, b, strict=True):
            assert x == y, (topic, x[0])


# -- 2. byte-identical replays -----------------------------------------------------------------------


@pytest.mark.parametrize("stage", ["lift", "map"])
def test_unchanged_replay_rewrites_every_mapper_channel(
    tmp_path: Path, main_log: Path, lift_replay: Path, stage: str, cli: Callable[..., CliResult]
) -> None:
    """Replays from lift and from map rewrite each recomputed mapper channel byte for byte, the end-of-run
    snapshot and the pose update the map stage receives included; diff says identical."""
    if stage == "lift":
        out = lift_replay
    else:
        out = tmp_path / "from-map.mcap"
        r = cli("replay", main_log, "--from", "map", "-o", out)
        assert r.exit_code == 0, r.stderr
    rec, rep = open_log(main_log), open_log(out)
    n = _frame_count(rec)
    own = {c.topic for c in rep.files[0].channel_infos()}
    recomputed = MAPPER_TOPICS if stage == "lift" else MAP_TOPICS
    assert set(recomputed) <= own
    if stage == "map":
        assert not set(LIFT_TOPICS) & own  # the lift's outputs come from the parent
    assert rec.read_topic(POSES_TOPIC), "the map stage should have had a pose update to apply"
    for topic in recomputed:
        a, b = _raw(rec, topic), _own_raw(rep, topic)
        assert a and a == b, topic
    assert _own_raw(rep, "/map/graph")[-1][0] == n  # the end-of-run snapshot is part of it
    d = cli("diff", main_log, out)
    assert d.exit_code == 0 and d.stdout.startswith("identical"), d.stdout


# -- 3. ablations ------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ABLATIONS)
def test_ablation_recipes_change_the_map(
    tmp_path: Path, main_log: Path, name: str, cli: Callable[..., CliResult]
) -> None:
    """Each recipe that recomputes the mapper changes a /map channel (diff exits 1 and names it), and
    nothing before the recipe's start stage."""
    recipe = REPO / "replays" / f"{name}.toml"
    start = load_recipe(recipe).replay["from"]
    out = tmp_path / f"{name}.mcap"
    r = cli("replay", main_log, recipe, "-o", out)
    assert r.exit_code == 0, r.stderr
    d = cli("diff", main_log, out)
    assert d.exit_code == 1, d.stdout
    assert any(line.lstrip().startswith("/map/") for line in d.stdout.splitlines()), d.stdout
    j = cli("diff", main_log, out, "--json")
    assert j.exit_code == 1
    names = get_pipeline("functional-slam").stage_names()
    recomputed = set(names[names.index(start) :])
    differing = {c["topic"] for c in json.loads(j.stdout)["channels"] if c["status"] != "identical"}
    assert {t.split("/")[1] for t in differing} <= recomputed, differing


# -- 4. evaluation and export ------------------------------------------------------------------------


def _has_geometry(n: SnapshotNode) -> bool:
    def finite(v: tuple[float, float, float]) -> bool:
        return bool(np.all(np.isfinite(v)))

    anchored = n.anchor_kf >= 0 and finite(n.box_min_anchor) and finite(n.box_max_anchor)
    return anchored or (finite(n.box_min_world) and finite(n.box_max_world))


def test_recorded_run_evaluates_and_exports(
    tmp_path: Path, main_log: Path, cli: Callable[..., CliResult]
) -> None:
    """eval --json reports numeric node R@3/R@10 and triplet R@5/R@10 (some GT nodes are found); export
    writes an OpenFunGraph JSON with exactly the final snapshot's nodes that have geometry."""
    r = cli("eval", main_log, "--json")
    assert r.exit_code == 0, r.stderr
    ev = json.loads(r.stdout)
    assert ev["graph_note"] == ""
    profiles = {g["profile"]: g for g in ev["graph"]}
    ofg = profiles["openfungraph"]
    assert [x["k"] for x in ofg["nodes"]] == [3, 10] and [x["k"] for x in ofg["triplets"]] == [5, 10]
    results = [x["categories"]["overall"] for x in ofg["nodes"]] + [x["overall"] for x in ofg["triplets"]]
    results += [x["node_assoc"] for x in ofg["triplets"]]
    for res in results:
        assert isinstance(res["recall"], float) and res["total"] > 0, res
        assert res["recall"] == pytest.approx(res["hits"] / res["total"])
    assert ofg["nodes"][-1]["categories"]["overall"]["hits"] > 0
    target = tmp_path / "g.json"
    x = cli("export", "graph", main_log, "-o", target)
    assert x.exit_code == 0, x.stderr
    doc = json.loads(target.read_text())
    exported = sorted(n["node_id"] for n in doc["objects"] + doc["parts"])
    snap = final_snapshot(open_log(main_log).read_topic("/map/graph"))
    assert snap is not None and snap.final
    expected = sorted(n.node_id for n in snap.nodes if _has_geometry(n))
    assert expected and exported == expected
    assert sorted(n.node_id for n in read_openfungraph_json(target).nodes) == expected


# -- 5. lineage --------------------------------------------------------------------------------------


def test_node_ids_are_lineage_ids(main_log: Path, twin_log: Path) -> None:
    """Same config, same node ids; every id is <role>-<frame>-<det> of its one birth event, and that
    detection is an observation of that frame which association turned into this node."""
    log, twin = open_log(main_log), open_log(twin_log)
    ids = [[n.node_id for n in s.nodes] for s in log.read_topic("/map/graph")]
    assert ids[-1] and ids == [[n.node_id for n in s.nodes] for s in twin.read_topic("/map/graph")]
    for topic in ("/map/events", "/map/graph"):
        assert _raw(log, topic) == _raw(twin, topic), topic
    births: dict[str, tuple[int, int, str]] = {}
    seen: set[str] = set()
    for m in log.read_topic("/map/events"):
        for e in m.nodes:
            seen.add(e.node_id)
            if e.kind is NodeEventKind.BIRTH:
                assert e.node_id not in births, e.node_id
                births[e.node_id] = (m.frame, e.det_id, e.role.value)
    for s in log.read_topic("/map/graph"):
        seen |= {n.node_id for n in s.nodes}
    assert births and seen <= set(births)
    observed = {
        (o.frame, d.det_id, d.role.value)
        for o in log.read_topic("/lift/observations")
        for d in o.observations
    }
    created = {
        (a.frame, r.det_id, r.node_id)
        for a in log.read_topic("/map/association")
        for r in a.records
        if r.outcome is AssociationOutcome.NEW
    }
    for node_id, (frame, det, role) in births.items():
        m = NODE_ID.match(node_id)
        assert m, node_id
        assert (m["role"], int(m["frame"]), int(m["det"])) == (role, frame, det), node_id
        assert (frame, det, role) in observed, node_id
        assert (frame, det, node_id) in created, node_id


# -- 6. end of run -----------------------------------------------------------------------------------


def test_the_last_snapshot_is_the_final_one(main_log: Path, late_log: Path) -> None:
    """The last /map/graph message is the end-of-run snapshot at frame = frame count (the only final one)."""
    for path in (main_log, late_log):
        log = open_log(path)
        n = _frame_count(log)
        snaps: list[GraphSnapshot] = log.read_topic("/map/graph")
        last_stamp = log.read_topic("/track/result")[-1].stamp_ns
        assert snaps[-1].final and snaps[-1].frame == n and snaps[-1].stamp_ns == last_stamp, path.name
        assert not any(s.final for s in snaps[:-1]), path.name


def _candidate_kf(log: Log) -> dict[str, int]:
    """Each node's current anchor-candidate keyframe (its last ``candidate`` event)."""
    out: dict[str, int] = {}
    for m in log.read_topic("/map/events"):
        for e in m.nodes:
            if e.kind is NodeEventKind.CANDIDATE:
                out[e.node_id] = e.kf_id
    return out


def test_a_pose_update_after_the_last_frame_moves_the_final_snapshot(late_log: Path) -> None:
    """The loop closed on the last frame yields an update that applies at the frame count; the final
    snapshot's keyframe-anchored nodes move by exactly that keyframe correction."""
    log = open_log(late_log)
    n = _frame_count(log)
    updates: list[PoseUpdate] = log.read_topic(POSES_TOPIC)
    assert updates[-1].frame == n - 1 and updates[-1].apply_at_frame == n
    tracks = log.read_topic("/track/result")
    before, after = keyframe_poses(tracks, updates[:-1]), keyframe_poses(tracks, updates)
    snaps: list[GraphSnapshot] = log.read_topic("/map/graph")
    prev, final = snaps[-2], snaps[-1]
    assert prev.frame == n - 1 and final.final  # the last frame's snapshot still has the old poses
    old = {x.node_id: x for x in prev.nodes}
    cand = _candidate_kf(log)
    moved = 0
    for node in final.nodes:
        p = old[node.node_id]
        if node.geom_source is not p.geom_source or node.anchor_kf != p.anchor_kf:
            continue  # the end-of-run consolidation changed where its geometry comes from
        if node.anchor_kf >= 0:
            k = node.anchor_kf
        elif node.geom_source is GeomSource.CANDIDATE_ANCHOR:
            k = cand[node.node_id]
        else:
            continue  # world-frame geometry, or a provisional anchor whose keyframe is not logged
        delta = after[k].rigid() @ np.linalg.inv(before[k].rigid())
        want = delta[:3, :3] @ np.asarray(p.centroid_world) + delta[:3, 3]
        np.testing.assert_allclose(node.centroid_world, want, atol=1e-9, err_msg=node.node_id)
        moved += int(np.linalg.norm(np.subtract(node.centroid_world, p.centroid_world)) > 1e-5)
    assert moved > 0, "the late update should move some keyframe-anchored node"


def _map_inputs(log: Log) -> Iterator[tuple[int, int, dict[str, Any], dict[str, Any]]]:
    """(frame, stamp, inputs, feedback) of every frame as the runner hands them to the map stage."""
    updates = {u.apply_at_frame: u for u in log.read_topic(POSES_TOPIC)}
    for b in log.iter_frames([*MAP.inputs, FRAME_TOPIC]):
        if FRAME_TOPIC not in b.messages:
            continue
        inputs = {t: m for t, m in b.messages.items() if t in MAP.inputs}
        yield b.frame, b.stamp_ns, inputs, ({POSES_TOPIC: updates[b.frame]} if b.frame in updates else {})


def test_map_finish_applies_a_pending_pose_update(main_log: Path) -> None:
    """Through the map stage directly: stepping the recorded inputs reproduces the recorded snapshots;
    a pose update handed to ``finish`` that shifts every keyframe by d shifts every keyframe-anchored
    node of the final snapshot by exactly d and leaves its keyframe-relative geometry alone."""
    log = open_log(main_log)
    info = log.run_info
    cls = run_config_type(get_pipeline(info.pipeline), get_source(str(info.source["kind"])))
    cfg = resolve_config(cls(), [Recipe("recorded", strip_redacted(info.config), {}, {})])
    seed = derive_seed(cfg.run.seed, "map")
    stage = MAP.factory(cfg.map, StageEnv(seed=seed, live=False))
    ctx_rng, cassette = np.random.default_rng(seed), Cassette(CassetteMode.REPLAY)
    codec = codec_for(GraphSnapshot)
    snaps: list[bytes] = []
    last = (0, 0)
    for frame, stamp, inputs, feedback in _map_inputs(log):
        out = stage.step(StageContext(frame, stamp, inputs, feedback, ctx_rng, "map", cassette))
        if "/map/graph" in out:
            snaps.append(codec.encode(out["/map/graph"]))
        last = (frame, stamp)
    recorded = [d for _, _, d in _raw(log, "/map/graph")]
    assert snaps == recorded[:-1]
    n = last[0] + 1
    poses = keyframe_poses(log.read_topic("/track/result"), log.read_topic(POSES_TOPIC))
    ks = sorted(poses)
    d = np.array([0.004, -0.003, 0.002])
    T = np.stack([poses[k].rigid() for k in ks])
    T[:, :3, 3] += d
    shift = PoseUpdate(
        last[0], last[1], n, tuple(ks), T, np.array([poses[k].scale for k in ks]),
        0, np.zeros((0, 2), np.int64), np.zeros(0), 0, 0.0, 0.0,
    )  # fmt: skip
    twin, twin_rng = copy.deepcopy(stage), copy.deepcopy(ctx_rng)
    plain = stage.finish(StageContext(n, last[1], {}, {}, ctx_rng, "map", cassette))["/map/graph"]
    moved = twin.finish(StageContext(n, last[1], {}, {POSES_TOPIC: shift}, twin_rng, "map", cassette))[
        "/map/graph"
    ]
    assert codec.encode(plain) == recorded[-1]
    assert [x.node_id for x in moved.nodes] == [x.node_id for x in plain.nodes]
    anchored = 0
    for a, b in zip(plain.nodes, moved.nodes, strict=True):
        assert (a.geom_source, a.anchor_kf) == (b.geom_source, b.anchor_kf), a.node_id
        assert (a.centroid_anchor, a.box_min_anchor, a.box_max_anchor) == (
            b.centroid_anchor, b.box_min_anchor, b.box_max_anchor,
        ), a.node_id  # fmt: skip
        if a.geom_source in ANCHOR_SOURCES:
            world_a = np.array([a.centroid_world, a.box_min_world, a.box_max_world])
            world_b = np.array([b.centroid_world, b.box_min_world, b.box_max_world])
            np.testing.assert_allclose(world_b - world_a, np.tile(d, (3, 1)), atol=1e-9, err_msg=a.node_id)
            anchored += 1
    assert anchored > 0


# -- 7. config ---------------------------------------------------------------------------------------


def _dotted(d: dict[str, Any], key: str) -> Any:
    for part in key.split("."):
        d = d[part]
    return d


def test_config_lists_lift_and_map_keys(cli: Callable[..., CliResult]) -> None:
    """fslam config synthetic-kitchen prints every lift.* and map.* setting with its doc and value."""
    r = cli("config", "synthetic-kitchen")
    assert r.exit_code == 0, r.stderr
    printed = tomllib.loads(r.stdout)
    preset = find_preset("synthetic-kitchen")
    assert preset is not None
    cfg = resolve_record_config(
        get_pipeline("functional-slam"), get_source("synthetic"), [load_recipe(preset)]
    )
    plain = config_to_dict(cfg)
    for section, cls in (("lift", LiftConfig), ("map", MapConfig)):
        keys = list(iter_settings(cls, prefix=f"{section}."))
        assert len(keys) > 5, section
        for s in keys:
            assert s.doc and f"# {s.doc}" in r.stdout, s.key
            value = _dotted(plain, s.key)
            if value is None:
                assert f"# {s.key.rsplit('.', 1)[1]} = (unset)" in r.stdout, s.key
            else:
                assert _dotted(printed, s.key) == value, s.key
