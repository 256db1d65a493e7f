"""Temporal posteriors: a child's local parent posterior (paper Eqs. 4–5) and a remote pair posterior.

Both accumulate per-frame support into r_t = Σ_s decay^(t−s) u_s (the paper's plain sum with
``decay = 1``; the reference decays by 0.95 per update, mapper.md §16.2), rank the candidates, and keep a
short top-1 history. Stability is "sufficient multi-frame support and consistent recent best
selections", made concrete as in the reference (mapper.md §7.3, §9.2).
"""

from __future__ import annotations

import itertools
from collections import deque
from collections.abc import Hashable, Mapping
from dataclasses import dataclass, field
from typing import Generic, TypeVar

__all__ = ["LocalParentPosterior", "PosteriorCore", "RemotePairPosterior"]

K = TypeVar("K", bound=Hashable)

_PRUNE = 1e-6


@dataclass
class PosteriorCore(Generic[K]):
    """Decayed accumulation, ranking and top-1 history over candidate keys."""

    history_size: int = 6
    window_by_updates: bool = False
    scores: dict[K, float] = field(default_factory=dict)
    support_frames: dict[K, list[int]] = field(default_factory=dict)
    history: deque[K | None] = field(default_factory=deque)
    history_frames: deque[int] = field(default_factory=deque)
    top1: K | None = None
    top2: K | None = None
    margin: float = 0.0
    latest_margin: float = 0.0
    last_u: dict[K, float] = field(default_factory=dict)
    last_update_frame: int = -1
    #: Bumped by every re-rank, so a reader can tell that the core may have changed.
    version: int = field(default=0, compare=False, repr=False)

    def accumulate(self, frame: int, u: Mapping[K, float], decay: float) -> None:
        """One update: latest margin from ``u``, decay, add ``u``, re-rank, push the history."""
        vals = sorted(u.values(), reverse=True)
        self.latest_margin = (vals[0] - vals[1]) if len(vals) > 1 else (vals[0] if vals else 0.0)
        if decay != 1.0:
            for k in list(self.scores):
                self.scores[k] *= decay
                if self.scores[k] < _PRUNE:
                    del self.scores[k]
                    self.support_frames.pop(k, None)
        for k in sorted(u, key=repr):
            self.scores[k] = self.scores.get(k, 0.0) + float(u[k])
            sf = self.support_frames.setdefault(k, [])
            if not sf or sf[-1] != frame:
                sf.append(frame)
        self.last_u = dict(u)
        self.last_update_frame = frame
        self.rank()
        self.history.append(self.top1)
        self.history_frames.append(frame)
        while len(self.history) > self.history_size:
            self.history.popleft()
            self.history_frames.popleft()

    def rank(self) -> None:
        """Recompute top1, top2 and the margin (ties broken by key order for determinism)."""
        self.version += 1
        ranked = sorted(self.scores.items(), key=lambda kv: (-kv[1], repr(kv[0])))
        self.top1 = ranked[0][0] if ranked else None
        self.top2 = ranked[1][0] if len(ranked) > 1 else None
        s1 = ranked[0][1] if ranked else 0.0
        s2 = ranked[1][1] if len(ranked) > 1 else 0.0
        self.margin = s1 - s2

    def support(self, key: K) -> int:
        """Distinct support frames of a candidate."""
        return len(self.support_frames.get(key, ()))

    def recent_support(self, key: K, window: int) -> int:
        """Support frames within the last ``window`` frame indices up to the last update (inclusive).

        With ``window_by_updates`` the window is the last ``window`` updates instead (the frames of the
        history), for a posterior updated on keyframes only (mapper.md §17.2).
        """
        if self.window_by_updates:
            frames = list(self.history_frames)[-window:]
            lo = frames[0] if frames else self.last_update_frame
        else:
            lo = self.last_update_frame - window + 1
        return sum(1 for f in self.support_frames.get(key, ()) if f >= lo)

    def switches(self, last: int) -> int:
        """Top-1 changes among the last ``last`` non-None history entries."""
        seq = [h for h in self.history if h is not None][-last:]
        return sum(1 for a, b in itertools.pairwise(seq) if a != b)

    def last_same(self, n: int) -> bool:
        """The last ``n`` history entries are the same non-None key."""
        if len(self.history) < n:
            return False
        tail = list(self.history)[-n:]
        return tail[0] is not None and all(h == tail[0] for h in tail)

    def drop(self, key: K) -> None:
        """Forget a candidate (nothing happens when the core does not know it)."""
        known = key in self.scores or key in self.support_frames or key in self.last_u
        if not known and all(h != key for h in self.history):
            return
        self.scores.pop(key, None)
        self.support_frames.pop(key, None)
        self.last_u.pop(key, None)
        self.history = deque((None if h == key else h) for h in self.history)
        self.rank()

    def rename(self, old: K, new: K) -> None:
        """Merge candidate ``old`` into ``new`` (scores add, frames union)."""
        if old not in self.scores and old not in self.support_frames:
            return
        self.scores[new] = self.scores.get(new, 0.0) + self.scores.pop(old, 0.0)
        frames = set(self.support_frames.pop(old, [])) | set(self.support_frames.get(new, []))
        self.support_frames[new] = sorted(frames)
        if old in self.last_u:
            self.last_u[new] = max(self.last_u.get(new, 0.0), self.last_u.pop(old))
        self.history = deque((new if h == old else h) for h in self.history)
        self.rank()


@dataclass
class LocalParentPosterior:
    """The posterior over parents of one child node (mapper.md §7.3).

    Attributes:
        child_id: The child node.
        core: Accumulated support per parent node id.
        stable_parent: The sticky stable parent ("" when none).
        stable_source: ``preferred`` or ``fallback``.
        stable_since_kf: Keyframe at which the stable parent was last committed.
        stable_now: The stability test passed at the last update.
        ambiguity: Consecutive unstable updates with a runner-up.
        fallback: Parent ids that came from fallback candidates.
        owner_mode: The child's owner mode at its last update (``prefer_carrier``, ``prefer_object``, '').
        last_evidence: Per parent, the latest frame evidence that entered the posterior (written and
            read by :mod:`fslam.map.local_edges`; opaque here).
    """

    child_id: str
    core: PosteriorCore[str] = field(default_factory=PosteriorCore)
    stable_parent: str = ""
    stable_source: str = ""
    stable_since_kf: int = -1
    stable_now: bool = False
    ambiguity: int = 0
    fallback: set[str] = field(default_factory=set)
    owner_mode: str = ""
    last_evidence: dict[str, object] = field(default_factory=dict)
    #: Bumped by :meth:`update` and by a :meth:`drop_parent` that changes something.
    version: int = field(default=0, compare=False, repr=False)

    def update(
        self,
        frame: int,
        u: Mapping[str, float],
        *,
        decay: float,
        min_support: int,
        recent_frames: int,
        stable_margin: float,
        latest_margin_div: float,
        max_switches: int,
    ) -> None:
        """Accumulate this frame's support and re-evaluate stability (mapper.md §7.3 steps 1–8)."""
        self.version += 1
        c = self.core
        c.accumulate(frame, u, decay)
        top = c.top1
        stable = (
            top is not None
            and c.support(top) >= min_support
            and c.recent_support(top, recent_frames) >= recent_frames
            and c.margin >= stable_margin
            and (c.top2 is None or c.latest_margin >= stable_margin / latest_margin_div)
            and c.switches(4) <= max_switches
            and c.last_same(recent_frames)
        )
        self.stable_now = bool(stable)
        if not stable and c.top2 is not None:
            self.ambiguity += 1
        else:
            self.ambiguity = 0
        if stable and top is not None:
            if top != self.stable_parent:
                self.stable_since_kf = -1
            self.stable_parent = top
            self.stable_source = "fallback" if top in self.fallback else "preferred"

    def unresolved(self, *, margin: float, frames: int) -> bool:
        """No stable parent, two candidates, a small effective margin, and a long ambiguity."""
        c = self.core
        if self.stable_parent or c.top1 is None or c.top2 is None:
            return False
        eff = c.latest_margin if c.top2 is not None else c.margin
        return eff <= margin and self.ambiguity >= frames

    def commit_ready(self, *, margin: float, frames: int) -> bool:
        """The stable parent is top1, the posterior is not unresolved, and stability holds."""
        return (
            bool(self.stable_parent)
            and self.stable_parent == self.core.top1
            and self.stable_now
            and not self.unresolved(margin=margin, frames=frames)
        )

    def drop_parent(self, parent_id: str) -> None:
        """Forget a parent (deleted or disallowed)."""
        if parent_id in self.fallback or self.stable_parent == parent_id:
            self.version += 1
        self.core.drop(parent_id)
        self.fallback.discard(parent_id)
        if self.stable_parent == parent_id:
            self.stable_parent = ""
            self.stable_source = ""


@dataclass
class RemotePairPosterior:
    """The posterior over (source node, target node) pairs of one label-level remote relation (§9.2).

    ``origins`` holds, per pair, the edge id derived from the evidence that first supported it;
    ``priors`` the template prior already added to the pair's score (:mod:`fslam.map.remote`).
    """

    relation_key: str
    relation_text: str
    src_label: str
    dst_label: str
    core: PosteriorCore[tuple[str, str]] = field(default_factory=PosteriorCore)
    stable_pair: tuple[str, str] | None = None
    ambiguity: int = 0
    best_view_frames: deque[int] = field(default_factory=lambda: deque(maxlen=5))
    origins: dict[tuple[str, str], str] = field(default_factory=dict)
    priors: dict[tuple[str, str], float] = field(default_factory=dict)

    def update(
        self,
        frame: int,
        omega: Mapping[tuple[str, str], float],
        *,
        decay: float,
        min_support: int,
        stable_margin: float,
        max_switches: int,
    ) -> None:
        """Accumulate this frame's ω and re-evaluate stability."""
        c = self.core
        c.accumulate(frame, omega, decay)
        if omega:
            self.best_view_frames.append(frame)
        if c.top2 is not None and c.margin < stable_margin:
            self.ambiguity += 1
        top = c.top1
        stable = (
            top is not None
            and c.support(top) >= min_support
            and c.margin >= stable_margin
            and c.switches(c.history_size) <= max_switches
        )
        if stable:
            self.stable_pair = top

    def inject(self, frame: int, pair: tuple[str, str], score: float) -> None:
        """Add backlog evidence at its original frame, without decay, then re-rank (mapper.md §9.4)."""
        c = self.core
        c.scores[pair] = c.scores.get(pair, 0.0) + float(score)
        sf = c.support_frames.setdefault(pair, [])
        if frame not in sf:
            sf.append(frame)
            sf.sort()
        c.rank()
