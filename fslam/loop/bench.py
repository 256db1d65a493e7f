"""Speed of functional-topology retrieval per keyframe against the number of past keyframes.

The signatures are synthetic but shaped like the mapper's: a building of rooms, each with a few objects
(O) holding carriers (C) with interaction units (U), labels drawn from a fixed vocabulary with Zipf
frequencies (so every room shares labels with many others), functional edges U→C, C→O and U→O, and
keyframes that see the nodes near a viewpoint inside one room (tracking-time centroids with noise). The
camera visits the rooms in order; in the *revisit* scenario the whole route is then driven again, so
queries come back to rooms seen long ago (shared node ids), and in the *exploration* scenario every query
keyframe is in a room never seen before (shared labels only).

Not part of ``fslam bench`` suites; call :func:`retrieval_timing` (docs/pipeline.md lists the figures).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fslam.loop.functional import FunctionalLoopConfig, TopologyIndex
from fslam.msgs import EdgeType, KeyframeSignature, Role, SignatureEdge

__all__ = ["RetrievalTiming", "retrieval_timing", "synthetic_signatures"]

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
    """

    n_past: int
    scenario: str
    n_queries: int
    query_ms_mean: float
    query_ms_max: float
    add_ms_mean: float
    scored_mean: float
    candidates_mean: float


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
            scored = []
            cands = []
            for s in sigs[n:]:
                t0 = time.perf_counter()
                r = index.query(s)
                q_ms.append((time.perf_counter() - t0) * 1e3)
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
                )
            )
    return out
