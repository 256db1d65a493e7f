"""``fslam sweep``: replay and evaluate every log × recipe; one table, a row per log, deltas to the first recipe.

A sweep is for logs a user already has, whatever preset they came from: each (log, recipe) pair is one
job that replays the log with the recipe (and the sweep's ``--set`` overrides) and evaluates the replay.
Jobs run on an executor (:mod:`fslam.bench.executor`: the local process pool, or Ray) and share the bench
cache: a replay's key is the log's content hash, the resolved config, the recipe and the fslam version
and code (:func:`fslam.bench.jobs._replay_key`, the key ``fslam bench`` uses), so a job is a pure function
of its inputs and a second sweep over the same logs reuses every replay and evaluation.

A job does all of its work in the worker, the content hash and the cache look-up included: the driver
reads no log (one metadata read to check the settings), and a job gets the log's path and returns its
evaluation, a few kB. Every worker must therefore see the logs and the cache at the same paths.

Typical use::

    spec = SweepSpec(logs=("a.mcap", "b.mcap"), recipes=("paper-exact", "rt-variant"))
    report = run_sweep(spec, Path("/tmp/sweep"))
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fslam.bench.aggregate import ATE_THRESHOLDS_MM, _aggregate_profile, _mean, success_curve
from fslam.bench.evaluate import EVALUATIONS
from fslam.bench.executor import ExecutorSpec, JobCounts, JobExecutor, ensure_available, open_executor
from fslam.bench.suite_file import VariantSpec
from fslam.bench.suites import BenchError, _check_overwrite, environment

__all__ = ["SWEEP_EVALUATIONS", "SweepProgress", "SweepReport", "SweepSpec", "run_sweep", "sweep_table"]

#: Evaluations of a sweep that names none.
SWEEP_EVALUATIONS = ("ate", "graph", "runtime")

#: Called with the job counts and the number of jobs in all.
SweepProgress = Callable[[JobCounts, int], None]

#: The graph profile of the table (the others stay in ``results.json``).
_TABLE_PROFILE = "openfungraph"


def _quiet(_s: str) -> None:
    """The default ``say``: print nothing."""


@dataclass(frozen=True)
class SweepSpec:
    """What a sweep replays and evaluates.

    Attributes:
        logs: The logs (MCAP paths), one table row each, in this order.
        recipes: Replay recipes (``replays/<name>.toml`` by name, or paths), one column group each; the
            first is the baseline of the deltas.
        sets: ``--set`` overrides applied to every replay, after the recipe.
        from_stage: First recomputed stage (empty: the recipe's ``[replay] from``, else the replay default).
        evaluations: What each replay is evaluated for (a subset of ``ate``, ``graph``, ``runtime``,
            ``correction``, ``mapper``).
        pose_setting: ``estimated`` (graph metrics aligned with the ATE Sim(3)) or ``gt``.
        eval_sets: ``--set`` overrides of the evaluation config (``LogEvalConfig``).
    """

    logs: tuple[str, ...]
    recipes: tuple[str, ...]
    sets: tuple[str, ...] = ()
    from_stage: str = ""
    evaluations: tuple[str, ...] = SWEEP_EVALUATIONS
    pose_setting: str = "estimated"
    eval_sets: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.logs:
            raise BenchError("sweep: no logs given")
        if not self.recipes:
            raise BenchError("sweep: no recipes given (--recipes R1.toml R2.toml ...)")
        names = self.recipe_names()
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise BenchError(f"sweep: recipe {dup[0]!r} is given twice (each recipe is one column group)")
        bad = [e for e in self.evaluations if e not in EVALUATIONS or e == "perturbation"]
        if bad:
            known = ", ".join(e for e in EVALUATIONS if e != "perturbation")
            raise BenchError(f"sweep: evaluation {bad[0]!r} is not one of {known}")
        if self.pose_setting not in ("estimated", "gt"):
            raise BenchError(f"sweep: pose setting {self.pose_setting!r} is not estimated or gt")

    def recipe_names(self) -> list[str]:
        """Column-group names: each recipe's file stem (``replays/paper-exact.toml`` → ``paper-exact``)."""
        return [Path(r).stem if r.endswith(".toml") else r for r in self.recipes]

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for ``results.json``)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


@dataclass(frozen=True)
class SweepReport:
    """What a sweep produced.

    Attributes:
        path: The output directory (``results.json``, ``README.md``, plots).
        results: The ``results`` part of ``results.json``.
        wall_s: Wall-clock seconds of the whole sweep.
    """

    path: Path
    results: dict[str, Any]
    wall_s: float


# -- the job (worker side) ----------------------------------------------------------------------------


@functools.cache
def _worker_digests() -> dict[str, str]:
    """The code digests of the fslam this worker process runs (once per process)."""
    from fslam.bench.jobs import _code_digests

    return _code_digests()


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def _recipe_id(recipe: Any) -> str:
    """A recipe's identity in the cache key: its content (overrides and ``[replay]`` table), not its path."""
    from fslam.bench.jobs import _key

    return "recipe:" + _key({"overrides": recipe.overrides, "replay": recipe.replay})[:32]


def _small(ev: Mapping[str, Any]) -> dict[str, Any]:
    """An evaluation without its trajectories: what a job sends back."""
    return {k: v for k, v in ev.items() if k != "trajectory"}


def _sweep_job(task: dict[str, Any]) -> dict[str, Any]:
    """Replay one log with one recipe and evaluate the replay, through the bench cache (worker side).

    The task holds the log's path (not its bytes) and the loaded recipe; the result is the evaluation
    without trajectories, the keys and the job's own wall time (``job_s``).
    """
    from fslam.bench.jobs import _error, _eval_key, _replay_key, _resolved_replay_config, _variant_job

    t0 = time.perf_counter()
    step = "read"
    try:
        log = Path(task["log"])
        if not log.is_file():
            raise BenchError(f"{log}: no such log (every worker must see the logs at the same path)")
        sha = _file_sha256(log)
        step = "config"
        v = VariantSpec(
            name=task["name"],
            recipes=(task["recipe_id"],),
            sets=tuple(task["sets"]),
            from_stage=task["from_stage"],
            pose_setting=task["pose_setting"],
        )
        recipe = task["recipe_object"]
        cfg = _resolved_replay_config(log, [recipe], v.sets)
        digests = _worker_digests()
        rkey = _replay_key(f"sha256:{sha}", cfg, v, digests)
        ekey = _eval_key(rkey, v, task["evaluations"], task["eval_sets"], digests)
        d = Path(task["cache"]) / "sweep" / sha[:20]
        d.mkdir(parents=True, exist_ok=True)
        replay_path = d / f"replay-{rkey[:16]}.mcap"
        eval_path = d / f"eval-{ekey[:16]}.json"
        keys = {"sha256": sha, "replay_key": rkey, "eval_key": ekey}
        if eval_path.exists() and replay_path.exists() and replay_path.with_suffix(".json").exists():
            try:
                ev = json.loads(eval_path.read_text())
                return {
                    "status": "ok",
                    "cached": True,
                    "eval": _small(ev),
                    "job_s": time.perf_counter() - t0,
                    **keys,
                }
            except (OSError, json.JSONDecodeError):
                pass
        step = "replay"
        res = _variant_job(
            {
                "log": str(replay_path),
                "parent": str(log),
                "variant": v.to_dict(),
                "replay_key": rkey,
                "eval_key": ekey,
                "eval_path": str(eval_path),
                "evaluations": list(task["evaluations"]),
                "eval_sets": list(task["eval_sets"]),
                "recipe_objects": [recipe],
            }
        )
        out = {k: v for k, v in res.items() if k != "eval"}
        if "eval" in res:
            out["eval"] = _small(res["eval"])
        return {**out, "cached": False, "job_s": time.perf_counter() - t0, **keys}
    except BaseException as exc:
        if isinstance(exc, KeyboardInterrupt):
            raise
        return {"status": "failed", "step": step, "error": _error(exc), "job_s": time.perf_counter() - t0}


# -- the table ----------------------------------------------------------------------------------------


def _scene_of(ev: Mapping[str, Any]) -> dict[str, Any] | None:
    profiles = ev.get("graph", {}).get("profiles", {})
    if _TABLE_PROFILE in profiles:
        return profiles[_TABLE_PROFILE]
    return next(iter(profiles.values()), None)


def _first_k(d: Mapping[str, Any]) -> str | None:
    return min(d, key=int) if d else None


def _metrics(agg: Mapping[str, Any] | None) -> dict[str, Any]:
    """(node K, overall node recall at K, triplet K, overall triplet recall at K) of a profile aggregate."""
    if not agg:
        return {"node_k": None, "node_recall": None, "triplet_k": None, "triplet_recall": None}
    nk, tk = _first_k(agg["nodes"]), _first_k(agg["triplets"])
    return {
        "node_k": nk,
        "node_recall": agg["nodes"][nk].get("overall") if nk else None,
        "triplet_k": tk,
        "triplet_recall": agg["triplets"][tk].get("overall") if tk else None,
    }


def _cell(res: Mapping[str, Any]) -> dict[str, Any]:
    """The table entry of one job: status, ATE and the primary graph profile's overall recalls."""
    if res.get("status") != "ok":
        return {"status": "failed", "step": res.get("step", ""), "error": res.get("error", "")}
    ev = res["eval"]
    ate = ev.get("ate", {})
    scene = _scene_of(ev)
    return {
        "status": "ok",
        "frames": ev.get("frames"),
        "keyframes": ev.get("keyframes"),
        "ate_mm": ate.get("optimized", {}).get("rmse_mm"),
        "odometry_ate_mm": ate.get("odometry", {}).get("rmse_mm"),
        "profile": scene.get("profile") if scene else None,
        **_metrics(_aggregate_profile([scene]) if scene else None),
    }


def _delta(b: float | None, a: float | None) -> float | None:
    return None if a is None or b is None else b - a


def _deltas(cells: Mapping[str, Mapping[str, Any]], names: Sequence[str]) -> dict[str, dict[str, Any]]:
    base = cells[names[0]]
    return {
        n: {m: _delta(cells[n].get(m), base.get(m)) for m in ("ate_mm", "node_recall", "triplet_recall")}
        for n in names[1:]
    }


def _results(
    spec: SweepSpec, jobs: Mapping[tuple[int, int], dict[str, Any]], counts: JobCounts
) -> dict[str, Any]:
    """The ``results`` dict: rows, the all-logs summary, failures and (apart) timings."""
    names = spec.recipe_names()
    rows = []
    failed = []
    timing_cells = []
    for i, log in enumerate(spec.logs):
        cells = {n: _cell(jobs[(i, j)]) for j, n in enumerate(names)}
        sha = next((jobs[(i, j)]["sha256"] for j in range(len(names)) if "sha256" in jobs[(i, j)]), None)
        rows.append({"log": log, "sha256": sha, "recipes": cells, "deltas": _deltas(cells, names)})
        for j, n in enumerate(names):
            res = jobs[(i, j)]
            if res.get("status") != "ok":
                failed.append(
                    {"log": log, "recipe": n, "step": res.get("step", ""), "error": res.get("error")}
                )
            timing_cells.append(
                {
                    "log": log,
                    "recipe": n,
                    "job_s": res.get("job_s"),
                    "cached": bool(res.get("cached", False)),
                    "ms_per_frame": {
                        st: t["ms_per_frame"] for st, t in res.get("eval", {}).get("timing", {}).items()
                    },
                }
            )
    summary: dict[str, dict[str, Any]] = {}
    runtime: dict[str, dict[str, float]] = {}
    for j, n in enumerate(names):
        oks = [jobs[(i, j)] for i in range(len(spec.logs)) if jobs[(i, j)].get("status") == "ok"]
        ates = [rows[i]["recipes"][n].get("ate_mm") for i in range(len(spec.logs))]
        valid = [a for a in ates if a is not None]
        scenes = [s for s in (_scene_of(r["eval"]) for r in oks) if s]
        profiles = sorted({s["profile"] for s in scenes})
        prof = _TABLE_PROFILE if _TABLE_PROFILE in profiles else (profiles[0] if profiles else None)
        agg = _aggregate_profile([s for s in scenes if s["profile"] == prof]) if prof else None
        curve = success_curve(ates)
        summary[n] = {
            "logs": len(spec.logs),
            "ok": len(oks),
            "ate_mm": _mean(valid),
            "ate_median_mm": float(np.median(valid)) if valid else None,
            "ate_rmse_mm": ates,
            "success_curve": curve,
            "auc_60mm": float(np.trapezoid(curve, ATE_THRESHOLDS_MM) / 60.0) if valid else 0.0,
            "profile": prof,
            "aggregation": agg.get("aggregation") if agg else None,
            **_metrics(agg),
        }
        stages: dict[str, list[float]] = {}
        for r in oks:
            for st, t in r["eval"].get("timing", {}).items():
                stages.setdefault(st, []).append(t["ms_per_frame"])
        runtime[n] = {st: float(np.mean(ms)) for st, ms in stages.items()}
    return {
        "recipes": names,
        "rows": rows,
        "summary": summary,
        "summary_deltas": _deltas(summary, names),
        "failed": failed,
        "jobs": {
            "total": len(jobs),
            "ok": len(jobs) - len(failed),
            "failed": len(failed),
            "cached": sum(1 for c in timing_cells if c["cached"]),
        },
        "timing": {
            "cells": timing_cells,
            "runtime_ms_per_frame": runtime,
            "counts": dataclasses.asdict(counts),
        },
    }


def _mm(v: float | None) -> str:
    return "–" if v is None else f"{v:.1f}"


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{100.0 * v:.1f}"


def _dmm(v: float | None) -> str:
    return "–" if v is None else f"{v:+.1f}"


def _dpct(v: float | None) -> str:
    return "–" if v is None else f"{100.0 * v:+.1f}"


def _ks(results: Mapping[str, Any]) -> tuple[str, str]:
    for c in [*results["summary"].values(), *(c for r in results["rows"] for c in r["recipes"].values())]:
        if c.get("node_k") or c.get("triplet_k"):
            return str(c.get("node_k") or "?"), str(c.get("triplet_k") or "?")
    return "3", "5"


def sweep_table(results: Mapping[str, Any]) -> str:
    """The sweep's table (Markdown): a row per log and one for all logs; per recipe ATE RMSE (mm), overall
    node and triplet recall (%), then each later recipe's deltas against the first.

    It holds only what the replays compute, no timings, so the same logs and recipes give the same table
    on any executor.
    """
    names: list[str] = list(results["recipes"])
    nk, tk = _ks(results)
    head = ["log"]
    for n in names:
        head += [f"{n} · ATE mm", f"{n} · nodes R@{nk} %", f"{n} · triplets R@{tk} %"]
    for n in names[1:]:
        head += [f"Δ {n} · ATE mm", f"Δ {n} · nodes pp", f"Δ {n} · triplets pp"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def cells(label: str, groups: Mapping[str, Mapping[str, Any]], deltas: Mapping[str, Any]) -> str:
        out = [label]
        for n in names:
            c = groups[n]
            if c.get("status") == "failed":
                out += [f"FAILED ({c.get('step') or 'job'})", "–", "–"]
            else:
                out += [_mm(c.get("ate_mm")), _pct(c.get("node_recall")), _pct(c.get("triplet_recall"))]
        for n in names[1:]:
            d = deltas[n]
            out += [_dmm(d["ate_mm"]), _dpct(d["node_recall"]), _dpct(d["triplet_recall"])]
        return "| " + " | ".join(out) + " |"

    for r in results["rows"]:
        lines.append(cells(f"`{r['log']}`", r["recipes"], r["deltas"]))
    lines.append(cells("**all logs**", results["summary"], results["summary_deltas"]))
    return "\n".join(lines) + "\n"


def _markdown(spec: SweepSpec, results: Mapping[str, Any], wall_s: float, executor: Mapping[str, Any]) -> str:
    env = environment()
    names = results["recipes"]
    jobs = results["jobs"]
    lines = [
        "# `fslam sweep`",
        "",
        f"Measured with fslam {env['fslam']}, Python {env['python']}, on {env['cpu']} ({env['cores']} cores).",
        "",
        f"{len(spec.logs)} logs × {len(names)} recipes = {jobs['total']} jobs: {jobs['ok']} ok, "
        f"{jobs['failed']} failed, {jobs['cached']} from the cache. Recipes: "
        + ", ".join(f"`{r}`" for r in spec.recipes)
        + (f"; `--set` {', '.join(f'`{s}`' for s in spec.sets)}" if spec.sets else "")
        + ".",
        "",
        "ATE: RMSE of the loop-closed trajectory after Sim(3) alignment (mm). Recall: overall nodes / triplets "
        f"at the smallest K of the `{_TABLE_PROFILE}` profile (per log; the **all logs** row aggregates the "
        "logs as the profile does). Deltas: each recipe minus the first (`"
        + names[0]
        + "`); lower ATE and higher recall are better. A failed job is marked and listed below.",
        "",
        sweep_table(results).rstrip("\n"),
        "",
    ]
    if results["failed"]:
        lines += ["## Failed jobs", "", "| log | recipe | step | error |", "|---|---|---|---|"]
        for f in results["failed"]:
            err = str(f["error"]).replace("|", "\\|").replace("\n", " ")
            lines.append(f"| `{f['log']}` | {f['recipe']} | {f['step']} | {err} |")
        lines.append("")
    job_s = [c["job_s"] for c in results["timing"]["cells"] if c["job_s"] is not None]
    lines += [
        "## Timing (wall clock: varies from run to run)",
        "",
        f"{wall_s:.1f} s in all on {executor.get('executor', '?')} ({executor.get('parallel', '?')} jobs at a "
        f"time); a job's own time (in its worker) {float(np.median(job_s)) if job_s else 0.0:.2f} s median, "
        f"{sum(job_s):.1f} s summed.",
        "",
    ]
    rt = results["timing"]["runtime_ms_per_frame"]
    stages = list(dict.fromkeys(st for n in names for st in rt.get(n, {})))
    if stages:
        lines += [
            "| recipe | " + " | ".join(f"{st} ms/frame" for st in stages) + " |",
            "|---|" + "---|" * len(stages),
        ]
        for n in names:
            lines.append(f"| {n} | " + " | ".join(_mm(rt.get(n, {}).get(st)) for st in stages) + " |")
        lines.append("")
    return "\n".join(lines)


# -- the driver ---------------------------------------------------------------------------------------


def _precheck(spec: SweepSpec, recipes: Sequence[Any]) -> None:
    """Resolve the first readable log's config with every recipe, so a bad ``--set`` fails before any job."""
    from fslam.bench.jobs import _resolved_replay_config
    from fslam.errors import ConfigError
    from fslam.log import open_log

    for log in spec.logs:
        try:
            open_log(Path(log)).run_info  # noqa: B018 (a damaged log is its jobs' failure, not the sweep's)
        except Exception:
            continue
        for r, name in zip(recipes, spec.recipes, strict=True):
            try:
                _resolved_replay_config(Path(log), [r], spec.sets)
            except ConfigError as exc:
                raise BenchError(f"sweep: recipe {name} with {log}: {exc}") from None
        return


def run_sweep(
    spec: SweepSpec,
    out_dir: Path,
    *,
    cache_dir: Path | None = None,
    executor: ExecutorSpec | JobExecutor | None = None,
    workers: int | None = None,
    force: bool = False,
    say: Callable[[str], None] = _quiet,
    progress: SweepProgress | None = None,
) -> SweepReport:
    """Replay and evaluate every log × recipe and write ``results.json``, ``README.md`` and plots to ``out_dir``.

    A job that fails (an unreadable log, a replay or evaluation error, a worker that died more often than
    its retries allow) is a failed cell in the table and an entry of ``results["failed"]``, never an
    exception.

    Args:
        spec: The logs, recipes and settings.
        out_dir: Output directory; an existing non-empty one is only overwritten with ``force``.
        cache_dir: Bench cache for replays and evaluations (default: ``$FSLAM_BENCH_CACHE``, else
            ``out_dir/.cache``). On a cluster, every worker must see it at the same path.
        executor: Where the jobs run: a spec (default: the local pool), or an open executor, which the
            caller keeps (it is not shut down; ``progress`` is then not called).
        workers: Local worker processes (default ``min(2, cpu count)``; the executor's ``max_parallel``
            wins when set).
        force: Overwrite an existing ``out_dir``.
        say: Called with progress lines.
        progress: Called with the job counts and the number of jobs after every change.

    Raises:
        BenchError: ``out_dir`` holds results and ``force`` is not set, a recipe cannot be loaded, or a
            ``--set`` does not resolve.
        ExecutorUnavailableError: The executor needs a dependency that is not installed.
    """
    from fslam.pipeline import load_recipe
    from fslam.pipeline.config import find_recipe

    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    _check_overwrite(out_dir, force=force, part="all")
    given = executor if isinstance(executor, JobExecutor) else None
    ex_spec = executor if isinstance(executor, ExecutorSpec) else ExecutorSpec()
    ensure_available(ex_spec)
    env_cache = os.environ.get("FSLAM_BENCH_CACHE", "")
    cache = (
        Path(cache_dir) if cache_dir is not None else (Path(env_cache) if env_cache else out_dir / ".cache")
    )
    recipes = [load_recipe(find_recipe(r)) for r in spec.recipes]
    _precheck(spec, recipes)
    names = spec.recipe_names()
    total = len(spec.logs) * len(names)
    n_workers = workers or min(2, os.cpu_count() or 1)

    def on_counts(c: JobCounts) -> None:
        if ex_spec.on_counts is not None:
            ex_spec.on_counts(c)
        if progress is not None:
            progress(c, total)

    pool = given if given is not None else open_executor(ex_spec, n_workers, on_counts=on_counts)
    say(f"sweep: {len(spec.logs)} logs × {len(names)} recipes = {total} jobs on {pool.describe()}")
    jobs: dict[tuple[int, int], dict[str, Any]] = {}
    try:
        futures = {}
        for i, log in enumerate(spec.logs):
            for j, (name, recipe) in enumerate(zip(spec.recipes, recipes, strict=True)):
                task = {
                    "log": os.path.abspath(log),
                    "name": names[j],
                    "recipe": name,
                    "recipe_id": _recipe_id(recipe),
                    "recipe_object": recipe,
                    "sets": list(spec.sets),
                    "from_stage": spec.from_stage,
                    "pose_setting": spec.pose_setting,
                    "evaluations": list(spec.evaluations),
                    "eval_sets": list(spec.eval_sets),
                    "cache": os.path.abspath(cache),
                }
                futures[pool.submit(_sweep_job, task)] = (i, j)
        import concurrent.futures as cf

        for fut in cf.as_completed(futures):
            i, j = futures[fut]
            try:
                res = fut.result()
            except BaseException as exc:
                if isinstance(exc, KeyboardInterrupt):
                    raise
                from fslam.bench.jobs import _error

                res = {"status": "failed", "step": "worker", "error": _error(exc)}
            jobs[(i, j)] = res
            what = (
                "ok" + (" (cached)" if res.get("cached") else "") if res.get("status") == "ok" else "FAILED"
            )
            say(f"[{len(jobs)}/{total}] {spec.logs[i]} × {names[j]}: {what}")
    finally:
        if given is None:
            pool.shutdown(wait=True, cancel_futures=True)
    wall = time.perf_counter() - t0
    results = _results(spec, jobs, pool.counts())
    info = {**ex_spec.to_dict(), **pool.info()}
    results["timing"].update({"wall_s": wall, "executor": info})
    out_dir.mkdir(parents=True, exist_ok=True)
    from fslam.bench import plots

    png: dict[str, str] = {}
    summary = results["summary"]
    if any(summary[n]["ate_mm"] is not None for n in names):
        png["ate_success"] = plots.plot_ate_success(
            {n: summary[n]["success_curve"] for n in names},
            ATE_THRESHOLDS_MM,
            out_dir / "ate_success.png",
            auc={n: summary[n]["auc_60mm"] for n in names},
            n_sequences=len(spec.logs),
        ).name
    runtime = results["timing"]["runtime_ms_per_frame"]
    if any(runtime.values()):
        png["runtime"] = plots.plot_runtime(runtime, out_dir / "runtime.png").name
    results["plots"] = png
    payload = {
        "command": "sweep",
        "environment": environment(),
        "config": {"sweep": spec.to_dict(), "executor": info},
        "results": results,
    }
    (out_dir / "results.json").write_text(json.dumps(payload, indent=2, sort_keys=True) + "\n")
    md = _markdown(spec, results, wall, info)
    if png:
        md += "\n" + "\n".join(f"![{k}]({v})" for k, v in png.items()) + "\n"
    (out_dir / "README.md").write_text(md)
    say(f"sweep: {wall:.1f} s, {results['jobs']['failed']} of {total} jobs failed; results in {out_dir}")
    return SweepReport(out_dir, results, wall)
