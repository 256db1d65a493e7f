"""Channel-by-channel diff of two logs (overlays resolved): the first differing frame per channel.

Messages are compared byte for byte together with their frame index and log time; channel schemas
are compared too. A channel that both logs read from the same physical file (an overlay and its
parent share every channel the overlay did not recompute) is identical without being read.
Wall-clock ``/<stage>/timing`` channels are ignored by default.

Both logs are read once, in lockstep by (log time, sequence), and each channel's k-th messages are
compared as they arrive, so memory does not grow with the length of the runs.
"""

from __future__ import annotations

import enum
import fnmatch
import hashlib
from collections import deque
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


_Key = tuple[int, int]  # (log time, sequence): the order both logs are read in
_Print = tuple[int, int, bytes]  # (sequence, log time, payload digest)


def _key(p: _Print) -> _Key:
    return (p[1], p[0])


def _differ(x: _Print, y: _Print) -> tuple[int, str]:
    """Where and why the first differing pair of messages differs."""
    if x[0] != y[0]:
        return min(x[0], y[0]), f"frame {x[0]} in A vs frame {y[0]} in B"
    if x[1] != y[1]:
        return x[0], "log time"
    return x[0], "payload"


class _Pairing:
    """Streaming positional comparison of one channel's messages in A and B.

    The k-th message of A is compared with the k-th of B as both logs are read in lockstep, so only
    the messages of one side that the other has not reached yet are held: those sharing the other
    side's next (log time, sequence), since a pending message older than that can no longer be
    matched (its pair is bound to differ), and only the first such one is kept. Memory per channel
    is therefore bounded by the messages of one frame, not by the length of the run.
    """

    def __init__(self) -> None:
        self.count: list[int] = [0, 0]
        self.first_of: list[int | None] = [None, None]  # first message's frame per side
        self.min_frame: int | None = None
        self.first: int | None = None
        self.reason = ""
        self.done = False
        self.doomed = False  # the head of ``pending`` cannot match: the rest need not be held
        self.pending: deque[_Print] = deque()
        self.pending_side = 0

    def feed(self, side: int, p: _Print, other_next: _Key | None) -> None:
        """Take the next message of side 0 (A) or 1 (B); ``other_next`` is the other side's next key."""
        self.count[side] += 1
        if self.first_of[side] is None:
            self.first_of[side] = p[0]
        self.min_frame = p[0] if self.min_frame is None else min(self.min_frame, p[0])
        if self.done:
            return
        if self.pending and self.pending_side != side:
            x = self.pending.popleft()
            a, b = (x, p) if side == 1 else (p, x)
            if a != b:
                self.first, self.reason = _differ(a, b)
                self.done = True
                self.pending.clear()
            elif not self.pending:
                self.doomed = False
            return
        self.pending_side = side
        if self.doomed:
            return
        self.pending.append(p)
        if other_next is None or _key(self.pending[0]) < other_next:
            self.doomed = True
            while len(self.pending) > 1:
                self.pending.pop()

    def result(self) -> tuple[int | None, str]:
        """(first differing frame, reason) once both sides are read: as a positional comparison."""
        if self.done:
            return self.first, self.reason
        a, b = self.count
        if a > b:
            return self.pending[0][0], f"{a - b} more message(s) in A"
        if b > a:
            return self.pending[0][0], f"{b - a} more message(s) in B"
        return None, ""


def _pair_channels(a: Log, b: Log, topics_a: Sequence[str], topics_b: Sequence[str]) -> dict[str, _Pairing]:
    """Read both logs once, in lockstep by (log time, sequence), pairing each channel's messages."""
    pairs: dict[str, _Pairing] = {t: _Pairing() for t in {*topics_a, *topics_b}}
    streams = [
        iter(a.iter_raw(topics_a)) if topics_a else iter(()),
        iter(b.iter_raw(topics_b)) if topics_b else iter(()),
    ]
    heads = [next(streams[0], None), next(streams[1], None)]
    while heads[0] is not None or heads[1] is not None:
        h0, h1 = heads
        side = (
            0
            if h1 is None or (h0 is not None and (h0.log_time, h0.sequence) <= (h1.log_time, h1.sequence))
            else 1
        )
        m = heads[side]
        assert m is not None
        heads[side] = next(streams[side], None)
        other = heads[1 - side]
        digest = hashlib.blake2b(m.data, digest_size=16).digest()
        pairs[m.topic].feed(
            side,
            (m.sequence, m.log_time, digest),
            None if other is None else (other.log_time, other.sequence),
        )
    return pairs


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
    pairs = _pair_channels(a, b, sorted(set(ca) - shared), sorted(set(cb) - shared))
    results: list[ChannelDiff] = []
    for topic in sorted(set(ca) | set(cb)):
        if topic in shared:
            results.append(
                ChannelDiff(topic, ChannelStatus.IDENTICAL, ca[topic].count, cb[topic].count, None, "")
            )
            continue
        p = pairs[topic]
        n_a, n_b = p.count
        if topic not in cb:
            results.append(ChannelDiff(topic, ChannelStatus.ONLY_A, n_a, 0, p.first_of[0], "missing in B"))
            continue
        if topic not in ca:
            results.append(ChannelDiff(topic, ChannelStatus.ONLY_B, 0, n_b, p.first_of[1], "missing in A"))
            continue
        x, y = ca[topic], cb[topic]
        if (x.schema_name, x.schema_data, x.message_encoding) != (
            y.schema_name,
            y.schema_data,
            y.message_encoding,
        ):
            results.append(
                ChannelDiff(
                    topic,
                    ChannelStatus.DIFFERENT,
                    n_a,
                    n_b,
                    p.min_frame,
                    f"schema ({x.schema_name} vs {y.schema_name})",
                )
            )
            continue
        first, reason = p.result()
        status = ChannelStatus.IDENTICAL if first is None else ChannelStatus.DIFFERENT
        results.append(ChannelDiff(topic, status, n_a, n_b, first, reason))
    return DiffResult(str(a.path), str(b.path), tuple(results), tuple(ignore))
