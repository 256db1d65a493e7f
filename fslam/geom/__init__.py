"""Geometry helpers: SE(3) / Sim(3) transforms, quaternions (``xyzw``), Umeyama, pinhole, PnP, matching.

Conventions: ``T_a_b`` is a 4×4 float64 transform mapping frame ``b`` to frame ``a``; tangent vectors
are ``[rotation, translation]`` in radians and metres; quaternions are ``[x, y, z, w]``.
"""

from __future__ import annotations

from fslam.geom.camera import backproject_px, project_points, sample_depth
from fslam.geom.errors import GeomError
from fslam.geom.quat import R_from_quat_xyzw, T_from_quat_xyzw, quat_xyzw_from_R, quat_xyzw_from_T
from fslam.geom.se3 import (
    check_T,
    exp_se3,
    exp_so3,
    hat,
    inv_T,
    log_se3,
    log_so3,
    make_T,
    project_to_rotation,
    rotation_angle_rad,
    transform_points,
)
from fslam.geom.sim3 import Sim3, umeyama

__all__ = [
    "GeomError",
    "R_from_quat_xyzw",
    "Sim3",
    "T_from_quat_xyzw",
    "backproject_px",
    "check_T",
    "exp_se3",
    "exp_so3",
    "hat",
    "inv_T",
    "log_se3",
    "log_so3",
    "make_T",
    "project_points",
    "project_to_rotation",
    "quat_xyzw_from_R",
    "quat_xyzw_from_T",
    "rotation_angle_rad",
    "sample_depth",
    "transform_points",
    "umeyama",
]
