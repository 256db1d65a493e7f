"""Dataset readers as pipeline sources: a path plus the reader's settings."""

from __future__ import annotations

import json
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fslam.config import setting
from fslam.errors import ConfigError
from fslam.msgs import Frame, GroundTruthMasks, GroundTruthScene
from fslam.sources.errors import SourceError
from fslam.sources.oracle import (
    OracleConfig,
    OracleProjector,
    describe_gt,
    export_openfungraph,
    load_functional_gt,
)
from fslam.sources.tum import TumConfig, open_tum

__all__ = ["ReaderSource", "TumSource", "TumSourceConfig", "open_reader_source"]


@dataclass(frozen=True)
class TumSourceConfig:
    """A TUM RGB-D sequence folder (rgb.txt / depth.txt / groundtruth.txt, or frames.txt)."""

    path: str = setting("", "The sequence folder (``fslam record tum:<folder>`` sets it).")
    tum: TumConfig = field(default_factory=TumConfig)
    functional_gt: str = setting(
        "",
        "Hand-made functional ground truth (fslam.functional_gt JSON, boxes in the ground-truth pose frame; "
        "relative to the working directory): the source then emits /gt/scene and depth-tested /gt/masks "
        "(oracle perception) and attaches the graph ground truth. Empty = none.",
    )
    oracle: OracleConfig = field(default_factory=OracleConfig)


class TumSource:
    """Frames of a TUM RGB-D sequence with their ground-truth poses (when the folder has them).

    With ``functional_gt`` set, every frame also carries ``/gt/masks``: the ground-truth boxes projected
    from the frame's ground-truth pose and kept where the measured depth agrees
    (:class:`~fslam.sources.oracle.OracleProjector`); frame 0 carries ``/gt/scene``. The simulated
    perception back ends read them as on the synthetic world: oracle perception on real frames.
    """

    def __init__(self, cfg: TumSourceConfig) -> None:
        if not cfg.path:
            raise ConfigError("source.path: no TUM folder given (fslam record tum:<folder> ...)")
        self.cfg = cfg
        self.seq = open_tum(Path(cfg.path), cfg.tum)
        self.gt = load_functional_gt(cfg.functional_gt) if cfg.functional_gt else None
        self.scene: Any = self.gt.to_scene() if self.gt is not None else None

    def num_frames(self) -> int:
        """Frames in the sequence."""
        return len(self.seq)

    def describe(self) -> dict[str, Any]:
        """Source description for the log."""
        out = self.seq.describe()
        if self.gt is not None:
            out["functional_gt"] = describe_gt(self.gt)
            out["perception_ground_truth"] = "oracle: hand-made boxes projected with a depth test"
        return out

    def attachments(self) -> list[tuple[str, str, bytes]]:
        """The ground-truth file, when the folder has one; the functional ground truth, when configured."""
        out = []
        p = self.seq.groundtruth_file
        if p is not None:
            out.append((f"ground_truth/{p.name}", "text/plain", p.read_bytes()))
        if self.gt is not None:
            out.append(
                (
                    "ground_truth/functional_gt.json",
                    "application/json",
                    Path(self.cfg.functional_gt).read_bytes(),
                )
            )
            out.append(
                (
                    "ground_truth/scene.json",
                    "application/json",
                    json.dumps(self.scene.to_dict(), sort_keys=True).encode(),
                )
            )
            with tempfile.TemporaryDirectory() as tmp:
                export_openfungraph(
                    self.gt,
                    tmp,
                    self.cfg.oracle.point_spacing_m,
                    hierarchy=self.cfg.oracle.hierarchy_relations,
                )
                for f in sorted(Path(tmp).rglob("*")):
                    if f.is_file():
                        media = "application/json" if f.suffix == ".json" else "application/octet-stream"
                        out.append(
                            (f"ground_truth/fungraph/{f.relative_to(tmp).as_posix()}", media, f.read_bytes())
                        )
        return out

    def frames(self) -> Iterator[Frame | tuple[Frame, Mapping[str, Any]]]:
        """The frames in order; with a functional ground truth, each with its ``/gt`` messages."""
        if self.gt is None:
            for f in self.seq:
                yield f.to_msg()
            return
        from fslam.sources.synthetic.scene import SCENE_SCHEMA

        projector = OracleProjector(self.scene, self.seq.camera, self.cfg.oracle)
        scene_json = json.dumps(self.scene.to_dict(), sort_keys=True, separators=(",", ":"))
        schema = "/".join(str(p) for p in SCENE_SCHEMA)
        for f in self.seq:
            if f.T_world_cam_gt is None:
                raise SourceError(
                    f"{f.rgb_path}: frame {f.index} has no ground-truth pose; source.functional_gt needs one "
                    "on every frame to project the boxes"
                )
            if f.depth is None:
                raise SourceError(
                    f"{f.rgb_path}: frame {f.index} has no depth; the oracle's depth test needs it"
                )
            msg = f.to_msg()
            instance, role = projector.project(f.T_world_cam_gt, f.depth_m())
            extras: dict[str, Any] = {"/gt/masks": GroundTruthMasks(f.index, f.stamp_ns, instance, role)}
            if f.index == 0:
                extras["/gt/scene"] = GroundTruthScene(0, f.stamp_ns, schema, scene_json)
            yield msg, extras


def _reader_config(kind: str, cfg_type: type, doc: str) -> type:
    """A ``source`` section: the folder / file (or device) plus the reader's own settings."""
    from dataclasses import make_dataclass

    path_name = "device" if kind == "camera" else "path"
    path_doc = (
        "Camera index, device path or URL (``fslam record camera:<n>`` sets it)."
        if kind == "camera"
        else f"The {kind} folder or file (``fslam record {kind}:<path>`` sets it)."
    )
    default_device = "0" if kind == "camera" else ""
    cls = make_dataclass(
        f"{cfg_type.__name__.removesuffix('Config')}SourceConfig",
        [
            (path_name, str, setting(default_device, path_doc)),
            ("reader", cfg_type, field(default_factory=cfg_type)),
        ],
        frozen=True,
    )
    cls.__doc__ = doc
    return cls


class ReaderSource:
    """Adapts a dataset reader (``frames()``, ``describe()``, ``attachments()``, ``close()``) to the runner."""

    def __init__(self, reader: Any) -> None:
        self.reader = reader

    def num_frames(self) -> int | None:
        """Frames in the source (None for live sources)."""
        return self.reader.num_frames()

    def describe(self) -> dict[str, Any]:
        """Source description for the log."""
        return dict(self.reader.describe())

    def attachments(self) -> list[tuple[str, str, bytes]]:
        """Ground-truth files of the source."""
        return list(self.reader.attachments())

    def frames(self) -> Iterator[Frame]:
        """The frames in order."""
        return self.reader.frames()

    @property
    def stop_reason(self) -> str:
        """Why a live source stopped (``interrupted`` after Ctrl-C), or empty."""
        return str(getattr(self.reader, "stop_reason", "") or "")

    def close(self) -> None:
        """Release the reader."""
        self.reader.close()


def open_reader_source(kind: str, cfg: Any) -> ReaderSource:
    """Open the reader of source ``kind`` from its ``source`` section."""
    if kind == "camera":
        from fslam.sources.camera import open_camera

        return ReaderSource(open_camera(cfg.device, cfg.reader))
    if not cfg.path:
        raise ConfigError(f"source.path: no {kind} path given (fslam record {kind}:<path> ...)")
    if kind == "fungraph3d":
        from fslam.sources.fungraph3d import open_fungraph3d

        return ReaderSource(open_fungraph3d(Path(cfg.path), cfg.reader))
    if kind == "scenefun3d":
        from fslam.sources.scenefun3d import open_scenefun3d

        return ReaderSource(open_scenefun3d(Path(cfg.path), cfg.reader))
    if kind == "images":
        from fslam.sources.images import open_image_folder

        return ReaderSource(open_image_folder(Path(cfg.path), cfg.reader))
    if kind == "video":
        from fslam.sources.images import open_video

        return ReaderSource(open_video(Path(cfg.path), cfg.reader))
    raise ConfigError(f"unknown reader source kind {kind!r}")
