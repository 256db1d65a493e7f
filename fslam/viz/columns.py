"""Columnar logging: per-frame rows are collected during the pass and sent once with ``send_columns``.

Every row is keyed by its frame and source stamp, so a column lands on the same ``frame`` and ``stamp``
timelines as the data logged row by row; the .rrd then grows linearly with the frames.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["ABSOLUTE_NS", "Clock", "Columns"]

# Relative stamps (synthetic sources start at 0) go on a duration timeline, absolute ones on a
# timestamp timeline; 1e17 ns is 1973, earlier than any real recording.
ABSOLUTE_NS = 10**17


@dataclass
class Clock:
    """The ``frame`` and ``stamp`` timelines; the stamp kind is fixed by the first stamp seen.

    Attributes:
        absolute: Stamps are wall-clock times (timestamp timeline), not times since the start.
    """

    absolute: bool | None = None

    def _is_absolute(self, stamp_ns: int) -> bool:
        if self.absolute is None:
            self.absolute = stamp_ns >= ABSOLUTE_NS
        return self.absolute

    def set(self, rec: Any, frame: int, stamp_ns: int) -> None:
        """Set both timelines of ``rec`` for row-by-row logging."""
        rec.set_time("frame", sequence=frame)
        if self._is_absolute(stamp_ns):
            rec.set_time("stamp", timestamp=np.datetime64(stamp_ns, "ns"))
        else:
            rec.set_time("stamp", duration=stamp_ns / 1e9)

    def index(self, rr: Any, frames: list[int], stamps: list[int]) -> list[Any]:
        """Time columns for ``send_columns``."""
        cols = [rr.TimeColumn("frame", sequence=np.asarray(frames, dtype=np.int64))]
        if stamps and self._is_absolute(stamps[0]):
            cols.append(rr.TimeColumn("stamp", timestamp=np.asarray(stamps, dtype="datetime64[ns]")))
        else:
            cols.append(rr.TimeColumn("stamp", duration=np.asarray(stamps, dtype=np.float64) / 1e9))
        return cols


@dataclass
class _Series:
    frames: list[int] = field(default_factory=list)
    stamps: list[int] = field(default_factory=list)
    rows: list[Any] = field(default_factory=list)


class Columns:
    """Collects rows per (entity, kind) and sends each as one column batch at the end.

    Kinds: ``scalar`` (one float per row), ``text`` ((text, level) per row), ``transform``
    ((translation, quaternion xyzw) per row, rigid) and ``point`` ((position, label or None) per row).
    """

    def __init__(self) -> None:
        self._series: dict[tuple[str, str], _Series] = defaultdict(_Series)

    def add(self, kind: str, entity: str, frame: int, stamp_ns: int, row: Any) -> None:
        """Append one row."""
        s = self._series[(entity, kind)]
        s.frames.append(frame)
        s.stamps.append(stamp_ns)
        s.rows.append(row)

    def rows(self, entity: str, kind: str) -> int:
        """Rows collected so far for ``entity``."""
        s = self._series.get((entity, kind))
        return 0 if s is None else len(s.rows)

    def send(self, rr: Any, rec: Any, clock: Clock) -> None:
        """Send every collected series (in entity order, so the output is deterministic)."""
        for (entity, kind), s in sorted(self._series.items()):
            if not s.rows:
                continue
            idx = clock.index(rr, s.frames, s.stamps)
            if kind == "scalar":
                cols = rr.Scalars.columns(scalars=np.asarray(s.rows, dtype=np.float64))
            elif kind == "text":
                cols = rr.TextLog.columns(text=[t for t, _ in s.rows], level=[lv for _, lv in s.rows])
            elif kind == "transform":
                cols = rr.Transform3D.columns(
                    translation=np.asarray([r[0] for r in s.rows], dtype=np.float64),
                    quaternion=np.asarray([r[1] for r in s.rows], dtype=np.float64),
                )
            elif kind == "point":
                labels = [r[1] for r in s.rows]
                cols = rr.Points3D.columns(
                    positions=np.asarray([r[0] for r in s.rows], dtype=np.float64),
                    labels=labels if any(lab is not None for lab in labels) else None,
                )
            else:  # pragma: no cover - kinds are fixed above
                msg = f"unknown column kind {kind!r}"
                raise ValueError(msg)
            rec.send_columns(entity, indexes=idx, columns=cols)
