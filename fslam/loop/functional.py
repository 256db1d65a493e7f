"""Object-topology and functional-topology loop candidates from keyframe graphlet signatures.

The paper's functional-topology-assisted loop closure (§3.4 and the supplementary material; the
reference's ``retrieve_object_topology_candidates`` / ``retrieve_functionalized_topology_candidates``,
mapper.md §13.3–13.4). A keyframe's signature Γ_k is the set of its graphlets (``/map/signature``: each
eligible node with its two nearest neighbours); only the first ``compare_graphlets`` of each keyframe,
in signature order, are compared. For graphlets ``g`` (query) and ``h`` (candidate):

* χ(v, u) = 1 if ``v`` and ``u`` are the same persistent node, or have the same role and the same
  non-empty label; else 0;
* S_sem(g, h) = max over the 3! correspondences σ of (1/3) Σ_a χ(v_a, u_σ(a));
* S_shape(g, h) = 1 / (1 + ‖η(g) − η(h)‖₁), η the sorted side lengths over the perimeter;
* w(g, h) = S_sem · S_shape, and h_g = argmax_h w(g, h);
* S_G(k, k') = (1/|Γ_k|) Σ_g w(g, h_g);
* ψ(g, h_g) = the fraction of the query's functional edges inside ``g`` (child → parent, typed) whose
  endpoints, mapped by σ, are an edge of the same type and direction in ``h_g``;
* S_F = Σ_g w ψ / Σ_g w over the graphlets with at least one functional edge (0 when there are none);
* S_FT = S_G (1 + S_F).

A keyframe is an object-topology candidate when S_G > τ_G and a functional-topology candidate when
S_FT > τ_FT; each stream keeps its top-K (ties: lower keyframe id), among keyframes at least
``min_gap_kf`` ids from the query. Where the paper leaves a choice open, σ maximises S_sem and then the
number of preserved edges, and h_g maximises w and then ψ, then the lower index; both rules are
independent of node and graphlet order.

**Inverted index.** A keyframe is scored only if it shares a key with the query. Each graphlet node has
up to two key components, its (role, label) type and its node id; a level-L key of a graphlet is the
sorted multiset of the components of L of its nodes (one component per node). Two graphlets share a
level-L key exactly when S_sem ≥ L/3, so the index gives every keyframe's best S_sem per query
graphlet without scoring it, hence the bound S_G ≤ mean_g max_h S_sem(g, h) (and S_FT ≤ 2 S_G, or
S_G when the query has no functional edge). Keyframes are scored in decreasing bound order, level 3
keys first, and the scan stops once no unscored keyframe's bound can reach the current K-th best score
of either stream: the result equals an exhaustive scan (``query(..., exhaustive=True)``), while the cost
of a query follows the keyframes that share whole graphlets with it, not the number of keyframes.

Everything is deterministic: no randomness, ties broken by index.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fslam.config import check_range, setting
from fslam.loop.errors import LoopError
from fslam.msgs import EdgeType, Role

__all__ = [
    "FunctionalLoopConfig",
    "GraphletScore",
    "SignatureEdgeLike",
    "SignatureLike",
    "TopologyIndex",
    "TopologyQuery",
    "TopologyScore",
    "pair_scores",
]

#: The 3! correspondences σ of a graphlet's nodes (σ[a] = the candidate position of query node a).
PERMUTATIONS: tuple[tuple[int, int, int], ...] = (
    (0, 1, 2),
    (0, 2, 1),
    (1, 0, 2),
    (1, 2, 0),
    (2, 0, 1),
    (2, 1, 0),
)
_PERMS = np.array(PERMUTATIONS, dtype=np.intp)
_EDGE_CODE = {t: i + 1 for i, t in enumerate(EdgeType)}
# Keyframes scored per vectorised batch: the first batch is small (it sets the top-K bar the bounds are
# tested against), later ones double. Speed only: results do not depend on it.
_BATCH_FIRST = 8
_BATCH_MAX = 256
_EPS = 1e-9  # margin of the bound tests (scores are sums of a few dozen floats)


@dataclass(frozen=True)
class FunctionalLoopConfig:
    """Object- and functional-topology loop candidates (section ``loop.functional``)."""

    enabled: bool = setting(
        False,
        "Propose object-/functional-topology candidates from /map/signature (off until its benchmark lands).",
    )
    object_topology: bool = setting(True, "Propose object-topology candidates (score S_G).")
    functional_topology: bool = setting(True, "Propose functional-topology candidates (score S_FT).")
    tau_g: float = setting(0.0, "τ_G: an object-topology candidate needs S_G > τ_G (reference: 0).")
    tau_ft: float = setting(0.0, "τ_FT: a functional-topology candidate needs S_FT > τ_FT (reference: 0).")
    top_k: int = setting(3, "Candidates kept per score (top-K of S_G and of S_FT).")
    min_gap_kf: int = setting(10, "Candidates are at least this many keyframe ids from the query.")
    compare_graphlets: int = setting(
        24, "Graphlets of each keyframe compared (the first, in signature order)."
    )
    exhaustive: bool = setting(False, "Score every stored keyframe instead of using the index (for checks).")
    verify_top_k_object_topology: int = setting(3, "Object-topology candidates verified per keyframe.")
    verify_top_k_functional_topology: int = setting(
        3, "Functional-topology candidates verified per keyframe."
    )
    skip_visual: bool = setting(
        False, "Reference: rank the topology streams among keyframes that are not visual candidates."
    )
    deficit_gate: bool = setting(
        False, "Reference deficit gate: no topology retrieval when a verified visual loop is long-range."
    )
    deficit_min_gap_kf: int = setting(
        15, "Deficit gate: a visual loop this many keyframes away is long-range."
    )
    audition: bool = setting(False, "Reference audition: keep only the best-utility verified supplements.")
    audition_max_per_kf: int = setting(1, "Audition: supplement loops kept per keyframe.")
    audition_min_match_frac: float = setting(0.08, "Audition: verification match fraction needed.")
    audition_min_utility: float = setting(0.35, "Audition: utility needed.")
    audition_w_geometry: float = setting(0.45, "Audition: weight of the geometry term.")
    audition_w_semantic: float = setting(
        0.25, "Audition: weight of the semantic term (the best stream score)."
    )
    audition_w_temporal: float = setting(0.20, "Audition: weight of the temporal term.")
    audition_w_novelty: float = setting(0.10, "Audition: weight of the novelty term.")
    audition_geometry_offset: float = setting(
        0.05, "Audition: geometry = clamp((match_frac − offset) / span)."
    )
    audition_geometry_span: float = setting(0.15, "Audition: span of the geometry term.")
    audition_temporal_span_kf: float = setting(50.0, "Audition: temporal = clamp(gap / span) (keyframes).")
    audition_novelty_functional_topology: float = setting(
        1.0, "Audition: novelty of a functional-topology pair."
    )
    audition_novelty_object_topology: float = setting(0.85, "Audition: novelty of an object-topology pair.")

    def __post_init__(self) -> None:
        check_range("loop.functional.tau_g", self.tau_g, lo=0.0)
        check_range("loop.functional.tau_ft", self.tau_ft, lo=0.0)
        check_range("loop.functional.top_k", self.top_k, lo=1)
        check_range("loop.functional.min_gap_kf", self.min_gap_kf, lo=1)
        check_range("loop.functional.compare_graphlets", self.compare_graphlets, lo=1)
        check_range("loop.functional.verify_top_k_object_topology", self.verify_top_k_object_topology, lo=0)
        check_range(
            "loop.functional.verify_top_k_functional_topology", self.verify_top_k_functional_topology, lo=0
        )
        check_range("loop.functional.deficit_min_gap_kf", self.deficit_min_gap_kf, lo=0)
        check_range("loop.functional.audition_max_per_kf", self.audition_max_per_kf, lo=0)
        check_range("loop.functional.audition_geometry_span", self.audition_geometry_span, lo=1e-9)
        check_range("loop.functional.audition_temporal_span_kf", self.audition_temporal_span_kf, lo=1e-9)


class SignatureEdgeLike(Protocol):
    """A functional edge of a signature, child → parent (:class:`fslam.msgs.SignatureEdge`)."""

    @property
    def child(self) -> int: ...
    @property
    def parent(self) -> int: ...
    @property
    def edge_type(self) -> EdgeType: ...


class SignatureLike(Protocol):
    """What retrieval needs of a keyframe signature (satisfied by :class:`fslam.msgs.KeyframeSignature`)."""

    @property
    def kf_id(self) -> int: ...
    @property
    def node_ids(self) -> tuple[str, ...]: ...
    @property
    def labels(self) -> tuple[str, ...]: ...
    @property
    def roles(self) -> tuple[Role, ...]: ...
    @property
    def edges(self) -> Sequence[SignatureEdgeLike]: ...
    @property
    def graphlets(self) -> np.ndarray: ...
    @property
    def shapes(self) -> np.ndarray: ...


@dataclass(frozen=True, eq=False)
class GraphletScore:
    """The best match ``h_g`` of a query graphlet ``g`` in a candidate keyframe.

    Attributes:
        query_graphlet: Index of ``g`` in the query signature.
        match_graphlet: Index of ``h_g`` in the candidate signature (-1 when the candidate has none).
        correspondence: σ: for each node position of ``g``, the matched node position of ``h_g``.
        query_nodes: Node ids of ``g``.
        match_nodes: The node of ``h_g`` matched to each node of ``g`` (empty when there is no ``h_g``).
        w: w(g, h_g).
        s_sem: S_sem(g, h_g).
        s_shape: S_shape(g, h_g).
        n_edges: |E_g|, the query's functional edges inside ``g``.
        n_preserved: Edges of E_g preserved by ``h_g`` under σ.
    """

    query_graphlet: int
    match_graphlet: int
    correspondence: tuple[int, int, int]
    query_nodes: tuple[str, ...]
    match_nodes: tuple[str, ...]
    w: float
    s_sem: float
    s_shape: float
    n_edges: int
    n_preserved: int

    @property
    def psi(self) -> float:
        """ψ(g, h_g) (NaN when ``g`` has no functional edge)."""
        return self.n_preserved / self.n_edges if self.n_edges else math.nan


@dataclass(frozen=True, eq=False)
class TopologyScore:
    """S_G, S_F and S_FT of a (query, candidate) keyframe pair and the per-graphlet matches behind them.

    Attributes:
        kf_id: Candidate keyframe.
        s_g: S_G.
        s_f: S_F.
        s_ft: S_FT = S_G (1 + S_F).
        matches: One :class:`GraphletScore` per compared query graphlet, in order.
    """

    kf_id: int
    s_g: float
    s_f: float
    s_ft: float
    matches: tuple[GraphletScore, ...]


@dataclass(frozen=True, eq=False)
class TopologyQuery:
    """Result of one retrieval.

    Attributes:
        query_kf: Query keyframe.
        object_topology: Candidates with S_G > τ_G, best first (at most top_k; empty when the stream is off).
        functional_topology: Candidates with S_FT > τ_FT, best first.
        n_query_graphlets: Query graphlets compared.
        n_keyframes: Keyframes in the index.
        n_scored: Keyframes whose scores were computed.
    """

    query_kf: int
    object_topology: tuple[TopologyScore, ...]
    functional_topology: tuple[TopologyScore, ...]
    n_query_graphlets: int
    n_keyframes: int
    n_scored: int


# ---------------------------------------------------------------------------------------------- parsing


@dataclass(frozen=True, eq=False)
class _Graphlets:
    """The compared graphlets of one signature, as the scoring needs them."""

    kf_id: int
    nodes: tuple[tuple[str, str, str], ...]  # node ids per graphlet, signature order
    types: list[tuple[tuple[Role, str] | None, ...]]  # (role, label) per node, None for an empty label
    shapes: np.ndarray  # G×3
    edges: list[dict[tuple[int, int], EdgeType]]  # per graphlet: (child pos, parent pos) → type


def _parse(sig: SignatureLike, limit: int) -> _Graphlets:
    kf = int(sig.kf_id)
    n = len(sig.node_ids)
    if len(sig.labels) != n or len(sig.roles) != n:
        raise LoopError(
            f"functional loop: signature of keyframe {kf} has {n} nodes but {len(sig.labels)} labels "
            f"and {len(sig.roles)} roles"
        )
    tri = np.asarray(sig.graphlets)
    shp = np.asarray(sig.shapes, dtype=np.float64)
    if tri.ndim != 2 or tri.shape[1:] != (3,) or shp.shape != tri.shape:
        raise LoopError(
            f"functional loop: signature of keyframe {kf} has graphlets {tri.shape} and shapes {shp.shape} "
            "(both must be G×3)"
        )
    if len(tri) and (tri.min() < 0 or tri.max() >= n):
        raise LoopError(
            f"functional loop: signature of keyframe {kf} has a graphlet index outside its {n} nodes"
        )
    if not np.isfinite(shp).all():
        raise LoopError(f"functional loop: signature of keyframe {kf} has a non-finite graphlet shape")
    tri = tri[:limit]
    edge_of: dict[tuple[int, int], EdgeType] = {}
    for e in sig.edges:
        if not (0 <= e.child < n and 0 <= e.parent < n):
            raise LoopError(f"functional loop: signature of keyframe {kf} has an edge outside its {n} nodes")
        edge_of[(int(e.child), int(e.parent))] = e.edge_type
    ids = sig.node_ids
    types = [(r, lab) if lab else None for r, lab in zip(sig.roles, sig.labels, strict=True)]
    nodes: list[tuple[str, str, str]] = []
    gtypes: list[tuple[tuple[Role, str] | None, ...]] = []
    gedges: list[dict[tuple[int, int], EdgeType]] = []
    for row in tri.tolist():
        nodes.append((ids[row[0]], ids[row[1]], ids[row[2]]))
        gtypes.append(tuple(types[i] for i in row))
        local: dict[tuple[int, int], EdgeType] = {}
        for a in range(3):
            for b in range(3):
                t = edge_of.get((row[a], row[b])) if a != b else None
                if t is not None:
                    local[(a, b)] = t
        gedges.append(local)
    return _Graphlets(kf, tuple(nodes), gtypes, shp[:limit].copy(), gedges)


# ---------------------------------------------------------------------------------- reference scoring


def pair_scores(
    query: SignatureLike, candidate: SignatureLike, *, compare_graphlets: int = 24
) -> TopologyScore:
    """S_G, S_F and S_FT of a keyframe pair, computed directly from the definitions (no index).

    This is the plain statement of the equations (one graphlet pair and one correspondence at a time);
    :class:`TopologyIndex` computes the same numbers vectorised.

    Args:
        query: Signature of the query keyframe k.
        candidate: Signature of the candidate keyframe k'.
        compare_graphlets: Graphlets of each keyframe compared (the first ones).

    Raises:
        LoopError: A malformed signature.
    """
    q = _parse(query, compare_graphlets)
    c = _parse(candidate, compare_graphlets)
    matches: list[GraphletScore] = []
    for gi, g_nodes in enumerate(q.nodes):
        g_types = q.types[gi]
        g_edges = q.edges[gi]
        best: tuple[float, float] | None = None  # (w, psi) of the best h so far
        best_match = GraphletScore(gi, -1, (0, 1, 2), g_nodes, (), 0.0, 0.0, 0.0, len(g_edges), 0)
        for hi, h_nodes in enumerate(c.nodes):
            h_types = c.types[hi]
            h_edges = c.edges[hi]
            best_perm: tuple[int, int, int] = PERMUTATIONS[0]
            best_key = (-1, -1)
            for perm in PERMUTATIONS:
                n_compat = 0
                for a in range(3):
                    v_id, u_id = g_nodes[a], h_nodes[perm[a]]
                    v_t, u_t = g_types[a], h_types[perm[a]]
                    if v_id == u_id or (v_t is not None and v_t == u_t):
                        n_compat += 1
                n_pres = sum(1 for (a, b), t in g_edges.items() if h_edges.get((perm[a], perm[b])) == t)
                if (n_compat, n_pres) > best_key:
                    best_key, best_perm = (n_compat, n_pres), perm
            s_sem = best_key[0] / 3
            l1 = sum(abs(float(x) - float(y)) for x, y in zip(q.shapes[gi], c.shapes[hi], strict=True))
            s_shape = 1.0 / (1.0 + l1)
            w = s_sem * s_shape
            psi = best_key[1] / len(g_edges) if g_edges else 0.0
            if best is None or (w, psi) > best:
                best = (w, psi)
                matched = tuple(h_nodes[best_perm[a]] for a in range(3))
                best_match = GraphletScore(
                    gi, hi, best_perm, g_nodes, matched, w, s_sem, s_shape, len(g_edges), best_key[1]
                )
        matches.append(best_match)
    n_q = len(q.nodes)
    s_g = sum(m.w for m in matches) / n_q if n_q else 0.0
    den = sum(m.w for m in matches if m.n_edges)
    num = sum(m.w * (m.n_preserved / m.n_edges) for m in matches if m.n_edges)
    s_f = num / den if den > 0 else 0.0
    return TopologyScore(int(candidate.kf_id), s_g, s_f, s_g * (1.0 + s_f), tuple(matches))


# ------------------------------------------------------------------------------------------------ index


class _IntArray:
    """An append-only int64 array with amortised O(1) append and O(1) views."""

    __slots__ = ("data", "size")

    def __init__(self) -> None:
        self.data = np.empty(8, dtype=np.int64)
        self.size = 0

    def append(self, x: int) -> None:
        if self.size == len(self.data):
            self.data = np.concatenate([self.data, np.empty(len(self.data), dtype=np.int64)])
        self.data[self.size] = x
        self.size += 1

    def view(self) -> np.ndarray:
        return self.data[: self.size]


@dataclass(frozen=True, eq=False)
class _Query:
    """The query's compared graphlets as arrays."""

    g: _Graphlets
    T: np.ndarray  # G×3 int32 type codes (-1: no type, or a type no stored keyframe has)
    N: np.ndarray  # G×3 int32 node codes (-1: a node no stored keyframe has)
    S: np.ndarray  # G×3 shapes
    n_edges: np.ndarray  # G int: functional edges inside each graphlet
    n_edges_1: np.ndarray  # G float: max(1, n_edges)
    has_edges: bool
    e9: np.ndarray  # G×6×E: 3 σ(child) + σ(parent) of each edge under each correspondence (padding 0)
    et: np.ndarray  # G×1×E×1 edge codes (-1 = padding, never equal to a stored code)
    keys: tuple[tuple[list[tuple[int, ...]], ...], ...]  # per level (3, 2, 1), per graphlet, its keys


def _components(t: int, n: int) -> tuple[int, ...]:
    """Key components of a node: its type (even codes; none for -1) and its id (odd codes; none for -1)."""
    return tuple(c for c, ok in ((2 * t, t >= 0), (2 * n + 1, n >= 0)) if ok)


def _graphlet_keys(T: Sequence[int], N: Sequence[int]) -> tuple[list[tuple[int, ...]], ...]:
    """Level-3, level-2 and level-1 keys of a graphlet (sorted component multisets)."""
    comps = [_components(int(T[a]), int(N[a])) for a in range(3)]
    out: list[list[tuple[int, ...]]] = []
    for level in (3, 2, 1):
        keys: set[tuple[int, ...]] = set()
        for subset in itertools.combinations(range(3), level):
            for choice in itertools.product(*(comps[a] for a in subset)):
                keys.add(tuple(sorted(choice)))
        out.append(sorted(keys))
    return tuple(out)


class TopologyIndex:
    """Keyframe signatures with an inverted index over graphlet keys (see the module docstring).

    Args:
        config: Retrieval settings (``enabled`` and the verification and audition fields are the loop
            stage's business and are ignored here).
    """

    def __init__(self, config: FunctionalLoopConfig | None = None) -> None:
        self.config = config if config is not None else FunctionalLoopConfig()
        C = self.config.compare_graphlets
        self._C = C
        self._ids: list[int] = []
        self._pos: dict[int, int] = {}
        self._kf = _IntArray()
        self._cap = 16
        self._T = np.full((self._cap, C, 3), -1, dtype=np.int32)
        self._N = np.full((self._cap, C, 3), -2, dtype=np.int32)
        self._S = np.zeros((self._cap, C, 3), dtype=np.float64)
        self._E = np.zeros((self._cap, C, 3, 3), dtype=np.int8)
        self._ng = np.zeros(self._cap, dtype=np.int64)
        self._nodes: list[tuple[tuple[str, str, str], ...]] = []
        self._type_code: dict[tuple[Role, str], int] = {}
        self._node_code: dict[str, int] = {}
        self._postings: dict[tuple[int, ...], _IntArray] = {}

    # ------------------------------------------------------------------ state

    @property
    def kf_ids(self) -> tuple[int, ...]:
        """Keyframes in the index, in insertion order."""
        return tuple(self._ids)

    def __len__(self) -> int:
        return len(self._ids)

    # ------------------------------------------------------------------ add / query

    def add(self, signature: SignatureLike) -> None:
        """Store a keyframe's signature.

        Raises:
            LoopError: Duplicate keyframe or malformed signature.
        """
        kf = int(signature.kf_id)
        if kf in self._pos:
            raise LoopError(f"functional loop: keyframe {kf} added twice")
        g = _parse(signature, self._C)
        p = len(self._ids)
        if p == self._cap:
            self._grow()
        G = len(g.nodes)
        for j in range(G):
            for a in range(3):
                t = g.types[j][a]
                self._T[p, j, a] = -1 if t is None else self._type_code.setdefault(t, len(self._type_code))
                self._N[p, j, a] = self._node_code.setdefault(g.nodes[j][a], len(self._node_code))
            for (a, b), et in g.edges[j].items():
                self._E[p, j, a, b] = _EDGE_CODE[et]
        self._S[p, :G] = g.shapes
        self._ng[p] = G
        keys: set[tuple[int, ...]] = set()
        for j in range(G):
            for level_keys in _graphlet_keys(self._T[p, j], self._N[p, j]):
                keys.update(level_keys)
        for key in keys:
            post = self._postings.get(key)
            if post is None:
                post = self._postings[key] = _IntArray()
            post.append(p)
        self._pos[kf] = p
        self._ids.append(kf)
        self._kf.append(kf)
        self._nodes.append(g.nodes)

    def query(
        self,
        signature: SignatureLike,
        *,
        exclude_kf_ids: Iterable[int] = (),
        exhaustive: bool | None = None,
    ) -> TopologyQuery:
        """Object- and functional-topology candidates for a query signature (which is not added).

        Args:
            signature: The query keyframe's signature.
            exclude_kf_ids: Keyframes that may not be candidates (besides those within ``min_gap_kf``).
            exhaustive: Score every stored keyframe (default: the config's ``exhaustive``).

        Raises:
            LoopError: Malformed signature.
        """
        cfg = self.config
        q = self._prepare(_parse(signature, self._C))
        G = len(q.g.nodes)
        n_kf = len(self._ids)
        want_g = cfg.object_topology
        want_ft = cfg.functional_topology
        if G == 0 or n_kf == 0 or not (want_g or want_ft):
            return TopologyQuery(q.g.kf_id, (), (), G, n_kf, 0)
        kf_arr = self._kf.view()
        allowed = np.abs(kf_arr - q.g.kf_id) >= cfg.min_gap_kf
        excl = [self._pos[int(e)] for e in exclude_kf_ids if int(e) in self._pos]
        if excl:
            allowed[np.asarray(excl, dtype=np.int64)] = False
        ft_factor = 2.0 if q.has_edges else 1.0  # S_FT = S_G (1 + S_F) with S_F ≤ 1 (0 without edges)
        scored: dict[int, tuple[float, float, float]] = {}
        best_g: list[tuple[float, int]] = []  # (−score, kf) of the best candidates passing τ
        best_ft: list[tuple[float, int]] = []

        def theta(best: list[tuple[float, int]]) -> float:
            return -best[cfg.top_k - 1][0] if len(best) >= cfg.top_k else -math.inf

        def worth(ub_g: np.ndarray) -> np.ndarray:
            """Which bounds could still enter the top-K of an enabled stream."""
            keep = np.zeros(len(ub_g), dtype=bool)
            if want_g:
                keep |= (ub_g > cfg.tau_g - _EPS) & (ub_g >= theta(best_g) - _EPS)
            if want_ft:
                ub_ft = ub_g * ft_factor
                keep |= (ub_ft > cfg.tau_ft - _EPS) & (ub_ft >= theta(best_ft) - _EPS)
            return keep

        def score(P: np.ndarray) -> None:
            s_g, s_f, s_ft, _ = self._score_batch(q, P)
            kfs = kf_arr[P].tolist()
            for p, kf, a, b, c in zip(
                P.tolist(), kfs, s_g.tolist(), s_f.tolist(), s_ft.tolist(), strict=True
            ):
                scored[p] = (a, b, c)
                if a > cfg.tau_g:
                    best_g.append((-a, kf))
                if c > cfg.tau_ft:
                    best_ft.append((-c, kf))
            best_g.sort()
            best_ft.sort()
            del best_g[cfg.top_k :], best_ft[cfg.top_k :]

        if exhaustive if exhaustive is not None else cfg.exhaustive:
            every = np.flatnonzero(allowed)
            for start in range(0, len(every), _BATCH_MAX):
                score(every[start : start + _BATCH_MAX])
        else:
            found_codes = np.zeros(0, dtype=np.int64)
            found_level = np.zeros(0, dtype=np.int64)
            batch = _BATCH_FIRST
            for li, level in enumerate((3, 2, 1)):
                arrays: list[np.ndarray] = []
                gids: list[int] = []
                for gi in range(G):
                    for key in q.keys[li][gi]:
                        post = self._postings.get(key)
                        if post is not None:
                            arrays.append(post.view())
                            gids.append(gi)
                if arrays:
                    lengths = np.fromiter((len(a) for a in arrays), dtype=np.int64, count=len(arrays))
                    codes = np.concatenate(arrays) * G + np.repeat(np.asarray(gids, dtype=np.int64), lengths)
                    new = np.unique(codes)
                    if len(found_codes):
                        new = new[~np.isin(new, found_codes, assume_unique=True)]
                    found_codes = np.concatenate([found_codes, new])
                    found_level = np.concatenate([found_level, np.full(len(new), level, dtype=np.int64)])
                if len(found_codes):
                    upos, inv = np.unique(found_codes // G, return_inverse=True)
                    lev_sum = np.bincount(inv, weights=found_level, minlength=len(upos))
                    n_found = np.bincount(inv, minlength=len(upos))
                    # a query graphlet not reached yet has S_sem ≤ (level − 1)/3 with this keyframe
                    ub = (lev_sum + (G - n_found) * (level - 1)) / (3.0 * G)
                    fresh = allowed[upos]
                    if scored:
                        fresh &= ~np.isin(upos, np.fromiter(scored, np.int64, len(scored)))
                    upos, ub = upos[fresh], ub[fresh]
                    order = np.lexsort((kf_arr[upos], -ub))
                    upos, ub = upos[order], ub[order]
                    while len(upos):
                        keep = worth(ub)
                        upos, ub = upos[keep], ub[keep]
                        if not len(upos):
                            break
                        score(upos[:batch])
                        upos, ub = upos[batch:], ub[batch:]
                        batch = min(2 * batch, _BATCH_MAX)
                # every keyframe not reached yet has S_sem ≤ (level − 1)/3 for every query graphlet
                if not worth(np.array([(level - 1) / 3.0]))[0]:
                    break

        def ranked(best: list[tuple[float, int]]) -> tuple[TopologyScore, ...]:
            if not best:
                return ()
            P = np.array([self._pos[kf] for _, kf in best], dtype=np.int64)
            det = self._score_batch(q, P, details=True)[3]
            return tuple(self._topology_score(q, int(p), scored[int(p)], tuple(d[:, i] for d in det))
                         for i, p in enumerate(P.tolist()))  # fmt: skip

        return TopologyQuery(
            q.g.kf_id,
            ranked(best_g) if want_g else (),
            ranked(best_ft) if want_ft else (),
            G,
            n_kf,
            len(scored),
        )

    def query_and_add(self, signature: SignatureLike, *, exclude_kf_ids: Iterable[int] = ()) -> TopologyQuery:
        """Query with a new keyframe's signature, then add it."""
        out = self.query(signature, exclude_kf_ids=exclude_kf_ids)
        self.add(signature)
        return out

    # ------------------------------------------------------------------ internals

    def _grow(self) -> None:
        cap = 2 * self._cap

        def grow(a: np.ndarray, fill: float) -> np.ndarray:
            out = np.full((cap, *a.shape[1:]), fill, dtype=a.dtype)
            out[: self._cap] = a
            return out

        self._T = grow(self._T, -1)
        self._N = grow(self._N, -2)
        self._S = grow(self._S, 0.0)
        self._E = grow(self._E, 0)
        self._ng = grow(self._ng, 0)
        self._cap = cap

    def _prepare(self, g: _Graphlets) -> _Query:
        G = len(g.nodes)
        T = np.full((G, 3), -1, dtype=np.int32)
        N = np.full((G, 3), -1, dtype=np.int32)
        for j in range(G):
            for a in range(3):
                t = g.types[j][a]
                if t is not None:
                    T[j, a] = self._type_code.get(t, -1)
                N[j, a] = self._node_code.get(g.nodes[j][a], -1)
        n_edges = np.array([len(e) for e in g.edges], dtype=np.int64)
        E = max(1, int(n_edges.max(initial=0)))
        ea = np.zeros((G, E), dtype=np.intp)
        eb = np.zeros((G, E), dtype=np.intp)
        et = np.full((G, E), -1, dtype=np.int8)
        for j, edges in enumerate(g.edges):
            for i, ((a, b), t_) in enumerate(sorted(edges.items())):
                ea[j, i], eb[j, i], et[j, i] = a, b, _EDGE_CODE[t_]
        e9 = np.ascontiguousarray(np.moveaxis(3 * _PERMS[:, ea] + _PERMS[:, eb], 0, 1))  # G×6×E
        # Unknown types and nodes (code -1) match nothing stored: they contribute no key component.
        per_graphlet = [_graphlet_keys(T[j], N[j]) for j in range(G)]
        keys = tuple(tuple(pg[li] for pg in per_graphlet) for li in range(3))
        return _Query(
            g,
            T,
            N,
            g.shapes,
            n_edges,
            np.maximum(n_edges, 1).astype(np.float64),
            bool(n_edges.sum() > 0),
            e9,
            et[:, None, :, None],
            keys,
        )

    def _score_batch(
        self, q: _Query, P: np.ndarray, *, details: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
        """S_G, S_F, S_FT of the keyframes at positions P (and, with ``details``, their matches).

        The candidate graphlets are flattened to M = n × C columns (the innermost, contiguous axis of
        every array). The detail arrays (each G×n, per query graphlet and keyframe) are: the matched
        graphlet h_g, the index of its correspondence σ in :data:`PERMUTATIONS`, the compatible-node
        count, S_shape, the preserved edges, and w.
        """
        G = len(q.g.nodes)
        n = len(P)
        ng = self._ng[P]
        Ce = max(1, int(ng.max(initial=0)))
        M = n * Ce
        Tc = self._T[P, :Ce].reshape(M, 3).T  # 3×M
        Nc = self._N[P, :Ce].reshape(M, 3).T
        # χ for every (query node a, candidate node b): G×3×3×M
        compat = (q.T[:, :, None, None] == Tc[None, None]) & (q.T >= 0)[:, :, None, None]
        compat |= q.N[:, :, None, None] == Nc[None, None]
        c8 = compat.view(np.int8)
        key = np.empty((G, 6, M), dtype=np.int8)  # 8 × compatible nodes + preserved edges, per σ
        for k, (x, y, z) in enumerate(PERMUTATIONS):
            np.add(c8[:, 0, x], c8[:, 1, y], out=key[:, k])
            key[:, k] += c8[:, 2, z]
        key <<= 3
        if q.has_edges:
            E9 = self._E[P, :Ce].reshape(M, 9).T  # 9×M: code of the edge (child, parent) = (i // 3, i % 3)
            hit = E9[q.e9] == q.et  # G×6×E×M
            key += hit.sum(2, dtype=np.int8)
        best = key.max(1)  # G×M: the best σ's (compatible nodes, preserved edges)
        Sc = self._S[P, :Ce].reshape(M, 3).T  # 3×M
        l1 = np.abs(q.S[:, 0:1] - Sc[0])
        l1 += np.abs(q.S[:, 1:2] - Sc[1])
        l1 += np.abs(q.S[:, 2:3] - Sc[2])
        s_shape = 1.0 / (1.0 + l1)  # G×M
        valid = (np.arange(Ce)[None, :] < ng[:, None]).reshape(M)
        w = np.where(valid, ((best >> 3) / 3.0) * s_shape, -1.0).reshape(G, n, Ce)
        psi = ((best & 7) / q.n_edges_1[:, None]).reshape(G, n, Ce)
        w_max = w.max(-1)  # G×n
        at_max = w == w_max[..., None]
        psi_g = np.where(at_max, psi, -1.0).max(-1)
        w_g = np.maximum(w_max, 0.0)
        s_g = w_g.sum(axis=0) / G
        if q.has_edges:
            has = q.n_edges > 0
            den = w_g[has].sum(axis=0)
            num = (w_g * psi_g)[has].sum(axis=0)
            s_f = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
        else:
            s_f = np.zeros_like(s_g)
        s_ft = s_g * (1.0 + s_f)
        if not details:
            return s_g, s_f, s_ft, ()
        h = np.argmax(np.where(at_max, psi, -1.0), axis=-1)  # G×n: max w, then max ψ, then lowest index
        pick = h[..., None]
        perm = np.argmax(key, axis=1).reshape(G, n, Ce)  # the first σ with the best key
        arrays = (
            perm,
            (best >> 3).reshape(G, n, Ce),
            s_shape.reshape(G, n, Ce),
            (best & 7).reshape(G, n, Ce),
        )
        det = tuple(np.take_along_axis(a, pick, -1)[..., 0] for a in arrays)
        return s_g, s_f, s_ft, (h, *det, w_g)

    def _topology_score(
        self, q: _Query, p: int, scores: tuple[float, float, float], det: tuple[np.ndarray, ...]
    ) -> TopologyScore:
        h, perm, cnt, s_shape, prs, w = (d.tolist() for d in det)
        n_valid = int(self._ng[p])
        matches = []
        for gi in range(len(q.g.nodes)):
            m_edges = int(q.n_edges[gi])
            g_nodes = q.g.nodes[gi]
            if n_valid == 0:
                matches.append(GraphletScore(gi, -1, (0, 1, 2), g_nodes, (), 0.0, 0.0, 0.0, m_edges, 0))
                continue
            sigma = PERMUTATIONS[perm[gi]]
            h_nodes = self._nodes[p][h[gi]]
            matched = tuple(h_nodes[sigma[a]] for a in range(3))
            matches.append(
                GraphletScore(
                    gi, h[gi], sigma, g_nodes, matched, w[gi], cnt[gi] / 3.0, s_shape[gi], m_edges, prs[gi]
                )
            )
        return TopologyScore(self._ids[p], scores[0], scores[1], scores[2], tuple(matches))
