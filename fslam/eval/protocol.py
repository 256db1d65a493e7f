"""The graph evaluator: node and triplet Recall@K of a predicted functional graph against ground truth.

Typical use::

    evaluator = GraphEvaluator(EvalConfig())            # loads the text encoders on first use
    gt = load_ground_truth(ann_json, rel_json, "0kitchen", "scans/0kitchen.ply")
    results = evaluator.evaluate_scene_profiles(gt, pred_graph, vocabulary=vocab)   # one per profile
    summary = aggregate(list_of_scene_results)          # micro and macro over sequences

Both profiles share box construction, IoU, label retrieval (with one embedding cache) and ground-truth
loading; :mod:`fslam.eval.profiles` lists what differs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fslam.eval.encoders import EncoderPair, TextEncoder, load_encoders
from fslam.eval.errors import EvalError
from fslam.eval.nodes import evaluate_nodes, node_categories
from fslam.eval.profiles import BoxFit, EvalConfig, Profile, ProfileSettings
from fslam.eval.results import (
    TRIPLET_METRICS,
    DatasetResult,
    MacroRecall,
    NodeRecall,
    Recall,
    SceneResult,
    TripletRecall,
)
from fslam.eval.retrieval import EmbeddingCache, RetrievalScores, Vocabulary, retrieval_scores
from fslam.eval.triplets import evaluate_triplets
from fslam.graph.annotations import GroundTruthScene
from fslam.graph.boxes import AABB, aabb_arrays, check_transform, iou_matrix, obb_hull_aabb, tight_aabb
from fslam.graph.errors import GraphError
from fslam.graph.model import FunctionalGraph, GraphNode, Triplet

__all__ = ["GraphEvaluator", "aggregate", "evaluate_scene", "gt_boxes"]


def gt_boxes(gt: FunctionalGraph, settings: ProfileSettings) -> list[AABB]:
    """The profile's box of every GT node: fitted to its points, or its stored box when it has none."""
    out = []
    for node in gt.nodes:
        if node.points is None or node.points.shape[0] == 0:
            out.append(node.box)
        elif settings.box_fit is BoxFit.OBB_HULL:
            out.append(obb_hull_aabb(node.points, gt.frame, use_hull=settings.obb_pca_on_hull))
        else:
            out.append(tight_aabb(node.points, gt.frame))
    return out


@dataclass(frozen=True, eq=False)
class _Prepared:
    """Per-scene inputs shared by the K passes of one profile."""

    gt_ids: list[str]
    cand_ids: list[str]
    iou: np.ndarray
    labels: RetrievalScores
    relations: RetrievalScores
    gt_triplets: tuple[Triplet, ...]
    gt_element: np.ndarray
    gt_object: np.ndarray
    pred_element: np.ndarray
    pred_object: np.ndarray
    n_pred_triplets: int


class GraphEvaluator:
    """Evaluates predicted graphs against ground truth under the configured profiles.

    Args:
        config: Evaluation config (profiles, their settings, encoder selection).
        encoders: Label / relation encoders; loaded from ``config.encoders`` on first use when omitted.
        cache: Embedding cache (vocabulary matrices and query vectors), shared across scenes.
    """

    def __init__(
        self,
        config: EvalConfig | None = None,
        *,
        encoders: EncoderPair | None = None,
        cache: EmbeddingCache | None = None,
    ) -> None:
        self.config = config or EvalConfig()
        self._encoders = encoders
        self.cache = cache or EmbeddingCache()

    @property
    def encoders(self) -> EncoderPair:
        """The encoders (loaded lazily)."""
        if self._encoders is None:
            self._encoders = load_encoders(self.config.encoders)
        return self._encoders

    def _scores(
        self,
        encoder: TextEncoder,
        queries: Sequence[str],
        vocab: Sequence[str],
        targets: Sequence[str],
        precomputed: np.ndarray | None,
        precomputed_encoder: str,
    ) -> RetrievalScores:
        V = self.cache.vocabulary(encoder, vocab, precomputed, precomputed_encoder)
        Q = self.cache.queries(encoder, [q for q in queries])
        valid = np.array([bool(q) for q in queries], dtype=bool)
        return retrieval_scores(Q, valid, V, vocab, targets)

    def _prepare(
        self, gt: FunctionalGraph, pred: FunctionalGraph, settings: ProfileSettings, vocab: Vocabulary
    ) -> _Prepared:
        gt_ids = [n.node_id for n in gt.nodes]
        gt_index = {g: i for i, g in enumerate(gt_ids)}
        triplets = pred.triplets(
            committed_only=settings.committed_only, complete_chains=settings.complete_chains
        )
        used = {t.element_id for t in triplets} | {t.object_id for t in triplets}
        cands: list[GraphNode] = [n for n in pred.nodes if n.node_id in used]
        cand_ids = [n.node_id for n in cands]
        cand_index = {c: i for i, c in enumerate(cand_ids)}
        g_min, g_max = aabb_arrays(gt_boxes(gt, settings))
        p_min, p_max = aabb_arrays([n.box for n in cands])
        iou = iou_matrix(g_min, g_max, p_min, p_max)
        enc = self.encoders
        labels = self._scores(
            enc.labels,
            [n.label for n in cands],
            vocab.labels,
            [n.label for n in gt.nodes],
            vocab.label_embeddings,
            vocab.label_embeddings_encoder,
        )
        gt_trips = gt.triplets(committed_only=False)
        relations = self._scores(
            enc.relations,
            [t.relation_text for t in triplets],
            vocab.relations,
            [t.relation_text for t in gt_trips],
            vocab.relation_embeddings,
            vocab.relation_embeddings_encoder,
        )
        return _Prepared(
            gt_ids=gt_ids,
            cand_ids=cand_ids,
            iou=iou,
            labels=labels,
            relations=relations,
            gt_triplets=gt_trips,
            gt_element=np.array([gt_index[t.element_id] for t in gt_trips], dtype=np.int64),
            gt_object=np.array([gt_index[t.object_id] for t in gt_trips], dtype=np.int64),
            pred_element=np.array([cand_index[t.element_id] for t in triplets], dtype=np.int64),
            pred_object=np.array([cand_index[t.object_id] for t in triplets], dtype=np.int64),
            n_pred_triplets=len(triplets),
        )

    def evaluate_scene(
        self,
        gt: GroundTruthScene | FunctionalGraph,
        pred: FunctionalGraph,
        *,
        profile: Profile | str = Profile.OPENFUNGRAPH,
        vocabulary: Vocabulary | None = None,
        T_gt_pred: np.ndarray | None = None,
        scale: float = 1.0,
        scene_id: str | None = None,
        sequence_id: str = "",
    ) -> SceneResult:
        """Evaluate one prediction under one profile.

        Args:
            gt: Ground truth (a :class:`GroundTruthScene`, whose failed relations are counted, or a graph).
            pred: The predicted graph.
            profile: ``openfungraph`` or ``hhofg``.
            vocabulary: The dataset-wide vocabularies; default: the labels and relation texts of ``gt``.
            T_gt_pred: Optional 4×4 mapping the prediction into the GT frame (the ATE alignment); boxes are
                re-boxed axis-aligned from their mapped corners.
            scale: Scale of that alignment (``x' = scale * R x + t``).
            scene_id: Scene id for the result (default: the GT scene id or the graph's ``meta``).
            sequence_id: Sequence / video id for the result.

        Raises:
            EvalError: A bad transform, or no encoder available.
        """
        prof = Profile(profile)
        settings = self.config.settings_for(prof)
        if isinstance(gt, GroundTruthScene):
            gt_graph, failed, sid = gt.graph, len(gt.failed_relations), gt.scene_id
        else:
            gt_graph, failed, sid = gt, 0, str(gt.meta.get("scene_id", ""))
        alignment = None
        if T_gt_pred is not None:
            try:
                M = check_transform(T_gt_pred, scale, "prediction alignment T_gt_pred")
            except GraphError as exc:
                raise EvalError(str(exc)) from None
            pred = pred.transformed(M, scale, gt_graph.frame)
            alignment = (tuple(float(x) for x in M.reshape(-1)), float(scale))
        vocab = vocabulary or Vocabulary.from_graphs([gt_graph])
        prep = self._prepare(gt_graph, pred, settings, vocab)
        nodes = evaluate_nodes(
            prep.gt_ids, prep.cand_ids, node_categories(gt_graph, settings), prep.iou, prep.labels, settings
        )
        triplets = evaluate_triplets(
            prep.gt_triplets,
            prep.gt_element,
            prep.gt_object,
            prep.pred_element,
            prep.pred_object,
            prep.iou,
            prep.labels,
            prep.relations,
            settings,
        )
        enc = self.encoders
        return SceneResult(
            scene_id=sid if scene_id is None else scene_id,
            sequence_id=sequence_id,
            profile=prof.value,
            label_encoder=enc.labels.name,
            relation_encoder=enc.relations.name,
            nodes=nodes,
            triplets=triplets,
            n_gt_nodes=len(gt_graph.nodes),
            n_gt_relations=len(prep.gt_triplets),
            n_failed_relations=failed,
            n_pred_nodes=len(pred.nodes),
            n_pred_candidates=len(prep.cand_ids),
            n_pred_triplets=prep.n_pred_triplets,
            gt_frame=gt_graph.frame,
            pred_frame=pred.frame,
            alignment=alignment,
        )

    def aggregate(self, results: Sequence[SceneResult]) -> DatasetResult:
        """:func:`aggregate` with the primary aggregation of the results' profile from the config."""
        if not results:
            raise EvalError("aggregate: no scene results")
        primary = self.config.settings_for(results[0].profile).aggregation.value
        return aggregate(results, primary_aggregation=primary)

    def evaluate_scene_profiles(
        self,
        gt: GroundTruthScene | FunctionalGraph,
        pred: FunctionalGraph,
        **kwargs: object,
    ) -> tuple[SceneResult, ...]:
        """:meth:`evaluate_scene` under every profile of ``config.profiles``, in order."""
        return tuple(
            self.evaluate_scene(gt, pred, profile=p, **kwargs)  # type: ignore[arg-type]
            for p in self.config.profiles
        )


def evaluate_scene(
    gt: GroundTruthScene | FunctionalGraph,
    pred: FunctionalGraph,
    *,
    profile: Profile | str = Profile.OPENFUNGRAPH,
    config: EvalConfig | None = None,
    encoders: EncoderPair | None = None,
    vocabulary: Vocabulary | None = None,
    T_gt_pred: np.ndarray | None = None,
    scale: float = 1.0,
) -> SceneResult:
    """One-shot :meth:`GraphEvaluator.evaluate_scene` (no cache kept between calls)."""
    return GraphEvaluator(config, encoders=encoders).evaluate_scene(
        gt, pred, profile=profile, vocabulary=vocabulary, T_gt_pred=T_gt_pred, scale=scale
    )


def _pool_nodes(results: Sequence[SceneResult], k: int) -> NodeRecall:
    pooled: dict[str, Recall] = {}
    for r in results:
        for name, rec in r.node(k).categories.items():
            pooled[name] = pooled[name] + rec if name in pooled else rec
    return NodeRecall(k, pooled)


def _pool_triplets(results: Sequence[SceneResult], k: int) -> TripletRecall:
    trips = [r.triplet(k) for r in results]
    zero = trips[0].edge_pred.zero_if_empty
    return TripletRecall(
        k,
        node_assoc=sum((t.node_assoc for t in trips), Recall(0, 0)),
        edge_pred=sum((t.edge_pred for t in trips), Recall(0, 0, zero)),
        overall=sum((t.overall for t in trips), Recall(0, 0)),
    )


def _mean(values: Sequence[float | None]) -> float | None:
    defined = [v for v in values if v is not None]
    return sum(defined) / len(defined) if defined else None


def aggregate(results: Sequence[SceneResult], *, primary_aggregation: str = "") -> DatasetResult:
    """Micro (pooled counts) and macro (mean of per-scene values) aggregates of one profile's results.

    Micro pooling is HH's "dataset micro recall": a scene evaluated for two sequences counts twice. Macro
    leaves out scenes where a value is undefined (e.g. no GT elements).

    Raises:
        EvalError: No results, or results of different profiles / encoders / K values.
    """
    if not results:
        raise EvalError("aggregate: no scene results")
    first = results[0]
    for r in results[1:]:
        if (r.profile, r.label_encoder, r.relation_encoder) != (
            first.profile,
            first.label_encoder,
            first.relation_encoder,
        ):
            raise EvalError(
                f"aggregate: scene '{r.scene_id}' was evaluated with {r.profile} / {r.label_encoder} / "
                f"{r.relation_encoder}, scene '{first.scene_id}' with {first.profile} / "
                f"{first.label_encoder} / {first.relation_encoder}"
            )
        if [n.k for n in r.nodes] != [n.k for n in first.nodes] or [t.k for t in r.triplets] != [
            t.k for t in first.triplets
        ]:
            raise EvalError(
                f"aggregate: scene '{r.scene_id}' has other K values than scene '{first.scene_id}'"
            )
    node_ks = [n.k for n in first.nodes]
    trip_ks = [t.k for t in first.triplets]
    micro_nodes = tuple(_pool_nodes(results, k) for k in node_ks)
    micro_trips = tuple(_pool_triplets(results, k) for k in trip_ks)
    macro_nodes = tuple(
        MacroRecall(
            k, {c: _mean([r.node(k).categories[c].value for r in results]) for c in first.node(k).categories}
        )
        for k in node_ks
    )
    macro_trips = tuple(
        MacroRecall(k, {m: _mean([r.triplet(k).metric(m).value for r in results]) for m in TRIPLET_METRICS})
        for k in trip_ks
    )
    if not primary_aggregation:
        primary_aggregation = "micro" if first.profile == Profile.HHOFG.value else "per_scene"
    return DatasetResult(
        profile=first.profile,
        label_encoder=first.label_encoder,
        relation_encoder=first.relation_encoder,
        primary_aggregation=primary_aggregation,
        scenes=tuple(results),
        micro_nodes=micro_nodes,
        micro_triplets=micro_trips,
        macro_nodes=macro_nodes,
        macro_triplets=macro_trips,
    )
