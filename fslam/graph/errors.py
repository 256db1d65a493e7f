"""Errors of the functional graph package."""

from __future__ import annotations

from fslam.errors import FslamError

__all__ = ["GraphError"]


class GraphError(FslamError):
    """A graph, graph file or ground-truth annotation is invalid (names the file, key or node)."""
