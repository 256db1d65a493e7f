"""The ``fslam demo``: record the synthetic kitchen, replay, diff, change a stage, diff again, eval, view.

It uses the embedded default source (the synthetic functional world with simulated tagger, LLM and
segmenter), so it needs no data, weights or network.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from fslam.diff import DiffResult, diff_logs
from fslam.eval.log_eval import LogEvaluation, evaluate_log
from fslam.log import open_log
from fslam.pipeline import record, replay
from fslam.viz import write_rrd

__all__ = [
    "DEMO_CHANGE",
    "DEMO_PIPELINE",
    "DEMO_SETTINGS",
    "DEMO_SOURCE",
    "TINY_SETTINGS",
    "DemoReport",
    "run_demo",
]

DEMO_PIPELINE = "functional-slam"
DEMO_SOURCE = "synthetic"
#: The embedded default recording: the synthetic kitchen, at a size that records in well under a minute.
DEMO_SETTINGS: tuple[str, ...] = (
    'source.preset="kitchen"',
    "source.render.width=320",
    "source.render.height=240",
    "source.trajectory.num_frames=300",
)
#: A seconds-long variant for smoke tests (``fslam demo --tiny``).
TINY_SETTINGS: tuple[str, ...] = ('source.preset="tiny"',)
#: The later-stage change the demo replays with: stricter loop verification.
DEMO_CHANGE = "loop.verify.min_inliers=120"


@dataclass(frozen=True)
class DemoReport:
    """Files and results of a demo run."""

    directory: Path
    recording: Path
    same: DiffResult
    changed: DiffResult
    evaluation: LogEvaluation
    rrd: Path


def _new_dir(root: Path) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    i = 1
    while (root / f"run-{i:03d}").exists():
        i += 1
    d = root / f"run-{i:03d}"
    d.mkdir()
    return d


def run_demo(
    root: Path, *, settings: tuple[str, ...] = DEMO_SETTINGS, say: Callable[[str], None] = lambda _s: None
) -> DemoReport:
    """Run the demo in a new ``run-NNN`` directory under ``root`` (nothing is overwritten)."""
    d = _new_dir(root)
    run = d / "run.mcap"
    r = record(pipeline_name=DEMO_PIPELINE, source_name=DEMO_SOURCE, sets=settings, out=run)
    say(f"1. recorded {r.frames} frames of the synthetic kitchen → {run}")
    same_path = d / "replay.mcap"
    replay(run, out=same_path, from_stage="perceive")
    same = diff_logs(open_log(run), open_log(same_path))
    verdict = "identical" if same.identical else "DIFFERENT"
    say(f"2. replayed from perceive (tags, LLM, segmenter from the cassette) → {same_path}: {verdict}")
    changed_path = d / "replay-changed.mcap"
    replay(run, out=changed_path, from_stage="loop", sets=[DEMO_CHANGE])
    changed = diff_logs(open_log(run), open_log(changed_path))
    topics = ", ".join(c.topic for c in changed.differing()) or "nothing"
    say(
        f"3. replayed with {DEMO_CHANGE} → {changed_path}: first difference at frame {changed.first_frame} on {topics}"
    )
    ev = evaluate_log(open_log(run))
    if ev.ate:
        say(
            f"4. ATE (Sim(3), keyframes): {ev.ate['optimized'].rmse_mm:.1f} mm with loop closure, "
            f"{ev.ate['odometry'].rmse_mm:.1f} mm odometry only"
        )
    rrd = d / "run.rrd"
    v = write_rrd(open_log(run), rrd)
    say(f"5. wrote the rerun recording {rrd} ({v.frames} frames); open it with `rerun {rrd}`")
    return DemoReport(d, run, same, changed, ev, rrd)
