"""Errors of the pipeline layer."""

from __future__ import annotations

from fslam.errors import FslamError
from fslam.external import ExternalCallError

# ExternalCallError is defined with the call interface (fslam.external) and re-exported here.
__all__ = ["CassetteMissError", "ExternalCallError", "PipelineError", "StageError"]


class PipelineError(FslamError):
    """A pipeline cannot be built or run (names the stage, frame or topic)."""


class StageError(PipelineError):
    """A stage broke its contract (wrong output topic or type)."""


class CassetteMissError(PipelineError):
    """Replay needed an external call that the log does not hold (names stage, frame and key)."""
