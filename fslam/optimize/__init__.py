"""Back-end optimisation: the keyframe pose graph (gtsam) with odometry and loop factors."""

from __future__ import annotations

from fslam.optimize.errors import OptimizeError
from fslam.optimize.pose_graph import (
    LoopFactorReport,
    PoseGraph,
    PoseGraphConfig,
    PoseGraphResult,
    RobustKernel,
    Solver,
)

__all__ = [
    "LoopFactorReport",
    "OptimizeError",
    "PoseGraph",
    "PoseGraphConfig",
    "PoseGraphResult",
    "RobustKernel",
    "Solver",
]
