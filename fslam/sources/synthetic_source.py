"""The synthetic world as a pipeline source: frames, ground-truth masks and ground-truth attachments."""

from __future__ import annotations

import json
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from fslam.config import setting
from fslam.errors import ConfigError
from fslam.msgs import Frame, GeneratorState, GroundTruthMasks, GroundTruthScene, NoiseRecipe
from fslam.sources.synthetic import (
    PRESETS,
    RenderConfig,
    SceneConfig,
    SyntheticConfig,
    SyntheticSequence,
    TrajectoryConfig,
    export_fungraph,
    preset,
)
from fslam.sources.synthetic.render import RenderedFrame
from fslam.sources.synthetic.scene import SCENE_SCHEMA

__all__ = ["SyntheticSource", "SyntheticSourceConfig", "expand_preset"]

DEPTH_UNITS_PER_M = 1000.0


@dataclass(frozen=True)
class SyntheticSourceConfig:
    """The synthetic functional world."""

    preset: str = setting(
        "kitchen", "World preset the other fields start from (kitchen, repetitive, tiny, ...)."
    )
    scene: SceneConfig = setting(SceneConfig(), "The room.")
    trajectory: TrajectoryConfig = setting(TrajectoryConfig(), "The camera path.")
    render: RenderConfig = setting(RenderConfig(), "Image size, intrinsics and sensor model.")
    seed: int = setting(0, "Seed of the world: scene, trajectory and per-frame sensor noise.")
    attach_fungraph: bool = setting(True, "Attach the ground truth in the FunGraph3D / OpenFunGraph format.")
    point_spacing_m: float = setting(0.02, "Spacing of the attached ground-truth scene point cloud (metres).")
    noise_free_images: bool = setting(
        True,
        "Log the noise-free images plus the noise generator's state (decoded bit for bit, ~4x smaller); "
        "false = the noisy pixels, as log.image_format says.",
    )

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ConfigError(
                f"source.preset: unknown preset {self.preset!r}; known: {', '.join(sorted(PRESETS))}"
            )

    def world(self) -> SyntheticConfig:
        """The world config of the synthetic package."""
        return SyntheticConfig(
            scene=self.scene, trajectory=self.trajectory, render=self.render, seed=self.seed
        )


def expand_preset(cfg: SyntheticSourceConfig) -> SyntheticSourceConfig:
    """The base config of ``cfg.preset`` (recipes and ``--set`` are applied on top of it again)."""
    w = preset(cfg.preset)
    return replace(cfg, scene=w.scene, trajectory=w.trajectory, render=w.render, seed=w.seed)


class SyntheticSource:
    """Frames of the synthetic world with their ground-truth pose and masks."""

    def __init__(self, cfg: SyntheticSourceConfig) -> None:
        self.cfg = cfg
        self.seq = SyntheticSequence(cfg.world())

    def num_frames(self) -> int:
        """Frames in the sequence."""
        return len(self.seq)

    def describe(self) -> dict[str, Any]:
        """Source description for the log."""
        cam = self.seq.camera
        return {
            "name": f"synthetic {self.cfg.preset}",
            "scene_id": self.seq.scene.scene_id,
            "scene_type": str(self.seq.scene.scene_type.value),
            "frames": len(self.seq),
            "size": [cam.width, cam.height],
            "nodes": len(self.seq.scene.nodes),
            "relations": len(self.seq.scene.relations),
        }

    def attachments(self) -> list[tuple[str, str, bytes]]:
        """The scene (fslam form) and, optionally, its FunGraph3D-format ground truth."""
        scene = self.seq.scene
        out = [
            (
                "ground_truth/scene.json",
                "application/json",
                json.dumps(scene.to_dict(), sort_keys=True).encode(),
            )
        ]
        if self.cfg.attach_fungraph:
            with tempfile.TemporaryDirectory() as tmp:
                export_fungraph([scene], Path(tmp), point_spacing_m=self.cfg.point_spacing_m)
                for p in sorted(Path(tmp).rglob("*")):
                    if p.is_file():
                        media = "application/json" if p.suffix == ".json" else "application/octet-stream"
                        out.append(
                            (f"ground_truth/fungraph/{p.relative_to(tmp).as_posix()}", media, p.read_bytes())
                        )
        return out

    def frames(self) -> Iterator[tuple[Frame, Mapping[str, Any]]]:
        """Frames with ``/gt/masks`` (and ``/gt/scene`` at frame 0); depth in millimetres (the sensor quantises to 1 mm)."""
        cam = self.seq.camera
        scene_json = json.dumps(self.seq.scene.to_dict(), sort_keys=True, separators=(",", ":"))
        schema = "/".join(str(p) for p in SCENE_SCHEMA)
        for i in range(len(self.seq)):
            f = self.seq.frame(i)
            img = f.image
            depth = np.clip(np.round(img.depth_m * DEPTH_UNITS_PER_M), 0, 65535).astype(np.uint16)
            noise = self._noise_recipe(img, depth) if self.cfg.noise_free_images else None
            frame = Frame(i, f.stamp_ns, img.rgb, depth, DEPTH_UNITS_PER_M, cam, f.T_world_cam, noise=noise)
            masks = GroundTruthMasks(i, f.stamp_ns, img.instance.astype(np.int32), img.role.astype(np.uint8))
            extras: dict[str, Any] = {"/gt/masks": masks}
            if i == 0:
                extras["/gt/scene"] = GroundTruthScene(0, f.stamp_ns, schema, scene_json)
            yield frame, extras

    def _noise_recipe(self, img: RenderedFrame, depth: np.ndarray) -> NoiseRecipe | None:
        """The frame's noise-free images and noise generator state (the log stores them instead of the noise)."""
        if img.rgb_clean is None or img.noise_state is None:
            return None
        r = self.seq.renderer.cfg
        # the noise-free depth in the sensor's units where the sensor reported depth (its dropout kept)
        gt = np.clip(np.round(img.depth_gt_m * DEPTH_UNITS_PER_M), 0, 65535).astype(np.uint16)
        depth_clean = np.where(depth > 0, gt, np.uint16(0))
        return NoiseRecipe(
            img.rgb_clean,
            depth_clean,
            GeneratorState.from_numpy(img.noise_state),
            r.rgb_noise_std,
            r.depth_noise_coeff,
        )
