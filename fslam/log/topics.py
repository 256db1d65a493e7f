"""Raw reads of chosen logical topics and decoding of single messages (``fslam diff``, ``fslam why``).

Only the named logical topics are read, so the chunk lanes they live in are the only ones
decompressed: the map, loop and optimize topics are in the small lane, never next to an image. A
reader can skip a message by its raw bytes before paying for its decoding.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

from fslam import msgs
from fslam.errors import FslamError
from fslam.log.errors import LogError
from fslam.log.reader import Log, RawMessage

__all__ = ["TopicReader"]


class TopicReader:
    """Raw messages of logical topics of one log, and their decoding."""

    def __init__(self, log: Log, *, error: type[FslamError] = LogError) -> None:
        """``error``: the exception type a message that does not decode raises (the caller's family)."""
        self.log = log
        self.error = error
        self.present = log.logical_topics()
        self._codecs: dict[str, Any] = {}
        self._logical: dict[str, str] = {}

    def has(self, topic: str) -> bool:
        """The log has a channel for the logical topic."""
        return topic in self.present

    def physical(self, topics: Sequence[str]) -> list[str]:
        """The primary physical channels of the present topics (their codecs are checked)."""
        phys: list[str] = []
        for t in topics:
            if t not in self.present:
                continue
            if t not in self._codecs:
                self._codecs[t] = self.log.codec(t)
            for p in self._codecs[t].primary_topics():
                self._logical[p] = t
                phys.append(p)
        return phys

    def raw(self, topics: Sequence[str]) -> Iterator[tuple[str, RawMessage]]:
        """(logical topic, raw message) of the present topics, in (log time, frame) order."""
        phys = self.physical(topics)
        if not phys:
            return
        for m in self.log.iter_raw(phys):
            yield self._logical[m.topic], m

    def decode(self, topic: str, m: RawMessage) -> Any:
        """Decode one single-channel message of ``topic``."""
        if topic not in self._codecs:
            self.physical([topic])
        try:
            return self._codecs[topic].decode({m.topic: m.data}, m.sequence, m.log_time)
        except msgs.MessageError as exc:
            raise self.error(f"{self.log.path}: topic {topic}, frame {m.sequence}: {exc}") from None

    def read(self, topic: str) -> list[Any]:
        """Every decoded message of a single-channel logical topic, in frame order."""
        return [self.decode(t, m) for t, m in self.raw([topic])]
