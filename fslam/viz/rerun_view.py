"""Write a log as a rerun recording: images, depth, camera and trajectories on ``frame`` and ``stamp``.

The recording is built with the rerun SDK directly (not ``rerun mcap convert``), so that every stage's
decisions can be shown with proper archetypes as the stages land. The recording id is derived from the
log's content hash, so two views of one log are the same recording in the viewer; the .rrd bytes still
differ between writes (rerun assigns fresh chunk ids), which ``rerun rrd compare`` ignores.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fslam.geom.quat import quat_xyzw_from_R
from fslam.log.errors import LogError
from fslam.log.reader import Log, file_sha256

__all__ = ["ViewResult", "write_rrd"]

# Relative stamps (synthetic sources start at 0) go on a duration timeline, absolute ones on a
# timestamp timeline; 1e17 ns is 1973, earlier than any real recording.
_ABSOLUTE_NS = 10**17


@dataclass(frozen=True)
class ViewResult:
    """What was written.

    Attributes:
        path: The .rrd file.
        frames: Frames on the ``frame`` timeline.
        images: RGB images logged.
        recording_id: The rerun recording id.
    """

    path: Path
    frames: int
    images: int
    recording_id: str


def _blueprint(rrb: Any, has_depth: bool) -> Any:
    views = [
        rrb.Spatial2DView(
            origin="/world/camera/image", contents="/world/camera/image/**", name="RGB + detections"
        )
    ]
    if has_depth:
        views.append(
            rrb.Spatial2DView(
                origin="/world/camera/image", contents="/world/camera/image/depth", name="Depth"
            )
        )
    views.append(
        rrb.Tabs(
            rrb.TextLogView(origin="/logs", name="Decisions"),
            rrb.TextDocumentView(origin="/llm", name="LLM"),
            rrb.TimeSeriesView(origin="/metrics", name="Metrics"),
            active_tab="Decisions",
        )
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="World"), rrb.Vertical(*views), column_shares=[3, 2]
        ),
        rrb.TimePanel(timeline="frame", expanded=False),
        collapse_panels=False,
    )


_ROLE_CLASS = {"O": 1, "C": 2, "U": 3}
_ROLE_COLOR = {"O": [70, 130, 230], "C": [240, 170, 40], "U": [230, 60, 60]}


def _translation_quat(T: np.ndarray) -> tuple[list[float], list[float]]:
    return [float(v) for v in T[:3, 3]], [float(v) for v in quat_xyzw_from_R(T[:3, :3])]


def write_rrd(
    log: Log,
    out: str | Path,
    *,
    image_every: int = 1,
    progress: Callable[[int, int | None], None] | None = None,
) -> ViewResult:
    """Write ``log`` as an .rrd recording.

    Args:
        log: The opened log.
        out: Output .rrd path (must not exist).
        image_every: Log every N-th RGB / depth image (poses are logged for every frame).
        progress: Called with (frames done, total or None).
    """
    import rerun as rr
    import rerun.blueprint as rrb

    out_path = Path(out)
    if out_path.exists():
        raise LogError(f"{out_path}: exists; choose another output for the recording")
    if image_every < 1:
        raise LogError(f"image_every must be >= 1, got {image_every}")
    digest = file_sha256(log.path)
    recording_id = hashlib.sha256(f"fslam-view:{digest}".encode()).hexdigest()[:32]
    topics = set(log.logical_topics())
    has_depth = any(c.topic == "/sensor/depth" for c in log.channels())
    rec = rr.RecordingStream("fslam", recording_id=recording_id, send_properties=False)
    rec.save(out_path, default_blueprint=_blueprint(rrb, has_depth))
    rec.set_log_time_enabled(False)
    rec.send_recording_name(f"{log.path.name} ({log.run_info.created_by}, {log.run_info.pipeline})")
    rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    layers = (
        "/sensor",
        "/track/result",
        "/perceive/tags",
        "/perceive/llm",
        "/perceive/detections",
        "/loop/candidates",
        "/loop/verification",
        "/optimize/poses",
        "/optimize/loops",
    )
    wanted = [t for t in layers if t in topics]
    total = next((c.count for c in log.channels() if c.topic == "/source/frame"), None)
    rec.log(
        "/world/camera/image/detections",
        rr.AnnotationContext(
            [(i, f"role {r}", c) for r, i in _ROLE_CLASS.items() for c in [_ROLE_COLOR[r]]]  # type: ignore[misc]
        ),
        static=True,
    )
    gt_traj: list[list[float]] = []
    track_traj: list[list[float]] = []
    kf_pos: dict[int, list[float]] = {}
    loops: list[tuple[list[float], list[float]]] = []
    n_frames = 0
    n_images = 0
    for bundle in log.iter_frames(wanted):
        f = bundle.frame
        rec.set_time("frame", sequence=f)
        if bundle.stamp_ns >= _ABSOLUTE_NS:
            rec.set_time("stamp", timestamp=np.datetime64(bundle.stamp_ns, "ns"))
        else:
            rec.set_time("stamp", duration=bundle.stamp_ns / 1e9)
        frame = bundle.messages.get("/sensor")
        track = bundle.messages.get("/track/result")
        pose = None
        if track is not None:
            pose = track.T_world_cam
            track_traj.append([float(v) for v in pose[:3, 3]])
        if frame is not None and frame.T_world_cam_gt is not None:
            gt_traj.append([float(v) for v in frame.T_world_cam_gt[:3, 3]])
            if pose is None:
                pose = frame.T_world_cam_gt
        if pose is not None:
            t, q = _translation_quat(pose)
            rec.log("/world/camera", rr.Transform3D(translation=t, quaternion=rr.Quaternion(xyzw=q)))
        if frame is not None:
            cam = frame.camera
            rec.log(
                "/world/camera/image",
                rr.Pinhole(
                    focal_length=[cam.fx, cam.fy],
                    principal_point=[cam.cx, cam.cy],
                    width=cam.width,
                    height=cam.height,
                    camera_xyz=rr.ViewCoordinates.RDF,
                ),
            )
            if f % image_every == 0:
                rec.log("/world/camera/image/rgb", rr.Image(frame.rgb, color_model="RGB"))
                if frame.depth is not None:
                    rec.log(
                        "/world/camera/image/depth", rr.DepthImage(frame.depth, meter=frame.depth_units_per_m)
                    )
                n_images += 1
        if track is not None and track.is_keyframe:
            rec.set_time("keyframe", sequence=track.new_kf_id)
            kf_pos[track.new_kf_id] = [float(v) for v in track.T_world_cam[:3, 3]]
            rec.log(
                "/logs/track",
                rr.TextLog(
                    f"frame {f}: keyframe {track.new_kf_id} ({track.note})", level=rr.TextLogLevel.INFO
                ),
            )
        if track is not None:
            rec.log("/metrics/track/inliers", rr.Scalars(float(track.n_inliers)))
            rec.log("/metrics/track/match_frac", rr.Scalars(float(track.match_frac)))
        _perception(rr, rec, bundle.messages, f, image_every)
        _loops(rr, rec, bundle.messages, f, kf_pos, loops)
        poses = bundle.messages.get("/optimize/poses")
        if poses is not None:
            rec.log(
                "/world/trajectory/optimized_keyframes",
                rr.LineStrips3D([poses.T_world_kf[:, :3, 3].tolist()], colors=[[200, 60, 200]], radii=0.006),
            )
            rec.log("/metrics/optimize/error_after", rr.Scalars(float(poses.error_after)))
        if gt_traj:
            rec.log(
                "/world/trajectory/ground_truth",
                rr.LineStrips3D([gt_traj], colors=[[60, 200, 60]], radii=0.005),
            )
        if track_traj:
            rec.log(
                "/world/trajectory/tracked",
                rr.LineStrips3D([track_traj], colors=[[230, 120, 30]], radii=0.005),
            )
        n_frames += 1
        if progress is not None:
            progress(n_frames, total)
    rec.disconnect()
    return ViewResult(out_path, n_frames, n_images, recording_id)


def _perception(rr: Any, rec: Any, m: dict[str, Any], f: int, image_every: int) -> None:
    """Detections as 2D boxes by role, tags and relation decisions as text, LLM exchanges as documents."""
    tags = m.get("/perceive/tags")
    if tags is not None:
        rec.log("/logs/perceive/tags", rr.TextLog(f"frame {f}: " + ", ".join(tags.tags)))
    llm = m.get("/perceive/llm")
    if llm is not None:
        parts = []
        for e in llm.exchanges:
            parts.append(
                f"### {e.kind.value} ({e.status}, key {e.cassette_key[:12]}…)\n\n```json\n{e.parsed_json[:4000]}\n```"
            )
        rec.log("/llm/exchanges", rr.TextDocument("\n\n".join(parts), media_type="text/markdown"))
    dets = m.get("/perceive/detections")
    if dets is None:
        return
    if dets.detections:
        rec.log(
            "/world/camera/image/detections",
            rr.Boxes2D(
                array=[d.box_xyxy for d in dets.detections],
                array_format=rr.Box2DFormat.XYXY,
                labels=[f"{d.label} {d.score:.2f}" for d in dets.detections],
                class_ids=[_ROLE_CLASS[d.role.value] for d in dets.detections],
            ),
        )
    else:
        rec.log("/world/camera/image/detections", rr.Clear(recursive=False))
    for r in dets.relations:
        child, parent = dets.detections[r.child_det], dets.detections[r.parent_det]
        level = rr.TextLogLevel.WARN if r.status.value.startswith("ambiguous") else rr.TextLogLevel.DEBUG
        rec.log(
            "/logs/perceive/relations",
            rr.TextLog(
                f"frame {f}: {child.label}#{r.child_det} → {parent.label}#{r.parent_det} [{r.edge_type.value}] "
                f"{r.status.value} contain {r.contain:.2f} mask {r.mask_contain:.2f}"
                + (" selected" if r.selected else ""),
                level=level,
            ),
        )
    rec.log("/metrics/perceive/detections", rr.Scalars(float(len(dets.detections))))


def _loops(
    rr: Any,
    rec: Any,
    m: dict[str, Any],
    f: int,
    kf_pos: dict[int, list[float]],
    loops: list[tuple[list[float], list[float]]],
) -> None:
    """Loop candidates with scores, verification outcomes and gate decisions; added loops as 3D arrows."""
    cands = m.get("/loop/candidates")
    if cands is not None and cands.candidates:
        text = ", ".join(f"kf {c.kf_id} {c.stream.value} {c.score:.3f}" for c in cands.candidates)
        rec.log(
            "/logs/loop/candidates", rr.TextLog(f"frame {f}: keyframe {cands.query_kf} candidates: {text}")
        )
    ver = m.get("/loop/verification")
    if ver is not None:
        for v in ver.results:
            level = rr.TextLogLevel.INFO if v.accepted else rr.TextLogLevel.DEBUG
            rec.log(
                "/logs/loop/verification",
                rr.TextLog(
                    f"frame {f}: kf {v.kf_query} ↔ kf {v.kf_match}: {v.reason} ({v.n_inliers}/{v.n_matches} inliers) {v.detail}",
                    level=level,
                ),
            )
    gate = m.get("/optimize/loops")
    if gate is not None:
        for d in gate.decisions:
            level = rr.TextLogLevel.INFO if d.added else rr.TextLogLevel.WARN
            rec.log(
                "/logs/optimize/loop_gate",
                rr.TextLog(f"frame {f}: loop kf {d.kf_query} ↔ kf {d.kf_match}: {d.reason}", level=level),
            )
            if d.added and d.kf_query in kf_pos and d.kf_match in kf_pos:
                loops.append((kf_pos[d.kf_query], kf_pos[d.kf_match]))
        if loops:
            origins = [a for a, _ in loops]
            vectors = [[b[i] - a[i] for i in range(3)] for a, b in loops]
            rec.log(
                "/world/loops",
                rr.Arrows3D(origins=origins, vectors=vectors, colors=[[255, 40, 40]], radii=0.004),
            )
