"""The temporal posterior core: accumulation, decay and the recent-support windows."""

from __future__ import annotations

from fslam.map.posterior import PosteriorCore


def _core(by_updates: bool) -> PosteriorCore[str]:
    c: PosteriorCore[str] = PosteriorCore(history_size=6, window_by_updates=by_updates)
    for f in (10, 20, 30):  # keyframe-only cadence: one update every 10 frames
        c.accumulate(f, {"p": 1.0}, decay=1.0)
    return c


def test_sum_without_decay_and_decayed_sum() -> None:
    c: PosteriorCore[str] = PosteriorCore()
    for f in range(3):
        c.accumulate(f, {"a": 1.0, "b": 0.5}, decay=1.0)
    assert c.scores == {"a": 3.0, "b": 1.5} and c.top1 == "a" and c.margin == 1.5
    d: PosteriorCore[str] = PosteriorCore()
    for f in range(3):
        d.accumulate(f, {"a": 1.0}, decay=0.5)
    assert d.scores["a"] == 1.0 + 0.5 + 0.25


def test_recent_window_in_frame_indices_misses_sparse_updates() -> None:
    # the reference window: the last 3 frame indices (28..30) hold only one support frame
    assert _core(False).recent_support("p", 3) == 1


def test_recent_window_in_updates_counts_the_last_updates() -> None:
    c = _core(True)
    assert c.recent_support("p", 3) == 3
    assert c.recent_support("p", 2) == 2
    c.accumulate(40, {"q": 1.0}, decay=1.0)  # an update without evidence for p
    assert c.recent_support("p", 3) == 2
