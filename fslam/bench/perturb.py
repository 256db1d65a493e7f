"""Ground-truth perturbation study: how the graph metrics respond to known, growing errors.

The ground-truth graph of a log is turned into a prediction (the *oracle*), which is then perturbed at
increasing levels: a level is the fraction of the eligible nodes (or edges) that are perturbed. The
perturbed subsets are nested (a seeded permutation is cut at each level) and every item always gets the
same perturbation, so a higher level is the lower level plus more errors, and recall can only fall.

Kinds of perturbation:

* ``move``: the box is shifted along an axis by a multiple of its own extent (or by fixed metres) to a
  place where it overlaps no ground-truth box, so the node is lost and recalls nothing else;
* ``relabel_synonym``: the label becomes a synonym from the knowledge table (mild: label retrieval often
  still ranks the ground-truth label in the top K);
* ``relabel_unrelated``: the label becomes an unrelated word (strong);
* ``drop``: the node and its edges are removed;
* ``reassign_edges``: the object end of an edge moves to the nearest other node of the same role.

The evaluator counts only predicted nodes incident to an edge (evaluation.md §1.3), so ground-truth nodes
that take part in no relation could never be recalled, even by the ground truth itself. With
``attach_isolated`` every node without an edge gets a committed self-loop with an empty relation text
(in the oracle, and again after a perturbation: a node whose partner was dropped, or whose edges were
reassigned, keeps its place in the pool). It enters the candidate pool, and an empty predicate never
matches, so level 0 scores 100 % and each kind shows only its own effect.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from fslam.bench.suites import BenchError
from fslam.config import setting
from fslam.eval.profiles import EvalConfig
from fslam.eval.protocol import GraphEvaluator, gt_boxes
from fslam.eval.results import SceneResult
from fslam.graph.annotations import GroundTruthScene
from fslam.graph.boxes import aabb_arrays, iou_matrix
from fslam.graph.model import AABB, EdgeStatus, EdgeType, FunctionalGraph, GraphEdge, GraphNode
from fslam.perceive.knowledge import canonical_label, synonyms

__all__ = [
    "UNRELATED_LABELS",
    "PerturbConfig",
    "PerturbKind",
    "PerturbResult",
    "oracle_graph",
    "perturb_graph",
    "perturbation_study",
    "synonym_for",
]

#: Labels unrelated to any indoor functional scene (the ``relabel_unrelated`` pool).
UNRELATED_LABELS: tuple[str, ...] = (
    "bicycle",
    "giraffe",
    "surfboard",
    "violin",
    "traffic cone",
    "tennis racket",
    "sailboat",
    "pineapple",
    "telescope",
    "snowman",
)


class PerturbKind(enum.StrEnum):
    """A kind of ground-truth perturbation (see the module docstring)."""

    MOVE = "move"
    RELABEL_SYNONYM = "relabel_synonym"
    RELABEL_UNRELATED = "relabel_unrelated"
    DROP = "drop"
    REASSIGN_EDGES = "reassign_edges"


@dataclass(frozen=True)
class PerturbConfig:
    """The GT perturbation study."""

    kinds: tuple[PerturbKind, ...] = setting(tuple(PerturbKind), "Perturbation kinds, in table order.")
    levels: tuple[float, ...] = setting((0.0, 0.1, 0.25, 0.5), "Fractions of nodes (edges) perturbed.")
    seed: int = setting(0, "Seed of the perturbed subsets and of each item's perturbation.")
    move_box_fraction: float = setting(
        1.5, "move: shift along an axis by this multiple of the box's extent on that axis (min 1 cm)."
    )
    move_m: float = setting(0.0, "move: shift by this many metres instead (0 = use move_box_fraction).")
    attach_isolated: bool = setting(
        True, "Give GT nodes without relations an empty self-loop so they enter the candidate pool."
    )
    unrelated_labels: tuple[str, ...] = setting(UNRELATED_LABELS, "relabel_unrelated: labels drawn from.")

    def __post_init__(self) -> None:
        object.__setattr__(self, "kinds", tuple(PerturbKind(k) for k in self.kinds))
        object.__setattr__(self, "levels", tuple(float(v) for v in self.levels))
        if not self.kinds:
            raise BenchError("perturbation: 'kinds' is empty")
        bad = [v for v in self.levels if not 0.0 <= v <= 1.0]
        if bad or not self.levels:
            raise BenchError(f"perturbation: levels must be fractions in [0, 1], got {list(self.levels)}")
        if list(self.levels) != sorted(set(self.levels)):
            raise BenchError(f"perturbation: levels must be increasing, got {list(self.levels)}")
        if self.move_box_fraction <= 0 or self.move_m < 0:
            raise BenchError("perturbation: move_box_fraction must be > 0 and move_m >= 0")
        if not self.unrelated_labels:
            raise BenchError("perturbation: 'unrelated_labels' is empty")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for results and cache keys)."""
        return {
            "kinds": [k.value for k in self.kinds],
            "levels": list(self.levels),
            "seed": self.seed,
            "move_box_fraction": self.move_box_fraction,
            "move_m": self.move_m,
            "attach_isolated": self.attach_isolated,
            "unrelated_labels": list(self.unrelated_labels),
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> PerturbConfig:
        """Inverse of :meth:`to_dict` (missing keys keep their defaults; unknown keys are errors)."""
        known = {f for f in PerturbConfig.__dataclass_fields__}
        unknown = sorted(set(d) - known)
        if unknown:
            raise BenchError(f"perturbation: unknown key(s) {unknown}; known: {sorted(known)}")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return PerturbConfig(**kw)


@dataclass(frozen=True)
class PerturbResult:
    """One perturbed prediction and its scores.

    Attributes:
        kind: The perturbation.
        level: Fraction of the eligible items perturbed.
        n_eligible: Nodes (edges for ``reassign_edges``) that this kind can perturb.
        n_perturbed: How many were perturbed.
        results: One scene result per evaluator profile.
    """

    kind: PerturbKind
    level: float
    n_eligible: int
    n_perturbed: int
    results: tuple[SceneResult, ...] = field(default_factory=tuple)


def _graph_of(gt: GroundTruthScene | FunctionalGraph) -> FunctionalGraph:
    return gt.graph if isinstance(gt, GroundTruthScene) else gt


def oracle_graph(gt: GroundTruthScene | FunctionalGraph, *, attach_isolated: bool = True) -> FunctionalGraph:
    """The ground truth as a prediction: same ids, labels, roles, boxes and relations (no points).

    Args:
        gt: Ground truth.
        attach_isolated: Add a committed, empty-text self-loop to every node without a relation (see the
            module docstring).
    """
    g = _graph_of(gt)
    nodes = [GraphNode(n.node_id, n.label, n.role, n.box) for n in g.nodes]
    edges = [
        GraphEdge(e.src, e.dst, e.edge_type, e.relation_text, status=EdgeStatus.COMMITTED, support_count=1)
        for e in g.edges
    ]
    oracle = FunctionalGraph(tuple(nodes), tuple(edges), g.frame, dict(g.meta))
    return _attach_isolated(oracle) if attach_isolated else oracle


def _attach_isolated(graph: FunctionalGraph) -> FunctionalGraph:
    """Replace the attachment self-loops: one per node without a (real) edge."""
    real = [e for e in graph.edges if not e.extra.get("attach")]
    used = {e.src for e in real} | {e.dst for e in real}
    loops = [
        GraphEdge(n.node_id, n.node_id, EdgeType.REMOTE, "", status=EdgeStatus.COMMITTED, extra={"attach": 1})
        for n in graph.nodes
        if n.node_id not in used
    ]
    return graph.with_edges([*real, *loops])


def synonym_for(label: str, rng: np.random.Generator) -> str | None:
    """A synonym of ``label`` from the knowledge table, or None when it has none.

    A composite ground-truth label (``"foucet / handle"``) is relabelled through one of its parts.
    """
    parts = [p.strip() for p in label.split("/") if p.strip()] or [label]
    options: list[str] = []
    for part in parts:
        canon = canonical_label(part)
        for s in (canon, *synonyms(canon)):
            if s not in (label, part) and s not in options:
                options.append(s)
    if not options:
        return None
    return options[int(rng.integers(len(options)))]


def _unrelated_for(label: str, pool: Sequence[str], rng: np.random.Generator) -> str:
    canon = {canonical_label(p.strip()) for p in label.split("/")}
    options = [p for p in pool if canonical_label(p) not in canon and p != label]
    if not options:
        raise BenchError(f"perturbation: no unrelated label for {label!r} in {list(pool)}")
    return options[int(rng.integers(len(options)))]


def _moved(
    box: AABB, rng: np.random.Generator, cfg: PerturbConfig, obstacles: tuple[np.ndarray, np.ndarray]
) -> AABB:
    """Shift ``box`` along an axis, preferring the shortest shift that clears every ground-truth box.

    Directions (±x, ±y, ±z) are tried in a seeded order, each at 1, 2 and 4 times the base shift; the
    first candidate that overlaps no obstacle wins (so a moved node cannot recall another node by
    accident), else the first direction at the base shift.
    """
    lo, hi = np.array(box.min_xyz), np.array(box.max_xyz)
    ext = hi - lo
    directions = [(a, s) for a in range(3) for s in (1.0, -1.0)]
    order = rng.permutation(len(directions))
    o_min, o_max = obstacles

    def shift(axis: int, sign: float, mult: float) -> np.ndarray:
        d = np.zeros(3)
        base = cfg.move_m if cfg.move_m > 0 else cfg.move_box_fraction * max(float(ext[axis]), 0.01)
        d[axis] = sign * mult * base
        return d

    for mult in (1.0, 2.0, 4.0):
        for j in order:
            d = shift(*directions[j], mult)
            if len(o_min) == 0 or not np.any(iou_matrix(lo + d, hi + d, o_min, o_max) > 0.0):
                return AABB(tuple(lo + d), tuple(hi + d), box.frame)
    d = shift(*directions[order[0]], 1.0)
    return AABB(tuple(lo + d), tuple(hi + d), box.frame)


def _centre(box: AABB) -> np.ndarray:
    return 0.5 * (np.array(box.min_xyz) + np.array(box.max_xyz))


def _count(level: float, n: int) -> int:
    return min(n, round(level * n))


def perturb_graph(
    base: FunctionalGraph,
    kind: PerturbKind | str,
    level: float,
    config: PerturbConfig | None = None,
    *,
    obstacles: Sequence[AABB] | None = None,
) -> tuple[FunctionalGraph, int, int]:
    """Perturb a prediction (usually :func:`oracle_graph`) at one level.

    Each item's perturbation is drawn from a generator seeded by ``config.seed``, the kind and the item,
    and the perturbed items are a prefix of a seeded permutation, so levels are nested.

    Args:
        base: The unperturbed prediction.
        kind: The perturbation.
        level: Fraction of the eligible items to perturb.
        config: Study settings.
        obstacles: Boxes a moved node should clear (default: the boxes of ``base``); pass the ground-truth
            boxes of every evaluator profile.

    Returns:
        The perturbed graph, the number of eligible items, and the number perturbed.
    """
    cfg = config or PerturbConfig()
    obs = aabb_arrays(list(obstacles) if obstacles is not None else [n.box for n in base.nodes])
    graph, n_eligible, n_done = _perturb(base, PerturbKind(kind), level, cfg, obs)
    if cfg.attach_isolated:
        graph = _attach_isolated(graph)
    return graph, n_eligible, n_done


def _perturb(
    base: FunctionalGraph,
    k: PerturbKind,
    level: float,
    cfg: PerturbConfig,
    obstacles: tuple[np.ndarray, np.ndarray],
) -> tuple[FunctionalGraph, int, int]:
    kind_index = list(PerturbKind).index(k)
    order_rng = np.random.default_rng([cfg.seed, kind_index, 0])
    item_rng = [np.random.default_rng([cfg.seed, kind_index, 1, i]) for i in range(len(base.nodes))]
    real_edges = [e for e in base.edges if not e.extra.get("attach")]

    if k is PerturbKind.REASSIGN_EDGES:
        by_role: dict[Any, list[GraphNode]] = {}
        for n in base.nodes:
            by_role.setdefault(n.role, []).append(n)

        def others(e: GraphEdge) -> list[GraphNode]:
            return [n for n in by_role[base.node(e.dst).role] if n.node_id not in (e.dst, e.src)]

        eligible = [i for i, e in enumerate(real_edges) if others(e)]
        chosen = {eligible[j] for j in order_rng.permutation(len(eligible))[: _count(level, len(eligible))]}
        edges = []
        for i, e in enumerate(real_edges):
            if i in chosen:
                c = _centre(base.node(e.dst).box)
                nearest = min(others(e), key=lambda n: (float(np.linalg.norm(_centre(n.box) - c)), n.node_id))
                e = replace(e, dst=nearest.node_id)
            edges.append(e)
        return base.with_edges(edges), len(eligible), len(chosen)

    new_labels: dict[int, str] = {}
    if k is PerturbKind.RELABEL_SYNONYM:
        for i, n in enumerate(base.nodes):
            s = synonym_for(n.label, item_rng[i])
            if s is not None:
                new_labels[i] = s
        eligible = sorted(new_labels)
    else:
        eligible = list(range(len(base.nodes)))
    perm = order_rng.permutation(len(eligible))
    chosen = {eligible[j] for j in perm[: _count(level, len(eligible))]}
    if k is PerturbKind.DROP:
        gone = {base.nodes[i].node_id for i in chosen}
        nodes = [n for i, n in enumerate(base.nodes) if i not in chosen]
        edges = [e for e in real_edges if e.src not in gone and e.dst not in gone]
        return FunctionalGraph(tuple(nodes), tuple(edges), base.frame, base.meta), len(eligible), len(chosen)
    nodes = []
    for i, n in enumerate(base.nodes):
        if i in chosen:
            if k is PerturbKind.MOVE:
                n = replace(n, box=_moved(n.box, item_rng[i], cfg, obstacles))
            elif k is PerturbKind.RELABEL_SYNONYM:
                n = replace(n, label=new_labels[i])
            else:
                n = replace(n, label=_unrelated_for(n.label, cfg.unrelated_labels, item_rng[i]))
        nodes.append(n)
    return base.with_nodes(nodes), len(eligible), len(chosen)


def perturbation_study(
    gt: GroundTruthScene | FunctionalGraph,
    config: PerturbConfig | None = None,
    *,
    evaluator: GraphEvaluator | None = None,
    scene_id: str | None = None,
) -> list[PerturbResult]:
    """Evaluate every kind × level of perturbation of ``gt`` under every profile of the evaluator.

    Args:
        gt: Ground truth (a :class:`GroundTruthScene` keeps its failed-relation count).
        config: Study settings.
        evaluator: Evaluator (its config names the profiles; default: both profiles, encoders loaded).
        scene_id: Scene id written into the results (default: the ground truth's).
    """
    cfg = config or PerturbConfig()
    ev = evaluator or GraphEvaluator(EvalConfig())
    base = oracle_graph(gt, attach_isolated=cfg.attach_isolated)
    obstacles = [n.box for n in base.nodes]
    for profile in ev.config.profiles:
        obstacles += gt_boxes(_graph_of(gt), ev.config.settings_for(profile))
    out = []
    for kind in cfg.kinds:
        for level in cfg.levels:
            pred, n_eligible, n_done = perturb_graph(base, kind, level, cfg, obstacles=obstacles)
            results = ev.evaluate_scene_profiles(
                gt, pred, scene_id=scene_id, sequence_id=f"{kind.value}@{level}"
            )
            out.append(PerturbResult(kind, level, n_eligible, n_done, results))
    return out
