"""The persistent functional graph's edges: one local parent per child, remote edges, TTL, hierarchy.

Local edges point child → parent (fslam's convention, :mod:`fslam.graph.model`); the reference stores
them parent → child (mapper.md §8.1). The internal hierarchy is O-C-U; :mod:`fslam.map.readout`
collapses it to O-U for evaluation.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, replace

from fslam.msgs import EdgeRetention, EdgeStatus, EdgeType

__all__ = ["EdgeStore", "Hierarchy", "PersistentEdge", "UpsertResult"]


@dataclass(frozen=True)
class PersistentEdge:
    """An edge of the persistent graph (mapper.md §8.1), child → parent / controller → target."""

    edge_id: str
    src: str
    dst: str
    edge_type: EdgeType
    relation_text: str
    status: EdgeStatus
    retention: EdgeRetention
    committed_kf: int
    support_count: int
    evidence_score: float
    first_seen_frame: int
    last_seen_frame: int
    last_update_source: str
    margin: float
    latest_margin: float
    recent_support_count: int
    switch_count: int

    def strength(self) -> tuple[int, int, int, float, float, float]:
        """The comparison tuple of two edges claiming the same child (mapper.md §8.2)."""
        return (
            int(self.status is EdgeStatus.COMMITTED),
            self.recent_support_count,
            self.support_count,
            self.margin,
            self.latest_margin,
            self.evidence_score,
        )

    def remote_key(self) -> str:
        """The remote-edge key ``src|rel|dst`` plus the endpoint nodes."""
        return f"{self.src}|{self.relation_text}|{self.dst}"


@dataclass(frozen=True)
class UpsertResult:
    """What an upsert did: ``added``, ``merged``, ``replaced`` (``previous`` set) or ``kept`` (refused)."""

    action: str
    edge: PersistentEdge
    previous: PersistentEdge | None = None


@dataclass(frozen=True)
class Hierarchy:
    """The O-C-U hierarchy built from every local edge, tentative ones included (mapper.md §8.3).

    Attributes:
        parent_u: Unit → its parent (carrier or object).
        parent_c: Carrier → its object.
        chains_uco: (U, C, O) where a unit's parent is a carrier that has an object parent.
        direct_uo: (U, O) for units attached directly to an object.
    """

    parent_u: dict[str, str]
    parent_c: dict[str, str]
    chains_uco: tuple[tuple[str, str, str], ...]
    direct_uo: tuple[tuple[str, str], ...]


_FLOAT_FIELDS = ("evidence_score", "margin", "latest_margin")


def _identical(a: PersistentEdge, b: PersistentEdge) -> bool:
    """Equal field by field, zeros of different sign told apart (so ``a`` may stand in for ``b``)."""
    return a == b and all(
        math.copysign(1.0, getattr(a, f)) == math.copysign(1.0, getattr(b, f)) for f in _FLOAT_FIELDS
    )


def _merge(old: PersistentEdge, new: PersistentEdge) -> PersistentEdge:
    status = EdgeStatus.COMMITTED if EdgeStatus.COMMITTED in (old.status, new.status) else new.status
    retention = (
        EdgeRetention.UNTIL_CONTRADICTED
        if EdgeRetention.UNTIL_CONTRADICTED in (old.retention, new.retention)
        else new.retention
    )
    return replace(
        old,
        relation_text=new.relation_text or old.relation_text,
        status=status,
        retention=retention,
        committed_kf=old.committed_kf if old.status is EdgeStatus.COMMITTED else new.committed_kf,
        support_count=max(old.support_count, new.support_count),
        evidence_score=max(old.evidence_score, new.evidence_score),
        first_seen_frame=min(old.first_seen_frame, new.first_seen_frame),
        last_seen_frame=max(old.last_seen_frame, new.last_seen_frame),
        last_update_source=new.last_update_source,
        margin=max(old.margin, new.margin),
        latest_margin=new.latest_margin,
        recent_support_count=max(old.recent_support_count, new.recent_support_count),
        switch_count=new.switch_count,
    )


class _Table(dict[str, PersistentEdge]):
    """A table of the edge store: a dict that reports every insertion and removal to the store's indexes.

    Every mutating dict method goes through :meth:`__setitem__` / :meth:`__delitem__`, so code that
    writes the table directly (``del store.remote[key]``, ``store.local.clear()``) keeps the indexes
    right.
    """

    __slots__ = ("_store", "_tid")

    def __init__(self, store: EdgeStore, tid: int) -> None:
        super().__init__()
        self._store = store
        self._tid = tid

    def __setitem__(self, key: str, edge: PersistentEdge) -> None:
        if self._tid == 0:
            self._store._changed_local.add(key)
        old = dict.get(self, key)
        if old is not None:
            self._store._unindex(self._tid, key, old)
        elif key not in self:
            self._store._sorted[self._tid] = None
        dict.__setitem__(self, key, edge)
        self._store._index(self._tid, key, edge)

    def __delitem__(self, key: str) -> None:
        if self._tid == 0:
            self._store._changed_local.add(key)
        old = dict.__getitem__(self, key)
        dict.__delitem__(self, key)
        self._store._unindex(self._tid, key, old)
        self._store._sorted[self._tid] = None

    def pop(self, key: str, *default: PersistentEdge | None) -> PersistentEdge | None:  # type: ignore[override]
        if key not in self:
            if default:
                return default[0]
            raise KeyError(key)
        edge = dict.__getitem__(self, key)
        del self[key]
        return edge

    def popitem(self) -> tuple[str, PersistentEdge]:
        if not self:
            raise KeyError("popitem(): the edge table is empty")
        key = next(reversed(self.keys()))
        edge = dict.__getitem__(self, key)
        del self[key]
        return key, edge

    def clear(self) -> None:
        for key in list(self):
            del self[key]

    def setdefault(self, key: str, default: PersistentEdge) -> PersistentEdge:  # type: ignore[override]
        if key not in self:
            self[key] = default
        return dict.__getitem__(self, key)

    def update(self, *args: object, **kwargs: PersistentEdge) -> None:  # type: ignore[override]
        for key, edge in dict(*args, **kwargs).items():  # type: ignore[call-overload]
            self[key] = edge

    def __ior__(self, other: object) -> _Table:  # type: ignore[override,misc]
        self.update(other)
        return self

    def __reduce__(self) -> tuple[type, tuple[dict[str, PersistentEdge]]]:
        # a table copied or pickled on its own is a plain dict; the store rebuilds its own tables
        return (dict, (dict(self),))


class EdgeStore:
    """Local edges keyed by child (one parent per child) and remote edges keyed by endpoints and text.

    ``local`` and ``remote`` are dicts (key → edge) that may be read and written directly. Beside them
    the store keeps indexes, updated on every write, so that the per-node queries (:meth:`touching`,
    :meth:`degree`, :meth:`children_of`) and the TTL prune cost what they return rather than a scan of
    every edge: the edges touching each node, the local edges under each parent, each node's committed
    and tentative degree, the sorted keys of each table, and a heap of the tentative TTL edges by last
    evidence.
    """

    def __init__(self) -> None:
        self._touch: dict[str, set[tuple[int, str]]] = {}
        self._kids: dict[str, set[str]] = {}
        self._ids: dict[str, set[tuple[int, str]]] = {}
        self._n_committed: dict[str, int] = {}
        self._n_tentative: dict[str, int] = {}
        self._committed_flips: dict[str, bool] = {}  # node → had a committed edge before its first flip
        self._changed_local: set[str] = set()
        self._sorted: list[list[str] | None] = [None, None]
        self._ttl_heap: list[tuple[int, int, str]] = []
        self._version = 0
        self._hierarchy: tuple[int, Hierarchy] | None = None
        self.local: dict[str, PersistentEdge] = _Table(self, 0)
        self.remote: dict[str, PersistentEdge] = _Table(self, 1)

    # ---- indexes ------------------------------------------------------------------------------------
    def _index(self, tid: int, key: str, e: PersistentEdge) -> None:
        self._version += 1
        ends = (e.src,) if e.src == e.dst else (e.src, e.dst)
        counts = (
            self._n_committed
            if e.status is EdgeStatus.COMMITTED
            else self._n_tentative
            if e.status is EdgeStatus.TENTATIVE
            else None
        )
        for n in ends:
            self._touch.setdefault(n, set()).add((tid, key))
            if counts is not None:
                counts[n] = counts.get(n, 0) + 1
                if counts is self._n_committed and counts[n] == 1:
                    self._committed_flips.setdefault(n, False)
        if tid == 0:
            self._kids.setdefault(e.dst, set()).add(key)
        self._ids.setdefault(e.edge_id, set()).add((tid, key))
        if e.status is EdgeStatus.TENTATIVE and e.retention is EdgeRetention.TTL:
            heapq.heappush(self._ttl_heap, (e.last_seen_frame, tid, key))

    def _unindex(self, tid: int, key: str, e: PersistentEdge) -> None:
        self._version += 1
        ends = (e.src,) if e.src == e.dst else (e.src, e.dst)
        counts = (
            self._n_committed
            if e.status is EdgeStatus.COMMITTED
            else self._n_tentative
            if e.status is EdgeStatus.TENTATIVE
            else None
        )
        for n in ends:
            keys = self._touch[n]
            keys.discard((tid, key))
            if not keys:
                del self._touch[n]
            if counts is not None:
                left = counts[n] - 1
                if left:
                    counts[n] = left
                else:
                    del counts[n]
                    if counts is self._n_committed:
                        self._committed_flips.setdefault(n, True)
        if tid == 0:
            kids = self._kids[e.dst]
            kids.discard(key)
            if not kids:
                del self._kids[e.dst]
        same_id = self._ids[e.edge_id]
        same_id.discard((tid, key))
        if not same_id:
            del self._ids[e.edge_id]
        # the TTL heap is cleaned lazily by prune_ttl

    def _keys(self, tid: int) -> list[str]:
        """The sorted keys of a table (cached until a key is added or removed)."""
        keys = self._sorted[tid]
        if keys is None:
            keys = self._sorted[tid] = sorted(self.local if tid == 0 else self.remote)
        return keys

    def _touch_keys(self, node_id: str) -> tuple[list[str], list[str]]:
        """The sorted local and remote keys of the edges touching a node."""
        local: list[str] = []
        remote: list[str] = []
        for tid, key in self._touch.get(node_id, ()):
            (local if tid == 0 else remote).append(key)
        local.sort()
        remote.sort()
        return local, remote

    def __getstate__(self) -> dict[str, dict[str, PersistentEdge]]:
        return {"local": dict(self.local), "remote": dict(self.remote)}

    def __setstate__(self, state: dict[str, dict[str, PersistentEdge]]) -> None:
        self.__init__()  # type: ignore[misc]
        for k, e in state["local"].items():
            self.local[k] = e
        for k, e in state["remote"].items():
            self.remote[k] = e

    # ---- writes -------------------------------------------------------------------------------------
    @staticmethod
    def _put(
        table: dict[str, PersistentEdge], key: str, old: PersistentEdge, merged: PersistentEdge
    ) -> PersistentEdge:
        """Store a merge result; one identical to the stored edge leaves the stored object in place."""
        if _identical(merged, old):
            return old
        table[key] = merged
        return merged

    def upsert_local(self, edge: PersistentEdge) -> UpsertResult:
        """Insert or update the edge of ``edge.src`` (mapper.md §8.2).

        A committed edge beats a tentative one; a tentative update of the identical committed edge is
        merged into it. Equal rank and the same parent merge; equal rank and another parent replace
        only with a larger strength tuple.
        """
        old = self.local.get(edge.src)
        if old is None:
            self.local[edge.src] = edge
            return UpsertResult("added", edge)
        same = old.dst == edge.dst and old.edge_type is edge.edge_type
        if same:
            merged = self._put(self.local, edge.src, old, _merge(old, edge))
            return UpsertResult("merged", merged, old)
        old_c = old.status is EdgeStatus.COMMITTED
        new_c = edge.status is EdgeStatus.COMMITTED
        if old_c and not new_c:
            return UpsertResult("kept", old)
        if new_c and not old_c:
            self.local[edge.src] = edge
            return UpsertResult("replaced", edge, old)
        if edge.strength() > old.strength():
            self.local[edge.src] = edge
            return UpsertResult("replaced", edge, old)
        return UpsertResult("kept", old)

    def force_local(self, edge: PersistentEdge) -> PersistentEdge | None:
        """Set the child's edge regardless of rank (commits and ablations); returns the previous edge."""
        old = self.local.get(edge.src)
        if old is not None and old.dst == edge.dst and old.edge_type is edge.edge_type:
            self._put(self.local, edge.src, old, _merge(old, edge))
            return None
        self.local[edge.src] = edge
        return old

    def upsert_remote(self, edge: PersistentEdge) -> UpsertResult:
        """Insert or update a remote edge (same rules, no one-per-child constraint)."""
        key = edge.remote_key()
        old = self.remote.get(key)
        if old is None:
            self.remote[key] = edge
            return UpsertResult("added", edge)
        merged = self._put(self.remote, key, old, _merge(old, edge))
        return UpsertResult("merged", merged, old)

    def prune_ttl(self, frame: int, ttl_frames: int) -> list[PersistentEdge]:
        """Drop tentative TTL edges whose last evidence is older than ``ttl_frames``; returns them.

        Local edges first, each table in key order. Only the heap entries older than the limit are
        looked at; an entry whose edge has changed since it was pushed is dropped (the new value has
        its own entry).
        """
        limit = frame - ttl_frames
        heap = self._ttl_heap
        due: tuple[set[str], set[str]] = (set(), set())
        tables = (self.local, self.remote)
        while heap and heap[0][0] < limit:
            _, tid, key = heapq.heappop(heap)
            e = tables[tid].get(key)
            if (
                e is not None
                and e.status is EdgeStatus.TENTATIVE
                and e.retention is EdgeRetention.TTL
                and e.last_seen_frame < limit
            ):
                due[tid].add(key)
        gone = []
        for tid, table in enumerate(tables):
            for k in sorted(due[tid]):
                gone.append(table[k])
                del table[k]
        return gone

    def remove_node(self, node_id: str) -> list[PersistentEdge]:
        """Remove every edge touching a node; returns them."""
        gone = []
        for table, keys in zip((self.local, self.remote), self._touch_keys(node_id), strict=True):
            for k in keys:
                gone.append(table[k])
                del table[k]
        return gone

    def rewire(self, loser: str, survivor: str) -> list[PersistentEdge]:
        """Point every edge of ``loser`` at ``survivor``; the stronger edge wins a clash, self-loops drop.

        Returns the edges that disappeared.
        """
        gone = []
        moved = []
        for table, keys in zip((self.local, self.remote), self._touch_keys(loser), strict=True):
            for k in keys:
                e = table[k]
                del table[k]
                src = survivor if e.src == loser else e.src
                dst = survivor if e.dst == loser else e.dst
                if src == dst:
                    gone.append(e)
                    continue
                moved.append((table is self.local, replace(e, src=src, dst=dst)))
        for is_local, e in moved:
            if is_local:
                old = self.local.get(e.src)
                if old is None or e.strength() > old.strength():
                    self.local[e.src] = e
                    if old is not None:
                        gone.append(old)
                else:
                    gone.append(e)
            else:
                key = e.remote_key()
                old = self.remote.get(key)
                self.remote[key] = e if old is None else _merge(old, e)
        return gone

    # ---- reads --------------------------------------------------------------------------------------
    def edges(self) -> list[PersistentEdge]:
        """Every edge, local then remote, in key order."""
        local, remote = self.local, self.remote
        return [local[k] for k in self._keys(0)] + [remote[k] for k in self._keys(1)]

    def touching(self, node_id: str) -> list[PersistentEdge]:
        """The edges with ``node_id`` as an endpoint, in :meth:`edges` order."""
        lk, rk = self._touch_keys(node_id)
        local, remote = self.local, self.remote
        return [local[k] for k in lk] + [remote[k] for k in rk]

    def last_with_id(self, edge_id: str) -> PersistentEdge | None:
        """The last edge in :meth:`edges` order whose id is ``edge_id`` (ids may repeat), or None."""
        slots = self._ids.get(edge_id)
        if not slots:
            return None
        tid, key = max(slots)
        return (self.local if tid == 0 else self.remote)[key]

    def degree(self, node_id: str) -> tuple[int, int]:
        """(committed, tentative) edges with ``node_id`` as an endpoint."""
        return self._n_committed.get(node_id, 0), self._n_tentative.get(node_id, 0)

    def committed_nodes(self) -> set[str]:
        """The nodes with a committed edge."""
        return set(self._n_committed)

    def has_committed(self, node_id: str) -> bool:
        """Some committed edge has ``node_id`` as an endpoint."""
        return node_id in self._n_committed

    def take_changed_local(self) -> set[str]:
        """The keys of the local edges written or removed since the last call."""
        changed, self._changed_local = self._changed_local, set()
        return changed

    def take_committed_flips(self) -> set[str]:
        """The nodes that gained their first or lost their last committed edge since the last call."""
        flips, self._committed_flips = self._committed_flips, {}
        return {n for n, before in flips.items() if (n in self._n_committed) != before}

    def children_of(self, parent_id: str) -> list[PersistentEdge]:
        """Local edges whose parent is ``parent_id``."""
        local = self.local
        return [local[k] for k in sorted(self._kids.get(parent_id, ()))]

    def hierarchy(self) -> Hierarchy:
        """The O-C-U hierarchy of the local edges (cached until an edge changes)."""
        cached = self._hierarchy
        if cached is not None and cached[0] == self._version:
            h = cached[1]
            return Hierarchy(dict(h.parent_u), dict(h.parent_c), h.chains_uco, h.direct_uo)
        parent_u: dict[str, str] = {}
        parent_c: dict[str, str] = {}
        for k in self._keys(0):
            e = self.local[k]
            if e.edge_type in (EdgeType.CU, EdgeType.OU):
                parent_u[e.src] = e.dst
            elif e.edge_type is EdgeType.OC:
                parent_c[e.src] = e.dst
        chains = []
        direct = []
        for u in sorted(parent_u):
            p = parent_u[u]
            e = self.local[u]
            if e.edge_type is EdgeType.CU:
                if p in parent_c:
                    chains.append((u, p, parent_c[p]))
            else:
                direct.append((u, p))
        h = Hierarchy(parent_u, parent_c, tuple(chains), tuple(direct))
        self._hierarchy = (self._version, h)
        return Hierarchy(dict(parent_u), dict(parent_c), h.chains_uco, h.direct_uo)
