"""Settings of the lift: mask → 3D support filtering, the relation-evidence rules, owner-context thresholds.

Every constant of mapper.md §3 (observation extraction), §6.6 (downsampling) and §7.1-7.2 (strong edges,
assignment strength) is a field here, with the reference value as its default.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from fslam.config import check_range, setting
from fslam.lift.dbscan import DbscanBackend
from fslam.msgs import PointMapSource

__all__ = ["LiftConfig"]


@dataclass(frozen=True)
class LiftConfig:
    """Detections → node observations with 3D support, and relation evidence η (section ``lift``)."""

    skip_labels: tuple[str, ...] = setting(
        (), "Labels never lifted (the reference skips hint-only 'cabinet' and suppressed 'stove')."
    )
    point_conf_thr: float = setting(
        0.3, "Dense (neural) pointmaps: a mask pixel is a support point if its confidence is > this."
    )
    depth_point_conf_thr: float = setting(
        0.0, "Depth pointmaps: the same test on the RGB-D confidence in [0, 1] (0 = every valid depth)."
    )
    min_points: int = setting(8, "Fewer valid points than this (or after the depth filter) drops it.")
    depth_filter: bool = setting(True, "Run the depth box-plot (IQR) filter on the points' z.")
    iqr_scale: float = setting(
        1.5, "Depth filter: keep z in [Q1 - s·IQR, Q3 + s·IQR] with this s (far side)."
    )
    iqr_near_scale: float | None = setting(None, "Depth filter: s on the near side; None = iqr_scale.")
    iqr_min_points: int = setting(4, "Depth filter: needs this many points, and keeps all if fewer remain.")
    iqr_min_keep: float = setting(0.35, "Depth filter: keeps all if less than this fraction would remain.")
    dbscan_keyframes: bool = setting(True, "DBSCAN-clean the support of keyframe observations (§3 re-clean).")
    dbscan_every_frame: bool = setting(
        False, "Also DBSCAN-clean every frame with the per-observation parameters (inactive on GPU in ref)."
    )
    kf_dbscan_voxel_m: float = setting(0.008, "Keyframe DBSCAN: voxel of the averaged input points (m).")
    kf_dbscan_eps_m: float = setting(0.025, "Keyframe DBSCAN: neighbourhood radius eps (m).")
    kf_dbscan_min_samples: int = setting(10, "Keyframe DBSCAN: min_samples of a core voxel.")
    kf_dbscan_keep: float = setting(0.4, "Keyframe DBSCAN: keep all unless this fraction survives.")
    obs_dbscan_voxel_m: float = setting(0.01, "Per-frame DBSCAN: voxel of the averaged input points (m).")
    obs_dbscan_eps_m: float = setting(0.03, "Per-frame DBSCAN: neighbourhood radius eps (m).")
    obs_dbscan_min_samples: int = setting(8, "Per-frame DBSCAN: min_samples of a core voxel.")
    obs_dbscan_keep: float = setting(0.35, "Per-frame DBSCAN: keep all unless this fraction survives.")
    dbscan_backend: DbscanBackend = setting(
        DbscanBackend.KDTREE, "DBSCAN labels: kdtree (fast) or sklearn; both give scikit-learn's labels."
    )
    dbscan_radius_scale: float = setting(
        1.5, "DBSCAN: original points within this × eps of the largest cluster's voxels are kept."
    )
    max_points: int = setting(512, "points_cam holds at most this many points (centroid/box use all).")
    voxel_m: float = setting(0.005, "Downsampling voxel of points_cam: first point per voxel (m).")
    border_margin_px: float = setting(2.0, "A box within this many pixels of an image edge touches it.")
    keep_border_no_link: bool = setting(
        False, "Keep border-touching detections without a selected 2D edge (ref: dropped)."
    )
    contain_thr: float = setting(0.9, "pass_thr: child-box fraction inside the parent box needed.")
    strong_mask_contain: float = setting(0.6, "A parent edge is strong with mask containment >= this...")
    strong_contain: float = setting(0.5, "...or box containment >= this (or when it is selected).")
    strength_selected: float = setting(1.0, "Assignment strength of a chosen confirmed_mask edge.")
    strength_confirmed: float = setting(0.85, "Assignment strength of a chosen confirmed edge.")
    evidence_include_gated: bool = setting(
        False, "Also list overlapping role-fitting pairs with δ = 0 (η = 0), for inspection."
    )

    def __post_init__(self) -> None:
        for key in (
            "point_conf_thr",
            "depth_point_conf_thr",
            "iqr_min_keep",
            "kf_dbscan_keep",
            "obs_dbscan_keep",
            "contain_thr",
            "strong_mask_contain",
            "strong_contain",
            "strength_selected",
            "strength_confirmed",
        ):
            check_range(f"lift.{key}", getattr(self, key), lo=0.0, hi=1.0)
        check_range("lift.min_points", self.min_points, lo=1)
        check_range("lift.iqr_scale", self.iqr_scale, lo=0.0, hi=100.0)
        if self.iqr_near_scale is not None:
            check_range("lift.iqr_near_scale", self.iqr_near_scale, lo=0.0, hi=100.0)
        check_range("lift.iqr_min_points", self.iqr_min_points, lo=1)
        for key in ("kf_dbscan_voxel_m", "kf_dbscan_eps_m", "obs_dbscan_voxel_m", "obs_dbscan_eps_m"):
            check_range(f"lift.{key}", getattr(self, key), lo=1e-5, hi=10.0)
        check_range("lift.kf_dbscan_min_samples", self.kf_dbscan_min_samples, lo=1)
        check_range("lift.obs_dbscan_min_samples", self.obs_dbscan_min_samples, lo=1)
        check_range("lift.dbscan_radius_scale", self.dbscan_radius_scale, lo=0.0, hi=100.0)
        check_range("lift.max_points", self.max_points, lo=1)
        check_range("lift.voxel_m", self.voxel_m, lo=1e-5, hi=10.0)
        check_range("lift.border_margin_px", self.border_margin_px, lo=0.0, hi=1000.0)

    def for_pointmap(self, source: PointMapSource) -> LiftConfig:
        """The settings for a pointmap of this source: depth pointmaps use ``depth_point_conf_thr``.

        The reference's 0.3 is in MASt3R confidence units (C = 1 + exp(·) ≥ 1, so it rejects no valid
        point there); an RGB-D pointmap's confidence is an inverse-variance weight in [0, 1] that falls
        below 0.3 beyond about 1.75 m, so depth pointmaps have their own threshold.
        """
        if source is PointMapSource.DEPTH:
            return replace(self, point_conf_thr=self.depth_point_conf_thr)
        return self
