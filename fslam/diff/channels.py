"""Channel-by-channel diff of two logs (overlays resolved): the first differing frame per channel.

Messages are compared byte for byte together with their frame index and log time; channel schemas
are compared too. A channel that both logs read from the same physical file (an overlay and its
parent share every channel the overlay did not recompute) is identical without being read.
Wall-clock ``/<stage>/timing`` channels are ignored by default.
"""

from __future__ import annotations

import enum
import fnmatch
import hashlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

from fslam.log.reader import ChannelInfo, Log

__all__ = ["DEFAULT_IGNORE", "ChannelDiff", "ChannelStatus", "DiffResult", "diff_logs"]

DEFAULT_IGNORE: tuple[str, ...] = ("/*/timing",)


class ChannelStatus(enum.StrEnum):
    """Outcome for one channel."""

    IDENTICAL = "identical"
    DIFFERENT = "different"
    ONLY_A = "only_a"
    ONLY_B = "only_b"


@dataclass(frozen=True)
class ChannelDiff:
    """Diff of one physical channel.

    Attributes:
        topic: Physical topic.
        status: identical / different / only_a / only_b.
        count_a: Messages in A.
        count_b: Messages in B.
        first_frame: First frame whose message differs (or exists on one side only); None if identical.
        reason: What differs first (``payload``, ``schema``, ``missing in B`` ...).
    """

    topic: str
    status: ChannelStatus
    count_a: int
    count_b: int
    first_frame: int | None
    reason: str


@dataclass(frozen=True)
class DiffResult:
    """Diff of two logs.

    Attributes:
        a: Path of A.
        b: Path of B.
        channels: Per-channel results, ordered by topic.
        ignored: Topic patterns that were skipped.
    """

    a: str
    b: str
    channels: tuple[ChannelDiff, ...]
    ignored: tuple[str, ...]

    @property
    def identical(self) -> bool:
        """Every compared channel is identical."""
        return all(c.status is ChannelStatus.IDENTICAL for c in self.channels)

    @property
    def first_frame(self) -> int | None:
        """The earliest differing frame over all channels."""
        frames = [c.first_frame for c in self.channels if c.first_frame is not None]
        return min(frames) if frames else None

    def differing(self) -> list[ChannelDiff]:
        """Channels that are not identical."""
        return [c for c in self.channels if c.status is not ChannelStatus.IDENTICAL]

    def to_json(self) -> dict[str, Any]:
        """A JSON-serialisable form."""
        return {
            "a": self.a,
            "b": self.b,
            "identical": self.identical,
            "first_frame": self.first_frame,
            "ignored": list(self.ignored),
            "channels": [{**asdict(c), "status": c.status.value} for c in self.channels],
        }


def _fingerprints(log: Log, topics: Sequence[str]) -> dict[str, list[tuple[int, int, bytes]]]:
    out: dict[str, list[tuple[int, int, bytes]]] = {t: [] for t in topics}
    for m in log.iter_raw(topics):
        out[m.topic].append((m.sequence, m.log_time, hashlib.blake2b(m.data, digest_size=16).digest()))
    return out


def _compare(a: list[tuple[int, int, bytes]], b: list[tuple[int, int, bytes]]) -> tuple[int | None, str]:
    for x, y in zip(a, b, strict=False):
        if x == y:
            continue
        if x[0] != y[0]:
            return min(x[0], y[0]), f"frame {x[0]} in A vs frame {y[0]} in B"
        if x[1] != y[1]:
            return x[0], "log time"
        return x[0], "payload"
    if len(a) > len(b):
        return a[len(b)][0], f"{len(a) - len(b)} more message(s) in A"
    if len(b) > len(a):
        return b[len(a)][0], f"{len(b) - len(a)} more message(s) in B"
    return None, ""


def _same_channel(x: ChannelInfo, y: ChannelInfo) -> bool:
    """Both logs resolve the channel to one physical file (so its messages are the same bytes)."""
    try:
        same_file = x.path.resolve() == y.path.resolve()
    except OSError:
        return False
    return same_file and (x.schema_name, x.schema_data, x.message_encoding, x.count) == (
        y.schema_name,
        y.schema_data,
        y.message_encoding,
        y.count,
    )


def diff_logs(a: Log, b: Log, *, ignore: Sequence[str] = DEFAULT_IGNORE) -> DiffResult:
    """Compare two logs channel by channel.

    Args:
        a: First log.
        b: Second log.
        ignore: fnmatch patterns of physical topics to skip (default: the timing channels).
    """

    def keep(topic: str) -> bool:
        return not any(fnmatch.fnmatchcase(topic, pat) for pat in ignore)

    ca: dict[str, ChannelInfo] = {c.topic: c for c in a.channels() if keep(c.topic)}
    cb: dict[str, ChannelInfo] = {c.topic: c for c in b.channels() if keep(c.topic)}
    # a channel both logs read from the same file (an overlay and its parent) is the same channel
    shared = {t for t in set(ca) & set(cb) if _same_channel(ca[t], cb[t])}
    fa = _fingerprints(a, sorted(set(ca) - shared))
    fb = _fingerprints(b, sorted(set(cb) - shared))
    results: list[ChannelDiff] = []
    for topic in sorted(set(ca) | set(cb)):
        if topic in shared:
            results.append(
                ChannelDiff(topic, ChannelStatus.IDENTICAL, ca[topic].count, cb[topic].count, None, "")
            )
            continue
        if topic not in cb:
            first = fa[topic][0][0] if fa[topic] else None
            results.append(ChannelDiff(topic, ChannelStatus.ONLY_A, len(fa[topic]), 0, first, "missing in B"))
            continue
        if topic not in ca:
            first = fb[topic][0][0] if fb[topic] else None
            results.append(ChannelDiff(topic, ChannelStatus.ONLY_B, 0, len(fb[topic]), first, "missing in A"))
            continue
        x, y = ca[topic], cb[topic]
        if (x.schema_name, x.schema_data, x.message_encoding) != (
            y.schema_name,
            y.schema_data,
            y.message_encoding,
        ):
            first = min((m[0] for m in fa[topic] + fb[topic]), default=None)
            results.append(
                ChannelDiff(
                    topic,
                    ChannelStatus.DIFFERENT,
                    len(fa[topic]),
                    len(fb[topic]),
                    first,
                    f"schema ({x.schema_name} vs {y.schema_name})",
                )
            )
            continue
        first, reason = _compare(fa[topic], fb[topic])
        status = ChannelStatus.IDENTICAL if first is None else ChannelStatus.DIFFERENT
        results.append(ChannelDiff(topic, status, len(fa[topic]), len(fb[topic]), first, reason))
    return DiffResult(str(a.path), str(b.path), tuple(results), tuple(ignore))
