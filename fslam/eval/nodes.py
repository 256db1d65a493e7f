"""Node Recall@K (evaluation.md §1): geometric gate, label retrieval, existence or one-to-one matching."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from fslam.eval.matching import first_valid, one_to_one
from fslam.eval.profiles import Matching, NodeCategories, ProfileSettings
from fslam.eval.results import NodeRecall, Recall
from fslam.eval.retrieval import RetrievalScores, compare
from fslam.graph.annotations import topology_roles
from fslam.graph.model import FunctionalGraph, Role

__all__ = ["evaluate_nodes", "node_categories"]


def node_categories(gt: FunctionalGraph, settings: ProfileSettings) -> dict[str, np.ndarray]:
    """Boolean masks over the GT nodes, per category, in table order (``overall`` last).

    OFG (``label_list``): ``element`` iff the GT label is one of ``settings.element_labels``, else
    ``object``. HH (``topology``): roles from the GT relation topology (``O``, ``C``, ``U``).
    """
    n = len(gt.nodes)
    if settings.node_categories is NodeCategories.LABEL_LIST:
        elements = set(settings.element_labels)
        is_el = np.array([node.label in elements for node in gt.nodes], dtype=bool)
        return {"object": ~is_el, "element": is_el, "overall": np.ones(n, dtype=bool)}
    pairs = [(t.element_id, t.object_id) for t in gt.triplets(committed_only=False)]
    roles = topology_roles([node.node_id for node in gt.nodes], pairs)
    out = {r.value: np.array([roles[node.node_id] is r for node in gt.nodes], dtype=bool) for r in Role}
    out["overall"] = np.ones(n, dtype=bool)
    return out


def evaluate_nodes(
    gt_ids: Sequence[str],
    pred_ids: Sequence[str],
    categories: Mapping[str, np.ndarray],
    iou: np.ndarray,
    labels: RetrievalScores,
    settings: ProfileSettings,
) -> tuple[NodeRecall, ...]:
    """Node recall at every ``settings.node_ks``.

    Args:
        gt_ids: GT node ids (G).
        pred_ids: Candidate predicted node ids (P): nodes incident to an evaluated edge.
        categories: Category → G-mask, from :func:`node_categories`.
        iou: G×P IoU of GT boxes and candidate boxes.
        labels: P×G retrieval of each GT label from each candidate label.
        settings: The profile.
    """
    geo = compare(iou, settings.iou_threshold, settings.iou_comparison)
    threshold = settings.node_cosine_threshold if settings.cosine_alternative else None
    out = []
    for k in settings.node_ks:
        valid = geo & labels.hits(k, threshold, settings.cosine_comparison).T
        recalls: dict[str, Recall] = {}
        overall_match = np.full(len(gt_ids), -1, dtype=np.int64)
        if settings.matching is Matching.EXISTENCE:
            overall_match = first_valid(valid)
            hit = overall_match >= 0
            for name, mask in categories.items():
                recalls[name] = Recall(int(np.count_nonzero(hit & mask)), int(np.count_nonzero(mask)))
        else:
            for name, mask in categories.items():
                rows = np.flatnonzero(mask)
                match = one_to_one(valid[rows], iou[rows])
                recalls[name] = Recall(int(np.count_nonzero(match >= 0)), int(rows.size))
                if name == "overall":
                    overall_match[rows] = match
        matches = {
            g: (pred_ids[j] if j >= 0 else None) for g, j in zip(gt_ids, overall_match.tolist(), strict=True)
        }
        out.append(NodeRecall(k, recalls, matches))
    return tuple(out)
