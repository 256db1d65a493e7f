"""``fslam diff --view``: the .rrd, read back with rerun's RrdReader, highlights what the diff found.

Expected values come from the diff's own documented ``--json`` output (tested in ``tests/diff``) and
from ``fslam.eval``'s alignment, never from the view's helpers.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from fslam.cli import app
from tests.conftest import CliResult
from tests.viz.test_view import _alignment, _at, _column, _verify

ABLATION = Path(__file__).resolve().parents[2] / "replays" / "wo-temporal-edge-posterior.toml"


@pytest.fixture(scope="module")
def ablation(tiny_run: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """:func:`tiny_run` replayed without the temporal edge posterior (the graph and decisions change)."""
    out = tmp_path_factory.mktemp("diffview") / "ablation.mcap"
    r = CliRunner().invoke(
        app, ["replay", str(tiny_run), "-o", str(out), str(ABLATION)], catch_exceptions=False
    )
    assert r.exit_code == 0, r.stdout + r.stderr
    return out


@pytest.fixture(scope="module")
def diffed(
    tiny_run: Path, ablation: Path, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, dict[str, Any]]:
    """(the .rrd of ``fslam diff --view``, the same diff's ``--json`` document)."""
    rrd = tmp_path_factory.mktemp("diffview") / "diff.rrd"
    r = CliRunner().invoke(
        app,
        ["diff", str(tiny_run), str(ablation), "--json", "--no-metrics", "--view", str(rrd)],
        catch_exceptions=False,
    )
    assert r.exit_code == 1, r.stdout + r.stderr
    return rrd, json.loads(r.stdout)


def _store(rrd: Path) -> Any:
    from rerun.chunk import RrdReader

    return RrdReader(rrd).stream().collect()


def _static(store: Any, entity: str, component: str) -> Any:
    rows = _column(store, entity, component, static=True)
    return rows[0][1] if rows else []


def _ids(labels: list[str]) -> list[str]:
    """The node id in a box label: the token that looks like ``U-000027-01``."""
    out = []
    for lab in labels:
        ids = [t.rstrip(":") for t in lab.split() if t.count("-") == 2 and t[0] in "OCU"]
        assert len(ids) >= 1, lab
        out.append(ids[0])
    return out


def _display_box(S: Any, lo: list[float], hi: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """The displayed axis-aligned box: the min / max of the 8 corners mapped by the eval's Sim(3)."""
    corners = np.array([[(hi if (c >> k) & 1 else lo)[k] for k in range(3)] for c in range(8)], dtype=float)
    mapped = np.array([S.apply(p) for p in corners])
    return mapped.min(axis=0), mapped.max(axis=0)


def test_diff_view_verifies(diffed: tuple[Path, dict[str, Any]]) -> None:
    """`rerun rrd verify` passes on the diff recording."""
    _verify(diffed[0])


def test_boxes_are_split_by_diff_status(tiny_run: Path, diffed: tuple[Path, dict[str, Any]]) -> None:
    """Added, removed and changed nodes are the diff's, each in its entity, at the eval-aligned place."""
    rrd, doc = diffed
    g = doc["graph"]
    assert g["counts"]["nodes_added"] + g["counts"]["nodes_removed"] + g["counts"]["nodes_changed"] > 0
    store = _store(rrd)
    base = "/diff/world/nodes"
    boxed = [n for n in g["nodes_added"] if n["box_min"] is not None]
    assert boxed, "the fixture's ablation adds nodes with boxes"
    assert _ids(_static(store, f"{base}/added", "Boxes3D:labels")) == [n["node_id"] for n in boxed]
    removed = [n["node_id"] for n in g["nodes_removed"] if n["box_min"] is not None]
    assert _ids(_static(store, f"{base}/removed", "Boxes3D:labels")) == removed
    changed = sorted(c["b"] for c in g["nodes_changed"])
    assert sorted(_ids(_static(store, f"{base}/changed/b", "Boxes3D:labels"))) == changed
    S = _alignment(tiny_run)  # run A's display frame, applied to both runs
    centers = np.asarray(_static(store, f"{base}/added", "Boxes3D:centers"), dtype=float)
    halves = np.asarray(_static(store, f"{base}/added", "Boxes3D:half_sizes"), dtype=float)
    for n, c, h in zip(boxed, centers, halves, strict=True):
        lo, hi = _display_box(S, n["box_min"], n["box_max"])
        np.testing.assert_allclose(c, (lo + hi) / 2, atol=1e-5)
        np.testing.assert_allclose(h, (hi - lo) / 2, atol=1e-5)
    # Every changed node's label says which fields changed.
    for lab, cid in zip(
        _static(store, f"{base}/changed/b", "Boxes3D:labels"),
        _ids(_static(store, f"{base}/changed/b", "Boxes3D:labels")),
        strict=True,
    ):
        change = next(c for c in g["nodes_changed"] if c["b"] == cid)
        for f in change["changes"]:
            assert f["field"] in lab


def test_edges_and_graph_view_hold_the_union(
    tiny_run: Path, ablation: Path, diffed: tuple[Path, dict[str, Any]]
) -> None:
    """Edge arrows per status; the graph view holds B's nodes plus A's removed nodes, coloured by status."""
    from fslam.diff.graph import load_graph
    from fslam.log import open_log

    rrd, doc = diffed
    g = doc["graph"]
    store = _store(rrd)
    for status, key, log in (("added", "edges_added", ablation), ("removed", "edges_removed", tiny_run)):
        view = load_graph(open_log(log))
        assert view is not None
        placed = {k for k, n in view.nodes.items() if n.centroid is not None or n.box_min is not None}
        # an arrow for each such edge whose two ends have geometry in their run, in the diff's order
        mark = "+ " if status == "added" else "− "
        want = [
            f"{mark}{e['edge_type']} {e['relation_text']}".strip()
            for e in g[key]
            if e["src"] in placed and e["dst"] in placed
        ]
        assert want, f"the fixture's ablation has {status} edges between placed nodes"
        assert _static(store, f"/diff/world/edges/{status}", "Arrows3D:labels") == want
    ids = _static(store, "/diff/graph", "GraphNodes:node_ids")
    assert len(ids) == g["b"]["nodes"] + g["counts"]["nodes_removed"]
    assert {f"A:{n['node_id']}" for n in g["nodes_removed"]} <= set(ids)
    assert {n["node_id"] for n in g["nodes_added"]} <= set(ids)


def test_timeline_has_the_first_decision_and_every_channel(diffed: tuple[Path, dict[str, Any]]) -> None:
    """The first divergent decision is a row at its frame; each differing channel at its first frame."""
    rrd, doc = diffed
    store = _store(rrd)
    first = doc["decisions"]["first"]
    rows = _at(store, "/diff/logs/decision", "TextLog:text")
    assert list(rows) == [first["frame"]]
    assert first["description"] in rows[first["frame"]][0]
    differing = [c for c in doc["channels"] if c["status"] != "identical"]
    assert differing
    for c in differing:
        rows = _column(store, f"/diff/logs/channels{c['topic']}", "TextLog:text")
        assert [f for f, _ in rows] == [c["first_frame"]]
        assert rows[0][1][0].startswith(f"{c['topic']}: {c['status']} from frame {c['first_frame']}")
    focus = _at(store, "/diff/world/first_decision", "Points3D:labels")
    assert list(focus) == [first["frame"]]
    summary = _static(store, "/diff/summary", "TextDocument:text")[0]
    assert f"frame **{first['frame']}**" in summary
    for c in doc["decisions"]["config_changes"]:
        assert f"`{c['key']}`" in summary


def test_identical_runs_highlight_nothing(
    tiny_run: Path, tmp_path: Path, cli: Callable[..., CliResult]
) -> None:
    """A run against itself: exit 0, every node unchanged, no decision row, and the summary says so."""
    rrd = tmp_path / "same.rrd"
    r = cli("diff", tiny_run, tiny_run, "--no-metrics", "--view", rrd)
    assert r.exit_code == 0, r.stdout + r.stderr
    assert f"wrote {rrd}" in r.stdout
    store = _store(rrd)
    for status in ("added", "removed", "changed/b"):
        assert _static(store, f"/diff/world/nodes/{status}", "Boxes3D:labels") == []
    assert _static(store, "/diff/world/nodes/unchanged", "Boxes3D:centers") != []
    # nothing is on the frame timeline at all: no decision row, no channel row
    with pytest.raises(ValueError, match="Index 'frame' does not exist"):
        _at(store, "/diff/logs/decision", "TextLog:text")
    assert "**identical**" in _static(store, "/diff/summary", "TextDocument:text")[0]


def test_view_never_overwrites(tiny_run: Path, tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """An existing --view output is refused before anything is compared: exit 2, the path named."""
    rrd = tmp_path / "taken.rrd"
    rrd.write_bytes(b"keep me")
    r = cli("diff", tiny_run, tiny_run, "--no-metrics", "--view", rrd)
    assert r.exit_code == 2
    assert str(rrd) in r.stdout + r.stderr
    assert rrd.read_bytes() == b"keep me"
