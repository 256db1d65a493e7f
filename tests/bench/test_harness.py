"""The ``fslam bench`` harness on tiny suites: outputs, plots, caching, failures, automatic graph metrics."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from fslam.bench import jobs
from fslam.bench.harness import BenchReport, load_suite, run_benchmark, success_curve
from fslam.bench.perturb import oracle_graph
from fslam.bench.suites import SUITES, BenchError
from fslam.eval import log_eval
from fslam.log import open_log

SUITE = """
[suite]
description = "test suite"
seeds = [0]
workers = 2

[[presets]]
name = "tiny"
recorder = "synthetic-tiny"

[[presets]]
name = "missing"
recorder = "no-such-preset"

[[variants]]
name = "rgbd"
replay = false

[[variants]]
name = "gt"
from = "track"
sets = ['track.backbone="ground_truth"']
pose_setting = "gt"

[[variants]]
name = "broken"
label = "changes a stage that is not recomputed: the replay itself refuses"
from = "perceive"
sets = ['track.backbone="ground_truth"']

[perturbation]
levels = [0.0, 0.5]
"""

PNGS = ("ate_success.png", "trajectories.png", "runtime.png", "perturbation.png")


def _suite(tmp: Path, text: str = SUITE, name: str = "tiny-test") -> Path:
    p = tmp / "suites" / f"{name}.toml"
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def first_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, BenchReport]:
    """The tiny suite, run once with two worker processes."""
    tmp = tmp_path_factory.mktemp("bench")
    spec = load_suite(_suite(tmp))
    lines: list[str] = []
    ticks: list[tuple[int, int, str]] = []
    report = run_benchmark(
        spec, tmp / "results", cache_dir=tmp / "cache", say=lines.append, progress=lambda *a: ticks.append(a)
    )
    assert ticks and ticks[-1][0] == ticks[-1][1] == 2 * (1 + 3 + 1)
    assert any("FAILED" in line for line in lines)
    return tmp, report


def _run(report: BenchReport, sequence: str, variant: str) -> dict[str, Any]:
    return next(r for r in report.results["runs"] if r["sequence"] == sequence and r["variant"] == variant)


def test_outputs_and_tables(first_run: tuple[Path, BenchReport]) -> None:
    """README, results.json and the PNG plots are written; the tables show ATE, the mapper's graph metrics
    (n/a only for the variant whose replay fails) and the study."""
    tmp, report = first_run
    out = tmp / "results"
    data = json.loads((out / "results.json").read_text())
    assert data["suite"] == "tiny-test" and data["results"]["cache"]["recordings_made"] == 1
    readme = (out / "README.md").read_text()
    for text in (
        "## Localization (ATE RMSE)",
        "### Ablation",
        "## GT perturbation study",
        "Overall Nodes R@3",
        "Node Assoc. R@5",
        "all-MiniLM-L6-v2",
        "`openfungraph`",
        "`hhofg`",
        "n/a",
        "## Runtime per module",
    ):
        assert text in readme, text
    for name in PNGS:
        img = cv2.imread(str(out / name))
        assert img is not None, name
        assert img.shape[0] > 200 and img.shape[1] > 200
        assert img.std() > 10 and len(np.unique(img.reshape(-1, 3), axis=0)) > 50, name
    assert data["results"]["plots"] == list(PNGS)
    gt = _run(report, "tiny/s0", "gt")
    assert gt["status"] == "ok" and gt["ate"]["optimized"]["rmse_mm"] < 5.0
    graph = gt["graph"]
    assert graph["available"] and graph["note"] == "" and set(graph["profiles"]) == {"openfungraph", "hhofg"}
    ofg = graph["profiles"]["openfungraph"]
    assert ofg["n_pred_nodes"] > 0 and [n["k"] for n in ofg["nodes"]] == [3, 10]
    for r in [n["categories"]["overall"] for n in ofg["nodes"]] + [t["overall"] for t in ofg["triplets"]]:
        assert r["total"] > 0 and r["recall"] == pytest.approx(r["hits"] / r["total"])
    assert ofg["nodes"][-1]["categories"]["overall"]["hits"] > 0
    gt_rows = [line for line in readme.splitlines() if line.startswith("| GT pose | gt | ")]
    assert gt_rows and not any("n/a" in line for line in gt_rows)
    broken_rows = [line for line in readme.splitlines() if line.startswith("| Estimated pose | broken | ")]
    assert broken_rows and all("n/a" in line for line in broken_rows)
    assert set(gt["timing"]) >= {"track", "perceive"}
    rgbd = _run(report, "tiny/s0", "rgbd")
    assert rgbd["status"] == "ok" and rgbd["ate"]["optimized"]["n_pairs"] > 5
    assert "| tiny/s0 | " in readme and "| gt | 1 / 2 |" in readme
    study = report.results["perturbation"]
    assert all(study["monotone"].values())
    assert study["table"]["drop"]["0"]["profiles"]["openfungraph"]["nodes"]["3"]["overall"] == 1.0


def test_failures_are_reported_not_raised(first_run: tuple[Path, BenchReport]) -> None:
    """A failing replay and a preset that does not exist show up as failed runs with their errors."""
    tmp, report = first_run
    broken = _run(report, "tiny/s0", "broken")
    assert broken["status"] == "failed" and broken["step"] == "replay"
    assert "track.backbone changed" in broken["error"]
    for v in ("rgbd", "gt", "broken"):
        assert _run(report, "missing/s0", v)["status"] == "failed"
    seq = next(s for s in report.results["sequences"] if s["id"] == "missing/s0")
    assert seq["status"] == "failed" and "no-such-preset" in seq["error"]
    readme = (tmp / "results" / "README.md").read_text()
    assert "## Failures" in readme and "track.backbone changed" in readme and "no-such-preset" in readme
    assert report.results["summary"]["ate"]["gt"]["success_curve"][-1] == 0.5  # the missing sequence fails


def test_second_run_uses_the_cache(first_run: tuple[Path, BenchReport]) -> None:
    """Nothing is recorded, replayed or evaluated again; the cached logs are untouched."""
    tmp, first = first_run
    logs = sorted((tmp / "cache").rglob("*.mcap"))
    assert len(logs) == 2  # the recording and the gt replay
    before = {p: p.stat().st_mtime_ns for p in logs}
    report = run_benchmark(load_suite(_suite(tmp)), tmp / "results2", cache_dir=tmp / "cache")
    c = report.cache
    assert c["recordings_made"] == 0 and c["recordings_reused"] == 1
    assert c["replays_made"] == 0 and c["replays_reused"] == 1
    assert c["evals_made"] == 0 and c["evals_reused"] == 2
    assert c["studies_made"] == 0 and c["studies_reused"] == 1
    assert {p: p.stat().st_mtime_ns for p in sorted((tmp / "cache").rglob("*.mcap"))} == before
    assert _run(report, "tiny/s0", "gt")["ate"] == _run(first, "tiny/s0", "gt")["ate"]
    assert _run(report, "tiny/s0", "broken")["status"] == "failed"


def test_record_key_follows_the_config() -> None:
    """Equivalent settings give the same recording key, a changed one another key."""
    _p, _s, _r, a = jobs._resolved_record("synthetic-tiny", ["run.seed=0"])
    _p, _s, _r, b = jobs._resolved_record("synthetic-tiny", ["run.seed=0", "run.seed=0"])
    _p, _s, _r, c = jobs._resolved_record("synthetic-tiny", ["run.seed=1"])
    assert jobs._key(a) == jobs._key(b) != jobs._key(c)


def test_graph_metrics_appear_once_the_log_has_a_graph(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With the log's predicted graph replaced by the ground truth itself (recall known to be 1), the tables
    show the same recall as fslam eval."""

    def oracle(log: Any, readout: log_eval.GraphReadout = log_eval.GraphReadout.OU) -> Any:
        return oracle_graph(log_eval.log_ground_truth_graph(log))

    monkeypatch.setattr(log_eval, "log_predicted_graph", oracle)
    text = """
[suite]
seeds = [0]
evaluations = ["ate", "graph"]

[[presets]]
name = "tiny"
recorder = "synthetic-tiny"

[[variants]]
name = "gt"
from = "track"
sets = ['track.backbone="ground_truth"']
pose_setting = "gt"
"""
    spec = load_suite(_suite(tmp_path, text, "graph"))
    assert spec.perturbation is None
    report = run_benchmark(spec, tmp_path / "out", cache_dir=tmp_path / "cache", workers=1)
    run = _run(report, "tiny/s0", "gt")
    assert run["graph"]["available"]
    assert run["graph"]["profiles"]["openfungraph"]["nodes"][0]["categories"]["overall"]["recall"] == 1.0
    log = open_log(next((tmp_path / "cache").rglob("replay-*.mcap")))
    ref = log_eval.evaluate_log(log, log_eval.LogEvalConfig(pose_setting=log_eval.PoseSetting.GT))
    for r in ref.graph:
        mine = run["graph"]["profiles"][r.profile]
        assert [n["categories"] for n in mine["nodes"]] == [n.to_dict()["categories"] for n in r.nodes]
        assert [(t["node_assoc"], t["overall"]) for t in mine["triplets"]] == [
            (t.node_assoc.to_dict(), t.overall.to_dict()) for t in r.triplets
        ]
    readme = (tmp_path / "out" / "README.md").read_text()
    assert "| GT pose | gt | 100.00 |" in readme


def test_suite_files_and_errors(tmp_path: Path) -> None:
    """The committed suites load (also with --quick), are registered, and bad suites name the problem."""
    full, quick = load_suite("synthetic"), load_suite("synthetic", quick=True)
    assert len(quick.presets) < len(full.presets) and quick.seeds == (0,)
    assert {"synthetic", "quick", "eval"} <= set(SUITES)
    assert load_suite("quick").presets[0].recorder == "synthetic-tiny"
    with pytest.raises(BenchError, match="no suite 'nope'"):
        load_suite("nope")
    with pytest.raises(BenchError, match=r"unknown key.*colour"):
        load_suite(
            _suite(
                tmp_path,
                SUITE.replace('[[variants]]\nname = "rgbd"', '[[variants]]\ncolour = 1\nname = "rgbd"'),
            )
        )
    with pytest.raises(BenchError, match="replay = false"):
        load_suite(_suite(tmp_path, SUITE.replace("replay = false", "replay = false\nsets = ['a=1']")))


def test_success_curve() -> None:
    """Fraction of sequences at or under each threshold; a failed run never succeeds."""
    assert success_curve([1.0, 3.0, None, 10.0], [0.0, 1.0, 5.0, 60.0]) == [0.0, 0.25, 0.5, 0.75]
    assert success_curve([], [1.0]) == [0.0]
