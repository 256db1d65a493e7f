"""Every constant of the online functional-graph mapper, with its default and a one-line doc.

Defaults follow the paper's equations; where the reference code (mapper.md) adds a safeguard the paper
does not have, the safeguard is a named boolean option whose default reproduces the reference
(``replays/paper-exact.toml`` turns them all off). Section numbers refer to
``reference/mapper.md``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from fslam.config import check_range, setting
from fslam.msgs import Role

__all__ = [
    "AnchorConfig",
    "AssocConfig",
    "AssocMode",
    "CabinetConfig",
    "ConsolidationConfig",
    "EvidenceMode",
    "FinalAdjustConfig",
    "LocalConfig",
    "MapConfig",
    "PerRole",
    "RemoteConfig",
]


@dataclass(frozen=True)
class PerRole:
    """A value per node role."""

    o: float = setting(0.0, "Value for objects (O).")
    c: float = setting(0.0, "Value for functional carriers (C).")
    u: float = setting(0.0, "Value for interaction units (U).")

    def get(self, role: Role) -> float:
        """The value of a role."""
        return {Role.O: self.o, Role.C: self.c, Role.U: self.u}[role]


def _per_role(o: float, c: float, u: float, doc: str) -> PerRole:
    return setting(PerRole(o, c, u), doc)


class AssocMode(enum.StrEnum):
    """Node association."""

    FUNCTIONAL = "functional"  # the paper: anchor geometry + functional context, Hungarian per role
    OPENFUNGRAPH = "openfungraph"  # ablation: world-frame 3D overlap + label similarity, greedy


class EvidenceMode(enum.StrEnum):
    """Per-frame local relation support u_t."""

    PAPER = "paper"  # u_t = max η (paper Eqs. 1, 4)
    REFERENCE = "reference"  # 2·selected + mask + 0.5·contain + 0.2 + 0.5·G^p − penalties (mapper.md §7.1)


@dataclass(frozen=True)
class AssocConfig:
    """Node association (paper Eq. 3 and supplementary; mapper.md §5)."""

    mode: AssocMode = setting(AssocMode.FUNCTIONAL, "functional (paper) or openfungraph (ablation).")
    w_overlap: float = setting(0.45, "Stage-1 weight of the projection overlap O.")
    w_dist: float = setting(0.15, "Stage-1 weight of the distance term D.")
    w_label: float = setting(0.30, "Stage-1 weight of the label term L.")
    w_subtype: float = setting(0.10, "Stage-1 weight of the subtype term T.")
    w_parent: float = setting(0.10, "Stage-1 weight of the parent-consistency term C.")
    w_penalty: float = setting(0.05, "Stage-1 weight of the parent penalty P (reference; paper: 0).")
    tau_scale: float = setting(1.2, "τ = clamp(tau_scale · node bbox diagonal, τ_min, τ_max).")
    tau_min: PerRole = _per_role(0.15, 0.08, 0.04, "Lower bound of τ per role (metres).")
    tau_max: PerRole = _per_role(1.2, 0.6, 0.35, "Upper bound of τ per role (metres).")
    label_same: float = setting(1.0, "L when the label equals the node's dominant label.")
    label_current: float = setting(0.85, "L when it equals the node's current label (reference tier).")
    label_seen: float = setting(0.7, "L when the label is in the node's label history.")
    label_other: float = setting(0.1, "L otherwise.")
    label_dominance: float = setting(3.0, "A label is dominant when its count ≥ this × the runner-up's.")
    subtype_neutral: float = setting(0.5, "T when either side has no reliable subtype.")
    parent_geom_w: float = setting(0.80, "C_par weight of the parent geometric consistency G^p.")
    parent_role_w: float = setting(0.15, "C_par weight of the parent role agreement R^p.")
    parent_label_w: float = setting(0.05, "C_par weight of the parent label agreement L^p.")
    penalty_preferred: float = setting(0.4, "P is lowered by this when the historical parent is preferred.")
    penalty_fallback: float = setting(0.6, "P is raised by this for a fallback parent under prefer_carrier.")
    hard_label_gate: bool = setting(
        True, "Safeguard: reject label alias similarity < 0.8 without overlap ≥ 0.8."
    )
    label_gate_similarity: float = setting(0.8, "Label gate: minimum alias similarity.")
    label_gate_overlap: float = setting(0.8, "Label gate: overlap that bypasses it.")
    label_alias_groups: tuple[tuple[str, ...], ...] = setting(
        (
            ("door", "cabinet door"),
            ("knob", "dial"),
            ("handle", "lever", "door handle", "cabinet door handle"),
            ("drawer", "cabinet drawer"),
            ("faucet", "tap"),
            ("stove", "cooktop", "burner"),
            ("switch", "light switch"),
            ("cabinet", "cupboard"),
        ),
        "Label alias groups (reference LEGACY_ALIAS_GROUPS, §5.3 step 4).",
    )
    label_alias_sim: float = setting(0.9, "Alias similarity of two different labels of one alias group.")
    min_iou: float = setting(0.0, "Minimum projected IoU (0 = off).")
    require_overlap: bool = setting(True, "Reject pairs whose effective overlap O is 0.")
    parent_conflict: bool = setting(True, "Safeguard: reject C_par below the conflict threshold.")
    parent_conflict_thr1: float = setting(0.30, "Parent hard-conflict threshold, stage 1.")
    parent_conflict_thr2: float = setting(0.35, "Parent hard-conflict threshold, stage 2.")
    parent_conflict_min_support: int = setting(
        2, "A top-1 (not stable) historical parent flags a conflict from this many support frames."
    )
    parent_soften_min_support: int = setting(
        3, "Stage-1 conflict softening: a stable historical parent with at least this support."
    )
    continuity: bool = setting(True, "Safeguard: continuity rescue from the recent-box prior (§5.3).")
    recent_gap_frames: int = setting(2, "Recent-box prior: maximum frame gap.")
    recent_min_overlap: float = setting(0.15, "Recent-box prior: minimum overlap.")
    recent_min_obs: int = setting(2, "Recent-box prior: minimum node observations.")
    continuity_c_overlap_w: float = setting(0.15, "C continuity: O := this × recent overlap.")
    continuity_c_tau_boost: float = setting(0.15, "C continuity: τ boost per unit recent overlap.")
    continuity_c_min_obs: int = setting(3, "C continuity: observations that make a carrier mature.")
    continuity_c_source_boost: tuple[float, float, float, float] = setting(
        (0.06, 0.05, 0.10, 0.08),
        "C continuity: τ boost when O > 0, for a fused / stable / provisional / candidate anchor.",
    )
    carrier_rerank: bool = setting(True, "Safeguard: geometry-confidence re-rank of carrier candidates.")
    carrier_rerank_w: float = setting(0.12, "Carrier re-rank penalty weight.")
    carrier_rerank_base: tuple[float, float, float, float, float, float, float] = setting(
        (0.98, 0.95, 0.75, 0.60, 0.35, 0.15, 0.05),
        "Carrier re-rank: base confidence per geometry source (fused, stable, provisional, candidate, "
        "world bbox, world centroid, none).",
    )
    carrier_rerank_obs_w: float = setting(0.10, "Carrier re-rank: confidence weight of min(obs, 4) / 4.")
    carrier_rerank_support_w: float = setting(
        0.10, "Carrier re-rank: confidence weight of min(support keyframes, 3) / 3."
    )
    carrier_rerank_stable_w: float = setting(0.10, "Carrier re-rank: confidence bonus of a stable node.")
    carrier_rerank_recent_w: float = setting(
        0.15, "Carrier re-rank: confidence weight of min(1, recent overlap)."
    )
    carrier_rerank_mature_obs: int = setting(
        3, "Carrier re-rank: non-stable candidates or those with at most this many observations pay."
    )
    multi_anchor_assist: bool = setting(True, "Safeguard: auxiliary-anchor bonus for weak primary anchors.")
    multi_anchor_max: float = setting(0.04, "Multi-anchor assist: maximum bonus.")
    multi_anchor_weak_points: int = setting(64, "Multi-anchor assist: a primary anchor below this is weak.")
    multi_anchor_weak_view: float = setting(
        0.08, "Multi-anchor assist: a primary view score below this is weak."
    )
    multi_anchor_support_w: tuple[float, float, float] = setting(
        (0.55, 0.25, 0.20), "Multi-anchor assist: weights of quality, min(1, points/ref), min(1, view/ref)."
    )
    multi_anchor_points_ref: float = setting(200.0, "Multi-anchor assist: point count of full support.")
    multi_anchor_view_ref: float = setting(0.3, "Multi-anchor assist: view score of full support.")
    multi_anchor_border_factor: float = setting(
        0.85, "Multi-anchor assist: factor for a border observation against a non-border anchor."
    )
    multi_anchor_depth_m: float = setting(
        1.5, "Multi-anchor assist: depth difference that costs support (m)."
    )
    multi_anchor_depth_factor: float = setting(
        0.75, "Multi-anchor assist: factor beyond that depth difference."
    )
    ledger_all_projectable: bool = setting(
        True,
        "Reference (§5.7, §17.6): every projectable same-role candidate enters the competition ledger; "
        "off: only the candidates within reach of the observation (the association block's columns).",
    )
    stage2: bool = setting(True, "Safeguard: distance-only second stage for newborn-like nodes (§5.6).")
    stage2_factor: float = setting(0.6, "Stage 2: τ_b = min(factor · τ, cap).")
    stage2_cap: PerRole = _per_role(0.40, 0.18, 0.10, "Stage 2: τ_b cap per role (metres).")
    stage2_w_dist: float = setting(0.45, "Stage-2 weight of D.")
    stage2_w_label: float = setting(0.40, "Stage-2 weight of L.")
    stage2_w_subtype: float = setting(0.10, "Stage-2 weight of T.")
    stage2_w_parent: float = setting(0.20, "Stage-2 weight of C.")
    stage2_w_penalty: float = setting(0.08, "Stage-2 weight of P.")
    stage2_newborn_obs: PerRole = _per_role(1, 2, 1, "Stage 2: nodes with at most this many observations.")
    ofg_min_overlap: float = setting(
        0.25, "openfungraph mode: minimum 3D box overlap (intersection / smaller)."
    )
    ofg_min_label_sim: float = setting(0.9, "openfungraph mode: minimum label alias similarity.")

    def __post_init__(self) -> None:
        for name in ("w_overlap", "w_dist", "w_label", "w_subtype", "w_parent", "w_penalty", "tau_scale"):
            check_range(f"map.assoc.{name}", getattr(self, name), lo=0.0)
        check_range("map.assoc.recent_gap_frames", self.recent_gap_frames, lo=0)


@dataclass(frozen=True)
class AnchorConfig:
    """Anchor-keyframe node geometry: candidate → provisional → stable (paper Eq. 2; mapper.md §6)."""

    stabilization: bool = setting(
        True, "Anchor-keyframe geometry; off = world-frame geometry at tracking-time poses (ablation)."
    )
    min_obs: PerRole = _per_role(2, 2, 3, "Observations needed before promotion, per role.")
    min_kf_support: PerRole = _per_role(2, 2, 2, "Supporting keyframes needed for promotion, per role.")
    pre_stable_accum_o: bool = setting(False, "Accumulate provisional geometry for O (reference: off).")
    pre_stable_accum_c: bool = setting(True, "Accumulate provisional geometry for C.")
    pre_stable_accum_u: bool = setting(True, "Accumulate provisional geometry for U.")
    freeze_candidate: bool = setting(
        True, "Reference: a non-stable node's candidate freezes once provisional support starts (§6.1)."
    )
    min_points: int = setting(8, "Candidate and fusion minimum points.")
    min_view_score: float = setting(0.01, "Candidate and fusion minimum view score.")
    center_gate: PerRole = _per_role(0.35, 0.20, 0.12, "Promotion: world-box centre deviation gate (m).")
    centroid_gate: PerRole = _per_role(0.35, 0.20, 0.12, "Promotion: centroid deviation gate (m).")
    border_c_obs: int = setting(3, "Border-touched carrier promotion: minimum observations.")
    border_c_points: int = setting(1024, "Border-touched carrier promotion: minimum points.")
    border_c_view: float = setting(0.12, "Border-touched carrier promotion: minimum view score.")
    assoc_ready_obs: int = setting(2, "Border carrier candidate is assoc-ready: minimum observations.")
    assoc_ready_points: int = setting(384, "Border carrier candidate is assoc-ready: minimum points.")
    assoc_ready_view: float = setting(0.08, "Border carrier candidate is assoc-ready: minimum view score.")
    fused_max_points: int = setting(512, "Fused local geometry: maximum points.")
    fused_voxel_m: float = setting(0.005, "Fused local geometry: voxel size of the downsampling (m).")
    accept_center_min_m: float = setting(0.05, "Fusion gate: centre distance floor (m).")
    accept_center_scale: float = setting(1.5, "Fusion gate: centre distance ≤ this × the larger scale.")
    accept_scale_ratio: float = setting(4.0, "Fusion gate: maximum scale ratio.")
    accept_centroid_min_m: float = setting(0.08, "Fusion gate: centroid distance floor (m).")
    accept_centroid_scale: float = setting(
        1.25, "Fusion gate: centroid distance ≤ this × the reference extent."
    )
    accept_box_expand: float = setting(0.35, "Fusion gate: box expansion per axis (fraction of max extent).")
    ema_alpha: float = setting(0.3, "World EMA weight of a new observation (centroid and box).")
    aux_anchors: bool = setting(True, "Safeguard: auxiliary anchors for stable nodes (§6.7).")
    aux_budget: int = setting(3, "Auxiliary anchors kept.")
    aux_min_quality: float = setting(0.3, "Auxiliary anchor: minimum observation quality.")
    aux_beat_margin: float = setting(0.05, "Auxiliary anchor: quality margin to replace the worst.")
    reanchor: bool = setting(True, "Safeguard: re-anchor to a better auxiliary anchor (§6.7).")
    reanchor_cooldown_kf: int = setting(5, "Re-anchoring cooldown (keyframes).")
    reanchor_margin: float = setting(0.2, "Re-anchoring: composite-score margin.")
    reanchor_min_support: int = setting(2, "Re-anchoring: minimum fused support keyframes.")
    reanchor_border_penalty: float = setting(0.15, "Re-anchor composite: penalty of a border view.")
    reanchor_view_w: float = setting(0.10, "Re-anchor composite: weight of min(1, view / view_norm).")
    reanchor_view_norm: float = setting(0.3, "Re-anchor composite: view score that saturates.")
    reanchor_points_w: float = setting(0.10, "Re-anchor composite: weight of min(1, points / points_norm).")
    reanchor_points_norm: float = setting(200.0, "Re-anchor composite: point count that saturates.")
    aux_min_points: int = setting(8, "Auxiliary anchor: minimum points.")
    aux_coverage_grid: int = setting(3, "Auxiliary anchor coverage hint: image grid of G×G cells.")
    quality_w_points: float = setting(0.50, "Observation quality: weight of min(1, points / points_norm).")
    quality_points_norm: float = setting(128.0, "Observation quality: point count that saturates.")
    quality_w_view: float = setting(0.35, "Observation quality: weight of min(1, view / view_norm).")
    quality_view_norm: float = setting(0.25, "Observation quality: view score that saturates.")
    quality_w_border: float = setting(0.15, "Observation quality: bonus of a view that avoids the border.")
    verify_diag_scale: float = setting(
        0.75, "Promotion world check: gates are at least this × the box diagonal."
    )
    verify_diag_floor_m: float = setting(0.001, "Promotion world check: diagonal floor (m).")
    verify_centroid_floor_m: float = setting(0.05, "Promotion world check: centroid gate floor (m).")
    accept_centroid_extent_floor_m: float = setting(
        0.05, "Fusion gate: floor of the reference extent in the centroid test (m)."
    )

    def __post_init__(self) -> None:
        check_range("map.anchor.min_points", self.min_points, lo=1)
        check_range("map.anchor.fused_max_points", self.fused_max_points, lo=8)
        check_range("map.anchor.fused_voxel_m", self.fused_voxel_m, lo=0.0)
        check_range("map.anchor.ema_alpha", self.ema_alpha, lo=0.0, hi=1.0)
        check_range("map.anchor.aux_budget", self.aux_budget, lo=0)
        check_range("map.anchor.aux_coverage_grid", self.aux_coverage_grid, lo=1)
        for name in ("reanchor_view_norm", "reanchor_points_norm", "quality_points_norm"):
            check_range(f"map.anchor.{name}", getattr(self, name), lo=1e-9)
        check_range("map.anchor.quality_view_norm", self.quality_view_norm, lo=1e-9)

    def accumulates(self, role: Role) -> bool:
        """Pre-stable accumulation is on for this role."""
        return {
            Role.O: self.pre_stable_accum_o,
            Role.C: self.pre_stable_accum_c,
            Role.U: self.pre_stable_accum_u,
        }[role]


@dataclass(frozen=True)
class LocalConfig:
    """Local relations: temporal edge posterior and graph commitment (paper Eqs. 4–5; mapper.md §7–8)."""

    temporal_posterior: bool = setting(
        True, "Temporal edge posterior; off = commit the best single-frame relation (ablation)."
    )
    evidence: EvidenceMode = setting(EvidenceMode.PAPER, "u_t: paper (max η) or reference (§7.1 score).")
    w_selected: float = setting(2.0, "Reference evidence: weight of a selected 2D edge.")
    w_mask: float = setting(1.0, "Reference evidence: weight of mask containment.")
    w_box: float = setting(0.5, "Reference evidence: weight of box containment.")
    w_visible: float = setting(0.2, "Reference evidence: constant visibility term.")
    w_geom: float = setting(0.5, "Reference evidence: weight of the parent geometry G^p.")
    w_bypass: float = setting(0.35, "Reference evidence: penalty for bypassing a viable preferred parent.")
    w_owner: float = setting(0.75, "Reference evidence: penalty against another stable owner.")
    decay: float = setting(1.0, "Per-update decay of r_t (paper: 1.0, r_t = Σ u; reference: 0.95).")
    min_support_frames: int = setting(3, "Stable parent: minimum support frames.")
    recent_frames: int = setting(3, "Stable parent: evidence in each of the last N frame indices.")
    recent_window_updates: bool = setting(
        False, "Count the recent windows in posterior updates, not frame indices (keyframe-only runs)."
    )
    stable_margin: float = setting(1.5, "Stable parent: minimum margin of r_t over the runner-up.")
    latest_margin_div: float = setting(3.0, "Stable parent: this frame's margin ≥ stable_margin / this.")
    history: int = setting(6, "Top-1 history length.")
    max_switches: int = setting(1, "Stable parent: maximum top-1 switches in the last 4 updates.")
    unresolved_frames: int = setting(
        5, "Unresolved: ambiguous updates before a posterior counts as unresolved."
    )
    unresolved_margin: float = setting(0.5, "Unresolved: effective margin at or below this.")
    owner_modes: bool = setting(True, "Safeguard: preferred / fallback parent pools (§7.2).")
    preferred_tau_mask: float = setting(0.6, "Strong current edge: mask containment.")
    preferred_tau_box: float = setting(0.5, "Strong current edge: box containment.")
    preferred_min_recent: int = setting(2, "Viable preferred parent: support frames in the last 6.")
    tentative: bool = setting(True, "Safeguard: tentative edges every frame (§7.5).")
    tentative_margin: float = setting(0.75, "Tentative: margin for the raw top-1.")
    tentative_replace_margin: float = setting(0.2, "Tentative: margin to replace another tentative edge.")
    ttl_frames: int = setting(8, "Tentative TTL edges are pruned this many frames after their last evidence.")
    lowshot: bool = setting(True, "Safeguard: single-frame low-shot edges kept until contradicted (§7.5).")
    lowshot_oc: float = setting(0.90, "Low-shot: minimum status strength, O-C.")
    lowshot_cu: float = setting(0.85, "Low-shot: minimum status strength, C-U.")
    lowshot_ou: float = setting(0.95, "Low-shot: minimum status strength, O-U.")
    sibling_arbitration: bool = setting(True, "Safeguard: unstable-sibling arbitration of low-shot edges.")
    sibling_margin: float = setting(0.75, "Unstable-sibling arbitration: best-second margin.")
    ownership_arbitration: bool = setting(True, "Safeguard: block O-U when a viable carrier claims the unit.")
    rehydrate_oc: bool = setting(True, "Safeguard: recreate missing O-C edges from posteriors (§7.6).")
    geom_box_expand_m: float = setting(0.05, "Reference G^p: parent box growth for the inside test (m).")
    owner_full_support: int = setting(3, "Owner penalty is full from this stable-owner support.")
    owner_weak_factor: float = setting(0.5, "Owner penalty factor below that support.")
    preferred_recent_window: int = setting(6, "Viable preferred parent: support window (frames).")
    preferred_max_switches: int = setting(2, "Viable preferred parent: maximum top-1 switches in the window.")
    tentative_min_support: int = setting(2, "Tentative: minimum support frames.")
    tentative_min_recent: int = setting(2, "Tentative: support frames within the last recent_frames indices.")
    tentative_max_switches: int = setting(2, "Tentative: maximum top-1 switches in the last 4 updates.")
    tentative_alt_window: float = setting(1.5, "Tentative: non-top-1 within max(this, stable_margin).")
    lowshot_ou_min_support: int = setting(2, "Low-shot: minimum support frames of an O-U edge.")
    lowshot_contain_strength: float = setting(0.9, "Low-shot: evidence strength of box containment ≥ τ_box.")
    lowshot_max_strong_parents: int = setting(1, "Low-shot: maximum strong parents of the type.")
    sibling_quality_gap: float = setting(1.5, "Sibling-duplicate risk: quality lead of a committed sibling.")
    sibling_close_m: PerRole = _per_role(0.20, 0.12, 0.08, "Sibling-duplicate risk: close centroids (m).")
    sibling_close_overlap: float = setting(0.20, "Sibling-duplicate risk: close 3D overlap.")
    sibling_close_iou: float = setting(0.10, "Sibling-duplicate risk: close 3D IoU.")
    sibling_w_strength: float = setting(2.0, "Sibling arbitration score: weight of the status strength.")
    sibling_w_signal: tuple[float, float, float, float] = setting(
        (0.4, 0.3, 0.2, 0.1), "Sibling arbitration signal: selected / pass_thr / chosen / strong (cap 1)."
    )
    sibling_w_quality: float = setting(0.6, "Sibling arbitration score: weight of min(quality / 10, 1).")
    sibling_w_support: float = setting(0.4, "Sibling arbitration score: weight of min(support, 3).")
    sibling_w_recent: float = setting(0.3, "Sibling arbitration score: weight of min(recent support, 3).")
    sibling_w_margin: float = setting(0.3, "Sibling arbitration score: weight of min(margin, 2).")
    sibling_w_latest: float = setting(0.2, "Sibling arbitration score: weight of min(latest margin, 1).")
    sibling_w_switch: float = setting(0.5, "Sibling arbitration score: penalty per top-1 switch.")

    def __post_init__(self) -> None:
        check_range("map.local.decay", self.decay, lo=0.0, hi=1.0)
        check_range("map.local.min_support_frames", self.min_support_frames, lo=1)
        check_range("map.local.history", self.history, lo=4)


@dataclass(frozen=True)
class RemoteConfig:
    """Remote relations (paper supplementary § Remote Relations; mapper.md §9)."""

    enabled: bool = setting(True, "Build remote relations.")
    w_det: float = setting(1.0, "λ_det.")
    w_conf: float = setting(1.0, "λ_conf.")
    w_cov: float = setting(0.35, "λ_cov (co-visibility).")
    w_mat: float = setting(0.35, "λ_mat (endpoint maturity).")
    w_dist: float = setting(0.45, "λ_dist (relation-aware distance prior).")
    decay: float = setting(1.0, "Per-update decay (paper: accumulate; reference: 0.95).")
    min_support_frames: int = setting(2, "Stable pair: minimum support frames.")
    stable_margin: float = setting(0.8, "Stable pair: minimum margin.")
    max_switches: int = setting(2, "Stable pair: maximum top-1 switches over the history.")
    tentative: bool = setting(True, "Safeguard: tentative remote edges every frame (§9.3).")
    tentative_margin: float = setting(0.35, "Tentative: minimum margin.")
    tentative_maturity: float = setting(0.25, "Tentative: minimum endpoint maturity.")
    tentative_dist: float = setting(0.15, "Tentative: minimum distance score.")
    tentative_covis_frames: int = setting(6, "Tentative: a shared observed frame within this window.")
    tentative_replace_margin: float = setting(0.15, "Tentative: margin to replace another tentative edge.")
    backlog: bool = setting(True, "Unresolved backlog of 2D remote evidence (§9.4).")
    backlog_per_key: int = setting(32, "Backlog entries per relation key.")
    backlog_total: int = setting(1024, "Backlog entries in total.")
    backlog_ttl_frames: int = setting(200, "Backlog entries expire after this many frames.")
    backlog_min_obs: int = setting(2, "Backlog resolution: candidate nodes need this many observations.")
    templates: bool = setting(True, "Scene-level remote templates as weak priors (§9.5).")
    template_maturity: float = setting(0.35, "Templates: minimum mean endpoint maturity.")
    template_spatial: float = setting(0.35, "Templates: minimum spatial score.")
    template_write: float = setting(0.55, "Templates: spatial score that writes a tentative edge.")
    template_top_k: int = setting(5, "Templates: candidates kept per frame.")
    template_max_m: float = setting(2.0, "Templates: default maximum endpoint distance (m).")
    dist_contact_m: float = setting(0.45, "D_ρ contact / mounting relations: 1 − min(d / this, 1).")
    dist_control_m: float = setting(0.75, "D_ρ control / power relations: preferred distance (m).")
    dist_control_width_m: float = setting(0.85, "D_ρ control / power: 1 − min(|d − preferred| / this, 1).")
    dist_generic_m: float = setting(1.5, "D_ρ other relations: 1 − min(d / this, 1).")
    tentative_min_support: int = setting(1, "Tentative: minimum support frames of the top-1 pair.")
    tentative_dist_near_m: float = setting(0.05, "Tentative distance score: 0.4 below this distance (m).")
    tentative_dist_knee_m: float = setting(
        3.0, "Tentative distance score: 1 − 0.5·d/knee up to the knee, then to 0 at twice the knee (m)."
    )
    endpoint_obs_w: float = setting(0.55, "Endpoint maturity: weight of min(1, obs / endpoint_obs_norm).")
    endpoint_obs_norm: int = setting(6, "Endpoint maturity: observations that saturate the term.")
    endpoint_span_w: float = setting(0.35, "Endpoint maturity: weight of the observed-frame span term.")
    endpoint_span_norm: int = setting(8, "Endpoint maturity: frame span that saturates the term.")
    endpoint_committed_w: float = setting(0.2, "Endpoint maturity: bonus for a node with a committed edge.")
    backlog_min_score: float = setting(0.5, "Backlog resolution: injected score is max(confidence, this).")
    template_capacity: int = setting(1024, "Templates kept; the least recently seen is evicted.")
    template_min_substring: int = setting(4, "Templates: a label matches as a substring of this many chars.")
    template_w_dist: float = setting(0.55, "Template spatial score: weight of the distance-range term.")
    template_w_mat: float = setting(0.20, "Template spatial score: weight of the mean endpoint maturity.")
    template_w_covis: float = setting(0.15, "Template spatial score: weight of the co-observation term.")
    template_w_view: float = setting(0.10, "Template spatial score: weight of the mean best view.")
    template_covis_window: int = setting(64, "Template spatial score: co-observation window (frames).")
    template_covis_norm: int = setting(4, "Template spatial score: co-observed frames that saturate it.")
    template_prior_w: float = setting(
        0.25,
        "Templates: a pair's weak prior in its relation posterior is at most this × its spatial score "
        "(fslam, paper § Remote Relations; 0 = reference, templates only write tentative edges).",
    )

    def __post_init__(self) -> None:
        check_range("map.remote.decay", self.decay, lo=0.0, hi=1.0)
        for name in ("dist_contact_m", "dist_control_width_m", "dist_generic_m", "tentative_dist_knee_m"):
            check_range(f"map.remote.{name}", getattr(self, name), lo=1e-9)
        for name in ("endpoint_obs_norm", "endpoint_span_norm", "template_covis_norm", "template_capacity"):
            check_range(f"map.remote.{name}", getattr(self, name), lo=1)
        check_range("map.remote.template_prior_w", self.template_prior_w, lo=0.0)


@dataclass(frozen=True)
class ConsolidationConfig:
    """Duplicate consolidation, orphan pruning and purges (mapper.md §10)."""

    enabled: bool = setting(True, "Competition-duplicate consolidation.")
    every_kf: int = setting(3, "Consolidate every N keyframes (and at the end of the run).")
    iou_merge: float = setting(0.25, "Merge when the world 3D IoU exceeds this.")
    carrier_max_dist_m: float = setting(0.40, "C-C merge safety: maximum centroid distance.")
    carrier_min_iou: float = setting(
        0.10, "C-C merge safety: minimum IoU (or overlap ≥ carrier_min_overlap)."
    )
    carrier_min_overlap: float = setting(0.20, "C-C merge safety: minimum overlap.")
    survivor_quality_gap: float = setting(0.5, "Survivor choice: quality gap that decides.")
    orphan_prune: bool = setting(True, "Safeguard: prune stale orphan units that lost parent competitions.")
    orphan_min_losses: int = setting(2, "Orphan prune: minimum parent-competition losses.")
    orphan_stale_frames: int = setting(8, "Orphan prune: frames since last seen.")
    orphan_loss_margin: float = setting(0.75, "Orphan prune: minimum last loss margin.")
    orphan_quality_gap: float = setting(1.0, "Orphan prune: the winner's quality lead.")
    quality_fused: float = setting(3.5, "Node quality: geometry from a stable fused anchor.")
    quality_stable_anchor: float = setting(3.0, "Node quality: geometry from a stable anchor.")
    quality_provisional: float = setting(2.0, "Node quality: geometry from a provisional anchor.")
    quality_candidate: float = setting(1.5, "Node quality: geometry from a candidate anchor.")
    quality_world_bbox: float = setting(0.5, "Node quality: geometry from the world EMA box.")
    quality_world_centroid: float = setting(0.2, "Node quality: geometry from the world EMA centroid.")
    quality_stable_bonus: float = setting(1.0, "Node quality: bonus for a stable node.")
    quality_points_cap: int = setting(1500, "Node quality: point counts are capped at this.")
    quality_w_primary: float = setting(0.005, "Node quality: per primary-anchor point.")
    quality_w_fused: float = setting(0.003, "Node quality: per fused point.")
    quality_w_candidate: float = setting(0.002, "Node quality: per candidate-anchor point.")
    quality_count_cap: int = setting(10, "Node quality: observation and visible counts are capped at this.")
    quality_w_obs: float = setting(0.2, "Node quality: per observation.")
    quality_w_visible: float = setting(0.1, "Node quality: per visible frame.")
    quality_view_cap: float = setting(2.0, "Node quality: the best view score is capped at this.")
    quality_degree_cap: int = setting(4, "Node quality: edge degrees are capped at this.")
    quality_w_committed: float = setting(2.0, "Node quality: per committed edge.")
    quality_w_tentative: float = setting(0.3, "Node quality: per tentative edge.")
    quality_committed_bonus: float = setting(1.5, "Node quality: bonus for any committed edge.")

    def __post_init__(self) -> None:
        check_range("map.consolidation.every_kf", self.every_kf, lo=1)


@dataclass(frozen=True)
class CabinetConfig:
    """Cabinet aggregation (not in the paper; mapper.md §11). Off, as the reference's policy default.

    The reference's ``main.py`` turns it on. Door and drawer carriers that no other object claims are
    grouped by front adjacency on their world boxes, seeded by the frame's cabinet detections, and
    each group with a committed seeded member becomes an aggregate cabinet node whose members are
    committed "part of" it.
    """

    enabled: bool = setting(
        False, "Aggregate door / drawer carriers into cabinet nodes (reference main.py: on)."
    )
    labels: tuple[str, ...] = setting(
        ("cabinet", "cupboard", "cabinetry"),
        "Cabinet labels: the frame trigger, the seed boxes and cabinet claims (reference: cabinet).",
    )
    member_labels: tuple[str, ...] = setting(("door", "drawer"), "Carrier labels that can be members.")
    door_labels: tuple[str, ...] = setting(("door",), "Member labels that need validated plane support.")
    seed_contain: float = setting(0.6, "Seed: the member's 2D box lies this much inside a cabinet box.")
    claim_mask: float = setting(0.6, "Claim: a current O-C mask containment at least this is strong.")
    claim_box: float = setting(0.5, "Claim: a current O-C box containment at least this is strong.")
    claim_min_support: int = setting(
        2, "Claim: a confident posterior parent has at least this many support frames."
    )
    claim_recent_frames: int = setting(
        3, "Claim: window (frames) of the confident posterior's recent support."
    )
    claim_min_recent: int = setting(
        2, "Claim: support frames of a confident posterior parent within that window."
    )
    claim_max_switches: int = setting(
        1, "Claim: most top-1 switches (last 4 updates) of a confident posterior."
    )
    depth_axis: int = setting(2, "World axis read as depth by the adjacency test (reference: z, §17.8).")
    depth_overlap_m: float = setting(
        0.03, "Adjacency: depth overlap ≥ min(this, depth_overlap_frac × smaller depth extent) (m)."
    )
    depth_overlap_frac: float = setting(
        0.25, "Adjacency: fraction of the smaller depth extent in the depth-overlap test."
    )
    depth_gap_m: float = setting(0.01, "Adjacency: maximum depth gap (m).")
    planar_overlap_m: float = setting(
        0.05, "Adjacency: planar overlap ≥ min(this, planar_overlap_frac × smaller extent) (m)."
    )
    planar_overlap_frac: float = setting(
        0.25, "Adjacency: fraction of the smaller planar extent in the planar-overlap test."
    )
    planar_gap_m: float = setting(0.025, "Adjacency: maximum gap on the other planar axis (m).")
    normal_min_quality: float = setting(
        0.15, "Plane normal: PCA quality 1 − λ0/λ1 at least this, else missing."
    )
    normal_max_angle_deg: float = setting(35.0, "Plane gate: maximum angle between two normals (degrees).")
    plane_max_offset_m: float = setting(
        0.12, "Plane gate: maximum centroid offset along the mean normal (m)."
    )
    normal_min_points: int = setting(8, "Plane normal: fewest geometry points for a PCA normal (fslam).")
    relation_text: str = setting("part of", "Relation text of member edges (the LLM's O-C text wins).")
    label: str = setting("cabinet", "Label of the aggregate nodes.")

    def __post_init__(self) -> None:
        check_range("map.cabinet.depth_axis", self.depth_axis, lo=0, hi=2)
        check_range("map.cabinet.normal_min_points", self.normal_min_points, lo=3)


@dataclass(frozen=True)
class FinalAdjustConfig:
    """The reference's policy-gated "temporary final adjustments" (mapper.md §12), each off by default.

    None of them is in the paper. They run at the end of the run after consolidation (with ``realtime``
    also after every keyframe commit), in the order of the fields below; the two display clean-ups
    change only the node positions the graph snapshots show.
    """

    realtime: bool = setting(False, "Also apply the enabled clean-ups after every keyframe commit.")
    drop_labels: bool = setting(False, "Delete the nodes whose label is in dropped_labels.")
    dropped_labels: tuple[str, ...] = setting((), "Labels drop_labels deletes.")
    drop_single_frame_cup_handle: bool = setting(
        False, "Remove handle → cup O-U edges with one support frame."
    )
    cup_labels: tuple[str, ...] = setting(("cup", "mug"), "Cup labels (drop_single_frame_cup_handle).")
    handle_labels: tuple[str, ...] = setting(("handle",), "Handle labels (drop_single_frame_cup_handle).")
    single_frame_max_support: int = setting(
        1, "An edge with at most this many support frames is single-frame."
    )
    merge_drawers: bool = setting(False, "Merge every drawer node into one (origin temp_merged_drawer).")
    drawer_labels: tuple[str, ...] = setting(("drawer",), "Drawer labels (merge_drawers).")
    one_handle_per_carrier: bool = setting(
        False, "Keep the strongest handle / knob C-U edge per door / drawer."
    )
    knob_labels: tuple[str, ...] = setting(
        ("handle", "knob"), "Handle / knob labels (one_handle_per_carrier)."
    )
    carrier_labels: tuple[str, ...] = setting(
        ("door", "drawer"), "Door / drawer labels (one_handle_per_carrier)."
    )
    one_cap_per_bottle: bool = setting(False, "Keep the strongest cap per bottle and delete the other caps.")
    bottle_labels: tuple[str, ...] = setting(("bottle",), "Bottle labels (one_cap_per_bottle, push_caps).")
    cap_labels: tuple[str, ...] = setting(
        ("cap", "bottle cap"), "Cap labels (one_cap_per_bottle, push_caps)."
    )
    drop_unsupported_edges: bool = setting(
        False, "Remove local edges without support for their parent in the child's 2D posterior."
    )
    one_child_per_label: bool = setting(
        False, "Keep the strongest child edge per (parent, child label); delete children left orphaned."
    )
    push_caps: bool = setting(False, "Display: show each cap at least cap_min_display_m from its bottle.")
    cap_min_display_m: float = setting(0.05, "Minimum display distance of a cap from its bottle (m; fslam).")
    one_parent_per_child: bool = setting(
        False, "Check the one-parent-per-child invariant (fslam's edge store holds it by construction)."
    )
    display_pointcloud_centroids: bool = setting(
        False, "Display: show node positions at the centroid of their geometry points."
    )

    def __post_init__(self) -> None:
        check_range("map.final.cap_min_display_m", self.cap_min_display_m, lo=0.0)
        check_range("map.final.single_frame_max_support", self.single_frame_max_support, lo=0)


@dataclass(frozen=True)
class MapConfig:
    """The online functional graph (paper § Online Functional Graph Mapping)."""

    assoc: AssocConfig = field(default_factory=AssocConfig)
    anchor: AnchorConfig = field(default_factory=AnchorConfig)
    local: LocalConfig = field(default_factory=LocalConfig)
    remote: RemoteConfig = field(default_factory=RemoteConfig)
    consolidation: ConsolidationConfig = field(default_factory=ConsolidationConfig)
    cabinet: CabinetConfig = field(default_factory=CabinetConfig)
    final: FinalAdjustConfig = field(default_factory=FinalAdjustConfig)
    keyframes_only_after_lock: bool = setting(
        False, "RT variant: update the graph on keyframes only once the scene is locked."
    )
    commit_keyframes_only: bool = setting(
        False, "Reference: commit ready edges only at keyframes (§16.3); the paper commits when ready."
    )
    skip_labels: tuple[str, ...] = setting((), "Labels whose nodes are purged (reference: cabinet, stove).")
    obs_ring_frames: int = setting(64, "Frames of observations remembered (place recognition, covisibility).")
    observed_frames_ring: int = setting(256, "Observed frames remembered per node (co-visibility).")
    graphlet_max: int = setting(64, "Graphlets per keyframe signature.")
    log_association: bool = setting(True, "Write /map/association (the candidate matrices).")
    log_posteriors: bool = setting(True, "Write /map/edge_posterior and /map/remote_posterior.")

    def __post_init__(self) -> None:
        check_range("map.obs_ring_frames", self.obs_ring_frames, lo=1)
        check_range("map.graphlet_max", self.graphlet_max, lo=0)
