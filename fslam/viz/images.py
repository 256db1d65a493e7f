"""The camera: pinhole, RGB (JPEG in the .rrd by default), depth (16-bit PNG), masks and 2D detections."""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from fslam.viz.graph import ROLE_CLASS, ROLE_COLOR, ROLE_NAME

if TYPE_CHECKING:
    from fslam.msgs import DetectionSet, Frame

__all__ = ["CameraImages"]


def _label_color(label: str) -> tuple[int, int, int]:
    h = zlib.crc32(label.encode())
    return (64 + h % 192, 64 + (h >> 8) % 192, 64 + (h >> 16) % 192)


@dataclass
class CameraImages:
    """Images of one run under ``{prefix}/world/camera/image``.

    Attributes:
        prefix: Entity prefix of the run.
        jpeg_quality: JPEG quality of the RGB images; 0 logs them raw.
        labels: Segmentation class id of every detection label seen (1-based, in order of appearance).
    """

    prefix: str
    jpeg_quality: int = 85
    labels: dict[str, int] = field(default_factory=dict)
    _pinhole: tuple[float, ...] | None = None

    @property
    def path(self) -> str:
        """The image entity."""
        return f"{self.prefix}/world/camera/image"

    def legends(self, rr: Any, rec: Any) -> None:
        """The role legend of the 2D detection boxes."""
        ctx = rr.AnnotationContext(
            [rr.AnnotationInfo(id=i, label=ROLE_NAME[r], color=ROLE_COLOR[r]) for r, i in ROLE_CLASS.items()]
        )
        rec.log(f"{self.path}/detections", ctx, static=True)

    def label_legend(self, rr: Any, rec: Any) -> None:
        """The label legend of the masks (logged once at the end, static)."""
        ctx = rr.AnnotationContext(
            [
                rr.AnnotationInfo(id=i, label=label, color=_label_color(label))
                for label, i in self.labels.items()
            ]
        )
        rec.log(f"{self.path}/masks", ctx, static=True)

    def frame(self, rr: Any, rec: Any, frame: Frame, with_images: bool) -> bool:
        """Pinhole (when it changes) and, when ``with_images``, RGB and depth; True when images were logged."""
        cam = frame.camera
        key = (cam.fx, cam.fy, cam.cx, cam.cy, float(cam.width), float(cam.height))
        if key != self._pinhole:
            rec.log(
                self.path,
                rr.Pinhole(
                    focal_length=[cam.fx, cam.fy],
                    principal_point=[cam.cx, cam.cy],
                    width=cam.width,
                    height=cam.height,
                    camera_xyz=rr.ViewCoordinates.RDF,
                ),
            )
            self._pinhole = key
        if not with_images:
            return False
        img = rr.Image(frame.rgb, color_model="RGB")
        rec.log(
            f"{self.path}/rgb", img.compress(jpeg_quality=self.jpeg_quality) if self.jpeg_quality > 0 else img
        )
        if frame.depth is not None:
            ok, png = cv2.imencode(".png", np.ascontiguousarray(frame.depth, dtype=np.uint16))
            if ok:
                rec.log(
                    f"{self.path}/depth",
                    rr.EncodedDepthImage(
                        png.tobytes(), media_type="image/png", meter=frame.depth_units_per_m
                    ),
                )
            else:  # pragma: no cover - OpenCV encodes any uint16 image
                rec.log(f"{self.path}/depth", rr.DepthImage(frame.depth, meter=frame.depth_units_per_m))
        return True

    def detections(self, rr: Any, rec: Any, dets: DetectionSet, with_masks: bool) -> None:
        """2D boxes by role and, when ``with_masks``, the masks as one segmentation image (by label)."""
        path = f"{self.path}/detections"
        if not dets.detections:
            rec.log(path, rr.Clear(recursive=False))
            if with_masks:
                rec.log(f"{self.path}/masks", rr.Clear(recursive=False))
            return
        rec.log(
            path,
            rr.Boxes2D(
                array=[d.box_xyxy for d in dets.detections],
                array_format=rr.Box2DFormat.XYXY,
                labels=[f"{d.label} #{d.det_id} {d.score:.2f}" for d in dets.detections],
                class_ids=[ROLE_CLASS[d.role.value] for d in dets.detections],
            ),
        )
        if not with_masks:
            return
        seg = np.zeros((dets.image_height, dets.image_width), dtype=np.uint16)
        masks = [(d, d.mask.to_bool()) for d in dets.detections]
        for d, m in sorted(masks, key=lambda dm: -int(dm[1].sum())):  # small masks drawn last, on top
            if m.shape != seg.shape:
                continue
            seg[m] = self.labels.setdefault(d.label, len(self.labels) + 1)
        rec.log(
            f"{self.path}/masks",
            rr.SegmentationImage(seg if len(self.labels) > 255 else seg.astype(np.uint8), opacity=0.5),
        )
