"""The mapper's explicit state, the per-frame input it consumes, and the decision records it emits.

Every algorithm module of :mod:`fslam.map` is a set of functions over a :class:`MapState` and a
:class:`FrameInput`; they write what a person might question into the :class:`FrameRecords` of the
frame, which the stage turns into log messages.
"""

from __future__ import annotations

from bisect import bisect_left
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fslam.map.config import MapConfig
from fslam.map.graph import EdgeStore
from fslam.map.nodes import FrameObs, KeyframePoses, NodeTrack
from fslam.map.posterior import LocalParentPosterior, RemotePairPosterior
from fslam.msgs import (
    AssociationBlock,
    AssociationRecord,
    CameraIntrinsics,
    EdgeEvent,
    GeomSource,
    LocalPosteriorUpdate,
    NodeEvent,
    OcuChain,
    RelationEvidence,
    RemoteEvidence,
    RemotePosteriorUpdate,
)

__all__ = ["BacklogEntry", "FrameInput", "FrameRecords", "MapState", "PairLedger", "RemoteTemplate"]


_LOW = (1 << 32) - 1  # a pending pair is code(a) << 32 | code(b)


class PairLedger(dict[tuple[str, str], int]):
    """Counts per unordered node pair (keys ``(a, b)`` with ``a < b``), indexed by node.

    A plain dict (insertion order, equality, ``repr``) that also knows each node's keys, so that a
    merge or a deletion rewrites one node's pairs without scanning the whole ledger. Keys are set with
    ``ledger[key] = n`` and removed with ``pop`` or ``del``; the other dict mutators are not used.

    Bumps are buffered: association adds a few thousand pairs per frame, mostly pairs it counted in
    the frames before, while the ledger is read only at keyframes (consolidation, deletions). A bump
    appends integer pair codes and turns the ledger into a :class:`_PendingLedger`, whose first read
    or write adds them in (the same counts, and the same insertion order of new keys, as one-by-one
    bumps) and turns it back; so reads of a ledger without pending bumps stay plain dict reads.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__()
        self._by_node: dict[str, set[tuple[str, str]]] = {}
        self._code: dict[str, int] = {}
        self._names: list[str] = []
        self._pend: list[np.ndarray] = []
        for k, v in dict(*args, **kwargs).items():
            self[k] = v

    # ---- the buffer -------------------------------------------------------------------------------
    def _code_of(self, node_id: str) -> int:
        d = self.__dict__
        code = d.setdefault("_code", {})
        c = code.get(node_id)
        if c is None:
            names = d.setdefault("_names", [])
            c = code[node_id] = len(names)
            names.append(node_id)
        return int(c)

    def codes(self, node_ids: list[str]) -> np.ndarray:
        """Integer codes of node ids (int64; new ids get the next codes)."""
        get = self.__dict__.setdefault("_code", {}).get
        out = list(map(get, node_ids))
        if None in out:
            out = [self._code_of(n) for n in node_ids]
        return np.array(out, dtype=np.int64)

    def _flush(self) -> None:
        pend = self.__dict__.get("_pend")
        if not pend:
            if type(self) is _PendingLedger:  # e.g. a copy made while bumps were pending
                self.__class__ = PairLedger
            return
        # tuple keys from bump, coded now in one pass; code arrays from bump_node as they are
        parts = [p if isinstance(p, np.ndarray) else self._pairs(p) for p in pend]
        pend.clear()  # in place: a copy of the state taken before this read holds the same list
        self.__class__ = PairLedger
        uniq, first, counts = np.unique(np.concatenate(parts), return_index=True, return_counts=True)
        order = np.argsort(first, kind="stable")  # new keys enter in the order of their first bump
        names = self.__dict__["_names"]
        by = self.__dict__.setdefault("_by_node", {})
        get, put = super().get, dict.__setitem__
        for k, c in zip(uniq[order].tolist(), counts[order].tolist(), strict=True):
            key = (names[k >> 32], names[k & _LOW])
            n = get(key)
            if n is None:
                by.setdefault(key[0], set()).add(key)
                by.setdefault(key[1], set()).add(key)
                put(self, key, c)
            else:
                put(self, key, n + c)

    def _pairs(self, keys: list[tuple[str, str]]) -> np.ndarray:
        c = self.codes([x for key in keys for x in key])
        return (c[0::2] << 32) | c[1::2]

    def bump(self, keys: list[tuple[str, str]]) -> None:
        """Add one to the count of each key (keys in ``(a, b)``, ``a < b`` form)."""
        if keys:
            self.__dict__.setdefault("_pend", []).append(list(keys))
            self.__class__ = _PendingLedger

    def bump_node(self, node_id: str, others: list[str], codes: np.ndarray | None = None) -> None:
        """Add one to the pair of ``node_id`` with each of ``others`` (sorted, distinct; itself skipped).

        ``codes`` are ``others``' :meth:`codes`, when the caller has them. The same counts as
        :meth:`bump` of those pairs in key order.
        """
        i = bisect_left(others, node_id)
        j = i + 1 if i < len(others) and others[i] == node_id else i
        c = self.codes(others) if codes is None else codes
        me = self._code_of(node_id)
        pend = self.__dict__.setdefault("_pend", [])
        if i:
            pend.append((c[:i] << 32) | me)
        if j < len(others):
            pend.append((me << 32) | c[j:])
        if pend:
            self.__class__ = _PendingLedger

    def __reduce_ex__(self, protocol: Any) -> Any:
        self._flush()  # pickle and copy see the counts and a plain ledger
        return super().__reduce_ex__(protocol)

    # ---- the dict, flushed first ------------------------------------------------------------------
    def __setitem__(self, key: tuple[str, str], value: int) -> None:
        self._flush()
        if not super().__contains__(key):
            by = self.__dict__.setdefault("_by_node", {})
            by.setdefault(key[0], set()).add(key)
            by.setdefault(key[1], set()).add(key)
        super().__setitem__(key, value)

    def _unindex(self, key: tuple[str, str]) -> None:
        by = self.__dict__.get("_by_node", {})
        for n in key:
            keys = by.get(n)
            if keys is not None:
                keys.discard(key)
                if not keys:
                    del by[n]

    def __delitem__(self, key: tuple[str, str]) -> None:
        self._flush()
        super().__delitem__(key)
        self._unindex(key)

    _MISSING: Any = object()

    def pop(self, key: tuple[str, str], default: Any = _MISSING) -> Any:  # type: ignore[override]
        """``dict.pop`` that keeps the node index."""
        self._flush()
        if super().__contains__(key):
            value = super().pop(key)
            self._unindex(key)
            return value
        if default is PairLedger._MISSING:
            raise KeyError(key)
        return default

    def keys_of(self, node_id: str) -> list[tuple[str, str]]:
        """The keys that name ``node_id``, in key order."""
        self._flush()
        return sorted(self.__dict__.get("_by_node", {}).get(node_id, ()))


class _PendingLedger(PairLedger):
    """A :class:`PairLedger` with pending bumps: every read adds them in first, and it becomes plain."""

    def __getitem__(self, key: tuple[str, str]) -> int:
        self._flush()
        return dict.__getitem__(self, key)

    def get(self, key: tuple[str, str], default: Any = None) -> Any:
        """``dict.get``."""
        self._flush()
        return dict.get(self, key, default)

    def __contains__(self, key: object) -> bool:
        self._flush()
        return dict.__contains__(self, key)

    def __iter__(self) -> Iterator[tuple[str, str]]:
        self._flush()
        return dict.__iter__(self)

    def __reversed__(self) -> Iterator[tuple[str, str]]:
        self._flush()
        return dict.__reversed__(self)

    def __len__(self) -> int:
        self._flush()
        return dict.__len__(self)

    def keys(self) -> Any:
        """``dict.keys``."""
        self._flush()
        return dict.keys(self)

    def values(self) -> Any:
        """``dict.values``."""
        self._flush()
        return dict.values(self)

    def items(self) -> Any:
        """``dict.items``."""
        self._flush()
        return dict.items(self)

    def copy(self) -> dict[tuple[str, str], int]:
        """``dict.copy``."""
        self._flush()
        return dict.copy(self)

    def __eq__(self, other: object) -> bool:
        self._flush()
        if isinstance(other, PairLedger):
            other._flush()
        return dict.__eq__(self, other)

    def __ne__(self, other: object) -> bool:
        eq = self.__eq__(other)
        return eq if eq is NotImplemented else not eq

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        self._flush()
        return dict.__repr__(self)


@dataclass
class FrameInput:
    """What the mapper sees for one frame.

    Attributes:
        frame: Frame index.
        stamp_ns: Source stamp.
        kf_id: Reference keyframe of the frame.
        new_kf_id: Keyframe the frame became (-1 when it is not a keyframe).
        T_world_cam: The frame's world pose under the current keyframe poses (or tracking-time poses
            when node stabilisation is off).
        camera: Intrinsics.
        observations: N_t with world geometry, in detection order.
        evidence: B_t.
        chains: O-C-U chains of the frame.
        remote: Remote 2D evidence.
        frame_result: The parsed LLM ``frame_result`` (present, remote candidates, atlas).
        scene_locked: The scene is locked.
    """

    frame: int
    stamp_ns: int
    kf_id: int
    new_kf_id: int
    T_world_cam: np.ndarray
    camera: CameraIntrinsics
    observations: list[FrameObs]
    evidence: tuple[RelationEvidence, ...]
    chains: tuple[OcuChain, ...]
    remote: tuple[RemoteEvidence, ...]
    frame_result: dict[str, Any]
    scene_locked: bool

    def by_det(self) -> dict[int, FrameObs]:
        """Observations by detection id."""
        return {int(o.obs.det_id): o for o in self.observations}  # type: ignore[attr-defined]


@dataclass
class BacklogEntry:
    """Unresolved 2D remote evidence (mapper.md §9.4)."""

    frame: int
    relation_key: str
    relation_text: str
    src_label: str
    dst_label: str
    src_node: str
    dst_node: str
    confidence: float
    from_det: int = -1
    to_det: int = -1


@dataclass
class RemoteTemplate:
    """A scene-level remote relation template (mapper.md §9.5)."""

    key: str
    src_label: str
    dst_label: str
    relation_text: str
    support: int
    last_seen_frame: int
    min_m: float
    max_m: float


@dataclass
class FrameRecords:
    """Decisions of one frame, turned into log messages by the stage."""

    assoc_blocks: list[AssociationBlock] = field(default_factory=list)
    assoc_records: list[AssociationRecord] = field(default_factory=list)
    node_events: list[NodeEvent] = field(default_factory=list)
    edge_events: list[EdgeEvent] = field(default_factory=list)
    local_updates: list[LocalPosteriorUpdate] = field(default_factory=list)
    remote_updates: list[RemotePosteriorUpdate] = field(default_factory=list)
    backlog_resolved: list[str] = field(default_factory=list)
    backlog_expired: int = 0


@dataclass
class MapState:
    """Everything the mapper knows.

    Attributes:
        cfg: The map config.
        nodes: Persistent nodes by id.
        poses: Keyframe poses (tracking-time and latest).
        edges: The persistent edge store.
        local_posteriors: Parent posterior per child node id.
        remote_posteriors: Pair posterior per relation key.
        competition: Child-competition counts per unordered node pair (the ledger, §5.7).
        parent_competition: Parent-competition counts per unordered node pair.
        backlog: Unresolved 2D remote evidence, per relation key.
        templates: Remote templates by key.
        relation_texts: (edge type, child label, parent label) → counts of relation texts.
        recent_obs: Ring of the last frames' (frame, {det_id: node_id}).
        frame_matches: This frame's det_id → node id.
        n_keyframes_committed: Keyframes committed so far.
        last_frame: Last frame processed.
        scene_locked: The scene lock was seen.
        assoc_index: Association's node-geometry index (a cache owned by :mod:`fslam.map.association`;
            it never changes a decision).
        local_children: The frame input and its matched U/C children with their candidate parents (a
            per-frame cache owned by :mod:`fslam.map.local_edges`).
        local_fresh: Per child with a local posterior, an upper bound of the newest frame among its
            support frames and stored evidence (an index kept by :mod:`fslam.map.local_edges`).
        local_live: The children whose ``local_fresh`` may still be within the TTL of the current frame.
        local_commits: Per child, the last decision of the stable commit and what could change it (an
            index owned by :mod:`fslam.map.local_edges`).
        label_index: Normalised label → node ids (an index owned by :mod:`fslam.map.remote`).
        snapshot_cache: The last snapshot's messages, reused where unchanged (owned by
            :mod:`fslam.map.readout`).
        template_pairs: The remote template candidate pairs kept across frames (owned by
            :mod:`fslam.map.remote`).
        cabinet: Cabinet groups and plane normals (owned by :mod:`fslam.map.cabinet`; None while
            ``map.cabinet`` is off).
        final_display: Display positions set by the final adjustments (owned by
            :mod:`fslam.map.final_adjust`; None while none is set).
    """

    cfg: MapConfig
    nodes: dict[str, NodeTrack] = field(default_factory=dict)
    poses: KeyframePoses = field(default_factory=KeyframePoses)
    edges: EdgeStore = field(default_factory=EdgeStore)
    local_posteriors: dict[str, LocalParentPosterior] = field(default_factory=dict)
    remote_posteriors: dict[str, RemotePairPosterior] = field(default_factory=dict)
    competition: PairLedger = field(default_factory=PairLedger)
    parent_competition: PairLedger = field(default_factory=PairLedger)
    backlog: dict[str, list[BacklogEntry]] = field(default_factory=dict)
    templates: dict[str, RemoteTemplate] = field(default_factory=dict)
    relation_texts: dict[tuple[str, str, str], dict[str, int]] = field(default_factory=dict)
    recent_obs: deque[tuple[int, dict[int, str]]] = field(default_factory=deque)
    frame_matches: dict[int, str] = field(default_factory=dict)
    n_keyframes_committed: int = 0
    last_frame: int = -1
    scene_locked: bool = False
    assoc_index: Any = None
    local_children: tuple[FrameInput, Any] | None = None
    local_fresh: dict[str, int] = field(default_factory=dict)
    local_live: set[str] = field(default_factory=set)
    local_commits: Any = None
    label_index: Any = None
    snapshot_cache: Any = None
    template_pairs: Any = None
    cabinet: Any = None
    final_display: Any = None

    def geom_source(self, node: NodeTrack) -> GeomSource:
        """A node's geometry source under the current poses and the config's assoc-ready rule (§4)."""
        a = self.cfg.anchor
        ready = node.candidate_assoc_ready(
            min_obs=a.assoc_ready_obs, min_points=a.assoc_ready_points, min_view=a.assoc_ready_view
        )
        return node.geom_source(self.poses, assoc_ready=ready)

    def sorted_nodes(self) -> list[NodeTrack]:
        """Nodes in id order (every iteration over nodes uses this order, for determinism)."""
        return [self.nodes[k] for k in sorted(self.nodes)]

    def note_competition(self, a: str, b: str, *, parent: bool = False) -> None:
        """Count one competition between two nodes."""
        if a == b:
            return
        key = (a, b) if a < b else (b, a)
        (self.parent_competition if parent else self.competition).bump([key])

    def relation_text(self, edge_type: str, child_label: str, parent_label: str) -> str:
        """The most frequent relation text for a label pair (ties broken lexically), or ''."""
        counts = self.relation_texts.get((edge_type, child_label, parent_label))
        if not counts:
            return ""
        if len(counts) == 1:
            return next(iter(counts))
        # integer counts and distinct texts: a strict total order, so the minimum is sorted()'s first
        return min(counts.items(), key=lambda kv: (-kv[1], kv[0]))[0]
