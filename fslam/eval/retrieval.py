"""Vocabularies, cached vocabulary embeddings, and top-K / cosine retrieval (evaluation.md §1.5, §2.6).

A predicted string (label or relation text) is encoded, the whole dataset vocabulary is ranked by cosine to
it, and a ground-truth string is retrieved at K when it is literally one of the top K vocabulary entries
(no case or synonym normalisation). Ties are broken by vocabulary order (a stable sort). The HH profile adds
an alternative: the cosine between the prediction and the ground-truth string's vocabulary row passes a
threshold. An empty predicted string, or a ground-truth string absent from the vocabulary, never hits.
"""

from __future__ import annotations

import enum
import hashlib
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fslam.eval.encoders import BERT_MODEL_ID, CLIP_MODEL_ID, TextEncoder, l2_normalize
from fslam.eval.errors import EvalError
from fslam.graph.annotations import AnnotationRecord, RelationRecord
from fslam.graph.model import FunctionalGraph

__all__ = [
    "NO_RANK",
    "Comparison",
    "EmbeddingCache",
    "RetrievalScores",
    "Vocabulary",
    "compare",
    "load_vocabulary",
    "retrieval_scores",
    "vocabulary_hash",
]

#: Rank given to a ground-truth string that cannot be retrieved (empty query or not in the vocabulary).
NO_RANK = np.iinfo(np.int64).max


class Comparison(enum.StrEnum):
    """Comparison of a score against a threshold."""

    GT = ">"
    GE = ">="


def compare(values: np.ndarray, threshold: float, op: Comparison) -> np.ndarray:
    """``values > threshold`` or ``values >= threshold`` (NaN never passes)."""
    v = np.asarray(values, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return v > threshold if op is Comparison.GT else v >= threshold


def vocabulary_hash(texts: Sequence[str]) -> str:
    """SHA-256 of the vocabulary strings in order (the embedding cache key)."""
    return hashlib.sha256(json.dumps(list(texts), ensure_ascii=False).encode("utf-8")).hexdigest()


@dataclass(frozen=True, eq=False)
class Vocabulary:
    """The dataset-wide label and relation vocabularies, optionally with shipped embeddings.

    Attributes:
        labels: Every node label of the dataset (``all_labels.json``), in file order.
        relations: Every relation text (``all_edges.json``), in file order.
        label_embeddings: Optional row-aligned matrix shipped with the dataset.
        label_embeddings_encoder: Name of the encoder that produced it (used only by that encoder).
        relation_embeddings: Optional row-aligned matrix for the relations.
        relation_embeddings_encoder: Name of its encoder.
    """

    labels: tuple[str, ...]
    relations: tuple[str, ...]
    label_embeddings: np.ndarray | None = None
    label_embeddings_encoder: str = ""
    relation_embeddings: np.ndarray | None = None
    relation_embeddings_encoder: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "labels", tuple(self.labels))
        object.__setattr__(self, "relations", tuple(self.relations))
        for what, strings, emb in (
            ("label", self.labels, self.label_embeddings),
            ("relation", self.relations, self.relation_embeddings),
        ):
            if any(not isinstance(s, str) for s in strings):
                raise EvalError(f"{what} vocabulary: every entry must be a string")
            if emb is not None and (emb.ndim != 2 or emb.shape[0] != len(strings)):
                raise EvalError(
                    f"{what} vocabulary: embedding matrix of shape {emb.shape} is not row-aligned with "
                    f"{len(strings)} entries"
                )

    @staticmethod
    def from_records(
        annotations: Iterable[AnnotationRecord], relations: Iterable[RelationRecord]
    ) -> Vocabulary:
        """All labels and relation texts of the given records (dataset-wide when given all scenes)."""
        return Vocabulary(
            tuple(dict.fromkeys(a.label for a in annotations)),
            tuple(dict.fromkeys(r.description for r in relations)),
        )

    @staticmethod
    def from_graphs(graphs: Iterable[FunctionalGraph]) -> Vocabulary:
        """All node labels and edge relation texts of the given (ground-truth) graphs, in order."""
        labels: dict[str, None] = {}
        rels: dict[str, None] = {}
        for g in graphs:
            for n in g.nodes:
                labels.setdefault(n.label)
            for e in g.edges:
                rels.setdefault(e.relation_text)
        return Vocabulary(tuple(labels), tuple(rels))


def _read_strings(path: Path) -> tuple[str, ...]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise EvalError(f"{path}: no such vocabulary file") from None
    except json.JSONDecodeError as exc:
        raise EvalError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(doc, list) or any(not isinstance(s, str) for s in doc):
        raise EvalError(f"{path}: expected a JSON list of strings")
    return tuple(doc)


def _read_matrix(path: Path | None) -> np.ndarray | None:
    if path is None or not path.exists():
        return None
    try:
        return np.asarray(np.load(path), dtype=np.float32)
    except (OSError, ValueError) as exc:
        raise EvalError(f"{path}: cannot read the embedding matrix ({exc})") from None


def load_vocabulary(
    labels_path: str | Path,
    relations_path: str | Path,
    *,
    label_embeddings_path: str | Path | None = None,
    relation_embeddings_path: str | Path | None = None,
    label_embeddings_encoder: str = CLIP_MODEL_ID,
    relation_embeddings_encoder: str = BERT_MODEL_ID,
) -> Vocabulary:
    """Read ``all_labels.json`` / ``all_edges.json`` and, when present, their shipped embedding matrices.

    The shipped matrices are CLIP / BERT embeddings; they are used only by an encoder of the same name.
    """
    labels = _read_strings(Path(labels_path))
    relations = _read_strings(Path(relations_path))
    lab = _read_matrix(Path(label_embeddings_path) if label_embeddings_path else None)
    rel = _read_matrix(Path(relation_embeddings_path) if relation_embeddings_path else None)
    return Vocabulary(
        labels,
        relations,
        lab,
        label_embeddings_encoder if lab is not None else "",
        rel,
        relation_embeddings_encoder if rel is not None else "",
    )


class EmbeddingCache:
    """In-memory embeddings: vocabulary matrices keyed by (encoder name, vocabulary hash), and per-string
    query vectors keyed by (encoder name, string)."""

    def __init__(self) -> None:
        self._vocab: dict[tuple[str, str], np.ndarray] = {}
        self._queries: dict[tuple[str, str], np.ndarray] = {}

    def vocabulary(
        self,
        encoder: TextEncoder,
        texts: Sequence[str],
        precomputed: np.ndarray | None = None,
        precomputed_encoder: str = "",
    ) -> np.ndarray:
        """The unit-row embedding matrix of a vocabulary (shipped rows if they come from this encoder)."""
        key = (encoder.name, vocabulary_hash(texts))
        hit = self._vocab.get(key)
        if hit is not None:
            return hit
        if (
            precomputed is not None
            and precomputed_encoder == encoder.name
            and precomputed.shape[1] == encoder.dim
        ):
            mat = l2_normalize(precomputed)
        elif texts:
            mat = np.asarray(encoder.encode(list(texts)), dtype=np.float32)
        else:
            mat = np.zeros((0, encoder.dim), dtype=np.float32)
        mat.setflags(write=False)
        self._vocab[key] = mat
        return mat

    def queries(self, encoder: TextEncoder, texts: Sequence[str]) -> np.ndarray:
        """Unit-row embeddings of query strings (each distinct string is encoded once per encoder)."""
        missing = list(dict.fromkeys(t for t in texts if (encoder.name, t) not in self._queries))
        if missing:
            vecs = np.asarray(encoder.encode(missing), dtype=np.float32)
            for t, v in zip(missing, vecs, strict=True):
                self._queries[(encoder.name, t)] = v
        if not texts:
            return np.zeros((0, encoder.dim), dtype=np.float32)
        return np.stack([self._queries[(encoder.name, t)] for t in texts])

    def clear_queries(self) -> None:
        """Forget the query vectors (keep the vocabulary matrices)."""
        self._queries.clear()

    def clear(self) -> None:
        """Forget everything."""
        self._vocab.clear()
        self._queries.clear()

    @property
    def vocabulary_keys(self) -> tuple[tuple[str, str], ...]:
        """(encoder name, vocabulary hash) of the cached matrices."""
        return tuple(self._vocab)


@dataclass(frozen=True, eq=False)
class RetrievalScores:
    """Queries × targets: the target's 0-based rank in each query's vocabulary ranking, and the cosine.

    Attributes:
        rank: Q×T int64; :data:`NO_RANK` where the target cannot be retrieved.
        cosine: Q×T float64 cosine to the target's vocabulary row; -inf where it cannot be retrieved.
    """

    rank: np.ndarray
    cosine: np.ndarray

    def hits(
        self, k: int, cosine_threshold: float | None = None, op: Comparison = Comparison.GT
    ) -> np.ndarray:
        """Q×T booleans: rank < K, or (with a threshold) the cosine passes it."""
        hit = self.rank < k
        if cosine_threshold is not None:
            hit = hit | compare(self.cosine, cosine_threshold, op)
        return hit


def retrieval_scores(
    query_vectors: np.ndarray,
    query_valid: np.ndarray,
    vocab_vectors: np.ndarray,
    vocab: Sequence[str],
    targets: Sequence[str],
) -> RetrievalScores:
    """Rank the vocabulary for every query and look up each target string's best rank and cosine.

    Args:
        query_vectors: Q×D unit rows.
        query_valid: Q booleans; an invalid query (empty string) retrieves nothing.
        vocab_vectors: V×D unit rows, aligned with ``vocab``.
        vocab: Vocabulary strings (duplicates allowed: the best rank / cosine among equal entries counts).
        targets: T ground-truth strings.
    """
    n_q, n_t = len(query_valid), len(targets)
    rank = np.full((n_q, n_t), NO_RANK, dtype=np.int64)
    cosine = np.full((n_q, n_t), -np.inf, dtype=np.float64)
    if n_q == 0 or n_t == 0 or len(vocab) == 0:
        return RetrievalScores(rank, cosine)
    q = np.asarray(query_vectors, dtype=np.float64).reshape(n_q, -1)
    v = np.asarray(vocab_vectors, dtype=np.float64).reshape(len(vocab), -1)
    sims = q @ v.T
    order = np.argsort(-sims, axis=1, kind="stable")
    ranks_of = np.empty_like(order)
    rows = np.arange(n_q)[:, None]
    ranks_of[rows, order] = np.arange(len(vocab))[None, :]
    positions: dict[str, list[int]] = {}
    for j, s in enumerate(vocab):
        positions.setdefault(s, []).append(j)
    valid = np.asarray(query_valid, dtype=bool)
    for t, s in enumerate(targets):
        idx = positions.get(s)
        if not idx:
            continue
        rank[:, t] = np.where(valid, ranks_of[:, idx].min(axis=1), NO_RANK)
        cosine[:, t] = np.where(valid, sims[:, idx].max(axis=1), -np.inf)
    return RetrievalScores(rank, cosine)
