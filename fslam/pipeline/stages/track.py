"""The track stage: the geometric backbone (CPU RGB-D tracker, ground truth with drift, or MASt3R-SLAM).

Outputs per frame ``/track/result`` (pose relative to the reference keyframe, keyframe decision) and
``/track/pointmap`` (the rule that rebuilds pointmap and confidence from the recorded depth); per
keyframe ``/track/features`` (what loop verification needs at replay time, without images). It
consumes ``/optimize/poses`` at the frame they apply.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from fslam.config import setting
from fslam.msgs import (
    Frame,
    KeyframeFeatures,
    PointMap,
    PointMapSource,
    PoseUpdate,
    TrackingResult,
    TrackStatus,
)
from fslam.pipeline.errors import PipelineError
from fslam.pipeline.stage import Stage, StageContext, StageEnv, StageSpec
from fslam.track.ground_truth import GroundTruthBackbone, GroundTruthConfig
from fslam.track.rgbd import RgbdTracker, RgbdTrackerConfig, extract_features

__all__ = ["TRACK", "Backbone", "Mast3rConfig", "TrackConfig", "TrackStage"]

POSES_TOPIC = "/optimize/poses"


class Backbone(enum.StrEnum):
    """Geometric backbone of the track stage."""

    RGBD = "rgbd"
    GROUND_TRUTH = "ground_truth"
    MAST3R = "mast3r"


@dataclass(frozen=True)
class Mast3rConfig:
    """The MASt3R-SLAM backbone (optional; needs its package and checkpoints)."""

    checkpoint_dir: str = setting("", "Folder with the MASt3R and retrieval checkpoints (never downloaded).")


@dataclass(frozen=True)
class TrackConfig:
    """The geometric backbone."""

    backbone: Backbone = setting(
        Backbone.RGBD,
        "rgbd (CPU tracker) or ground_truth (exact or drifting); mast3r is not implemented in this build.",
    )
    rgbd: RgbdTrackerConfig = field(default_factory=RgbdTrackerConfig)
    ground_truth: GroundTruthConfig = field(default_factory=GroundTruthConfig)
    mast3r: Mast3rConfig = field(default_factory=Mast3rConfig)
    gt_keyframe_features: bool = setting(
        True,
        "ground_truth backbone: extract ORB features of keyframes (with depth) so loops can be verified.",
    )


def _require_mast3r(cfg: Mast3rConfig) -> None:
    raise PipelineError(
        "track.backbone = mast3r: not implemented in this build (no MASt3R-SLAM adapter exists; installing "
        "the package would not help); use track.backbone = rgbd (sources with depth) or ground_truth "
        "(sources with poses)"
    )


class TrackStage(Stage):
    """Runs the configured backbone frame by frame."""

    def __init__(self, cfg: TrackConfig, env: StageEnv) -> None:
        self.cfg = cfg
        if cfg.backbone is Backbone.MAST3R:
            _require_mast3r(cfg.mast3r)
        self._tracker: RgbdTracker | None = None
        self._gt: GroundTruthBackbone | None = None
        self._kf_count = 0

    # -- helpers ------------------------------------------------------------------------------------
    def _pointmap(self, frame: int, stamp: int) -> PointMap:
        c = self.cfg.rgbd
        return PointMap(
            frame,
            stamp,
            PointMapSource.DEPTH,
            None,
            None,
            c.min_depth_m,
            c.max_depth_m,
            c.depth_sigma_m,
            c.depth_sigma_quad,
            c.conf_ref_depth_m,
        )

    def _apply_feedback(self, ctx: StageContext) -> None:
        upd: PoseUpdate | None = ctx.feedback.get(POSES_TOPIC)
        if upd is None:
            return
        kf_ids = [int(k) for k in upd.kf_ids]
        if self._tracker is not None:
            self._tracker.update_keyframe_poses(kf_ids, upd.T_world_kf)
        if self._gt is not None:
            self._gt.update_keyframe_poses(kf_ids, upd.T_world_kf)

    def step(self, ctx: StageContext) -> Mapping[str, Any]:
        frame: Frame = ctx.inputs["/sensor"]
        self._apply_feedback(ctx)
        if self.cfg.backbone is Backbone.RGBD:
            return self._step_rgbd(ctx, frame)
        return self._step_ground_truth(ctx, frame)

    def _step_rgbd(self, ctx: StageContext, frame: Frame) -> Mapping[str, Any]:
        depth = frame.depth_m()
        if depth is None:
            raise PipelineError(
                f"track (rgbd), frame {ctx.frame}: the source has no depth, and the RGB-D tracker needs it; "
                "use track.backbone = ground_truth (sources with poses); an RGB-only backbone is not implemented in this build"
            )
        if self._tracker is None:
            self._tracker = RgbdTracker(frame.camera, self.cfg.rgbd)
        r = self._tracker.track(ctx.frame, ctx.stamp_ns, frame.rgb, depth)
        result = TrackingResult(
            ctx.frame,
            ctx.stamp_ns,
            r.kf_id,
            r.new_kf_id,
            r.is_keyframe,
            r.T_kf_cam,
            r.T_world_cam,
            r.status,
            r.n_matches,
            r.n_inliers,
            float(r.match_frac),
            r.reloc.accepted_kf_id if r.reloc is not None else -1,
            r.note,
            r.information if r.is_keyframe else None,
        )
        out: dict[str, Any] = {
            "/track/result": result,
            "/track/pointmap": self._pointmap(ctx.frame, ctx.stamp_ns),
        }
        if r.features is not None:
            out["/track/features"] = r.features
        return out

    def _step_ground_truth(self, ctx: StageContext, frame: Frame) -> Mapping[str, Any]:
        if frame.T_world_cam_gt is None:
            raise PipelineError(
                f"track (ground truth), frame {ctx.frame}: the source has no ground-truth pose; "
                "use track.backbone = rgbd (RGB-D sources)"
            )
        if self._gt is None:
            self._gt = GroundTruthBackbone(self.cfg.ground_truth, ctx.rng)
        s = self._gt.step(frame.T_world_cam_gt)
        status = TrackStatus.INIT if ctx.frame == 0 else TrackStatus.OK
        note = "ground truth" + (" (exact)" if self._gt.exact else " with drift")
        if s.is_keyframe:
            note += "; keyframe by motion" if ctx.frame else "; first keyframe"
        result = TrackingResult(
            ctx.frame,
            ctx.stamp_ns,
            s.kf_id,
            s.new_kf_id,
            s.is_keyframe,
            s.T_kf_cam,
            s.T_world_cam,
            status,
            0,
            0,
            1.0,
            -1,
            note,
            s.information,
        )
        out: dict[str, Any] = {"/track/result": result}
        depth = frame.depth_m()
        if depth is not None:
            out["/track/pointmap"] = self._pointmap(ctx.frame, ctx.stamp_ns)
        if s.is_keyframe and self.cfg.gt_keyframe_features and depth is not None:
            uv, desc, pts = extract_features(frame.rgb, depth, frame.camera, self.cfg.rgbd)
            out["/track/features"] = KeyframeFeatures(
                ctx.frame, ctx.stamp_ns, s.new_kf_id, uv, desc, pts, frame.camera, "orb"
            )
        return out


TRACK = StageSpec(
    name="track",
    config_type=TrackConfig,
    outputs={
        "/track/result": TrackingResult,
        "/track/pointmap": PointMap,
        "/track/features": KeyframeFeatures,
    },
    factory=TrackStage,
    inputs=("/sensor",),
    feedback=(POSES_TOPIC,),
    doc="Geometric backbone: frame pose relative to its reference keyframe, keyframes, pointmap, features.",
)
