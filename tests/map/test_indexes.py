"""The mapper's indexes agree with a full scan: the edge store, labels, live posteriors, template pairs."""

from __future__ import annotations

import copy
import math
import pickle
import random
from dataclasses import replace

import numpy as np

from fslam.map import remote
from fslam.map.consolidation import delete_node, merge_nodes
from fslam.map.graph import EdgeStore, Hierarchy, PersistentEdge
from fslam.map.local_edges import _live_posteriors, note_fresh
from fslam.map.posterior import LocalParentPosterior
from fslam.map.state import FrameRecords, MapState, RemoteTemplate
from fslam.msgs import EdgeRetention, EdgeStatus, EdgeType, Role
from tests.map.remote_helpers import add_node, frame_input, frame_obs, make_state

NODES = [f"N{i}" for i in range(8)]


def _random_edge(rng: random.Random, k: int) -> PersistentEdge:
    src, dst = rng.choice(NODES), rng.choice(NODES)
    return PersistentEdge(
        edge_id=f"e{rng.randrange(6)}",
        src=src,
        dst=dst,
        edge_type=rng.choice([EdgeType.OC, EdgeType.CU, EdgeType.OU, EdgeType.REMOTE]),
        relation_text=rng.choice(["", "a", "b"]),
        status=rng.choice([EdgeStatus.TENTATIVE, EdgeStatus.COMMITTED, EdgeStatus.REMOVED]),
        retention=rng.choice([EdgeRetention.TTL, EdgeRetention.UNTIL_CONTRADICTED]),
        committed_kf=rng.randrange(-1, 3),
        support_count=rng.randrange(4),
        evidence_score=rng.choice([0.0, -0.0, 0.5, 1.0]),
        first_seen_frame=k - rng.randrange(5),
        last_seen_frame=k - rng.randrange(12),
        last_update_source="test",
        margin=rng.choice([0.0, -0.0, 0.3]),
        latest_margin=rng.random(),
        recent_support_count=rng.randrange(3),
        switch_count=rng.randrange(2),
    )


def _scan_edges(store: EdgeStore) -> list[PersistentEdge]:
    return [store.local[k] for k in sorted(store.local)] + [store.remote[k] for k in sorted(store.remote)]


def _scan_prune(
    local: dict[str, PersistentEdge], remote_: dict[str, PersistentEdge], frame: int, ttl: int
) -> list[PersistentEdge]:
    gone = []
    for table in (local, remote_):
        for k in sorted(table):
            e = table[k]
            if (
                e.status is EdgeStatus.TENTATIVE
                and e.retention is EdgeRetention.TTL
                and e.last_seen_frame < frame - ttl
            ):
                gone.append(e)
                del table[k]
    return gone


def _scan_hierarchy(store: EdgeStore) -> Hierarchy:
    parent_u = {
        e.src: e.dst for k, e in sorted(store.local.items()) if e.edge_type in (EdgeType.CU, EdgeType.OU)
    }
    parent_c = {e.src: e.dst for k, e in sorted(store.local.items()) if e.edge_type is EdgeType.OC}
    chains = tuple(
        (u, p, parent_c[p])
        for u, p in sorted(parent_u.items())
        if store.local[u].edge_type is EdgeType.CU and p in parent_c
    )
    direct = tuple((u, p) for u, p in sorted(parent_u.items()) if store.local[u].edge_type is not EdgeType.CU)
    return Hierarchy(parent_u, parent_c, chains, direct)


def _check_store(store: EdgeStore) -> None:
    edges = _scan_edges(store)
    assert store.edges() == edges
    for n in [*NODES, "X"]:
        touching = [e for e in edges if n in (e.src, e.dst)]
        assert store.touching(n) == touching
        committed = sum(e.status is EdgeStatus.COMMITTED for e in touching)
        tentative = sum(e.status is EdgeStatus.TENTATIVE for e in touching)
        assert store.degree(n) == (committed, tentative)
        assert store.has_committed(n) == (committed > 0)
        assert store.children_of(n) == [
            store.local[k] for k in sorted(store.local) if store.local[k].dst == n
        ]
    for i in range(6):
        same = [e for e in edges if e.edge_id == f"e{i}"]
        assert store.last_with_id(f"e{i}") == (same[-1] if same else None)
    if all(k == e.src for k, e in store.local.items()):
        assert store.hierarchy() == _scan_hierarchy(store)


def test_edge_store_indexes_agree_with_a_full_scan() -> None:
    """Random upserts, forced writes, direct dict writes, removals, rewires and TTL prunes."""
    rng = random.Random(7)
    store = EdgeStore()
    flips_seen: dict[str, bool] = {}
    for k in range(1500):
        before = {n: store.has_committed(n) for n in NODES}
        op = rng.randrange(10)
        e = _random_edge(rng, k)
        if op == 0:
            store.upsert_local(e if e.edge_type is not EdgeType.REMOTE else replace(e, edge_type=EdgeType.OU))
        elif op == 1:
            store.force_local(replace(e, edge_type=EdgeType.OC))
        elif op == 2:
            store.upsert_remote(replace(e, edge_type=EdgeType.REMOTE))
        elif op == 3:
            store.local[e.src] = e
        elif op == 4 and store.remote:
            key = rng.choice(sorted(store.remote))
            if rng.random() < 0.5:
                del store.remote[key]
            else:
                store.remote.pop(key)
        elif op == 5:
            store.remove_node(rng.choice(NODES))
        elif op == 6:
            a, b = rng.sample(NODES, 2)
            store.rewire(a, b)
        elif op == 7:
            ttl = rng.randrange(1, 6)
            local, remote_ = dict(store.local), dict(store.remote)
            assert store.prune_ttl(k, ttl) == _scan_prune(local, remote_, k, ttl)
            assert store.local == local and store.remote == remote_
        elif op == 8 and rng.random() < 0.05:
            store.local.clear()
        else:
            store.remote[e.remote_key()] = replace(e, edge_type=EdgeType.REMOTE)
        for n in NODES:
            flips_seen.setdefault(n, before[n])
        if rng.random() < 0.2:
            flips = store.take_committed_flips()
            assert flips == {n for n in NODES if store.has_committed(n) != flips_seen[n]}
            flips_seen = {}
        _check_store(store)
    for clone in (copy.deepcopy(store), pickle.loads(pickle.dumps(store))):
        _check_store(clone)
        assert clone.edges() == store.edges()


def test_merges_that_change_nothing_keep_the_stored_edge() -> None:
    """A merge identical to the stored edge leaves it in place; a zero of the other sign does not."""
    store = EdgeStore()
    e = replace(_random_edge(random.Random(1), 5), src="A", dst="B", edge_type=EdgeType.OU, latest_margin=0.0)
    store.upsert_local(e)
    assert store.upsert_local(e).edge is store.local["A"] is e
    signed = replace(e, latest_margin=-0.0)  # equal to e, but the merge takes the new latest margin
    assert signed == e
    store.force_local(signed)
    assert store.local["A"] is not e and math.copysign(1.0, store.local["A"].latest_margin) == -1.0


# --------------------------------------------------------------------------------------------------
# labels, live posteriors and template pairs over a changing map


LABELS = ["light switch", "wall switch", "ceiling light", "lamp", "electric outlet", "kettle"]


def _scan_labels(state: MapState) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for nid, n in state.nodes.items():
        out.setdefault(remote.norm_text(n.label), set()).add(nid)
    return out


def _brute_candidates(state: MapState, frame: int) -> list[tuple[float, str, str, str]]:
    """Every template pair that passes the gates, by :func:`remote.template_spatial_score`."""
    rc = state.cfg.remote
    out = []
    for tkey in sorted(state.templates):
        t = state.templates[tkey]
        for s in state.sorted_nodes():
            if not remote._label_matches(t.src_label, s.label, rc.template_min_substring):
                continue
            for d in state.sorted_nodes():
                if s.node_id == d.node_id or not remote._label_matches(
                    t.dst_label, d.label, rc.template_min_substring
                ):
                    continue
                score, mat = remote.template_spatial_score(state, t, s, d, frame)
                if mat >= rc.template_maturity and score >= rc.template_spatial:
                    out.append((score, tkey, s.node_id, d.node_id))
    return sorted(out, key=lambda c: (-c[0], c[1], c[2], c[3]))


def test_label_index_live_posteriors_and_template_pairs_agree_with_a_full_scan() -> None:
    """Observations, relabels, births, merges, deletions, committed-edge flips and template changes."""
    rng = random.Random(3)
    state = make_state(remote={"template_covis_window": 6, "template_top_k": 1000})
    for i in range(40):
        frames = sorted(rng.sample(range(-40, 0), rng.randrange(1, 10)))
        c = (rng.uniform(0, 24), rng.uniform(0, 2), rng.uniform(0, 24))
        view = rng.choice([rng.random(), 1.0])
        add_node(state, f"V{i:02d}", Role.U, rng.choice(LABELS), centroid=c, frames=frames, best_view=view)
    born = 0
    for frame in range(60):
        # the templates change their distance ranges now and then
        for key, (src, dst) in enumerate([("light switch", "light"), ("electric outlet", "kettle")]):
            lo, hi = (0.0, rng.choice([2.0, 4.0])) if frame % 13 == 0 else (0.0, 2.0)
            t = state.templates.get(f"t{key}")
            if t is None or frame % 13 == 0:
                state.templates[f"t{key}"] = RemoteTemplate(f"t{key}", src, dst, "r", 1, frame, lo, hi)
        # a few nodes are observed (they move, relabel, gain a better view); one is born
        seen = rng.sample(sorted(state.nodes), 3)
        fos = []
        for det, nid in enumerate(seen):
            n = state.nodes[nid]
            n.obs_count += 1
            n.observed_frames.append(frame)
            n.last_seen_frame = frame
            n.centroid_world_est = n.centroid_world_est + rng.uniform(-0.5, 0.5)
            n.best_view_score = max(n.best_view_score, rng.random())
            if rng.random() < 0.2:
                n.label = rng.choice(LABELS)
            fos.append(frame_obs(det, n.label, n.role, nid, n.centroid_world_est))
        if frame % 7 == 3:
            nid = f"W{born:02d}"
            born += 1
            add_node(
                state,
                nid,
                Role.U,
                rng.choice(LABELS),
                centroid=(rng.uniform(0, 24), 1.0, 5.0),
                frames=(frame,),
            )
            fos.append(frame_obs(9, state.nodes[nid].label, Role.U, nid, state.nodes[nid].centroid_world_est))
        # committed edges come and go (endpoint maturity), nodes merge and go away
        a, b = rng.sample(sorted(state.nodes), 2)
        if rng.random() < 0.3:
            state.edges.remote[f"{a}|r|{b}"] = replace(
                _random_edge(rng, frame), src=a, dst=b, edge_type=EdgeType.REMOTE, status=EdgeStatus.COMMITTED
            )
        elif state.edges.remote and rng.random() < 0.3:
            del state.edges.remote[rng.choice(sorted(state.edges.remote))]
        if frame % 11 == 5:
            merge_nodes(state, a, b, frame, "test", FrameRecords())
        if frame % 17 == 8:
            delete_node(state, rng.choice(sorted(state.nodes)), frame, "test", FrameRecords())
        fin = frame_input(frame, fos)
        index = remote._labels(state, fin)
        assert index.groups == _scan_labels(state)
        pairs = state.template_pairs
        if not isinstance(pairs, remote._TemplatePairs):
            pairs = state.template_pairs = remote._TemplatePairs(state.cfg.remote)
        got = sorted(pairs.candidates(state, fin, index), key=lambda c: (-c[0], c[1], c[2], c[3]))
        assert got == _brute_candidates(state, frame)


def test_live_posteriors_cover_every_posterior_with_recent_support() -> None:
    """A child left out of the live set has no support or evidence within the TTL."""
    state = make_state()
    ttl = state.cfg.local.ttl_frames
    rng = random.Random(5)
    for frame in range(80):
        for cid in rng.sample([f"C{i}" for i in range(30)], 4):
            post = state.local_posteriors.setdefault(cid, LocalParentPosterior(cid))
            post.core.accumulate(frame, {rng.choice(["P0", "P1"]): 1.0}, 1.0)
            note_fresh(state, cid, frame)
        if frame == 40:
            made = LocalParentPosterior("Z")  # made outside the mapper: the index is rebuilt
            made.core.support_frames["P0"] = [frame]
            state.local_posteriors["Z"] = made
        live = set(_live_posteriors(state, frame))
        for cid, post in state.local_posteriors.items():
            newest = max(
                [post.core.last_update_frame] + [max(f) for f in post.core.support_frames.values() if f]
            )
            if newest >= frame - ttl:
                assert cid in live
    assert np.isfinite(ttl)


def _plan(rng: random.Random, nodes: list[str], frame: int) -> dict[str, object]:
    parents = {"C": [n for n in nodes if n[0] == "O"], "U": [n for n in nodes if n[0] in "CO"]}
    # a few nodes per frame, so that most children go unobserved while their edges stay committed
    seen = sorted(rng.sample(nodes, rng.randrange(2, 6)) if frame % 30 >= 8 else nodes)
    support = {}
    for child in seen:
        options = parents.get(child[0], [])
        if not options or rng.random() < 0.1:
            continue
        # each child mostly supports one parent (it becomes stable and committed), now and then another
        k = int(child[1:])
        true = options[(k + (frame // 60 if k % 4 == 0 else 0)) % len(options)]
        support[(child, true)] = 2.5
        if rng.random() < 0.2:
            support[(child, rng.choice(options))] = rng.choice([0.4, 0.9])
    return {
        "support": support,
        "seen": sorted(set(seen) | {n for pair in support for n in pair}),
        "keyframe": rng.random() < 0.5,
        "relabel": (
            rng.choice([n for n in seen if n[0] in "CO"] or nodes),
            rng.choice(["drawer", "door", "cabinet"]),
        )
        if rng.random() < 0.3
        else None,
        "text": (rng.choice(["C-U", "O-C", "O-U"]), rng.choice(["pull", "push", "turn"]))
        if rng.random() < 0.5
        else None,
        "pairs": [
            (a, b)
            for a in ("handle", "knob", "drawer", "door")
            for b in ("drawer", "door", "cabinet", "oven")
            if rng.random() < 0.3
        ],
        "merge": rng.random() < 0.05 and frame > 10,
        "delete": rng.random() < 0.03 and frame > 10,
    }


def test_incremental_commits_and_live_posteriors_match_visiting_every_posterior() -> None:
    """Random frames, keyframe commits, relabels, relation texts, merges and deletions, side by side."""
    from unittest import mock

    from fslam.map import local_edges
    from tests.map.local_helpers import Scene
    from tests.map.local_helpers import make_state as local_state

    def scene() -> Scene:
        s = Scene(local_state())
        for k in range(1, 4):
            s.node(f"O{k}", Role.O, ("cabinet", "oven")[k % 2])
        for k in range(1, 7):
            s.node(f"C{k}", Role.C, ("drawer", "door")[k % 2])
        for k in range(1, 13):
            s.node(f"U{k}", Role.U, ("handle", "knob")[k % 2])
        return s

    fast, full = scene(), scene()
    rng = random.Random(11)
    everything = lambda state, frame: sorted(state.local_posteriors)  # noqa: E731
    for frame in range(150):
        nodes = sorted(fast.state.nodes)
        plan = _plan(rng, nodes, frame)
        for s, reference in ((fast, False), (full, True)):
            st = s.state
            if plan["relabel"] is not None:
                nid, label = plan["relabel"]  # type: ignore[misc]
                if nid in st.nodes and nid in plan["seen"]:  # type: ignore[operator]
                    st.nodes[nid].label = label
            if plan["text"] is not None:
                kind, text = plan["text"]  # type: ignore[misc]
                for a, b in plan["pairs"]:  # type: ignore[attr-defined]
                    counts = st.relation_texts.setdefault((kind, a, b), {})
                    counts[text] = max(counts.values(), default=0) + 1  # the argmax moves to it
            if reference:
                st.local_commits = None
                with mock.patch.object(local_edges, "_live_posteriors", everything):
                    s.step(frame, plan["support"], seen=plan["seen"], keyframe=plan["keyframe"])  # type: ignore[arg-type]
            else:
                s.step(frame, plan["support"], seen=plan["seen"], keyframe=plan["keyframe"])  # type: ignore[arg-type]
            if plan["merge"] and {"U1", "U2"} <= st.nodes.keys():
                merge_nodes(st, "U1", "U2", frame, "test", s.records[-1])
            if plan["delete"] and "C3" in st.nodes:
                delete_node(st, "C3", frame, "test", s.records[-1])
                s.dets.pop("C3")
        assert [vars(e) for e in fast.records[-1].edge_events] == [
            vars(e) for e in full.records[-1].edge_events
        ]
        assert fast.state.edges.edges() == full.state.edges.edges()
    assert any(e.kind.value == "commit" for r in fast.records for e in r.edge_events)
