"""The map stage: the paper's online functional graph over the lifted observations.

Per frame it reads ``/lift/observations`` (3D support and relation evidence), ``/track/result`` (the
frame's reference keyframe and relative pose) and ``/perceive/frame_result`` (relation texts, remote
templates, the scene lock), and the optimiser's ``/optimize/poses`` at the frame they apply; it never
reads images, depth, masks or ground truth. It writes the association matrices, node and edge events,
posteriors, a graph snapshot per keyframe and at the end of the run, and keyframe signatures.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from fslam.map.config import MapConfig
from fslam.map.mapper import Mapper, MapStep
from fslam.msgs import (
    AssociationSet,
    EdgePosteriorSet,
    FrameResult,
    GraphSnapshot,
    KeyframeSignature,
    MapEvents,
    ObservationSet,
    PoseUpdate,
    RemotePosteriorSet,
    TrackingResult,
)
from fslam.pipeline.errors import PipelineError
from fslam.pipeline.stage import Stage, StageContext, StageEnv, StageSpec

__all__ = ["MAP", "MapStage"]

POSES_TOPIC = "/optimize/poses"


class MapStage(Stage):
    """Thin wrapper of :class:`fslam.map.mapper.Mapper`."""

    def __init__(self, cfg: MapConfig, env: StageEnv) -> None:
        self.cfg = cfg
        self.mapper = Mapper(cfg)

    def _outputs(self, ctx: StageContext, out: MapStep) -> dict[str, Any]:
        rec = out.records
        res: dict[str, Any] = {}
        f, s = ctx.frame, ctx.stamp_ns
        if self.cfg.log_association and (rec.assoc_blocks or rec.assoc_records):
            res["/map/association"] = AssociationSet(f, s, tuple(rec.assoc_blocks), tuple(rec.assoc_records))
        if rec.node_events or rec.edge_events:
            res["/map/events"] = MapEvents(f, s, out.kf_id, tuple(rec.node_events), tuple(rec.edge_events))
        if self.cfg.log_posteriors and rec.local_updates:
            res["/map/edge_posterior"] = EdgePosteriorSet(f, s, tuple(rec.local_updates))
        if self.cfg.log_posteriors and (rec.remote_updates or rec.backlog_resolved or rec.backlog_expired):
            size = sum(len(v) for v in self.mapper.state.backlog.values())
            res["/map/remote_posterior"] = RemotePosteriorSet(
                f, s, tuple(rec.remote_updates), size, tuple(rec.backlog_resolved), rec.backlog_expired
            )
        if out.snapshot is not None:
            res["/map/graph"] = out.snapshot
        if out.signature is not None:
            res["/map/signature"] = out.signature
        return res

    def step(self, ctx: StageContext) -> Mapping[str, Any]:
        track: TrackingResult | None = ctx.inputs.get("/track/result")
        if track is None:
            raise PipelineError(f"map, frame {ctx.frame}: no /track/result")
        obs: ObservationSet | None = ctx.inputs.get("/lift/observations")
        fr: FrameResult | None = ctx.inputs.get("/perceive/frame_result")
        upd: PoseUpdate | None = ctx.feedback.get(POSES_TOPIC)
        out = self.mapper.step(ctx.frame, ctx.stamp_ns, track, obs, fr, [upd] if upd is not None else [])
        return self._outputs(ctx, out)

    def finish(self, ctx: StageContext) -> Mapping[str, Any]:
        upd: PoseUpdate | None = ctx.feedback.get(POSES_TOPIC)
        out = self.mapper.finish(ctx.frame, ctx.stamp_ns, [upd] if upd is not None else [])
        return self._outputs(ctx, out)


MAP = StageSpec(
    name="map",
    config_type=MapConfig,
    outputs={
        "/map/association": AssociationSet,
        "/map/events": MapEvents,
        "/map/edge_posterior": EdgePosteriorSet,
        "/map/remote_posterior": RemotePosteriorSet,
        "/map/graph": GraphSnapshot,
        "/map/signature": KeyframeSignature,
    },
    factory=MapStage,
    inputs=("/lift/observations", "/track/result", "/perceive/frame_result"),
    feedback=(POSES_TOPIC,),
    doc="Online functional graph: anchor-keyframe nodes, functional-context association, edge posteriors.",
)
