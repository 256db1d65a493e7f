"""Speed of loop retrieval per keyframe: functional topology against the number of past keyframes, and
the visual bag-of-words index's per-keyframe time through its vocabulary retrainings (stalls).

The signatures are synthetic but shaped like the mapper's: a building of rooms, each with a few objects
(O) holding carriers (C) with interaction units (U), labels drawn from a fixed vocabulary with Zipf
frequencies (so every room shares labels with many others), functional edges U→C, C→O and U→O, and
keyframes that see the nodes near a viewpoint inside one room (tracking-time centroids with noise). The
camera visits the rooms in order; in the *revisit* scenario the whole route is then driven again, so
queries come back to rooms seen long ago (shared node ids), and in the *exploration* scenario every query
keyframe is in a room never seen before (shared labels only).

The visual benchmark (:func:`visual_timing`) feeds the bag-of-words index keyframes of ORB-like
descriptors: a world of appearance prototypes, each keyframe a window of them along a route (so that
neighbouring keyframes overlap) with per-observation bit noise, and times ``query_and_add`` per keyframe,
the stage's call, with retraining amortised (the default) or at once (``retrain_budget_per_keyframe = 0``).

Not part of ``fslam bench`` suites; call :func:`retrieval_timing` and :func:`visual_timing`
(docs/pipeline.md and benchmarks/results/loop/ list the figures).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fslam.loop.functional import FunctionalLoopConfig, TopologyIndex
from fslam.loop.retrieval import BowConfig, BowIndex
from fslam.msgs import EdgeType, KeyframeSignature, Role, SignatureEdge

__all__ = [
    "RetrievalTiming",
    "VisualTiming",
    "retrieval_timing",
    "synthetic_descriptors",
    "synthetic_signatures",
    "visual_timing",
]

_O_LABELS = ("cabinet", "refrigerator", "oven", "dishwasher", "table", "sink", "microwave", "wardrobe",
             "dresser", "desk", "shelf", "stove")  # fmt: skip
_C_LABELS = ("door", "drawer", "lid", "panel", "tray", "shelf board", "flap", "front")
_U_LABELS = ("handle", "knob", "button", "switch", "latch", "pull", "dial", "lever")
_KF_PER_VISIT = 10


def _zipf(rng: np.random.Generator, labels: Sequence[str]) -> str:
    p = 1.0 / np.arange(1, len(labels) + 1)
    return labels[int(rng.choice(len(labels), p=p / p.sum()))]


@dataclass(frozen=True)
class _Room:
    ids: list[str]
    roles: list[Role]
    labels: list[str]
    centroids: np.ndarray  # n×3
    parent: list[int]  # index of the functional parent, -1 none


def _room(rng: np.random.Generator, r: int) -> _Room:
    ids: list[str] = []
    roles: list[Role] = []
    labels: list[str] = []
    cent: list[np.ndarray] = []
    parent: list[int] = []
    origin = np.array([6.0 * r, 0.0, 0.0])

    def add(role: Role, label: str, c: np.ndarray, par: int) -> int:
        ids.append(f"{role.value}-{r:05d}-{len(ids):02d}")
        roles.append(role)
        labels.append(label)
        cent.append(c)
        parent.append(par)
        return len(ids) - 1

    for _ in range(int(rng.integers(3, 6))):
        o = add(Role.O, _zipf(rng, _O_LABELS), origin + rng.uniform([0, 0, 0], [5, 5, 2]), -1)
        for _ in range(int(rng.integers(1, 4))):
            c = add(Role.C, _zipf(rng, _C_LABELS), cent[o] + rng.normal(0, 0.3, 3), o)
            for _ in range(int(rng.integers(1, 3))):
                add(Role.U, _zipf(rng, _U_LABELS), cent[c] + rng.normal(0, 0.08, 3), c)
        if rng.random() < 0.3:
            add(Role.U, _zipf(rng, _U_LABELS), cent[o] + rng.normal(0, 0.1, 3), o)
    return _Room(ids, roles, labels, np.array(cent), parent)


def _signature(rng: np.random.Generator, room: _Room, kf: int, max_graphlets: int) -> KeyframeSignature:
    view = room.centroids[int(rng.integers(len(room.ids)))]
    d = np.linalg.norm(room.centroids - view, axis=1)
    vis = sorted(int(i) for i in np.argsort(d)[: int(rng.integers(6, 15))])
    index = {v: i for i, v in enumerate(vis)}
    cent = room.centroids[vis] + rng.normal(0, 0.02, (len(vis), 3))
    edges = []
    connected = set()
    for v in vis:
        par = room.parent[v]
        if par in index:
            kind = {
                (Role.U, Role.C): EdgeType.CU,
                (Role.C, Role.O): EdgeType.OC,
                (Role.U, Role.O): EdgeType.OU,
            }[(room.roles[v], room.roles[par])]
            edges.append(SignatureEdge(index[v], index[par], kind))
            connected.add(index[v])
    ids = [room.ids[v] for v in vis]
    eligible = [i for i, v in enumerate(vis) if room.roles[v] is not Role.U or i in connected]
    tris: list[tuple[int, int, int]] = []
    shapes: list[list[float]] = []
    seen: set[frozenset[int]] = set()
    order = sorted(eligible, key=lambda i: ids[i])
    if len(order) >= 3:
        for a in order:
            near = sorted((float(np.linalg.norm(cent[a] - cent[j])), ids[j], j) for j in order if j != a)
            tri = frozenset((a, near[0][2], near[1][2]))
            if tri in seen:
                continue
            seen.add(tri)
            i, j, k = sorted(tri, key=lambda x: ids[x])
            sides = sorted(float(np.linalg.norm(cent[x] - cent[y])) for x, y in ((i, j), (j, k), (i, k)))
            per = sum(sides) + 1e-9
            tris.append((i, j, k))
            shapes.append([s / per for s in sides])
            if len(tris) >= max_graphlets:
                break
    return KeyframeSignature(
        kf,
        kf,
        kf,
        tuple(ids),
        tuple(room.labels[v] for v in vis),
        tuple(room.roles[v] for v in vis),
        cent,
        tuple(edges),
        np.array(tris, np.int32).reshape(-1, 3),
        np.array(shapes, np.float64).reshape(-1, 3),
    )


def synthetic_signatures(
    n_keyframes: int, *, revisit: bool = True, seed: int = 0, max_graphlets: int = 64
) -> list[KeyframeSignature]:
    """Keyframe signatures of a drive through a building (see the module docstring).

    Args:
        n_keyframes: Keyframes to generate.
        revisit: Drive the route twice (the second half revisits the first); else visit new rooms only.
        seed: Generator seed.
        max_graphlets: Graphlets per signature (the mapper's ``map.graphlet_max``).
    """
    rng = np.random.default_rng(seed)
    visits = -(-n_keyframes // _KF_PER_VISIT)
    n_rooms = -(-visits // 2) if revisit else visits
    rooms = [_room(rng, r) for r in range(n_rooms)]
    out = []
    for kf in range(n_keyframes):
        room = rooms[(kf // _KF_PER_VISIT) % n_rooms]
        out.append(_signature(rng, room, kf, max_graphlets))
    return out


@dataclass(frozen=True)
class RetrievalTiming:
    """Per-keyframe retrieval time with a given number of past keyframes.

    Attributes:
        n_past: Keyframes in the index when the queries start.
        scenario: ``revisit`` or ``exploration``.
        n_queries: Query keyframes timed.
        query_ms_mean: Mean time of ``TopologyIndex.query`` (milliseconds).
        query_ms_max: Largest query time.
        add_ms_mean: Mean time of adding a signature to the index.
        scored_mean: Mean keyframes scored per query (the rest were skipped by the index and bounds).
        candidates_mean: Mean functional-topology candidates returned per query.
        query_cpu_ms_mean: Mean CPU time (this thread) of a query: the work itself, without what other
            processes on a shared machine took from it.
        query_cpu_ms_max: Largest CPU time of a query.
    """

    n_past: int
    scenario: str
    n_queries: int
    query_ms_mean: float
    query_ms_max: float
    add_ms_mean: float
    scored_mean: float
    candidates_mean: float
    query_cpu_ms_mean: float = 0.0
    query_cpu_ms_max: float = 0.0


def retrieval_timing(
    n_past: Sequence[int] = (100, 1000, 10000),
    *,
    n_queries: int = 50,
    seed: int = 0,
    config: FunctionalLoopConfig | None = None,
    scenarios: Sequence[str] = ("revisit", "exploration"),
) -> list[RetrievalTiming]:
    """Time functional-topology retrieval (query, then add) per keyframe.

    Args:
        n_past: Past keyframe counts to measure at.
        n_queries: Keyframes queried (and then added) after the first ``n_past``.
        seed: Signature generator seed.
        config: Retrieval settings (the defaults of ``loop.functional``).
        scenarios: ``revisit`` and/or ``exploration``.
    """
    cfg = config if config is not None else FunctionalLoopConfig()
    out = []
    for scenario in scenarios:
        for n in n_past:
            sigs = synthetic_signatures(n + n_queries, revisit=scenario == "revisit", seed=seed)
            index = TopologyIndex(cfg)
            t_add = 0.0
            for s in sigs[:n]:
                t0 = time.perf_counter()
                index.add(s)
                t_add += time.perf_counter() - t0
            q_ms = []
            q_cpu = []
            scored = []
            cands = []
            for s in sigs[n:]:
                c0 = time.thread_time()
                t0 = time.perf_counter()
                r = index.query(s)
                q_ms.append((time.perf_counter() - t0) * 1e3)
                q_cpu.append((time.thread_time() - c0) * 1e3)
                index.add(s)
                scored.append(r.n_scored)
                cands.append(len(r.functional_topology))
            out.append(
                RetrievalTiming(
                    n,
                    scenario,
                    n_queries,
                    float(np.mean(q_ms)),
                    float(np.max(q_ms)),
                    t_add / max(n, 1) * 1e3,
                    float(np.mean(scored)),
                    float(np.mean(cands)),
                    float(np.mean(q_cpu)),
                    float(np.max(q_cpu)),
                )
            )
    return out


def synthetic_descriptors(
    n_keyframes: int, *, n_desc: int = 500, seed: int = 0, route_prototypes: int = 40000
) -> list[np.ndarray]:
    """ORB-like keyframe descriptors along a route (see the module docstring).

    Keyframe ``k`` sees ``n_desc`` prototypes drawn from a window that slides 100 prototypes per keyframe
    along a loop of ``route_prototypes`` (so the route is revisited once the window wraps), each with
    5 % of its bits flipped.
    """
    rng = np.random.default_rng(seed)
    protos = rng.integers(0, 256, (route_prototypes, 32), dtype=np.uint8)
    out = []
    for k in range(n_keyframes):
        start = (100 * k) % route_prototypes
        idx = (start + rng.integers(0, 4 * n_desc, n_desc)) % route_prototypes
        flips = np.packbits(rng.random((n_desc, 256)) < 0.05, axis=1)
        out.append(protos[idx] ^ flips)
    return out


@dataclass(frozen=True)
class VisualTiming:
    """Per-keyframe time of the visual index's ``query_and_add``.

    Attributes:
        budget: ``loop.retrieval.retrain_budget_per_keyframe`` (0 = retrain at once).
        n_keyframes: Keyframes added.
        step_ms: Wall time of every keyframe's query and add (milliseconds), in order.
        step_cpu_ms: Its CPU time (this thread): the work itself, without what other processes on a
            shared machine took from it.
        trainings: Vocabulary trainings completed.
        training_ends: Keyframe index at which each training's vocabulary was put in use.
    """

    budget: int
    n_keyframes: int
    step_ms: tuple[float, ...]
    step_cpu_ms: tuple[float, ...]
    trainings: int
    training_ends: tuple[int, ...]

    @property
    def max_ms(self) -> float:
        """The slowest keyframe."""
        return max(self.step_ms, default=0.0)

    @property
    def max_cpu_ms(self) -> float:
        """The largest CPU time of one keyframe."""
        return max(self.step_cpu_ms, default=0.0)

    def percentile_ms(self, q: float, *, cpu: bool = False) -> float:
        """A percentile (0–100) of the per-keyframe wall (or CPU) time."""
        t = self.step_cpu_ms if cpu else self.step_ms
        return float(np.percentile(t, q)) if t else 0.0


def visual_timing(
    n_keyframes: int = 320,
    *,
    budgets: Sequence[int] = (BowConfig().retrain_budget_per_keyframe, 0),
    n_desc: int = 500,
    seed: int = 0,
) -> list[VisualTiming]:
    """Time the visual index per keyframe over a run that crosses its retrainings.

    Args:
        n_keyframes: Keyframes to add (the default crosses every retraining, up to 256 keyframes).
        budgets: Values of ``retrain_budget_per_keyframe`` to measure.
        n_desc: Descriptors per keyframe (the tracker keeps up to 500).
        seed: Descriptor generator seed.
    """
    descs = synthetic_descriptors(n_keyframes, n_desc=n_desc, seed=seed)
    out = []
    for budget in budgets:
        index = BowIndex(BowConfig(retrain_budget_per_keyframe=budget))
        times = []
        cpu = []
        ends = []
        for k, d in enumerate(descs):
            before = index.n_trainings
            c0 = time.thread_time()
            t0 = time.perf_counter()
            index.query_and_add(k, d)
            times.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.thread_time() - c0) * 1e3)
            if index.n_trainings != before:
                ends.append(k)
        out.append(
            VisualTiming(budget, n_keyframes, tuple(times), tuple(cpu), index.n_trainings, tuple(ends))
        )
    return out


# ------------------------------------------------------------------------------------ loop recall


@dataclass(frozen=True)
class LoopRecall:
    """Which streams found the true revisits of a recorded run (ground truth from the log).

    A keyframe pair is a *true revisit* when they are at least ``min_gap_kf`` keyframes apart and at
    least ``min_overlap`` of the query's 3D features (``/track/features``, placed by the ground-truth
    poses) project inside the candidate's image, in front of it and within its depth range. A loop is
    *wrong* when its pair is not a true revisit.

    Attributes:
        n_keyframes: Keyframes of the run.
        n_revisit_queries: Query keyframes with at least one true revisit.
        found: Per stream (``visual``, ``object_topology``, ``functional_topology``), the revisit queries
            for which that stream proposed a true revisit that verification accepted.
        found_only: Per stream, of those, the queries no other stream found.
        proposed: Per stream, candidates proposed (all, not only verified).
        proposed_wrong: Per stream, proposed candidates that are not true revisits.
        verified_wrong: Per stream, wrong candidates that verification accepted.
        gate_added: Verified loops the optimiser's gate added, true / wrong.
    """

    n_keyframes: int
    n_revisit_queries: int
    found: dict[str, int]
    found_only: dict[str, int]
    proposed: dict[str, int]
    proposed_wrong: dict[str, int]
    verified_wrong: dict[str, int]
    gate_added: tuple[int, int]

    def recall(self, stream: str) -> float:
        """Fraction of the revisit queries the stream found."""
        return self.found.get(stream, 0) / self.n_revisit_queries if self.n_revisit_queries else 0.0


def loop_recall(path: str, *, min_gap_kf: int = 10, min_overlap: float = 0.3) -> LoopRecall:
    """Measure the loop streams of a recorded run against its ground-truth poses (see :class:`LoopRecall`).

    Args:
        path: The log (its overlay chain is resolved).
        min_gap_kf: Keyframes closer than this are not revisits (``loop.functional.min_gap_kf``).
        min_overlap: Fraction of the query's 3D features the candidate must see.
    """
    # the benchmark reads logs; retrieval itself never does
    from fslam.log.channels import GtPose
    from fslam.log.reader import open_log
    from fslam.msgs import codec_for

    log = open_log(path)
    codec = codec_for(GtPose)
    gt = {}
    for m in log.iter_raw(["/gt/pose"]):
        g = codec.decode(m.data)
        gt[g.frame] = np.asarray(g.T_world_cam, dtype=np.float64)
    feats = {f.kf_id: f for f in log.read_topic("/track/features")}
    kf_ids = sorted(feats)
    pts_w: dict[int, np.ndarray] = {}
    T_cam_w: dict[int, np.ndarray] = {}
    for k in kf_ids:
        f = feats[k]
        T = gt[f.frame]
        P = np.asarray(f.points_kf, dtype=np.float64)
        P = P[np.isfinite(P).all(axis=1) & (P[:, 2] > 0)]
        pts_w[k] = P @ T[:3, :3].T + T[:3, 3]
        T_cam_w[k] = np.linalg.inv(T)

    def overlap(a: int, b: int) -> float:
        P = pts_w[a]
        if not len(P):
            return 0.0
        T = T_cam_w[b]
        c = feats[b].camera
        X = P @ T[:3, :3].T + T[:3, 3]
        z = X[:, 2]
        ok = (z > 0.3) & (z < 5.0)
        u = c.fx * X[:, 0] / np.where(ok, z, 1.0) + c.cx
        v = c.fy * X[:, 1] / np.where(ok, z, 1.0) + c.cy
        ok &= (u >= 0) & (u <= c.width - 1) & (v >= 0) & (v <= c.height - 1)
        return float(ok.mean())

    true: dict[int, set[int]] = {}
    for i, a in enumerate(kf_ids):
        for b in kf_ids[:i]:
            if a - b >= min_gap_kf and overlap(a, b) >= min_overlap:
                true.setdefault(a, set()).add(b)
    streams = ("visual", "object_topology", "functional_topology")
    proposed = dict.fromkeys(streams, 0)
    proposed_wrong = dict.fromkeys(streams, 0)
    for msg in log.read_topic("/loop/candidates"):
        for c in msg.candidates:
            s = str(c.stream)
            proposed[s] = proposed.get(s, 0) + 1
            if c.kf_id not in true.get(msg.query_kf, ()):
                proposed_wrong[s] = proposed_wrong.get(s, 0) + 1
    found_by: dict[int, set[str]] = {}
    verified_wrong = dict.fromkeys(streams, 0)
    for msg in log.read_topic("/loop/verification"):
        for v in msg.results:
            if not v.accepted:
                continue
            ok = v.kf_match in true.get(v.kf_query, ())
            for s in v.streams or ("visual",):
                if ok:
                    found_by.setdefault(v.kf_query, set()).add(str(s))
                else:
                    verified_wrong[str(s)] = verified_wrong.get(str(s), 0) + 1
    added_true = added_wrong = 0
    if any(ci.topic == "/optimize/loops" for ci in log.channels()):
        for msg in log.read_topic("/optimize/loops"):
            for d in msg.decisions:
                if d.added:
                    if d.kf_match in true.get(d.kf_query, ()):
                        added_true += 1
                    else:
                        added_wrong += 1
    found = {s: sum(1 for q in true if s in found_by.get(q, ())) for s in streams}
    found_only = {s: sum(1 for q in true if found_by.get(q, set()) == {s}) for s in streams}
    return LoopRecall(
        len(kf_ids),
        len(true),
        found,
        found_only,
        proposed,
        proposed_wrong,
        verified_wrong,
        (added_true, added_wrong),
    )
