"""Write one or two logs as a rerun recording: every stage and every decision on ``frame`` and ``stamp``.

The recording is built with the rerun SDK directly (not ``rerun mcap convert``). Per-frame scalar
series, text logs and camera poses are collected and sent as columns (``send_columns``); whole
trajectories and keyframe markers are logged once (static); images are JPEG-compressed (depth as
16-bit PNG), so the .rrd grows linearly with the frames and stays smaller than its log. Everything is
drawn in one gravity-up frame (:mod:`fslam.viz.trajectories`). With two logs the entities of each run
live under ``/a`` and ``/b`` on shared timelines.

The recording id is derived from the logs' content hashes, so two views of one log are the same
recording in the viewer; the .rrd bytes still differ between writes (rerun assigns fresh chunk ids),
which ``rerun rrd compare`` ignores.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fslam.geom.quat import quat_xyzw_from_R
from fslam.log.errors import LogError
from fslam.log.reader import Log, file_sha256
from fslam.viz.blueprint import blueprint
from fslam.viz.columns import Clock, Columns
from fslam.viz.decisions import log_association, log_map_events, log_perception_text, log_posteriors
from fslam.viz.graph import log_graph, log_graph_legends
from fslam.viz.images import CameraImages
from fslam.viz.loops import LoopPanel
from fslam.viz.trajectories import DisplayFrame, PoseBook, display_frame

__all__ = ["RunView", "ViewResult", "write_rrd"]

_TOPICS = (
    "/source/frame",
    "/sensor",
    "/track/result",
    "/perceive/tags",
    "/perceive/llm",
    "/perceive/detections",
    "/map/association",
    "/map/events",
    "/map/edge_posterior",
    "/map/graph",
    "/loop/candidates",
    "/loop/verification",
    "/loop/topology",
    "/optimize/poses",
    "/optimize/loops",
)
_GT = (60, 200, 60)
_EST = (230, 120, 30)
_KF = (255, 210, 0)


@dataclass(frozen=True)
class RunView:
    """What was written for one run.

    Attributes:
        log: The log's path.
        prefix: Entity prefix (empty for a single run).
        frames: Source frames (``/source/frame`` ticks; messages of other frames, such as the end-of-run
            pseudo-frame, are still logged).
        images: RGB images logged.
        alignment: How the estimate was brought into the displayed world.
    """

    log: Path
    prefix: str
    frames: int
    images: int
    alignment: str


@dataclass(frozen=True)
class ViewResult:
    """What was written.

    Attributes:
        path: The .rrd file.
        frames: Frames of the first run.
        images: RGB images of the first run.
        recording_id: The rerun recording id.
        runs: Every run.
    """

    path: Path
    frames: int
    images: int
    recording_id: str
    runs: tuple[RunView, ...]


def write_rrd(
    logs: Log | Sequence[Log],
    out: str | Path,
    *,
    image_every: int = 1,
    jpeg_quality: int = 85,
    progress: Callable[[int, int | None], None] | None = None,
) -> ViewResult:
    """Write ``logs`` (one, or two side by side under ``/a`` and ``/b``) as an .rrd recording.

    Args:
        logs: The opened log, or two logs.
        out: Output .rrd path (must not exist).
        image_every: Log every N-th RGB / depth / mask image (poses and decisions every frame).
        jpeg_quality: JPEG quality of the RGB images (1–100); 0 stores them raw.
        progress: Called with (frames done, total or None).
    """
    import rerun as rr
    import rerun.blueprint as rrb

    runs = [logs] if isinstance(logs, Log) else list(logs)
    if not 1 <= len(runs) <= 2:
        raise LogError(f"fslam view shows one or two logs, got {len(runs)}")
    out_path = Path(out)
    if out_path.exists():
        raise LogError(f"{out_path}: exists; choose another output for the recording")
    if image_every < 1:
        raise LogError(f"image_every must be >= 1, got {image_every}")
    if not 0 <= jpeg_quality <= 100:
        raise LogError(f"jpeg_quality must be in 0..100, got {jpeg_quality}")
    prefixes = [""] if len(runs) == 1 else ["/a", "/b"]
    digests = ":".join(file_sha256(log.path) for log in runs)
    recording_id = hashlib.sha256(f"fslam-view:{digests}".encode()).hexdigest()[:32]
    rec = rr.RecordingStream("fslam", recording_id=recording_id, send_properties=False)
    rec.save(out_path, default_blueprint=blueprint(rrb, prefixes))
    rec.set_log_time_enabled(False)
    rec.send_recording_name(
        " | ".join(f"{log.path.name} ({log.run_info.created_by}, {log.run_info.pipeline})" for log in runs)
    )
    totals = [next((c.count for c in log.channels() if c.topic == "/source/frame"), None) for log in runs]
    total = None if any(t is None for t in totals) else sum(t for t in totals if t is not None)
    clock = Clock()
    done = [0]

    def tick() -> None:
        done[0] += 1
        if progress is not None:
            progress(done[0], total)

    views = []
    for log, prefix in zip(runs, prefixes, strict=True):
        views.append(_write_run(rr, rec, log, prefix, clock, image_every, jpeg_quality, tick))
    rec.disconnect()
    return ViewResult(out_path, views[0].frames, views[0].images, recording_id, tuple(views))


def _pose_row(T: np.ndarray) -> tuple[list[float], list[float]]:
    """Translation and quaternion of a rigid pose (rerun draws a pinhole only under isometric transforms)."""
    return [float(v) for v in T[:3, 3]], [float(v) for v in quat_xyzw_from_R(T[:3, :3])]


def _write_run(
    rr: Any,
    rec: Any,
    log: Log,
    p: str,
    clock: Clock,
    image_every: int,
    jpeg_quality: int,
    tick: Callable[[], None],
) -> RunView:
    view: DisplayFrame = display_frame(log)
    topics = set(log.logical_topics())
    rec.log(f"{p}/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log(
        f"{p}/description",
        rr.TextDocument(f"**{log.path.name}**: {view.note}", media_type="text/markdown"),
        static=True,
    )
    log_graph_legends(rr, rec, p)
    cam = CameraImages(p, jpeg_quality)
    cam.legends(rr, rec)
    cols = Columns()
    book = PoseBook()
    loops = LoopPanel(p)
    gt_pts: list[np.ndarray] = []
    est_pts: list[np.ndarray] = []
    snapshot = None
    n_frames = 0
    n_images = 0
    for bundle in log.iter_frames([t for t in _TOPICS if t in topics]):
        f, stamp = bundle.frame, bundle.stamp_ns
        m = bundle.messages
        clock.set(rec, f, stamp)
        with_images = f % image_every == 0
        frame = m.get("/sensor")
        track = m.get("/track/result")
        if frame is not None:
            n_images += cam.frame(rr, rec, frame, with_images)
            if frame.T_world_cam_gt is not None:
                g = np.asarray(frame.T_world_cam_gt, dtype=np.float64)
                gt_pts.append(g[:3, 3])
                cols.add("point", f"{p}/world/trajectory/ground_truth/now", f, stamp, (g[:3, 3], None))
                if track is None:
                    cols.add("transform", f"{p}/world/camera", f, stamp, _pose_row(g))
        if track is not None:
            T = view.pose(track.T_world_cam)
            est_pts.append(T[:3, 3])
            cols.add("transform", f"{p}/world/camera", f, stamp, _pose_row(T))
            cols.add("point", f"{p}/world/trajectory/estimate/now", f, stamp, (T[:3, 3], None))
            cols.add("scalar", f"{p}/plots/track/inliers", f, stamp, float(track.n_inliers))
            cols.add("scalar", f"{p}/plots/track/match_frac", f, stamp, float(track.match_frac))
            if book.add_track(track):
                cols.add(
                    "point", f"{p}/world/trajectory/keyframes", f, stamp, (T[:3, 3], f"kf {track.new_kf_id}")
                )
                cols.add(
                    "text",
                    f"{p}/logs/track",
                    f,
                    stamp,
                    (f"frame {f}: keyframe {track.new_kf_id} (ref {track.kf_id}; {track.note})", "INFO"),
                )
        dets = m.get("/perceive/detections")
        if dets is not None:
            cam.detections(rr, rec, dets, with_images)
        log_perception_text(rr, rec, p, m, f, stamp, cols)
        assoc = m.get("/map/association")
        if assoc is not None:
            log_association(rr, rec, p, assoc, cols, stamp)
        post = m.get("/map/edge_posterior")
        if post is not None:
            log_posteriors(p, post, cols)
        events = m.get("/map/events")
        if events is not None:
            log_map_events(p, events, cols)
        snap = m.get("/map/graph")
        if snap is not None:
            snapshot = snap
        upd = m.get("/optimize/poses")
        if upd is not None:
            before = {k: s.t for k, s in book.poses.items()}
            book.add_update(upd)
            loops.pose_update(rr, rec, upd, before, book, view, cols, stamp)
        if snapshot is not None and (snap is not None or upd is not None):
            log_graph(rr, rec, p, snapshot, book.poses, view)
            cols.add("scalar", f"{p}/plots/map/nodes", f, stamp, float(len(snapshot.nodes)))
            cols.add(
                "scalar",
                f"{p}/plots/map/committed_edges",
                f,
                stamp,
                float(sum(e.status.value == "committed" for e in snapshot.edges)),
            )
        loops.frame(rr, rec, m, f, stamp, book, view, cols)
        if "/source/frame" in m:
            n_frames += 1
            tick()
    cols.send(rr, rec, clock)
    world = f"{p}/world"
    if gt_pts:
        rec.log(
            f"{world}/trajectory/ground_truth",
            rr.LineStrips3D([np.stack(gt_pts)], colors=[_GT], radii=0.004, labels=["ground truth"]),
            static=True,
        )
    if est_pts:
        rec.log(
            f"{world}/trajectory/estimate",
            rr.LineStrips3D(
                [np.stack(est_pts)], colors=[_EST], radii=0.004, labels=["estimate (tracking time)"]
            ),
            static=True,
        )
    if book.poses:
        ks = sorted(book.poses)
        rec.log(
            f"{world}/keyframes",
            rr.Points3D(
                view.points(np.stack([book.poses[k].t for k in ks])),
                labels=[f"kf {k}" for k in ks],
                colors=[_KF],
                radii=0.006,
            ),
            static=True,
        )
    if cam.labels:
        cam.label_legend(rr, rec)
    return RunView(log.path, p, n_frames, n_images, view.note)
