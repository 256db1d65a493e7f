"""Evaluation: absolute trajectory error (ATE)."""

from __future__ import annotations

from fslam.eval.ate import (
    AlignMode,
    Association,
    AteConfig,
    AteError,
    AteResult,
    Trajectory,
    associate,
    associate_nearest,
    compute_ate,
    m_to_mm,
    read_tum_trajectory,
    write_tum_trajectory,
)

__all__ = [
    "AlignMode",
    "Association",
    "AteConfig",
    "AteError",
    "AteResult",
    "Trajectory",
    "associate",
    "associate_nearest",
    "compute_ate",
    "m_to_mm",
    "read_tum_trajectory",
    "write_tum_trajectory",
]
