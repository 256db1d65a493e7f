"""Graph diff: identical replays, the ablation recipes' expected changes, node correspondence by lineage
and by geometry, ``--at-frame``, the config keys that differ, the CLI's exit codes and bad input."""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from fslam.diff import (
    DecisionKind,
    GraphDiffConfig,
    MatchMode,
    config_changes,
    diff_graphs,
    diff_runs,
    lineage_relation,
)
from fslam.diff.decisions import flatten_config
from fslam.diff.graph import NodeView, load_graph, match_nodes
from fslam.log import open_log
from fslam.msgs import GraphSnapshot
from tests.conftest import REPO, CliResult
from tests.diff.conftest import RECIPES


def _snapshot_frames(path: Path) -> list[int]:
    return [s.frame for s in open_log(path).read_topic("/map/graph")]


def _final(path: Path) -> GraphSnapshot:
    snaps = open_log(path).read_topic("/map/graph")
    return next(s for s in reversed(snaps) if s.final)


# -- identical ---------------------------------------------------------------------------------------


def test_identical_replay_is_identical(
    kitchen: Path, replay_of: Callable[[str], Path], cli: Callable[..., CliResult]
) -> None:
    """An unchanged replay: exit 0, every node and edge matched by lineage id, nothing changed, no
    divergent decision, no config key differs."""
    same = replay_of("same")
    r = diff_runs(open_log(kitchen), open_log(same), metrics=False)
    assert r.identical and r.graph.identical and r.decisions.first is None
    assert r.graph.mode is MatchMode.LINEAGE and r.graph.mode_reason == "b is a replay of a"
    final = _final(kitchen)
    assert len(r.graph.matched) == len(final.nodes) > 0
    assert all(m.a == m.b and m.distance_m == 0.0 for m in r.graph.matched)
    assert r.graph.matched_edges == sum(e.status.value != "removed" for e in final.edges) > 0
    assert r.decisions.config_changes == ()
    c = cli("diff", kitchen, same, "--no-metrics")
    assert c.exit_code == 0 and c.stdout.startswith("identical"), c.stdout
    assert "none diverges" in c.stdout and "config: identical" in c.stdout


# -- each recipe ---------------------------------------------------------------------------------------


def _expected_config_keys(kitchen: Path, name: str) -> set[str]:
    """The recipe's keys whose value differs from the recorded run's (read from the TOML directly)."""
    recipe = tomllib.loads((REPO / "replays" / f"{name}.toml").read_text())
    recipe.pop("replay", None)
    base = flatten_config(open_log(kitchen).run_info.config)
    return {k for k, v in flatten_config(recipe).items() if base.get(k) != v}


@pytest.mark.parametrize("name", RECIPES)
def test_recipe_changes_the_graph_as_expected(
    kitchen: Path, replay_of: Callable[[str], Path], name: str, cli: Callable[..., CliResult]
) -> None:
    """Each ablation recipe: a changed graph of the kind the recipe must cause, a divergent decision,
    and exactly the recipe's effective keys among the config keys that differ."""
    b = replay_of(name)
    r = diff_runs(open_log(kitchen), open_log(b), metrics=False)
    g = r.graph
    assert not r.identical and not g.identical and r.decisions.first is not None
    assert g.mode is MatchMode.LINEAGE
    assert {c.key for c in r.decisions.config_changes} == _expected_config_keys(kitchen, name)
    assert g.a is not None and g.b is not None
    first = r.decisions.first
    if name == "wo-node-stabilization":
        # no anchors at all: every node stable in A has lost its stability in B
        assert not any(n.stable for n in g.b.nodes.values())
        stable_a = {m.a for m in g.matched if g.a.nodes[m.a].stable}
        assert stable_a
        lost = {
            c.a for c in g.changed_nodes if any(f.field == "stable" and f.a and not f.b for f in c.changes)
        }
        assert lost == stable_a
        assert first.kind in {DecisionKind.ANCHOR, DecisionKind.PROMOTION, DecisionKind.ASSOCIATION}
    elif name == "wo-temporal-edge-posterior":
        # every frame's best relation is committed at once: B has no tentative local edge, and A's
        # tentative edges were committed or dropped
        local_b = [e for e in g.b.edges if e.edge_type != "remote"]
        assert local_b and all(e.status == "committed" for e in local_b)
        tentative_a = {e.edge_id for e in g.a.edges if e.edge_type != "remote" and e.status == "tentative"}
        assert tentative_a
        committed = {c.a.edge_id for c in g.changed_edges if any(f.field == "status" for f in c.changes)}
        dropped = {e.edge_id for e in g.removed_edges}
        assert tentative_a <= committed | dropped
        assert first.kind in {DecisionKind.EDGE_COMMIT, DecisionKind.EDGE_UPDATE}
    elif name == "paper-exact":
        # no tentative, low-shot or rehydrated local edges: those of A are gone or committed in B
        assert not [e for e in g.b.edges if e.edge_type != "remote" and e.status == "tentative"]
        assert g.removed_edges
        assert any(f.field in {"parent", "geometry"} for c in g.changed_nodes for f in c.changes)
    elif name == "rt-variant":
        # perception and graph updates on keyframes only after the lock: fewer updates, nodes A saw
        # that B never created
        n_a = len(open_log(kitchen).read_topic("/map/association"))
        n_b = len(open_log(b).read_topic("/map/association"))
        assert n_b < n_a
        assert g.removed_nodes
        assert first.stage.value == "map"
    d = cli("diff", kitchen, b, "--no-metrics")
    assert d.exit_code == 1, d.stdout
    assert "first divergent decision: frame" in d.stdout and "config keys that differ" in d.stdout


def test_sibling_replays_share_lineage(kitchen: Path, replay_of: Callable[[str], Path]) -> None:
    """Two replays of one run are compared by lineage id; a run against itself too."""
    a, b = open_log(replay_of("same")), open_log(replay_of("paper-exact"))
    assert lineage_relation(a, b) == f"a and b are replays of {kitchen.name}"
    assert lineage_relation(b, open_log(kitchen)) == "a is a replay of b"
    assert lineage_relation(a, a) == "a and b are the same log"
    assert diff_graphs(a, b).mode is MatchMode.LINEAGE


# -- geometry correspondence ---------------------------------------------------------------------------


def test_two_seeds_are_matched_by_geometry(kitchen: Path, kitchen_seed1: Path) -> None:
    """Two recordings of one world with other seeds are unrelated by replay: their nodes are matched
    one-to-one by label and world centroid within the gate, maximally, and a tighter gate keeps only
    closer pairs."""
    a, b = open_log(kitchen), open_log(kitchen_seed1)
    assert lineage_relation(a, b) is None
    g = diff_graphs(a, b)
    assert g.mode is MatchMode.GEOMETRY and g.a is not None and g.b is not None
    assert len(g.matched) >= len(g.a.nodes) // 2
    assert len({m.a for m in g.matched}) == len({m.b for m in g.matched}) == len(g.matched)
    for m in g.matched:
        x, y = g.a.nodes[m.a], g.b.nodes[m.b]
        assert x.label == y.label == m.label
        assert x.centroid is not None and y.centroid is not None
        assert m.distance_m is not None and m.distance_m <= 0.3
        assert math.isclose(math.dist(x.centroid, y.centroid), m.distance_m, abs_tol=1e-9)
    assert any(m.a != m.b for m in g.matched)  # lineage ids alone would not have paired them
    # maximal: no unmatched pair of equal labels is left within the gate
    matched_a, matched_b = {m.a for m in g.matched}, {m.b for m in g.matched}
    for x in g.a.nodes.values():
        for y in g.b.nodes.values():
            if x.node_id in matched_a or y.node_id in matched_b or x.label != y.label:
                continue
            assert x.centroid is None or y.centroid is None or math.dist(x.centroid, y.centroid) > 0.3
    tight = diff_graphs(a, b, GraphDiffConfig(match_dist_m=0.05))
    assert 0 < len(tight.matched) < len(g.matched)
    assert all(m.distance_m is not None and m.distance_m <= 0.05 for m in tight.matched)
    by_id = diff_graphs(a, b, GraphDiffConfig(match=MatchMode.LINEAGE))
    assert {(m.a, m.b) for m in by_id.matched} != {(m.a, m.b) for m in g.matched}


def _node(node_id: str, label: str, x: float | None, role: str = "U") -> NodeView:
    c = None if x is None else (x, 0.0, 0.0)
    return NodeView(node_id, label, role, "", False, -1, "world_bbox", "logged", c, None, None)


def test_geometric_assignment_is_one_to_one_and_maximal() -> None:
    """A nearest-first matching would pair a1 with b1 and leave a2 alone; the assignment pairs both.
    Labels must be equal, the gate is inclusive, nodes without geometry stay unmatched."""
    a = {n.node_id: n for n in (_node("a1", "knob", 0.0), _node("a2", "knob", 0.28), _node("a3", "tap", 0.0))}
    b = {
        n.node_id: n
        for n in (_node("b1", "knob", 0.14), _node("b2", "knob", -0.2), _node("b3", "handle", 0.0))
    }
    got = {(m.a, m.b) for m in match_nodes(a, b, MatchMode.GEOMETRY, 0.3)}
    assert got == {("a1", "b2"), ("a2", "b1")}
    assert match_nodes(a, b, MatchMode.GEOMETRY, 0.1) == []
    c = {"c1": _node("c1", "knob", None), "c2": _node("c2", "knob", 0.3)}
    assert [(m.a, m.b) for m in match_nodes(c, {"b": _node("b", "knob", 0.0)}, MatchMode.GEOMETRY, 0.3)] == [
        ("c2", "b")
    ]
    # of two candidates at equal distance, the one with the same role wins
    d = {"o": _node("o", "knob", 0.1, role="O"), "u": _node("u", "knob", -0.1)}
    assert [(m.a, m.b) for m in match_nodes(d, {"b": _node("b", "knob", 0.0)}, MatchMode.GEOMETRY, 0.3)] == [
        ("u", "b")
    ]


def test_config_changes_name_every_differing_key() -> None:
    """Nested keys are flattened; a key present in one run only says so."""
    got = config_changes({"map": {"w": 1, "x": None}, "s": "k"}, {"map": {"w": 2}, "s": "k", "new": [1]})
    assert [(c.key, c.a, c.b, c.only_in) for c in got] == [
        ("map.w", 1, 2, None),
        ("map.x", None, None, "a"),
        ("new", None, [1], "b"),
    ]


def test_config_changes_compare_moved_keys_at_their_new_place() -> None:
    """An older log's perceive.sim_segmenter.rules is perceive.rules in a newer one: no change by location
    alone, while a changed value under the moved key is still reported at its new name."""
    old = {"perceive": {"sim_segmenter": {"seed_offset": 1, "rules": {"nms_iou": 0.5}}}}
    new = {"perceive": {"sim_segmenter": {"seed_offset": 1}, "rules": {"nms_iou": 0.5}}}
    assert config_changes(old, new) == ()
    changed = {"perceive": {"sim_segmenter": {"seed_offset": 1}, "rules": {"nms_iou": 0.6}}}
    assert [(c.key, c.a, c.b) for c in config_changes(old, changed)] == [("perceive.rules.nms_iou", 0.5, 0.6)]


def test_geometry_is_recomposed_from_the_latest_keyframe_poses(kitchen: Path) -> None:
    """Anchored nodes are placed as fslam eval places them (node_world_box under keyframe_poses)."""
    from fslam.eval.log_eval import keyframe_poses, node_world_box

    log = open_log(kitchen)
    view = load_graph(log)
    assert view is not None and view.final
    poses = keyframe_poses(log.read_topic("/track/result"), log.read_topic("/optimize/poses"))
    anchored = [n for n in _final(kitchen).nodes if n.anchor_kf >= 0]
    assert anchored
    for n in anchored:
        placed = node_world_box(n, poses)
        assert placed is not None
        box, how = placed
        v = view.nodes[n.node_id]
        assert v.placed == how == "anchor"
        assert v.box_min == pytest.approx(box.min_xyz) and v.box_max == pytest.approx(box.max_xyz)
        assert v.centroid == pytest.approx(tuple(poses[n.anchor_kf].apply(list(n.centroid_anchor))))


# -- --at-frame ------------------------------------------------------------------------------------------


def test_at_frame_compares_the_snapshot_at_or_before(
    kitchen: Path, replay_of: Callable[[str], Path], cli: Callable[..., CliResult]
) -> None:
    """--at-frame N takes each run's last snapshot at or before N (nodes as that snapshot holds them);
    an unchanged replay is identical there too; a negative frame is an error (exit 2)."""
    frames = _snapshot_frames(kitchen)
    mid = frames[len(frames) // 2]
    later = next(f for f in frames if f > mid)
    n = later - 1 if later - 1 > mid else mid  # a frame between two snapshots when there is one
    expected = max(f for f in frames if f <= n)
    snap = next(s for s in open_log(kitchen).read_topic("/map/graph") if s.frame == expected)
    b = replay_of("wo-node-stabilization")
    g = diff_graphs(open_log(kitchen), open_log(b), GraphDiffConfig(at_frame=n))
    assert g.a is not None and g.b is not None
    assert (
        g.a.frame == expected and not g.a.final and g.b.frame == max(f for f in _snapshot_frames(b) if f <= n)
    )
    assert set(g.a.nodes) == {x.node_id for x in snap.nodes}
    assert not g.identical  # the ablation has changed the graph by mid-run
    same = diff_graphs(open_log(kitchen), open_log(replay_of("same")), GraphDiffConfig(at_frame=n))
    assert same.identical and len(same.matched) == len(snap.nodes)
    j = cli("diff", kitchen, b, "--at-frame", str(n), "--json", "--no-metrics")
    assert j.exit_code == 1
    doc = json.loads(j.stdout)
    assert doc["graph"]["at_frame"] == n and doc["graph"]["a"]["frame"] == expected
    assert doc["graph"]["a"]["final"] is False
    bad = cli("diff", kitchen, b, "--at-frame", "-1", "--no-metrics")
    assert bad.exit_code == 2 and "--at-frame" in bad.stderr


# -- JSON, exit codes, bad input ------------------------------------------------------------------------


def _doc_section() -> str:
    text = (REPO / "docs" / "inspect.md").read_text()
    start = text.index("## fslam diff")
    end = text.find("\n## ", start + 1)
    return text[start : end if end > 0 else len(text)]


def _keys(v: Any, path: str = "") -> set[str]:
    """Every dict key of a JSON document (lists merged), except inside record fields and posteriors."""
    out: set[str] = set()
    if isinstance(v, dict):
        for k, x in v.items():
            out.add(k)
            if k not in {"fields", "posterior"}:
                out |= _keys(x, f"{path}.{k}")
    elif isinstance(v, list):
        for x in v:
            out |= _keys(x, path)
    return out


def test_json_has_the_documented_keys(
    kitchen: Path, kitchen_seed1: Path, replay_of: Callable[[str], Path], cli: Callable[..., CliResult]
) -> None:
    """--json parses; it keeps the channel diff's keys and adds graph, decisions and metrics; every key
    it writes is documented in docs/inspect.md (fslam diff)."""
    doc_text = _doc_section()
    seen: set[str] = set()
    for b, extra in ((replay_of("wo-temporal-edge-posterior"), ()), (kitchen_seed1, ("--limit", "3"))):
        r = cli("diff", kitchen, b, "--json", *extra)
        assert r.exit_code == 1, r.stderr
        doc = json.loads(r.stdout)
        assert doc["schema"] == "fslam.diff/2" and doc["identical"] is False
        assert {"a", "b", "channels", "first_frame", "ignored", "channels_identical"} <= doc.keys()
        assert {"graph", "decisions", "metrics"} <= doc.keys()
        assert doc["graph"]["counts"]["nodes_matched"] == len(doc["graph"]["matched"])  # JSON is uncapped
        first = doc["decisions"]["first"]
        assert first["kind"] in {k.value for k in DecisionKind} and first["frame"] >= 0
        assert doc["metrics"]["available"] is True
        seen |= _keys(doc)
    missing = sorted(k for k in seen if f"`{k}`" not in doc_text)
    assert not missing, f"keys of fslam diff --json not documented in docs/inspect.md: {missing}"


def test_json_of_logs_without_a_mapper(tmp_path: Path, toy_log: Path, cli: Callable[..., CliResult]) -> None:
    """Logs without /map/graph, decisions or ground truth: the sections are skipped with a reason."""
    r = cli("diff", toy_log, toy_log, "--json")
    assert r.exit_code == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["identical"] is True
    assert doc["graph"]["available"] is False and "/map/graph" in doc["graph"]["reason"]
    assert doc["decisions"]["first"] is None and doc["decisions"]["topics"] == []
    assert doc["metrics"]["available"] is False and "/track/result" in doc["metrics"]["reason"]


def test_ignoring_the_graph_skips_the_graph_diff(
    kitchen: Path, replay_of: Callable[[str], Path], cli: Callable[..., CliResult]
) -> None:
    """--ignore applies to every part: an ignored /map/graph is not compared."""
    r = cli("diff", kitchen, replay_of("paper-exact"), "--json", "--no-metrics", "--ignore", "/map/*")
    doc = json.loads(r.stdout)
    assert doc["graph"]["available"] is False and "ignored" in doc["graph"]["reason"]
    assert not any(t.startswith("/map/") for t in doc["decisions"]["topics"])
    assert doc["metrics"] is None


@pytest.mark.parametrize("case", ["missing", "corrupt", "option"])
def test_bad_input_exits_2_naming_the_culprit(
    tmp_path: Path, kitchen: Path, case: str, cli: Callable[..., CliResult]
) -> None:
    """A missing or corrupt log, or a bad option value: exit 2 with one line naming it."""
    if case == "missing":
        bad = tmp_path / "nope.mcap"
        r = cli("diff", kitchen, bad, "--no-metrics")
        assert r.exit_code == 2 and str(bad) in r.stderr
    elif case == "corrupt":
        bad = tmp_path / "corrupt.mcap"
        bad.write_bytes(b"this is not an mcap file at all" * 10)
        r = cli("diff", bad, kitchen, "--no-metrics")
        assert r.exit_code == 2 and str(bad) in r.stderr
    else:
        r = cli("diff", kitchen, kitchen, "--match", "bogus")
        assert r.exit_code == 2 and "--match" in r.stderr
        r = cli("diff", kitchen, kitchen, "--match-dist", "0")
        assert r.exit_code == 2 and "--match-dist" in r.stderr
