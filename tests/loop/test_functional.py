"""Object- and functional-topology retrieval: the paper's scores on hand-built graphlets, and the index."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pytest

from fslam.loop import LoopError
from fslam.loop.functional import FunctionalLoopConfig, TopologyIndex, pair_scores
from fslam.msgs import EdgeType, KeyframeSignature, Role, SignatureEdge

O, C, U = Role.O, Role.C, Role.U  # noqa: E741
CU, OC, OU = EdgeType.CU, EdgeType.OC, EdgeType.OU

Node = tuple[str, Role, str]


def sig(
    kf: int,
    nodes: Sequence[Node],
    edges: Sequence[tuple[str, str, EdgeType]],
    graphlets: Sequence[tuple[str, str, str]],
    shapes: Sequence[tuple[float, float, float]],
) -> KeyframeSignature:
    """A signature from node ids: edges are (child, parent, type), graphlets name their three nodes."""
    ids = [n[0] for n in nodes]
    at = {i: k for k, i in enumerate(ids)}
    return KeyframeSignature(
        kf,
        kf,
        kf,
        tuple(ids),
        tuple(n[2] for n in nodes),
        tuple(n[1] for n in nodes),
        np.zeros((len(nodes), 3)),
        tuple(SignatureEdge(at[c], at[p], t) for c, p, t in edges),
        np.array([[at[x] for x in g] for g in graphlets], np.int32).reshape(-1, 3),
        np.array(shapes, np.float64).reshape(-1, 3),
    )


def kitchen(
    kf: int, shape: tuple[float, float, float] = (0.2, 0.35, 0.45), prefix: str = ""
) -> KeyframeSignature:
    """A cabinet O1 with a door C1 and its handle U1 (U1 → C1 → O1): one graphlet."""
    nodes = [(prefix + "O1", O, "cabinet"), (prefix + "C1", C, "door"), (prefix + "U1", U, "handle")]
    edges = [(prefix + "U1", prefix + "C1", CU), (prefix + "C1", prefix + "O1", OC)]
    return sig(kf, nodes, edges, [(prefix + "O1", prefix + "C1", prefix + "U1")], [shape])


def index_of(*sigs: KeyframeSignature, **cfg: object) -> TopologyIndex:
    idx = TopologyIndex(FunctionalLoopConfig(**cfg))  # type: ignore[arg-type]
    for s in sigs:
        idx.add(s)
    return idx


# ------------------------------------------------------------------------------------------ the scores


def test_identical_graphlets_score_one() -> None:
    """The same graphlet seen again: S_sem = S_shape = w = 1, S_G = 1, ψ = 1, S_F = 1, S_FT = 2."""
    a, b = kitchen(0), kitchen(20)
    s = pair_scores(b, a)
    assert (s.s_g, s.s_f, s.s_ft) == (1.0, 1.0, 2.0)
    (m,) = s.matches
    assert (m.s_sem, m.s_shape, m.w, m.psi) == (1.0, 1.0, 1.0, 1.0)
    assert m.match_nodes == m.query_nodes == ("O1", "C1", "U1")
    r = index_of(a).query(b)
    assert [x.kf_id for x in r.object_topology] == [0] and [x.kf_id for x in r.functional_topology] == [0]
    assert (r.functional_topology[0].s_g, r.functional_topology[0].s_ft) == (1.0, 2.0)


def test_permuted_graphlet_scores_the_same() -> None:
    """Node order, graphlet node order and graphlet order do not change any score or the correspondence."""
    nodes = [("O1", O, "cabinet"), ("C1", C, "door"), ("U1", U, "handle"), ("C2", C, "drawer")]
    edges = [("U1", "C1", CU), ("C1", "O1", OC), ("C2", "O1", OC)]
    g1, g2 = ("O1", "C1", "U1"), ("O1", "C1", "C2")
    s1, s2 = (0.2, 0.35, 0.45), (0.25, 0.3, 0.45)
    query = sig(30, nodes, edges, [g1, g2], [s1, s2])
    original = sig(0, nodes, edges, [g1, g2], [s1, s2])
    permuted = sig(1, nodes[::-1], edges[::-1], [g2[::-1], ("U1", "O1", "C1")], [s2, s1])
    a, b = pair_scores(query, original), pair_scores(query, permuted)
    assert (a.s_g, a.s_f, a.s_ft) == (1.0, 1.0, 2.0)
    assert (b.s_g, b.s_f, b.s_ft) == (a.s_g, a.s_f, a.s_ft)
    assert [m.match_nodes for m in b.matches] == [m.query_nodes for m in b.matches] == [g1, g2]
    r = index_of(original, permuted).query(query)
    assert [(x.kf_id, x.s_g, x.s_ft) for x in r.functional_topology] == [(0, 1.0, 2.0), (1, 1.0, 2.0)]


def test_scores_by_hand() -> None:
    """A two-graphlet query against a look-alike: every term computed by hand from the definitions."""
    q_nodes = [
        ("O1", O, "cabinet"),
        ("C1", C, "door"),
        ("U1", U, "handle"),
        ("O2", O, "oven"),
        ("C2", C, "tray"),
    ]
    q_edges = [("U1", "C1", CU), ("C1", "O1", OC), ("C2", "O2", OC)]
    query = sig(
        40,
        q_nodes,
        q_edges,
        [("O1", "C1", "U1"), ("O2", "C2", "C1")],
        [(3 / 12, 4 / 12, 5 / 12), (0.3, 0.3, 0.4)],
    )
    # candidate: other node ids; graphlet 0 has the same labels with the handle on the cabinet (U → O) and
    # an equilateral shape; graphlet 1 has a knob instead of the tray.
    c_nodes = [
        ("o1", O, "cabinet"),
        ("c1", C, "door"),
        ("u1", U, "handle"),
        ("o2", O, "oven"),
        ("k2", U, "knob"),
    ]
    c_edges = [("u1", "o1", OU), ("c1", "o1", OC), ("k2", "o2", OU)]
    cand = sig(
        0,
        c_nodes,
        c_edges,
        [("o1", "c1", "u1"), ("o2", "k2", "c1")],
        [(1 / 3, 1 / 3, 1 / 3), (0.3, 0.3, 0.4)],
    )
    # g0 ↔ h0: S_sem = 3/3; η distance |1/4 − 1/3| + 0 + |5/12 − 1/3| = 1/6 → S_shape = 6/7; w = 6/7;
    #   E_g0 = {U1→C1 (C-U), C1→O1 (O-C)}: only C1→O1 survives (u1 hangs on o1) → ψ = 1/2.
    #   g0 ↔ h1 (oven, knob, door): only the door matches → 1/3 · 1/(1 + 1/20 + 1/30 + 1/60) = 1/3.3 < 6/7.
    w0, psi0 = 6 / 7, 1 / 2
    # g1 (oven, tray, door) ↔ h1 (oven, knob, door): S_sem = 2/3, S_shape = 1 → w = 2/3; C2→O2 (O-C) has
    #   no counterpart (k2 → o2 is U-O) → ψ = 0. g1 ↔ h0 (cabinet, door, handle): door only → 1/3 · ... < 2/3.
    w1, psi1 = 2 / 3, 0.0
    s_g = (w0 + w1) / 2
    s_f = (w0 * psi0 + w1 * psi1) / (w0 + w1)
    s = pair_scores(query, cand)
    assert s.s_g == pytest.approx(s_g, abs=1e-12)
    assert s.s_f == pytest.approx(s_f, abs=1e-12)
    assert s.s_ft == pytest.approx(s_g * (1 + s_f), abs=1e-12)
    m0, m1 = s.matches
    assert (m0.match_graphlet, m0.s_sem, m0.n_edges, m0.n_preserved) == (0, 1.0, 2, 1)
    assert m0.s_shape == pytest.approx(6 / 7, abs=1e-12)
    assert m0.match_nodes == ("o1", "c1", "u1")
    assert (m1.match_graphlet, m1.n_edges, m1.n_preserved) == (1, 1, 0)
    assert m1.s_sem == pytest.approx(2 / 3, abs=1e-12)
    assert m1.match_nodes[0] == "o2" and m1.match_nodes[2] == "c1"  # oven ↔ oven, door ↔ door
    r = index_of(cand).query(query)
    (got,) = r.functional_topology
    assert got.s_g == pytest.approx(s_g, abs=1e-12) and got.s_ft == pytest.approx(s_g * (1 + s_f), abs=1e-12)
    assert [(m.match_graphlet, m.n_preserved) for m in got.matches] == [(0, 1), (1, 0)]


def test_graphlets_without_edges_leave_s_f_to_the_others() -> None:
    """S_F averages ψ over the query graphlets with functional edges only (weighted by w)."""
    nodes = [
        ("O1", O, "cabinet"),
        ("C1", C, "door"),
        ("U1", U, "handle"),
        ("O2", O, "table"),
        ("O3", O, "chair"),
    ]
    edges = [("U1", "C1", CU), ("C1", "O1", OC)]
    graphlets = [("O1", "C1", "U1"), ("O2", "O3", "O1")]
    shapes = [(0.2, 0.35, 0.45), (0.3, 0.3, 0.4)]
    query = sig(20, nodes, edges, graphlets, shapes)
    cand = sig(0, nodes, edges, graphlets, [(0.2, 0.35, 0.45), (0.25, 0.35, 0.4)])
    w1 = 1 / (1 + 0.05 + 0.05)
    s = pair_scores(query, cand)
    assert s.s_g == pytest.approx((1 + w1) / 2, abs=1e-12)
    assert s.s_f == 1.0  # the edgeless graphlet does not dilute it
    assert s.s_ft == pytest.approx((1 + w1), abs=1e-12)
    assert math.isnan(s.matches[1].psi)


def test_mirrored_layout_ranks_below_the_true_revisit() -> None:
    """Same labels and a mirror-exact shape, but the handle hangs on the cabinet: first by S_G, last by S_FT."""
    q_shape = (0.2, 0.35, 0.45)
    revisit = kitchen(0, shape=(0.22, 0.34, 0.44))  # the same nodes, seen with a little shape noise
    mirror_nodes = [("m-O1", O, "cabinet"), ("m-C1", C, "door"), ("m-U1", U, "handle")]
    mirror = sig(
        5, mirror_nodes, [("m-U1", "m-O1", OU), ("m-C1", "m-O1", OC)], [("m-O1", "m-C1", "m-U1")], [q_shape]
    )
    query = kitchen(30, shape=q_shape)
    s_g_revisit = 1 / (1 + 0.02 + 0.01 + 0.01)  # S_sem 1 (same ids), ψ = 1 → S_FT = 2 S_G
    s_g_mirror = 1.0  # S_sem 1 (role + label), identical η; ψ = 1/2 (only C → O survives) → S_FT = 1.5
    r = index_of(revisit, mirror).query(query)
    assert [(x.kf_id, x.s_g) for x in r.object_topology] == [
        (5, pytest.approx(s_g_mirror, abs=1e-12)),
        (0, pytest.approx(s_g_revisit, abs=1e-12)),
    ]
    assert [(x.kf_id, x.s_ft) for x in r.functional_topology] == [
        (0, pytest.approx(2 * s_g_revisit, abs=1e-12)),
        (5, pytest.approx(1.5, abs=1e-12)),
    ]


def test_compatibility_needs_a_label_or_the_same_node() -> None:
    """Empty labels match only the same node id; role matters; a shared id matches even if the label moved."""
    base = [("O1", O, "cabinet"), ("C1", C, "door"), ("U1", U, "")]
    query = sig(20, base, [], [("O1", "C1", "U1")], [(0.2, 0.35, 0.45)])
    other_unlabelled = sig(
        0,
        [("O1", O, "cabinet"), ("C1", C, "door"), ("U9", U, "")],
        [],
        [("O1", "C1", "U9")],
        [(0.2, 0.35, 0.45)],
    )
    relabelled = sig(
        1,
        [("O1", O, "cupboard"), ("C7", O, "door"), ("U1", U, "")],
        [],
        [("O1", "C7", "U1")],
        [(0.2, 0.35, 0.45)],
    )
    assert pair_scores(query, other_unlabelled).s_g == pytest.approx(2 / 3, abs=1e-12)
    assert pair_scores(query, relabelled).s_g == pytest.approx(
        2 / 3, abs=1e-12
    )  # O1 by id, U1 by id, C7 wrong role


# -------------------------------------------------------------------------------------- retrieval rules


def test_candidates_closer_than_the_gap_are_excluded() -> None:
    """Only keyframes at least min_gap_kf ids from the query are candidates; explicit exclusions hold too."""
    idx = index_of(*(kitchen(k) for k in range(30)), top_k=50)
    r = idx.query(kitchen(30))
    assert sorted(x.kf_id for x in r.object_topology) == list(range(21))  # |30 − 20| = 10 is allowed
    r = index_of(*(kitchen(k) for k in range(30)), top_k=50, min_gap_kf=25).query(kitchen(30))
    assert sorted(x.kf_id for x in r.functional_topology) == list(range(6))
    r = idx.query(kitchen(30), exclude_kf_ids=[0, 3])
    assert sorted(x.kf_id for x in r.object_topology) == [k for k in range(21) if k not in (0, 3)]
    assert index_of(kitchen(0)).query(kitchen(9)).object_topology == ()


def test_top_k_per_score_and_thresholds() -> None:
    """Each stream keeps its own top-K; τ_G and τ_FT cut below; ties go to the lower keyframe id."""
    q_shape = (0.2, 0.35, 0.45)
    # S_G by distance of η from the query's; keyframes 0-2 have the functional edges (ψ = 1), 3-5 do not.
    dists = {0: 0.3, 1: 0.2, 2: 0.1, 3: 0.0, 4: 0.05, 5: 0.15}
    sigs = []
    for kf, d in dists.items():
        shape = (0.2 - d / 2, 0.35, 0.45 + d / 2)  # ‖η − η_query‖₁ = d
        s = kitchen(kf, shape=shape, prefix=f"k{kf}-")
        if kf >= 3:
            s = sig(kf, [(f"k{kf}-O1", O, "cabinet"), (f"k{kf}-C1", C, "door"), (f"k{kf}-U1", U, "handle")], [],
                    [(f"k{kf}-O1", f"k{kf}-C1", f"k{kf}-U1")], [shape])  # fmt: skip
        sigs.append(s)
    query = kitchen(20, shape=q_shape)
    s_g = {kf: 1 / (1 + d) for kf, d in dists.items()}
    s_ft = {kf: s_g[kf] * (2 if kf < 3 else 1) for kf in dists}
    r = index_of(*sigs).query(query)
    assert [x.kf_id for x in r.object_topology] == sorted(dists, key=lambda k: -s_g[k])[:3] == [3, 4, 2]
    assert [x.kf_id for x in r.functional_topology] == sorted(dists, key=lambda k: -s_ft[k])[:3] == [2, 1, 0]
    r = index_of(*sigs, tau_g=0.93, tau_ft=1.75).query(query)
    assert [x.kf_id for x in r.object_topology] == [3, 4]  # S_G(2) = 1/1.1 < τ_G
    assert [x.kf_id for x in r.functional_topology] == [2]
    r = index_of(*sigs, object_topology=False, top_k=2).query(query)
    assert r.object_topology == () and [x.kf_id for x in r.functional_topology] == [2, 1]
    twins = index_of(kitchen(4), kitchen(2), kitchen(3), top_k=2).query(kitchen(20))
    assert [x.kf_id for x in twins.object_topology] == [2, 3]


def test_malformed_signatures_raise() -> None:
    """A signature with a graphlet outside its nodes, or a keyframe added twice, names the keyframe."""
    good = kitchen(3)
    bad = KeyframeSignature(7, 7, 7, good.node_ids, good.labels, good.roles, good.centroids_world, good.edges,
                            np.array([[0, 1, 5]], np.int32), good.shapes)  # fmt: skip
    with pytest.raises(LoopError, match="keyframe 7"):
        index_of(good).query(bad)
    with pytest.raises(LoopError, match="keyframe 3 added twice"):
        index_of(good, good)


# ------------------------------------------------------------------------------- index vs brute force

_LABELS = {O: ("cabinet", "oven", ""), C: ("door", "drawer"), U: ("handle", "knob", "")}


def _random_run(seed: int, n_kf: int = 70, n_nodes: int = 30) -> list[KeyframeSignature]:
    """Keyframes seeing random subsets of a small world with few labels (many ties and partial matches)."""
    rng = np.random.default_rng(seed)
    roles = [(O, C, U)[i % 3] for i in range(n_nodes)]
    world = [(f"N{i}", r, _LABELS[r][int(rng.integers(len(_LABELS[r])))]) for i, r in enumerate(roles)]
    out = []
    for kf in range(n_kf):
        vis = sorted(rng.choice(n_nodes, int(rng.integers(3, 10)), replace=False).tolist())
        nodes = [world[i] for i in vis]
        ids = [n[0] for n in nodes]
        edges = []
        for c in ids:  # at most one parent per child, as the mapper's signatures
            p = ids[int(rng.integers(len(ids)))]
            if p != c and rng.random() < 0.6:
                edges.append((c, p, (CU, OC, OU)[int(rng.integers(3))]))
        n_g = int(rng.integers(0, 9))
        graphlets = [tuple(rng.choice(ids, 3, replace=False).tolist()) for _ in range(n_g)]
        raw = np.sort(rng.uniform(0.1, 1.0, (n_g, 3)), axis=1)
        if kf % 7 == 3 and n_g:
            raw[0] = (0.3, 0.4, 0.5)  # exact shape repeats across keyframes
        shapes = [tuple(x) for x in raw / raw.sum(axis=1, keepdims=True)]
        out.append(sig(kf, nodes, edges, graphlets, shapes))  # type: ignore[arg-type]
    return out


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_index_returns_what_a_brute_force_scan_returns(seed: int) -> None:
    """For every query: the pruned index, its exhaustive mode and a scan of pair_scores give the same lists."""
    run = _random_run(seed)
    cfg = {"compare_graphlets": 6, "top_k": 3}
    idx = index_of(**cfg)
    scored = eligible = 0
    for q in run:
        got = idx.query(q)
        full = idx.query(q, exhaustive=True)
        scan = [pair_scores(q, c, compare_graphlets=6) for c in run[: q.kf_id] if q.kf_id - c.kf_id >= 10]
        for stream, key in (("object_topology", "s_g"), ("functional_topology", "s_ft")):
            want = sorted(
                (s for s in scan if getattr(s, key) > 0), key=lambda s: (-getattr(s, key), s.kf_id)
            )[:3]
            a, b = getattr(got, stream), getattr(full, stream)
            assert [x.kf_id for x in a] == [x.kf_id for x in b] == [x.kf_id for x in want], (q.kf_id, stream)
            for x, y, z in zip(a, b, want, strict=True):
                assert (x.s_g, x.s_f, x.s_ft) == (y.s_g, y.s_f, y.s_ft)
                assert (x.s_g, x.s_f, x.s_ft) == pytest.approx((z.s_g, z.s_f, z.s_ft), abs=1e-12)
                assert [(m.match_graphlet, m.match_nodes, m.n_preserved) for m in x.matches] == [
                    (m.match_graphlet, m.match_nodes, m.n_preserved) for m in z.matches
                ]
        scored += got.n_scored
        eligible += full.n_scored
        idx.add(q)
    assert scored < eligible  # the index skipped keyframes that could not be candidates
