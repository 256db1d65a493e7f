"""The persistent functional graph's edges: one local parent per child, remote edges, TTL, hierarchy.

Local edges point child → parent (fslam's convention, :mod:`fslam.graph.model`); the reference stores
them parent → child (mapper.md §8.1). The internal hierarchy is O-C-U; :mod:`fslam.map.readout`
collapses it to O-U for evaluation.
"""

from __future__ import annotations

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


class EdgeStore:
    """Local edges keyed by child (one parent per child) and remote edges keyed by endpoints and text."""

    def __init__(self) -> None:
        self.local: dict[str, PersistentEdge] = {}
        self.remote: dict[str, PersistentEdge] = {}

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
            merged = _merge(old, edge)
            self.local[edge.src] = merged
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
            self.local[edge.src] = _merge(old, edge)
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
        merged = _merge(old, edge)
        self.remote[key] = merged
        return UpsertResult("merged", merged, old)

    def prune_ttl(self, frame: int, ttl_frames: int) -> list[PersistentEdge]:
        """Drop tentative TTL edges whose last evidence is older than ``ttl_frames``; returns them."""
        gone = []
        for table in (self.local, self.remote):
            for k in sorted(table):
                e = table[k]
                if (
                    e.status is EdgeStatus.TENTATIVE
                    and e.retention is EdgeRetention.TTL
                    and e.last_seen_frame < frame - ttl_frames
                ):
                    gone.append(e)
                    del table[k]
        return gone

    def remove_node(self, node_id: str) -> list[PersistentEdge]:
        """Remove every edge touching a node; returns them."""
        gone = []
        for table in (self.local, self.remote):
            for k in sorted(table):
                e = table[k]
                if node_id in (e.src, e.dst):
                    gone.append(e)
                    del table[k]
        return gone

    def rewire(self, loser: str, survivor: str) -> list[PersistentEdge]:
        """Point every edge of ``loser`` at ``survivor``; the stronger edge wins a clash, self-loops drop.

        Returns the edges that disappeared.
        """
        gone = []
        moved = []
        for table in (self.local, self.remote):
            for k in sorted(table):
                e = table[k]
                if loser in (e.src, e.dst):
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

    def edges(self) -> list[PersistentEdge]:
        """Every edge, local then remote, in key order."""
        return [self.local[k] for k in sorted(self.local)] + [self.remote[k] for k in sorted(self.remote)]

    def children_of(self, parent_id: str) -> list[PersistentEdge]:
        """Local edges whose parent is ``parent_id``."""
        return [self.local[k] for k in sorted(self.local) if self.local[k].dst == parent_id]

    def hierarchy(self) -> Hierarchy:
        """The O-C-U hierarchy of the local edges."""
        parent_u: dict[str, str] = {}
        parent_c: dict[str, str] = {}
        for k in sorted(self.local):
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
        return Hierarchy(parent_u, parent_c, tuple(chains), tuple(direct))
