"""Training-free visual place recognition over keyframes: an online binary bag of words with TF-IDF.

The vocabulary is built from the sequence itself. Its words are the leaves of a hierarchical
k-majority tree (a vocabulary tree, Nistér & Stewénius 2006, with the binary k-majority clustering of
DBoW2, Gálvez-López & Tardós 2012): every node splits its descriptors into ``branching`` clusters
seeded by k-means++ on Hamming distance, whose centres are bitwise majority votes. The tree is
trained once ``train_after_keyframes`` keyframes exist and *grown* by retraining on all stored
keyframes whenever their number has multiplied by ``retrain_growth`` (up to
``retrain_max_keyframes``); after a retraining every keyframe is re-quantised and the inverted file
rebuilt.

**Training without stalls.** A (re)training is a sequence of small work units (k-means++ seeding of
one tree node, the assignment of one chunk of descriptors, one chunk of a majority vote, the
re-quantisation of one keyframe), each with a cost counted in descriptor-centre comparisons. Each
``add`` runs units until ``retrain_budget_per_keyframe`` is spent, so the work is spread over the
following keyframes while the previous vocabulary keeps answering queries and indexing new keyframes;
when the last unit is done the new vocabulary, its IDF and the rebuilt inverted file replace the old
ones at once. The split depends only on the descriptors and the budget, never on the clock, so results
stay a pure function of the keyframes added; the vocabulary itself is the one a blocking training on
the same descriptors gives (``retrain_budget_per_keyframe = 0`` trains at once, the former behaviour).

A keyframe's bag-of-words vector is its word histogram weighted by inverse document frequency
(``idf = ln(N / n_w)`` over the keyframes the vocabulary was trained on) and L1 normalised. Scores are
the DBoW2 L1 score ``s(v, w) = 1 - ½‖v - w‖₁``, which for L1-normalised vectors equals
``Σ_w min(v_w, w_w)`` over the words they share; it is accumulated through an inverted file
(word → keyframes, weights). A query returns the top-k keyframes with a score above ``min_score``,
excluding the query keyframe and its temporal neighbours.

Everything is deterministic given ``seed``: sampling and seeding use a seeded numpy generator and all
ties break by index.
"""

from __future__ import annotations

from collections.abc import Generator, Iterable, Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from fslam.config import check_range, setting
from fslam.geom.matching import hamming
from fslam.loop.errors import LoopError

__all__ = [
    "BowConfig",
    "BowIndex",
    "RetrievalCandidate",
    "Vocabulary",
    "train_vocabulary",
    "train_vocabulary_steps",
]


@dataclass(frozen=True)
class BowConfig:
    """Settings of the online bag-of-words retrieval (section ``loop.retrieval``)."""

    branching: int = setting(10, "Children per vocabulary-tree node (k).")
    depth: int = setting(4, "Levels of the vocabulary tree (up to branching^depth words).")
    kmajority_iterations: int = setting(8, "k-majority iterations per node.")
    min_node_size: int = setting(10, "Vocabulary nodes with fewer training descriptors are not split.")
    train_after_keyframes: int = setting(8, "Train the vocabulary once this many keyframes are stored.")
    retrain_growth: float = setting(2.0, "Retrain when the keyframe count has grown by this factor.")
    retrain_max_keyframes: int = setting(256, "No retraining beyond this many keyframes.")
    max_train_descriptors: int = setting(20000, "Descriptors sampled (deterministically) for training.")
    retrain_budget_per_keyframe: int = setting(
        300_000,
        "Training work per added keyframe (descriptor-centre comparisons, ~30 ns each); 0 = train at once.",
    )
    top_k: int = setting(8, "Candidates returned per query (reference retrieval.k = 8).")
    min_score: float = setting(0.02, "Minimum L1 TF-IDF score of a candidate, in [0, 1].")
    temporal_gap: int = setting(10, "Candidates within this many keyframe ids of the query are excluded.")
    seed: int = setting(0, "Seed of vocabulary sampling and k-means++ seeding.")

    def __post_init__(self) -> None:
        check_range("loop.retrieval.branching", self.branching, lo=2)
        check_range("loop.retrieval.depth", self.depth, lo=1, hi=8)
        check_range("loop.retrieval.train_after_keyframes", self.train_after_keyframes, lo=1)
        check_range("loop.retrieval.retrain_growth", self.retrain_growth, lo=1.0)
        check_range("loop.retrieval.retrain_budget_per_keyframe", self.retrain_budget_per_keyframe, lo=0)
        check_range("loop.retrieval.min_score", self.min_score, lo=0.0, hi=1.0)
        check_range("loop.retrieval.top_k", self.top_k, lo=1)
        check_range("loop.retrieval.temporal_gap", self.temporal_gap, lo=0)


@dataclass(frozen=True, eq=False)
class RetrievalCandidate:
    """One retrieved keyframe.

    Attributes:
        kf_id: Keyframe id.
        score: L1 TF-IDF similarity to the query, in [0, 1].
        rank: 0 for the best candidate.
    """

    kf_id: int
    score: float
    rank: int


#: Descriptors per work unit of a training (assignment and majority chunks).
_CHUNK = 2048
#: Fixed cost of one training work unit, in descriptor-centre comparisons: measured, a unit takes about
#: 12 µs plus 30 ns per comparison, so the budget tracks time for small and large units alike.
_UNIT_OVERHEAD = 400
_R = TypeVar("_R")


def _assign_steps(desc: np.ndarray, C: np.ndarray, out: np.ndarray) -> Generator[int, None, None]:
    """Nearest centre (Hamming; ties → lower index) of every descriptor into ``out``, chunk by chunk."""
    for s in range(0, len(desc), _CHUNK):
        e = min(s + _CHUNK, len(desc))
        out[s:e] = np.argmin(hamming(desc[s:e, None, :], C[None, :, :]), axis=1)
        yield (e - s) * len(C)


def _majority_steps(
    desc: np.ndarray, assign: np.ndarray, n_clusters: int
) -> Generator[int, None, tuple[np.ndarray, np.ndarray]]:
    """Bitwise majority (ties → 0) of each cluster of packed descriptors; returns packed centres, counts.

    The bit sums are integers accumulated chunk by chunk, so the result does not depend on the chunking.
    """
    counts = np.bincount(assign, minlength=n_clusters)
    sums = np.zeros((n_clusters, 8 * desc.shape[1]), dtype=np.int32)
    for s in range(0, len(desc), _CHUNK):
        e = min(s + _CHUNK, len(desc))
        a = assign[s:e]
        order = np.argsort(a, kind="stable")
        groups, starts = np.unique(a[order], return_index=True)
        bits = np.unpackbits(desc[s:e][order], axis=1)
        sums[groups] += np.add.reduceat(bits, starts, axis=0, dtype=np.int32)
        yield (e - s) * 8
    keep = counts > 0
    return np.packbits(2 * sums[keep] > counts[keep][:, None], axis=1), counts[keep]


def _kmajority_steps(
    desc: np.ndarray, k: int, iterations: int, rng: np.random.Generator
) -> Generator[int, None, np.ndarray]:
    """k-majority clustering of N packed descriptors (k-means++ seeding on Hamming distance), in steps.

    Returns the K×D packed centres (K <= k; clusters that empty out are dropped).
    """
    n = len(desc)
    first = int(rng.integers(n))
    centers = [desc[first]]
    d2 = hamming(desc, desc[first][None, :]).astype(np.float64) ** 2
    yield n
    for _ in range(1, k):
        total = float(d2.sum())
        if total <= 0.0:
            break
        idx = min(int(np.searchsorted(np.cumsum(d2), rng.random() * total, side="right")), n - 1)
        centers.append(desc[idx])
        d2 = np.minimum(d2, hamming(desc, desc[idx][None, :]).astype(np.float64) ** 2)
        yield n
    C = np.stack(centers)
    assign = np.full(n, -1)
    for _ in range(iterations):
        new = np.empty(n, dtype=np.int64)
        yield from _assign_steps(desc, C, new)
        if np.array_equal(new, assign):
            break
        assign = new
        C, counts = yield from _majority_steps(desc, assign, len(C))
        if len(C) < int(assign.max()) + 1 or np.any(counts == 0):
            assign = np.full(n, -1)
    return C


def _run(steps: Generator[int, None, _R]) -> _R:
    """Run a stepped computation to its end and return its result."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


def _kmajority(desc: np.ndarray, k: int, iterations: int, rng: np.random.Generator) -> np.ndarray:
    """k-majority clustering of N packed descriptors at once (see :func:`_kmajority_steps`)."""
    return _run(_kmajority_steps(desc, k, iterations, rng))


@dataclass(frozen=True, eq=False)
class Vocabulary:
    """A trained vocabulary tree.

    Attributes:
        branching: Children per node.
        depth: Levels.
        centers: Per level ``l``, a (branching^(l+1))×D uint8 array of packed node centres
            (children of node ``i`` at level ``l-1`` are rows ``i*k .. i*k+k-1``).
        valid: Per level, a boolean mask of the nodes that exist.
        idf: (branching^depth) float64 inverse document frequency per leaf word.
    """

    branching: int
    depth: int
    centers: tuple[np.ndarray, ...]
    valid: tuple[np.ndarray, ...]
    idf: np.ndarray

    @property
    def n_words(self) -> int:
        """Number of leaf slots (some may be empty)."""
        return self.branching**self.depth

    def words(self, descriptors: np.ndarray) -> np.ndarray:
        """Leaf word id of each descriptor (N int64)."""
        if len(descriptors) == 0:
            return np.zeros(0, dtype=np.int64)
        desc = np.ascontiguousarray(descriptors, dtype=np.uint8)
        k = self.branching
        node = np.zeros(len(desc), dtype=np.int64)
        big = np.iinfo(np.int64).max // 4
        for level in range(self.depth):
            child = node[:, None] * k + np.arange(k)[None, :]
            dist = hamming(desc[:, None, :], self.centers[level][child])
            dist = np.where(self.valid[level][child], dist, big)
            node = child[np.arange(len(desc)), np.argmin(dist, axis=1)]
        return node


def train_vocabulary(
    descriptors: np.ndarray,
    *,
    branching: int,
    depth: int,
    iterations: int,
    rng: np.random.Generator,
    min_node_size: int = 1,
) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """Hierarchical k-majority clustering of N×D uint8 descriptors (packed centres and validity per level).

    Nodes with fewer than ``min_node_size`` descriptors are not split further.
    """
    return _run(
        train_vocabulary_steps(
            descriptors,
            branching=branching,
            depth=depth,
            iterations=iterations,
            rng=rng,
            min_node_size=min_node_size,
        )
    )


def train_vocabulary_steps(
    descriptors: np.ndarray,
    *,
    branching: int,
    depth: int,
    iterations: int,
    rng: np.random.Generator,
    min_node_size: int = 1,
) -> Generator[int, None, tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]]:
    """:func:`train_vocabulary` as a generator of work units.

    Each ``next`` does one unit and yields its cost (descriptor-centre comparisons); the generator's
    return value is the trained tree, the same as :func:`train_vocabulary` gives with the same ``rng``.
    """
    desc = np.ascontiguousarray(descriptors, dtype=np.uint8)
    D = desc.shape[1]
    centers = [np.zeros((branching ** (lv + 1), D), dtype=np.uint8) for lv in range(depth)]
    valid = [np.zeros(branching ** (lv + 1), dtype=bool) for lv in range(depth)]
    frontier: list[tuple[int, np.ndarray]] = [(0, np.arange(len(desc)))]
    for level in range(depth):
        nxt: list[tuple[int, np.ndarray]] = []
        for node, members in frontier:
            if len(members) == 0:
                continue
            sub = desc[members]
            if len(members) < min_node_size:
                # Too few descriptors to split reliably: a single child carries the node down, so its
                # word is shared by all of them (leaves hold at least min_node_size descriptors or
                # everything that reached them).
                C, _ = yield from _majority_steps(sub, np.zeros(len(sub), dtype=np.int64), 1)
            else:
                C = yield from _kmajority_steps(sub, branching, iterations, rng)
            assign = np.empty(len(sub), dtype=np.int64)
            yield from _assign_steps(sub, C, assign)
            for j in range(len(C)):
                child = node * branching + j
                centers[level][child] = C[j]
                valid[level][child] = True
                nxt.append((child, members[assign == j]))
        frontier = nxt
    return tuple(centers), tuple(valid)


class BowIndex:
    """Keyframe database with an online vocabulary, TF-IDF vectors and an inverted file.

    Args:
        config: Retrieval settings.
    """

    def __init__(self, config: BowConfig | None = None) -> None:
        self.config = config if config is not None else BowConfig()
        self._ids: list[int] = []
        self._pos: dict[int, int] = {}
        self._desc: list[np.ndarray] = []
        self._vocab: Vocabulary | None = None
        self._trained_on = 0  # keyframes stored when the latest training started
        self._n_trainings = 0
        self._job: Generator[int, None, None] | None = None
        self._vecs: list[tuple[np.ndarray, np.ndarray]] = []  # per keyframe: (word ids, weights)
        # Inverted file: word-sorted arrays built at the last training, plus keyframes added since.
        self._base_ptr = np.zeros(1, dtype=np.int64)
        self._base_pos = np.zeros(0, dtype=np.int64)
        self._base_wts = np.zeros(0)
        self._extra: dict[int, tuple[list[int], list[float]]] = {}
        self._extra_arrays: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    # ------------------------------------------------------------------ state

    @property
    def kf_ids(self) -> tuple[int, ...]:
        """Keyframes in the database, in insertion order."""
        return tuple(self._ids)

    @property
    def vocabulary(self) -> Vocabulary | None:
        """The current vocabulary (None before the first training)."""
        return self._vocab

    @property
    def n_trainings(self) -> int:
        """How many times the vocabulary has been (re)trained."""
        return self._n_trainings

    # ------------------------------------------------------------------ add / query

    def add(self, kf_id: int, descriptors: np.ndarray) -> None:
        """Store a keyframe's N×32 uint8 ORB descriptors (may start or advance a (re)training).

        Raises:
            LoopError: Duplicate keyframe id or malformed descriptors.
        """
        kf_id = int(kf_id)
        if kf_id in self._pos:
            raise LoopError(f"retrieval: keyframe {kf_id} added twice")
        desc = self._check(descriptors, f"keyframe {kf_id}")
        self._pos[kf_id] = len(self._ids)
        self._ids.append(kf_id)
        self._desc.append(desc)
        if self._vocab is not None:
            self._index(len(self._ids) - 1)
        if self._job is None and self._needs_training():
            self._job = self._training()
        if self._job is not None:
            self._advance(self.config.retrain_budget_per_keyframe)
        if self._vocab is not None and self._job is None and not self._can_retrain():
            # Descriptors are kept only for retraining; once it can no longer happen, free them.
            empty = np.zeros((0, 32), dtype=np.uint8)
            for i in range(len(self._desc)):
                self._desc[i] = empty

    @property
    def training_pending(self) -> bool:
        """A (re)training has started and its vocabulary is not in use yet."""
        return self._job is not None

    def query(
        self,
        descriptors: np.ndarray,
        *,
        query_kf_id: int | None = None,
        k: int | None = None,
        exclude_kf_ids: Iterable[int] = (),
        temporal_gap: int | None = None,
    ) -> tuple[RetrievalCandidate, ...]:
        """Top-k stored keyframes most similar to a set of descriptors.

        Args:
            descriptors: N×32 uint8 query descriptors.
            query_kf_id: The query's own keyframe id: it and keyframes within ``temporal_gap`` ids of
                it are excluded.
            k: Candidates to return (``top_k`` when omitted).
            exclude_kf_ids: Further keyframes to exclude.
            temporal_gap: Override of the configured gap (0 excludes only the query itself).

        Returns:
            Candidates with score > ``min_score``, best first (ties: lower keyframe id first).
        """
        desc = self._check(descriptors, "query")
        if self._vocab is None or not self._ids or len(desc) == 0:
            return ()
        cfg = self.config
        scores = self._scores(self._vector(desc))
        ids = np.asarray(self._ids)
        keep = np.ones(len(ids), dtype=bool)
        gap = cfg.temporal_gap if temporal_gap is None else int(temporal_gap)
        if query_kf_id is not None:
            keep &= np.abs(ids - int(query_kf_id)) > gap
            keep &= ids != int(query_kf_id)
        excl = {int(e) for e in exclude_kf_ids}
        if excl:
            keep &= ~np.isin(ids, np.fromiter(excl, dtype=np.int64))
        keep &= scores > cfg.min_score
        cand = np.flatnonzero(keep)
        order = cand[np.lexsort((ids[cand], -scores[cand]))]
        top = order[: (cfg.top_k if k is None else int(k))]
        return tuple(RetrievalCandidate(int(ids[i]), float(scores[i]), r) for r, i in enumerate(top))

    def query_and_add(
        self, kf_id: int, descriptors: np.ndarray, *, k: int | None = None
    ) -> tuple[RetrievalCandidate, ...]:
        """Query with a new keyframe, then add it (the reference's add-after-query order)."""
        out = self.query(descriptors, query_kf_id=kf_id, k=k)
        self.add(kf_id, descriptors)
        return out

    def score(self, descriptors_a: np.ndarray, descriptors_b: np.ndarray) -> float:
        """L1 TF-IDF similarity of two descriptor sets under the current vocabulary (0 before training)."""
        if self._vocab is None:
            return 0.0
        wa, va = self._vector(self._check(descriptors_a, "a"))
        wb, vb = self._vector(self._check(descriptors_b, "b"))
        common, ia, ib = np.intersect1d(wa, wb, assume_unique=True, return_indices=True)
        return float(np.minimum(va[ia], vb[ib]).sum()) if len(common) else 0.0

    def reloc_candidates(self, descriptors: np.ndarray, k: int) -> Sequence[int]:
        """Relocalisation proposals for the tracker (:class:`fslam.track.RelocCandidateSource`)."""
        return [c.kf_id for c in self.query(descriptors, k=k)]

    # ------------------------------------------------------------------ internals

    @staticmethod
    def _check(descriptors: np.ndarray, what: str) -> np.ndarray:
        d = np.asarray(descriptors)
        if d.ndim != 2 or d.dtype != np.uint8 or (len(d) and d.shape[1] != 32):
            raise LoopError(
                f"retrieval: {what} descriptors must be N×32 uint8 (ORB), got {d.shape} {d.dtype}"
            )
        return np.ascontiguousarray(d)

    def _needs_training(self) -> bool:
        cfg = self.config
        n = len(self._ids)
        if self._trained_on == 0:
            return n >= cfg.train_after_keyframes
        return n <= cfg.retrain_max_keyframes and n >= cfg.retrain_growth * self._trained_on

    def _can_retrain(self) -> bool:
        cfg = self.config
        return (
            len(self._ids) <= cfg.retrain_max_keyframes
            and cfg.retrain_growth * self._trained_on <= cfg.retrain_max_keyframes
        )

    def _advance(self, budget: int) -> None:
        """Run training units until ``budget`` comparisons are spent (0: to the end)."""
        assert self._job is not None
        spent = 0
        try:
            while budget <= 0 or spent < budget:
                spent += next(self._job) + _UNIT_OVERHEAD
        except StopIteration:
            self._job = None

    def _training(self) -> Generator[int, None, None]:
        """One (re)training as work units: train on the keyframes stored now, re-quantise, swap."""
        cfg = self.config
        prev_trained_on = self._trained_on
        self._trained_on = n_train = len(self._desc)
        rng = np.random.default_rng([cfg.seed, self._n_trainings])
        total = sum(len(d) for d in self._desc[:n_train])
        yield total
        if total < cfg.branching:
            self._trained_on = prev_trained_on  # too little to train on: try again at the next keyframe
            return
        all_desc = np.concatenate([d for d in self._desc[:n_train] if len(d)])
        if total > cfg.max_train_descriptors:
            pick = np.sort(rng.choice(total, cfg.max_train_descriptors, replace=False))
            train = all_desc[pick]
        else:
            train = all_desc
        del all_desc
        centers, valid = yield from train_vocabulary_steps(
            train,
            branching=cfg.branching,
            depth=cfg.depth,
            iterations=cfg.kmajority_iterations,
            rng=rng,
            min_node_size=cfg.min_node_size,
        )
        vocab = Vocabulary(cfg.branching, cfg.depth, centers, valid, np.zeros(cfg.branching**cfg.depth))
        # Re-quantise every stored keyframe; the loops re-read the count, so keyframes added while this
        # runs are included. The IDF counts the keyframes stored when quantisation ends.
        hist: list[tuple[np.ndarray, np.ndarray]] = []  # per keyframe: unique words, counts
        cost = cfg.branching * cfg.depth
        while len(hist) < len(self._desc):
            d = self._desc[len(hist)]
            hist.append(np.unique(vocab.words(d), return_counts=True))
            yield max(1, len(d) * cost)
        df = np.bincount(np.concatenate([u for u, _ in hist]), minlength=vocab.n_words).astype(np.float64)
        n_docs = float(len(hist))
        idf = np.where(df > 0, np.log(n_docs / np.maximum(df, 1.0)), np.log(n_docs))
        vocab = Vocabulary(cfg.branching, cfg.depth, centers, valid, idf)
        vecs: list[tuple[np.ndarray, np.ndarray]] = []
        while len(vecs) < len(self._desc):
            i = len(vecs)
            if i < len(hist):
                vecs.append(self._weights(vocab, *hist[i]))
            else:
                d = self._desc[i]
                vecs.append(self._weights(vocab, *np.unique(vocab.words(d), return_counts=True)))
            yield max(1, len(vecs[-1][0]))
        # The swap: one vectorised rebuild of the inverted file.
        self._vocab = vocab
        self._n_trainings += 1
        self._vecs = vecs
        self._set_base(vecs)

    @staticmethod
    def _weights(vocab: Vocabulary, uniq: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """L1-normalised TF-IDF weights of a word histogram (empty when it has no weight)."""
        if len(uniq) == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        v = counts / counts.sum() * vocab.idf[uniq]
        total = float(v.sum())
        if total <= 0.0:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        return uniq.astype(np.int64), v / total

    def _set_base(self, vecs: Sequence[tuple[np.ndarray, np.ndarray]]) -> None:
        """Rebuild the inverted file from every keyframe's vector (word-sorted CSR arrays)."""
        assert self._vocab is not None
        lens = np.fromiter((len(w) for w, _ in vecs), dtype=np.int64, count=len(vecs))
        words = np.concatenate([w for w, _ in vecs]) if len(vecs) else np.zeros(0, dtype=np.int64)
        wts = np.concatenate([x for _, x in vecs]) if len(vecs) else np.zeros(0)
        pos = np.repeat(np.arange(len(vecs), dtype=np.int64), lens)
        order = np.argsort(words, kind="stable")  # stable: keyframes in insertion order per word
        self._base_pos = pos[order]
        self._base_wts = wts[order]
        self._base_ptr = np.searchsorted(words[order], np.arange(self._vocab.n_words + 1))
        self._extra = {}
        self._extra_arrays = {}

    def _vector(self, desc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sorted unique word ids and their L1-normalised TF-IDF weights under the current vocabulary."""
        assert self._vocab is not None
        w = self._vocab.words(desc)
        if len(w) == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        return self._weights(self._vocab, *np.unique(w, return_counts=True))

    def _index(self, pos: int) -> None:
        """Add the keyframe at ``pos`` to the inverted file (after the base arrays)."""
        wid, wts = self._vector(self._desc[pos])
        self._vecs.append((wid, wts))
        for w, x in zip(wid.tolist(), wts.tolist(), strict=True):
            lst = self._extra.setdefault(w, ([], []))
            lst[0].append(pos)
            lst[1].append(x)
            self._extra_arrays.pop(w, None)

    def _posting(self, w: int) -> tuple[np.ndarray, np.ndarray] | None:
        arr = self._extra_arrays.get(w)
        if arr is not None:
            return arr
        a, b = int(self._base_ptr[w]), int(self._base_ptr[w + 1])
        lst = self._extra.get(w)
        if lst is None:
            return (self._base_pos[a:b], self._base_wts[a:b]) if b > a else None
        arr = (
            np.concatenate([self._base_pos[a:b], np.asarray(lst[0], dtype=np.int64)]),
            np.concatenate([self._base_wts[a:b], np.asarray(lst[1], dtype=np.float64)]),
        )
        self._extra_arrays[w] = arr
        return arr

    def _scores(self, query: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """L1 scores of every stored keyframe against a query vector, through the inverted file."""
        docs_all = []
        mins_all = []
        for w, qw in zip(query[0].tolist(), query[1].tolist(), strict=True):
            post = self._posting(w)
            if post is None:
                continue
            docs, wts = post
            docs_all.append(docs)
            mins_all.append(np.minimum(wts, qw))
        if not docs_all:
            return np.zeros(len(self._ids))
        return np.bincount(
            np.concatenate(docs_all), weights=np.concatenate(mins_all), minlength=len(self._ids)
        )
