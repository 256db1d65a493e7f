"""The ``fslam bench`` harness: record → replay (each variant) → evaluate, over presets × seeds × variants.

A suite is a TOML file (``benchmarks/suites/<name>.toml``; the format is in ``docs/benchmarks.md``). Every
(preset, seed) pair is one *sequence*: it is recorded once, then each *variant* either evaluates the
recording itself or replays it with recipes and ``--set`` overrides and evaluates the replay. Recordings,
replays and evaluation results are cached under a cache directory, keyed by a hash of what produced them
(the resolved config, the fslam version and a digest of the fslam sources), so a second run reuses them.
Runs go to a pool of local worker processes; a run that fails is reported in the tables and in
``results.json``, never a crash of the suite.

Typical use::

    spec = load_suite("synthetic")                        # benchmarks/suites/synthetic.toml
    report = run_benchmark(spec, Path("benchmarks/results/synthetic"), say=print)

The work is split by job: :mod:`fslam.bench.suite_file` parses suites, :mod:`fslam.bench.jobs` runs and
caches the record / replay+evaluate / perturbation jobs (:mod:`fslam.bench.evaluate` evaluates one log),
:mod:`fslam.bench.aggregate` builds the ``results`` dict and :mod:`fslam.bench.markdown` the README; this
module schedules the jobs and re-exports the public names of the others.

The graph metrics of a run are computed whenever its log has a ``/map/graph`` channel (the mapper's
output) and a ground-truth graph; until then they read "n/a".
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fslam import __version__
from fslam.bench.aggregate import ATE_THRESHOLDS_MM, _results, _Seq, _trajectories, success_curve
from fslam.bench.evaluate import (
    DEFAULT_EVALUATIONS,
    EVALUATIONS,
    channel_digests,
    evaluate_run,
    keyframe_correction,
)
from fslam.bench.executor import ExecutorKind, ExecutorSpec, JobExecutor, ensure_available, open_executor
from fslam.bench.jobs import (
    Progress,
    Say,
    _code_digests,
    _default_cache_dir,
    _error,
    _eval_key,
    _key,
    _perturb_job,
    _quiet,
    _record_job,
    _replay_key,
    _resolved_record,
    _resolved_replay,
    _variant_job,
    cached_recording,
)
from fslam.bench.markdown import _markdown
from fslam.bench.suite_file import PresetSpec, SuiteSpec, VariantSpec, find_suite, load_suite, suite_dirs
from fslam.bench.suites import write_results

__all__ = [
    "ATE_THRESHOLDS_MM",
    "DEFAULT_EVALUATIONS",
    "EVALUATIONS",
    "BenchReport",
    "PresetSpec",
    "Progress",
    "Say",
    "SuiteSpec",
    "VariantSpec",
    "cached_recording",
    "channel_digests",
    "evaluate_run",
    "find_suite",
    "keyframe_correction",
    "load_suite",
    "run_benchmark",
    "run_toml_suite",
    "success_curve",
    "suite_dirs",
    "suite_markdown",
]


@dataclass(frozen=True)
class BenchReport:
    """What a benchmark run produced.

    Attributes:
        path: The results directory.
        results: The ``results`` part of ``results.json``.
        wall_s: Wall-clock seconds of the whole run.
        cache: Counters: recordings / replays / evaluations / studies made and reused.
    """

    path: Path
    results: dict[str, Any]
    wall_s: float
    cache: dict[str, int]


def run_benchmark(
    spec: SuiteSpec,
    out_dir: Path,
    *,
    cache_dir: Path | None = None,
    workers: int | None = None,
    say: Say = _quiet,
    progress: Progress | None = None,
    executor: ExecutorSpec | None = None,
) -> BenchReport:
    """Run a suite and write ``README.md``, ``results.json`` and the PNG plots into ``out_dir``.

    Args:
        spec: The suite (:func:`load_suite`).
        out_dir: Results directory (created).
        cache_dir: Cache directory (default: ``FSLAM_BENCH_CACHE``, the suite's ``cache_dir``, else
            ``benchmarks/.cache`` next to the suites folder).
        workers: Worker processes (default: the suite's, else ``min(2, cpu count)``); 1 runs in-process.
        say: Called with one line per finished job.
        progress: Called with (jobs done, jobs in all, what finished).
        executor: Where the jobs run (default: the local pool of ``workers`` processes; its
            ``max_parallel``, when set, replaces ``workers``). Ray is started at the first job that is not
            cached, and ``results.json`` then names it under ``executor``.

    Raises:
        ExecutorUnavailableError: The executor needs a dependency that is not installed.
    """
    t_start = time.perf_counter()
    ensure_available(executor)
    cache = Path(cache_dir) if cache_dir is not None else _default_cache_dir(spec)
    n_workers = (
        (executor.max_parallel if executor else 0) or workers or spec.workers or min(2, os.cpu_count() or 1)
    )
    digests = _code_digests()
    counters = dict.fromkeys(
        (
            "recordings_made",
            "recordings_reused",
            "replays_made",
            "replays_reused",
            "evals_made",
            "evals_reused",
            "studies_made",
            "studies_reused",
            "failed",
        ),
        0,
    )
    seqs = [
        _Seq(p, seed, f"{p.name}/s{seed}", [*spec.sets, *p.sets, *[f"{k}={seed}" for k in spec.seed_keys]])
        for p in spec.presets
        for seed in spec.seeds
    ]
    do_perturb = spec.perturbation is not None and "perturbation" in spec.evaluations
    total = len(seqs) * (1 + len(spec.variants) + (1 if do_perturb else 0))
    done = 0
    say(
        f"suite {spec.name}: {len(seqs)} sequences × {len(spec.variants)} variants, {n_workers} worker(s), cache {cache}"
    )

    def tick(label: str, outcome: str) -> None:
        nonlocal done
        done += 1
        say(f"[{done}/{total}] {label}: {outcome}")
        if progress is not None:
            progress(done, total, label)

    pool: JobExecutor | None = None
    pending: dict[cf.Future[Any], tuple[str, _Seq, str]] = {}

    def submit(
        fn: Callable[[dict[str, Any]], dict[str, Any]], task: dict[str, Any], kind: str, seq: _Seq, name: str
    ) -> None:
        nonlocal pool, n_workers
        if pool is None:
            pool = open_executor(executor, n_workers)
            n_workers = pool.parallel
            if executor is not None and executor.kind is not ExecutorKind.LOCAL:
                say(f"jobs run on {pool.describe()}")
        pending[pool.submit(fn, task)] = (kind, seq, name)

    def fail_variants(seq: _Seq, why: str) -> None:
        for v in spec.variants:
            seq.runs[v.name] = {"status": "failed", "step": "record", "error": why}
            counters["failed"] += 1
            tick(f"{seq.id} {v.name}", "skipped (no recording)")
        if do_perturb:
            seq.perturbation = {"status": "failed", "step": "record", "error": why}
            tick(f"{seq.id} perturbation", "skipped (no recording)")

    def after_record(seq: _Seq) -> None:
        assert seq.dir is not None
        parent = seq.dir / "record.mcap"
        for v in spec.variants:
            label = f"{seq.id} {v.name}"
            try:
                if v.replay:
                    _recipes, cfg = _resolved_replay(parent, v)
                    rkey = _replay_key(seq.key, cfg, v, digests)
                    log_path = seq.dir / f"replay-{rkey[:16]}.mcap"
                else:
                    rkey = seq.key
                    log_path = parent
                ekey = _eval_key(rkey, v, spec.evaluations, spec.eval_sets, digests)
                eval_path = seq.dir / f"eval-{ekey[:16]}.json"
            except Exception as exc:
                seq.runs[v.name] = {"status": "failed", "step": "replay", "error": _error(exc)}
                counters["failed"] += 1
                tick(label, f"FAILED ({_error(exc)})")
                continue
            replay_cached = v.replay and log_path.exists() and log_path.with_suffix(".json").exists()
            if eval_path.exists() and (not v.replay or replay_cached):
                try:
                    ev = json.loads(eval_path.read_text())
                    seq.runs[v.name] = {"status": "ok", "eval": ev, "cached": True, "log": str(log_path)}
                    counters["evals_reused"] += 1
                    counters["replays_reused"] += int(v.replay)
                    tick(label, "cached")
                    continue
                except (OSError, json.JSONDecodeError):
                    pass
            task = {
                "log": str(log_path),
                "parent": str(parent),
                "variant": v.to_dict(),
                "replay_key": rkey,
                "eval_key": ekey,
                "eval_path": str(eval_path),
                "evaluations": list(spec.evaluations),
                "eval_sets": list(spec.eval_sets),
            }
            counters["replays_reused"] += int(bool(replay_cached))
            submit(_variant_job, task, "variant", seq, v.name)
        if do_perturb:
            assert spec.perturbation is not None
            pcfg = spec.perturbation.to_dict()
            pkey = _key({"kind": "perturb", "parent": seq.key, "config": pcfg, "code": digests["eval"]})
            ppath = seq.dir / f"perturb-{pkey[:16]}.json"
            if ppath.exists():
                try:
                    seq.perturbation = {
                        "status": "ok",
                        "study": json.loads(ppath.read_text()),
                        "cached": True,
                    }
                    counters["studies_reused"] += 1
                    tick(f"{seq.id} perturbation", "cached")
                    return
                except (OSError, json.JSONDecodeError):
                    pass
            task = {"log": str(parent), "config": pcfg, "key": pkey, "path": str(ppath), "sequence": seq.id}
            submit(_perturb_job, task, "perturb", seq, "perturbation")

    try:
        for seq in seqs:
            label = f"{seq.id} record"
            try:
                pipeline, source, recipes, cfg = _resolved_record(seq.preset.recorder, seq.sets)
            except Exception as exc:
                seq.record = {"status": "failed", "step": "record", "error": _error(exc)}
                counters["failed"] += 1
                tick(label, f"FAILED ({_error(exc)})")
                fail_variants(seq, "recording failed")
                continue
            seq.key = _key(
                {
                    "kind": "record",
                    "pipeline": pipeline,
                    "source": source,
                    "config": cfg,
                    "fslam": __version__,
                    "code": digests["run"],
                }
            )
            seq.dir = cache / "runs" / seq.key[:20]
            rec = seq.dir / "record.mcap"
            if rec.exists() and rec.with_suffix(".json").exists():
                try:
                    seq.record = {
                        "status": "ok",
                        "cached": True,
                        **json.loads(rec.with_suffix(".json").read_text()),
                    }
                    counters["recordings_reused"] += 1
                    tick(label, "cached")
                    after_record(seq)
                    continue
                except (OSError, json.JSONDecodeError):
                    pass
            task = {
                "path": str(rec),
                "pipeline": pipeline,
                "source": source,
                "recipes": recipes,
                "sets": seq.sets,
                "key": seq.key,
                "sequence": seq.id,
                "recorder": seq.preset.recorder,
            }
            submit(_record_job, task, "record", seq, "record")

        while pending:
            finished, _ = cf.wait(list(pending), return_when=cf.FIRST_COMPLETED)
            for fut in finished:
                kind, seq, name = pending.pop(fut)
                label = f"{seq.id} {name}"
                try:
                    res = fut.result()
                except BaseException as exc:
                    if isinstance(exc, KeyboardInterrupt):
                        raise
                    res = {"status": "failed", "step": kind, "error": _error(exc)}
                ok = res.get("status") == "ok"
                outcome = (
                    f"ok ({res.get('wall_s', 0.0):.1f} s)"
                    if ok
                    else (
                        res.get("note", "skipped")
                        if res.get("status") == "skipped"
                        else f"FAILED ({res.get('error')})"
                    )
                )
                if kind == "record":
                    seq.record = res
                    tick(label, outcome)
                    if ok:
                        counters["recordings_made"] += 1
                        after_record(seq)
                    else:
                        counters["failed"] += 1
                        fail_variants(seq, "recording failed")
                elif kind == "variant":
                    counters["replays_made"] += int(bool(res.get("made_replay")))
                    if ok:
                        counters["evals_made"] += 1
                    else:
                        counters["failed"] += 1
                    seq.runs[name] = res
                    tick(label, outcome)
                else:
                    seq.perturbation = res
                    counters["studies_made"] += int(ok)
                    counters["failed"] += int(res.get("status") == "failed")
                    tick(label, outcome)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)

    wall = time.perf_counter() - t_start
    results = _results(spec, seqs, counters, wall, n_workers, cache)
    if executor is not None and executor.kind is not ExecutorKind.LOCAL:
        results["executor"] = {**executor.to_dict(), **(pool.info() if pool is not None else {})}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    from fslam.bench import plots

    results["plots"] = plots.write_suite_plots(out_dir, results, _trajectories(spec, seqs))
    write_results(out_dir, spec.name, results, _markdown(spec, results), config={"suite": spec.to_dict()})
    say(f"suite {spec.name}: {wall:.0f} s; results in {out_dir}")
    return BenchReport(out_dir, results, wall, counters)


def suite_markdown(spec: SuiteSpec, results: dict[str, Any]) -> str:
    """The README body :func:`run_benchmark` writes for ``results`` (without the machine header)."""
    return _markdown(spec, results)


def run_toml_suite(
    name: str | Path,
    out_dir: Path,
    *,
    quick: bool = False,
    say: Say = _quiet,
    progress: Progress | None = None,
    executor: ExecutorSpec | None = None,
) -> Path:
    """Load a suite file by name or path and run it (the shape of a ``SUITES`` entry)."""
    spec = load_suite(name, quick=quick)
    return run_benchmark(spec, Path(out_dir), say=say, progress=progress, executor=executor).path
