"""Triplet Recall@K (evaluation.md §2): Node Assoc., Edge Pred. and Overall Triplets."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fslam.eval.matching import first_valid, one_to_one
from fslam.eval.profiles import Matching, ProfileSettings
from fslam.eval.results import Recall, TripletMatch, TripletRecall
from fslam.eval.retrieval import RetrievalScores, compare
from fslam.graph.model import Triplet

__all__ = ["evaluate_triplets"]


def evaluate_triplets(
    gt_triplets: Sequence[Triplet],
    gt_element: np.ndarray,
    gt_object: np.ndarray,
    pred_element: np.ndarray,
    pred_object: np.ndarray,
    iou: np.ndarray,
    labels: RetrievalScores,
    relations: RetrievalScores,
    settings: ProfileSettings,
) -> tuple[TripletRecall, ...]:
    """Triplet recall at every ``settings.triplet_ks``.

    A predicted edge associates a GT relation when its element passes the geometric and label gates
    against the GT element and its object against the GT object (the same K for both endpoints and the
    predicate, §2.5); it recalls the relation when the predicate is retrieved too. OFG counts existence
    (any edge, many relations per edge); HH solves two one-to-one assignments (endpoints; endpoints and
    predicate) with pair quality the mean of the two endpoint IoUs.

    Args:
        gt_triplets: The R valid GT relations (element → object).
        gt_element: R indices of the GT element nodes (rows of ``iou``).
        gt_object: R indices of the GT object nodes.
        pred_element: E indices of the predicted element nodes (columns of ``iou``).
        pred_object: E indices of the predicted object nodes.
        iou: G×P IoU of GT nodes and candidate predicted nodes.
        labels: P×G label retrieval.
        relations: E×R retrieval of each GT relation text from each predicted relation text.
        settings: The profile.
    """
    n_rel, n_edge = len(gt_triplets), len(pred_element)
    ge = np.asarray(gt_element, dtype=np.int64)[:, None]
    go = np.asarray(gt_object, dtype=np.int64)[:, None]
    pe = np.asarray(pred_element, dtype=np.int64)[None, :]
    po = np.asarray(pred_object, dtype=np.int64)[None, :]
    geo = compare(iou, settings.iou_threshold, settings.iou_comparison)
    if n_rel and n_edge:
        quality = 0.5 * (iou[ge, pe] + iou[go, po])
    else:
        quality = np.zeros((n_rel, n_edge))
    label_thr = settings.triplet_label_cosine_threshold if settings.cosine_alternative else None
    rel_thr = settings.relation_cosine_threshold if settings.cosine_alternative else None
    out = []
    for k in settings.triplet_ks:
        node_ok = geo & labels.hits(k, label_thr, settings.cosine_comparison).T
        if n_rel and n_edge:
            ends = node_ok[ge, pe] & node_ok[go, po]
            full = ends & relations.hits(k, rel_thr, settings.cosine_comparison).T
        else:
            ends = np.zeros((n_rel, n_edge), dtype=bool)
            full = ends
        if settings.matching is Matching.EXISTENCE:
            assoc = first_valid(ends)
            recalled = first_valid(full)
        else:
            assoc = one_to_one(ends, quality)
            recalled = one_to_one(full, quality)
        n_assoc = int(np.count_nonzero(assoc >= 0))
        n_full = int(np.count_nonzero(recalled >= 0))
        matches = tuple(
            TripletMatch(
                t.element_id,
                t.object_id,
                t.relation_text,
                int(a) if a >= 0 else None,
                int(r) if r >= 0 else None,
            )
            for t, a, r in zip(gt_triplets, assoc.tolist(), recalled.tolist(), strict=True)
        )
        out.append(
            TripletRecall(
                k,
                node_assoc=Recall(n_assoc, n_rel),
                edge_pred=Recall(n_full, n_assoc, settings.edge_pred_empty_is_zero),
                overall=Recall(n_full, n_rel),
                matches=matches,
            )
        )
    return tuple(out)
