"""Back-end optimisation: the keyframe pose graph (gtsam) with odometry and loop factors, and the loop gate."""

from __future__ import annotations

from fslam.optimize.errors import OptimizeError
from fslam.optimize.loop_gate import LoopGateLimits, LoopGateVerdict, gate_loop, path_between_m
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
    "LoopGateLimits",
    "LoopGateVerdict",
    "OptimizeError",
    "PoseGraph",
    "PoseGraphConfig",
    "PoseGraphResult",
    "RobustKernel",
    "Solver",
    "gate_loop",
    "path_between_m",
]
