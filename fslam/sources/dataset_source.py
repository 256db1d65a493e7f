"""Dataset readers as pipeline sources: a path plus the reader's settings."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fslam.config import setting
from fslam.errors import ConfigError
from fslam.msgs import Frame
from fslam.sources.tum import TumConfig, open_tum

__all__ = ["ReaderSource", "TumSource", "TumSourceConfig", "open_reader_source"]


@dataclass(frozen=True)
class TumSourceConfig:
    """A TUM RGB-D sequence folder (rgb.txt / depth.txt / groundtruth.txt, or frames.txt)."""

    path: str = setting("", "The sequence folder (``fslam record tum:<folder>`` sets it).")
    tum: TumConfig = field(default_factory=TumConfig)


class TumSource:
    """Frames of a TUM RGB-D sequence with their ground-truth poses (when the folder has them)."""

    def __init__(self, cfg: TumSourceConfig) -> None:
        if not cfg.path:
            raise ConfigError("source.path: no TUM folder given (fslam record tum:<folder> ...)")
        self.cfg = cfg
        self.seq = open_tum(Path(cfg.path), cfg.tum)

    def num_frames(self) -> int:
        """Frames in the sequence."""
        return len(self.seq)

    def describe(self) -> dict[str, Any]:
        """Source description for the log."""
        return self.seq.describe()

    def attachments(self) -> list[tuple[str, str, bytes]]:
        """The ground-truth file, when the folder has one."""
        p = self.seq.groundtruth_file
        if p is None:
            return []
        return [(f"ground_truth/{p.name}", "text/plain", p.read_bytes())]

    def frames(self) -> Iterator[Frame]:
        """The frames in order."""
        for f in self.seq:
            yield f.to_msg()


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
