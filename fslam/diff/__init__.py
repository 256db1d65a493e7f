"""Run diffs: channel by channel, first differing frame per channel."""

from __future__ import annotations

from fslam.diff.channels import ChannelDiff, ChannelStatus, DiffResult, diff_logs

__all__ = ["ChannelDiff", "ChannelStatus", "DiffResult", "diff_logs"]
