"""Write a log as a rerun recording: images, depth, camera and trajectories on ``frame`` and ``stamp``.

The recording is built with the rerun SDK directly (not ``rerun mcap convert``), so that every stage's
decisions can be shown with proper archetypes as the stages land. The recording id is derived from the
log's content hash, so two views of one log are the same recording in the viewer; the .rrd bytes still
differ between writes (rerun assigns fresh chunk ids), which ``rerun rrd compare`` ignores.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fslam.log.channels import matrix_to_quat_xyzw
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
    views = [rrb.Spatial2DView(origin="/world/camera/image", contents="/world/camera/image/rgb", name="RGB")]
    if has_depth:
        views.append(
            rrb.Spatial2DView(
                origin="/world/camera/image", contents="/world/camera/image/depth", name="Depth"
            )
        )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="World"), rrb.Vertical(*views), column_shares=[3, 2]
        ),
        rrb.TimePanel(timeline="frame", expanded=False),
        collapse_panels=False,
    )


def _translation_quat(T: np.ndarray) -> tuple[list[float], list[float]]:
    return [float(v) for v in T[:3, 3]], [float(v) for v in matrix_to_quat_xyzw(T[:3, :3])]


def write_rrd(log: Log, out: str | Path, *, image_every: int = 1) -> ViewResult:
    """Write ``log`` as an .rrd recording.

    Args:
        log: The opened log.
        out: Output .rrd path (must not exist).
        image_every: Log every N-th RGB / depth image (poses are logged for every frame).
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
    wanted = [t for t in ("/sensor", "/track/result") if t in topics]
    gt_traj: list[list[float]] = []
    track_traj: list[list[float]] = []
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
    rec.disconnect()
    return ViewResult(out_path, n_frames, n_images, recording_id)
