"""A synthetic RGB-D sequence: scene + trajectory + renderer, with random access to frames."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fslam.msgs.base import CameraIntrinsics
from fslam.sources.synthetic.errors import SyntheticError
from fslam.sources.synthetic.generator import generate_scene
from fslam.sources.synthetic.presets import SyntheticConfig
from fslam.sources.synthetic.render import RenderedFrame, Renderer
from fslam.sources.synthetic.scene import Scene
from fslam.sources.synthetic.trajectory import make_trajectory

__all__ = ["SyntheticFrame", "SyntheticSequence"]


@dataclass(frozen=True, eq=False)
class SyntheticFrame:
    """One frame of a sequence with its ground-truth pose.

    Attributes:
        index: Frame index from 0.
        stamp_ns: Source stamp.
        T_world_cam: 4×4 float64 ground-truth camera-to-world pose.
        image: The rendered images and masks.
    """

    index: int
    stamp_ns: int
    T_world_cam: np.ndarray
    image: RenderedFrame


class SyntheticSequence:
    """Frames of a synthetic world; frame ``i`` is the same bytes whatever order frames are read in.

    The sensor noise of frame ``i`` comes from a generator seeded with ``(seed, 2, i)``.
    """

    def __init__(self, cfg: SyntheticConfig, scene: Scene | None = None) -> None:
        self.cfg = cfg
        self.scene = scene if scene is not None else generate_scene(cfg.scene, cfg.seed)
        self.trajectory = make_trajectory(self.scene, cfg.trajectory, cfg.seed)
        self.renderer = Renderer(self.scene, cfg.render)

    @property
    def camera(self) -> CameraIntrinsics:
        """The intrinsics of every frame."""
        return self.renderer.camera

    def __len__(self) -> int:
        return len(self.trajectory)

    def frame(self, index: int) -> SyntheticFrame:
        """Render frame ``index``."""
        if not 0 <= index < len(self.trajectory):
            raise SyntheticError(
                f"frame {index} is out of range: the sequence has {len(self.trajectory)} frames"
            )
        stamp_ns, T = self.trajectory[index]
        prev = self.trajectory[index - 1][1] if index > 0 else None
        rng = np.random.default_rng([self.cfg.seed, 2, index])
        return SyntheticFrame(index, stamp_ns, T.copy(), self.renderer.render(T, rng, prev))
