"""The sweep benchmark: the same 30-job sweep (10 tiny logs × 3 recipes) on the local pool and on Ray.

Run from the repository root: ``python benchmarks/results/sweep/run_bench.py WORKDIR``. It records the
10 logs once (``synthetic-tiny`` with world seeds 0–9, into ``WORKDIR/logs``), then runs local, Ray,
local, Ray back to back, each from an empty cache, with 2 jobs at a time (the local pool's 2 processes;
a Ray instance with ``num_cpus=2`` started by the run). It also times empty jobs through both executors
(the scheduling overhead per job), and writes ``results.json`` next to this file.
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
RECIPES = (str(HERE / "base.toml"), str(HERE / "gt.toml"), "paper-exact")
PARALLEL = 2


def _noop(task: dict[str, Any]) -> dict[str, Any]:
    return {"status": "ok", "i": task["i"]}


def _empty_jobs(kind: str, n: int) -> dict[str, float]:
    """Round trip of one empty job at a time, and throughput of ``n`` in flight, through one executor."""
    from fslam.bench.executor import ExecutorKind, ExecutorSpec, open_executor

    t0 = time.perf_counter()
    ex = open_executor(ExecutorSpec(kind=ExecutorKind(kind), max_parallel=PARALLEL), PARALLEL)
    try:
        for f in [ex.submit(_noop, {"i": i}) for i in range(2 * PARALLEL)]:  # start the workers
            f.result()
        start_s = time.perf_counter() - t0
        lat = []
        for i in range(n):
            t = time.perf_counter()
            ex.submit(_noop, {"i": i}).result()
            lat.append(time.perf_counter() - t)
        t = time.perf_counter()
        for f in [ex.submit(_noop, {"i": i}) for i in range(n)]:
            f.result()
        thr = time.perf_counter() - t
    finally:
        ex.shutdown()
    return {
        "start_s": start_s,
        "round_trip_ms_median": 1e3 * statistics.median(lat),
        "round_trip_ms_mean": 1e3 * statistics.fmean(lat),
        "in_flight_ms_per_job": 1e3 * thr / n,
        "jobs": n,
    }


def _sweep(kind: str, logs: list[str], work: Path, tag: str) -> dict[str, Any]:
    from fslam.bench.executor import ExecutorKind, ExecutorSpec
    from fslam.bench.sweep import SweepSpec, run_sweep, sweep_table

    cache = work / f"cache-{tag}"
    shutil.rmtree(cache, ignore_errors=True)
    spec = SweepSpec(logs=tuple(logs), recipes=RECIPES)
    t = time.perf_counter()
    rep = run_sweep(
        spec,
        work / f"out-{tag}",
        cache_dir=cache,
        executor=ExecutorSpec(kind=ExecutorKind(kind), max_parallel=PARALLEL),
        workers=PARALLEL,
        force=True,
    )
    wall = time.perf_counter() - t
    cells = rep.results["timing"]["cells"]
    job_s = [c["job_s"] for c in cells]
    return {
        "executor": kind,
        "wall_s": wall,
        "jobs": len(cells),
        "failed": rep.results["jobs"]["failed"],
        "job_s_sum": sum(job_s),
        "job_s_median": statistics.median(job_s),
        "job_s_max": max(job_s),
        # wall × parallel − Σ job time, per job: start-up, scheduling, result transfer and the idle tail.
        "overhead_ms_per_job": 1e3 * (wall * PARALLEL - sum(job_s)) / len(cells),
        "table": sweep_table(rep.results),
    }


def main() -> None:
    """Record the logs, time empty jobs, run the four sweeps, write results.json."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    from fslam.bench.jobs import cached_recording
    from fslam.bench.suites import environment

    work = Path(sys.argv[1])
    logs = []
    for seed in range(10):
        rec, _ = cached_recording("synthetic-tiny", [f"source.seed={seed}"], work / "rec")
        p = work / "logs" / f"world{seed}.mcap"
        p.parent.mkdir(parents=True, exist_ok=True)
        if not p.exists():
            os.link(rec, p)
        logs.append(str(p))
    empty = {k: _empty_jobs(k, 200) for k in ("local", "ray")}
    print(json.dumps(empty, indent=1), flush=True)
    runs = []
    for rnd in (1, 2):
        for kind in ("local", "ray"):
            r = _sweep(kind, logs, work, f"{kind}{rnd}")
            r["round"] = rnd
            print({k: v for k, v in r.items() if k != "table"}, flush=True)
            runs.append(r)
    tables = {r["table"] for r in runs}
    out = {
        "environment": environment(),
        "parallel": PARALLEL,
        "recipes": list(RECIPES),
        "logs": len(logs),
        "empty_jobs": empty,
        "runs": [{k: v for k, v in r.items() if k != "table"} for r in runs],
        "tables_identical": len(tables) == 1,
        "table": runs[0]["table"],
    }
    (HERE / "results.json").write_text(json.dumps(out, indent=2, sort_keys=True) + "\n")
    print("tables identical:", out["tables_identical"])


if __name__ == "__main__":
    main()
