"""``fslam sweep``: the table, deltas, failures, cache and CLI; the same tables on a local Ray cluster.

Two tiny synthetic logs (two worlds) × two recipes (an unchanged replay from loop, and ground-truth
tracking from track), plus a file that is not a log. The sweeps evaluate ATE and runtime: graph metrics
load text encoders in every new process (tens of seconds here), so the graph columns are checked on scene
results built by hand. The Ray tests share one local Ray session (``ray.init(num_cpus=2,
include_dashboard=False)``) and start from caches without the replays, so the work runs in Ray's workers.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from fslam.bench.evaluate import evaluate_run
from fslam.bench.executor import ExecutorKind, ExecutorSpec, JobCounts, RayExecutor
from fslam.bench.jobs import cached_recording
from fslam.bench.suites import BenchError
from fslam.bench.sweep import SweepReport, SweepSpec, _cell, run_sweep, sweep_table
from fslam.log import open_log
from tests.conftest import CliResult

BASE = '[replay]\ndescription = "unchanged replay"\nfrom = "loop"\n'
GT = '[replay]\ndescription = "ground-truth tracking"\nfrom = "track"\n\n[track]\nbackbone = "ground_truth"\n'
EVALS = ("ate", "runtime")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Two recorded tiny logs, a file that is not one, and the two recipe files."""
    tmp = tmp_path_factory.mktemp("sweep")
    logs = []
    for seed in (0, 1):
        rec, _meta = cached_recording("synthetic-tiny", [f"source.seed={seed}"], tmp / "rec")
        p = tmp / f"world{seed}.mcap"
        os.link(rec, p)
        logs.append(str(p))
    bad = tmp / "broken.mcap"
    bad.write_bytes(b"not an mcap file at all")
    (tmp / "base.toml").write_text(BASE)
    (tmp / "gt.toml").write_text(GT)
    return {
        "tmp": tmp,
        "logs": logs,
        "bad": str(bad),
        "recipes": (str(tmp / "base.toml"), str(tmp / "gt.toml")),
    }


def _spec(inputs: dict[str, Any]) -> SweepSpec:
    return SweepSpec(logs=(*inputs["logs"], inputs["bad"]), recipes=inputs["recipes"], evaluations=EVALS)


@pytest.fixture(scope="module")
def local(inputs: dict[str, Any]) -> SweepReport:
    """The sweep on the local executor, jobs in this process."""
    tmp = inputs["tmp"]
    return run_sweep(_spec(inputs), tmp / "local", cache_dir=tmp / "cache", workers=1)


def _quality(r: SweepReport) -> dict[str, Any]:
    """What must not depend on the executor: the table and the rows, summary and failures behind it."""
    res = r.results
    return {
        "table": sweep_table(res),
        **{k: res[k] for k in ("recipes", "rows", "summary", "summary_deltas", "failed")},
    }


def test_table_has_a_row_per_log_and_a_group_per_recipe(inputs: dict[str, Any], local: SweepReport) -> None:
    """Rows in log order; each cell's ATE is the evaluation of its replay; deltas are gt minus base."""
    res = local.results
    assert res["recipes"] == ["base", "gt"]
    assert [r["log"] for r in res["rows"]] == [*inputs["logs"], inputs["bad"]]
    cache = inputs["tmp"] / "cache" / "sweep"
    for row in res["rows"][:2]:
        base, gt = row["recipes"]["base"], row["recipes"]["gt"]
        assert base["status"] == gt["status"] == "ok"
        assert row["sha256"] and (cache / row["sha256"][:20]).is_dir()
        replays = sorted((cache / row["sha256"][:20]).glob("replay-*.mcap"))
        assert len(replays) == 2
        by_backbone = {open_log(p).run_info.config["track"]["backbone"]: p for p in replays}
        assert set(by_backbone) == {"rgbd", "ground_truth"}
        for cell, backbone in ((base, "rgbd"), (gt, "ground_truth")):
            ev = evaluate_run(by_backbone[backbone], pose_setting="estimated", evaluations=["ate"])
            assert cell["ate_mm"] == ev["ate"]["optimized"]["rmse_mm"]
        assert gt["ate_mm"] < 1.0 < base["ate_mm"]
        assert row["deltas"]["gt"]["ate_mm"] == gt["ate_mm"] - base["ate_mm"]
        assert base["node_recall"] is None  # no graph evaluation asked for: "–" in the table
    table = sweep_table(res).splitlines()
    assert table[0].startswith(
        "| log | base · ATE mm | base · nodes R@3 % | base · triplets R@5 % | gt · ATE mm"
    )
    assert "Δ gt · ATE mm" in table[0]
    first = res["rows"][0]["recipes"]
    assert table[2].split(" | ")[1:3] == [f"{first['base']['ate_mm']:.1f}", "–"]
    assert table[-1].startswith("| **all logs** |")
    mean = (res["rows"][0]["recipes"]["gt"]["ate_mm"] + res["rows"][1]["recipes"]["gt"]["ate_mm"]) / 2
    assert res["summary"]["gt"]["ate_mm"] == pytest.approx(mean)


def _recall(hits: int, total: int) -> dict[str, Any]:
    return {"hits": hits, "total": total, "recall": hits / total if total else None, "zero_if_empty": False}


def _scene(node_hits: int, triplet_hits: int) -> dict[str, Any]:
    """A hand-made openfungraph scene result: 20 GT nodes (12 objects, 8 elements), 10 GT triplets."""
    nodes = [
        {
            "k": k,
            "matches": {},
            "categories": {
                "object": _recall(node_hits, 12),
                "element": _recall(0, 8),
                "overall": _recall(node_hits, 20),
            },
        }
        for k in (3, 10)
    ]
    triplets = [
        {
            "k": k,
            "matches": [],
            "node_assoc": _recall(triplet_hits, 10),
            "edge_pred": _recall(triplet_hits, triplet_hits),
            "overall": _recall(triplet_hits, 10),
        }
        for k in (5, 10)
    ]
    return {
        "profile": "openfungraph",
        "scene_id": "hand-made",
        "sequence_id": "",
        "label_encoder": "x",
        "relation_encoder": "x",
        "gt_frame": "world",
        "pred_frame": "world",
        "alignment": {"matrix": [1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0], "scale": 1.0},
        "n_gt_nodes": 20,
        "n_gt_relations": 10,
        "n_failed_relations": 0,
        "n_pred_nodes": 15,
        "n_pred_candidates": 6,
        "n_pred_triplets": 4,
        "nodes": nodes,
        "triplets": triplets,
    }


def test_graph_columns_come_from_the_primary_profile() -> None:
    """Overall node recall at the smallest node K and triplet recall at the smallest triplet K, in %."""
    cell = _cell({"status": "ok", "eval": {"ate": {}, "graph": {"profiles": {"openfungraph": _scene(5, 3)}}}})
    assert (cell["node_k"], cell["triplet_k"]) == ("3", "5")
    assert cell["node_recall"] == pytest.approx(5 / 20)
    assert cell["triplet_recall"] == pytest.approx(3 / 10)
    other = _cell(
        {"status": "ok", "eval": {"ate": {}, "graph": {"profiles": {"openfungraph": _scene(9, 4)}}}}
    )
    delta = {"ate_mm": None, "node_recall": 0.2, "triplet_recall": 0.1}
    table = sweep_table(
        {
            "recipes": ["a", "b"],
            "rows": [{"log": "x.mcap", "recipes": {"a": cell, "b": other}, "deltas": {"b": delta}}],
            "summary": {"a": cell, "b": other},
            "summary_deltas": {"b": delta},
        }
    ).splitlines()
    assert "a · nodes R@3 %" in table[0] and "b · triplets R@5 %" in table[0]
    assert table[2] == "| `x.mcap` | – | 25.0 | 30.0 | – | 45.0 | 40.0 | – | +20.0 | +10.0 |"


def test_a_failing_job_is_reported_not_raised(inputs: dict[str, Any], local: SweepReport) -> None:
    """The file that is not a log: both its cells fail, named in the table, the JSON and the README."""
    res = local.results
    bad = res["rows"][2]
    assert {c["status"] for c in bad["recipes"].values()} == {"failed"}
    assert [(f["log"], f["recipe"]) for f in res["failed"]] == [
        (inputs["bad"], "base"),
        (inputs["bad"], "gt"),
    ]
    assert all(inputs["bad"] in f["error"] for f in res["failed"])
    assert res["jobs"] == {"total": 6, "ok": 4, "failed": 2, "cached": 0}
    readme = (local.path / "README.md").read_text()
    assert "FAILED" in readme and "## Failed jobs" in readme
    assert sweep_table(res) in readme


def test_outputs_and_the_cache(inputs: dict[str, Any], local: SweepReport) -> None:
    """JSON, Markdown and plots are written; a second sweep reuses every replay and gives the same table."""
    payload = json.loads((local.path / "results.json").read_text())
    assert payload["command"] == "sweep"
    assert payload["results"]["rows"] == local.results["rows"]
    assert payload["config"]["sweep"]["recipes"] == list(inputs["recipes"])
    assert payload["config"]["executor"]["executor"] == "local"
    for png in ("ate_success.png", "runtime.png"):
        assert (local.path / png).stat().st_size > 1000
    with pytest.raises(BenchError, match="pass --force"):
        run_sweep(_spec(inputs), local.path, cache_dir=inputs["tmp"] / "cache", workers=1)
    seen: list[JobCounts] = []
    progress: list[tuple[JobCounts, int]] = []
    again = run_sweep(
        _spec(inputs),
        local.path,
        cache_dir=inputs["tmp"] / "cache",
        executor=ExecutorSpec(max_parallel=1, on_counts=seen.append),
        force=True,
        progress=lambda c, n: progress.append((c, n)),
    )
    assert again.results["jobs"]["cached"] == 4
    assert seen[-1] == JobCounts(submitted=6, running=0, completed=6, failed=2)
    assert progress[-1] == (seen[-1], 6) and len(progress) == len(seen)
    assert _quality(again) == _quality(local)


def test_cli_sweep(inputs: dict[str, Any], local: SweepReport, cli: Callable[..., CliResult]) -> None:
    """``fslam sweep LOGS --recipes R1 R2 --out``: the library's table (from the cache), exit 0."""
    out = inputs["tmp"] / "cli"
    r = cli(
        "sweep",
        *inputs["logs"],
        inputs["bad"],
        "--recipes",
        *inputs["recipes"],
        "--out",
        out,
        "--cache",
        inputs["tmp"] / "cache",
        "--evaluations",
        ",".join(EVALS),
        "--max-parallel",
        "1",
    )
    assert r.exit_code == 1, r.stderr  # the failed jobs are reported in the table, and in the exit code
    assert "4 of 6 jobs ok, 2 failed" in r.stdout
    res = json.loads((out / "results.json").read_text())["results"]
    assert res["jobs"]["cached"] == 4
    assert sweep_table(res) == sweep_table(local.results)
    assert cli("sweep", *inputs["logs"], "--recipes", *inputs["recipes"], "--out", out).exit_code == 1
    ok = cli(
        "sweep",
        *inputs["logs"],
        "--recipes",
        *inputs["recipes"],
        "--out",
        inputs["tmp"] / "cli-ok",
        "--cache",
        inputs["tmp"] / "cache",
        "--evaluations",
        ",".join(EVALS),
        "--max-parallel",
        "1",
    )
    assert ok.exit_code == 0 and "4 of 4 jobs ok, 0 failed" in ok.stdout, ok.stderr
    gone = inputs["tmp"] / "no-such.mcap"
    r = cli("sweep", gone, "--recipes", *inputs["recipes"], "--out", inputs["tmp"] / "cli-gone")
    assert r.exit_code == 2 and f"{gone}: no such log file" in r.stderr
    assert not (inputs["tmp"] / "cli-gone").exists()


# -- on a local Ray cluster ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ray_session() -> Iterator[Any]:
    """One local Ray instance for the module: 2 CPUs, no dashboard."""
    ray = pytest.importorskip("ray", reason='Ray is not installed (pip install -e ".[cluster]")')
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        yield ray
    finally:
        ray.cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
        ray.shutdown()


def test_ray_sweep_gives_the_local_table(
    inputs: dict[str, Any], local: SweepReport, ray_session: Any
) -> None:
    """The sweep on Ray (fresh cache: every replay runs in a Ray worker) has the local executor's tables."""
    tmp = inputs["tmp"]
    rep = run_sweep(
        _spec(inputs),
        tmp / "ray",
        cache_dir=tmp / "cache-ray",
        executor=ExecutorSpec(kind=ExecutorKind.RAY),
    )
    assert rep.results["jobs"]["cached"] == 0
    assert rep.results["timing"]["executor"]["executor"] == "ray"
    assert _quality(rep) == _quality(local)
    assert ray_session.is_initialized()  # a Ray instance this process started itself is left running


def _die_once(marker: str, fn: Callable[[dict[str, Any]], Any], task: dict[str, Any]) -> Any:
    """The job, but on its first attempt its worker process is SIGKILLed while it holds the job.

    The kill comes before the job writes anything to the cache (a timer during the replay raced with a fast
    replay that finished and cached its result first), so the retry must replay again.
    """
    attempts = Path(marker)
    with attempts.open("a") as f:
        f.write(f"{os.getpid()}\n")
    if len(attempts.read_text().split()) == 1:
        os.kill(os.getpid(), signal.SIGKILL)
        time.sleep(120)  # not reached: SIGKILL cannot be caught
    return fn(task)


def _raise(task: dict[str, Any]) -> Any:
    raise RuntimeError(f"injected failure for {Path(task['log']).name}")


class _Faulty(RayExecutor):
    """Ray executor whose one chosen job is wrapped (killed once, or made to raise)."""

    def __init__(self, spec: ExecutorSpec, victim: tuple[str, str], wrap: Callable[..., Any]) -> None:
        super().__init__(spec)
        self.victim, self.wrap = victim, wrap

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Any:
        task = args[0]
        if (task["log"], task["name"]) == self.victim:
            return super().submit(self.wrap, *args)
        return super().submit(fn, *args, **kwargs)


def test_ray_worker_killed_mid_job_is_retried(
    inputs: dict[str, Any], local: SweepReport, ray_session: Any
) -> None:
    """A worker SIGKILLed while it runs a job: Ray retries the job in a new worker; the table is the same."""
    tmp = inputs["tmp"]
    marker = tmp / "attempts"
    victim = (inputs["logs"][1], "gt")

    def wrap(task: dict[str, Any]) -> Any:
        from fslam.bench.sweep import _sweep_job

        return _die_once(str(marker), _sweep_job, task)

    # The first Ray sweep's cache without the victim log's replays: its two jobs replay again.
    shutil.copytree(tmp / "cache-ray", tmp / "cache-kill")
    sha = local.results["rows"][1]["sha256"]
    shutil.rmtree(tmp / "cache-kill" / "sweep" / sha[:20])
    ex = _Faulty(ExecutorSpec(kind=ExecutorKind.RAY, max_retries=2), victim, wrap)
    try:
        rep = run_sweep(_spec(inputs), tmp / "ray-kill", cache_dir=tmp / "cache-kill", executor=ex)
    finally:
        ex.shutdown()
    assert rep.results["jobs"]["cached"] == 2
    pids = marker.read_text().split()
    assert len(pids) == 2 and pids[0] != pids[1]
    assert _quality(rep) == _quality(local)


def test_ray_job_that_raises_is_reported(
    inputs: dict[str, Any], local: SweepReport, ray_session: Any
) -> None:
    """An exception out of a Ray task is a failed cell naming it; the other cells are unchanged."""
    tmp = inputs["tmp"]
    victim = (inputs["logs"][0], "base")
    ex = _Faulty(ExecutorSpec(kind=ExecutorKind.RAY), victim, _raise)
    try:
        rep = run_sweep(_spec(inputs), tmp / "ray-raise", cache_dir=tmp / "cache-ray", executor=ex)
    finally:
        ex.shutdown()
    res = rep.results
    cell = res["rows"][0]["recipes"]["base"]
    assert cell["status"] == "failed" and cell["step"] == "worker"
    assert "injected failure for world0.mcap" in cell["error"]
    assert res["jobs"]["failed"] == 3
    assert res["rows"][1:] == local.results["rows"][1:]
    assert res["rows"][0]["recipes"]["gt"] == local.results["rows"][0]["recipes"]["gt"]
