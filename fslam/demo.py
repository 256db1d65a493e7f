"""The ``fslam demo``: record, replay, diff, change a stage, diff again, view.

It uses the embedded default source, so it needs no data, weights or network.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from fslam.diff import DiffResult, diff_logs
from fslam.log import open_log
from fslam.pipeline import record, replay
from fslam.viz import write_rrd

__all__ = ["DEMO_PIPELINE", "DEMO_SETTINGS", "DEMO_SOURCE", "DemoReport", "run_demo"]

DEMO_PIPELINE = "demo"
DEMO_SOURCE = "builtin"
#: The embedded default recording: the built-in orbit with a drifting ground-truth backbone.
DEMO_SETTINGS: tuple[str, ...] = (
    "source.frames=90",
    "source.width=320",
    "source.height=240",
    'track.backbone="ground_truth"',
    "track.ground_truth.drift_rot_rad_per_m=0.02",
    "track.ground_truth.drift_trans_per_m=0.02",
)
#: The stage change the demo replays with.
DEMO_CHANGE = "track.ground_truth.drift_trans_per_m=0.05"


@dataclass(frozen=True)
class DemoReport:
    """Files and results of a demo run."""

    directory: Path
    recording: Path
    same: DiffResult
    changed: DiffResult
    rrd: Path


def _new_dir(root: Path) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    i = 1
    while (root / f"run-{i:03d}").exists():
        i += 1
    d = root / f"run-{i:03d}"
    d.mkdir()
    return d


def run_demo(root: Path, *, say: Callable[[str], None] = lambda _s: None) -> DemoReport:
    """Run the demo in a new ``run-NNN`` directory under ``root`` (nothing is overwritten)."""
    d = _new_dir(root)
    run = d / "run.mcap"
    r = record(pipeline_name=DEMO_PIPELINE, source_name=DEMO_SOURCE, sets=DEMO_SETTINGS, out=run)
    say(f"1. recorded {r.frames} frames → {run}")
    same_path = d / "replay.mcap"
    replay(run, out=same_path, from_stage="track")
    same = diff_logs(open_log(run), open_log(same_path))
    say(
        f"2. replayed from track unchanged → {same_path}: diff says {'identical' if same.identical else 'DIFFERENT'}"
    )
    changed_path = d / "replay-changed.mcap"
    replay(run, out=changed_path, from_stage="track", sets=[DEMO_CHANGE])
    changed = diff_logs(open_log(run), open_log(changed_path))
    topics = ", ".join(c.topic for c in changed.differing())
    say(
        f"3. replayed with {DEMO_CHANGE} → {changed_path}: first difference at frame {changed.first_frame} on {topics}"
    )
    rrd = d / "run.rrd"
    v = write_rrd(open_log(run), rrd)
    say(f"4. wrote rerun recording {rrd} ({v.frames} frames); open it with `rerun {rrd}`")
    return DemoReport(d, run, same, changed, rrd)
