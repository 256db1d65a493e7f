"""The jobs of a benchmark run and their cache: keys, the worker-side record / replay+eval / perturbation jobs.

Recordings, replays and evaluation results are cached under a cache directory, keyed by a hash of what
produced them (the resolved config, the fslam version and a digest of the fslam sources). Each job runs in a
worker process (or inline) and returns a JSON-ready dict with a ``status``; a failure is returned, not raised.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import hashlib
import json
import multiprocessing
import os
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import fslam
from fslam import __version__
from fslam.bench.evaluate import _EVAL_FORMAT, _evaluator, _slim, evaluate_run
from fslam.bench.perturb import PerturbConfig
from fslam.bench.suite_file import SuiteSpec, VariantSpec
from fslam.bench.suites import BenchError
from fslam.errors import FslamError

__all__ = ["cached_recording"]


Say = Callable[[str], None]


Progress = Callable[[int, int, str], None]


def _quiet(_s: str) -> None:
    """The default ``say``: print nothing."""


#: Sources that do not produce a log (the run digest skips them) and those that evaluate one.
_RUN_CODE_EXCLUDE = ("bench/", "eval/", "viz/", "diff/", "cli.py", "demo.py")
_EVAL_CODE = ("eval/", "graph/", "bench/evaluate.py", "bench/jobs.py", "bench/perturb.py")


def _digest(select: Callable[[str], bool]) -> str:
    root = Path(fslam.__file__).resolve().parent
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        rel = p.relative_to(root).as_posix()
        if select(rel):
            h.update(rel.encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def _code_digests() -> dict[str, str]:
    """Digests of the sources that produce a log (run) and that evaluate one (eval)."""
    return {
        "run": _digest(lambda rel: not rel.startswith(_RUN_CODE_EXCLUDE)),
        "eval": _digest(lambda rel: rel.startswith(_EVAL_CODE)),
    }


def _key(payload: Mapping[str, Any]) -> str:
    text = json.dumps(payload, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _resolved_record(recorder: str, sets: Sequence[str]) -> tuple[str, str, list[Any], dict[str, Any]]:
    """(pipeline, source kind, recipes, resolved config dict) of a recording, as ``fslam record`` resolves it."""
    from fslam.config import config_to_dict
    from fslam.pipeline import (
        default_config,
        find_preset,
        get_pipeline,
        get_source,
        load_recipe,
        resolve_config,
    )

    preset = find_preset(recorder)
    if preset is None:
        raise BenchError(f"{recorder!r} is not a recording preset (recorders/<name>.toml) or preset file")
    recipe = load_recipe(preset)
    pipeline, source = recipe.preset.get("pipeline"), recipe.preset.get("source")
    if not pipeline or not source:
        raise BenchError(f"{preset}: a recording preset needs [preset] pipeline and source")
    spec, src = get_pipeline(str(pipeline)), get_source(str(source))
    default = default_config(spec, src)
    cfg = resolve_config(default, [recipe], sets)
    if src.expand is not None:
        cfg = resolve_config(dataclasses.replace(default, source=src.expand(cfg.source)), [recipe], sets)
    return str(pipeline), str(source), [recipe], config_to_dict(cfg)


def _resolved_replay(parent: Path, variant: VariantSpec) -> tuple[list[Any], dict[str, Any]]:
    """(recipes, resolved config dict) of a replay of ``parent``, as ``fslam replay`` resolves it."""
    from fslam.pipeline import load_recipe
    from fslam.pipeline.config import find_recipe

    recipes = [load_recipe(find_recipe(r)) for r in variant.recipes]
    return recipes, _resolved_replay_config(parent, recipes, variant.sets)


def _resolved_replay_config(parent: Path, recipes: Sequence[Any], sets: Sequence[str]) -> dict[str, Any]:
    """The resolved config dict of a replay of ``parent`` with loaded ``recipes`` and ``sets``."""
    from fslam.config import config_to_dict, strip_redacted
    from fslam.log import open_log
    from fslam.pipeline import Recipe, get_pipeline, get_source, resolve_config
    from fslam.pipeline.config import run_config_type

    info = open_log(parent).run_info
    cls = run_config_type(get_pipeline(info.pipeline), get_source(str(info.source.get("kind", ""))))
    base = resolve_config(cls(), [Recipe(f"{parent} (recorded config)", strip_redacted(info.config), {}, {})])
    return config_to_dict(resolve_config(base, list(recipes), list(sets)))


def _replay_key(
    parent_key: str, cfg: Mapping[str, Any], variant: VariantSpec, digests: Mapping[str, str]
) -> str:
    """Cache key of a replay: its parent log's key, resolved config, start stage, recipes, fslam and code."""
    return _key(
        {
            "kind": "replay",
            "parent": parent_key,
            "config": cfg,
            "from": variant.from_stage,
            "recipes": variant.recipes,
            "fslam": __version__,
            "code": digests["run"],
        }
    )


def _eval_key(
    log_key: str,
    variant: VariantSpec,
    evaluations: Sequence[str],
    eval_sets: Sequence[str],
    digests: Mapping[str, str],
) -> str:
    """Cache key of an evaluation: the evaluated log's key, pose setting, evaluations, format and code."""
    return _key(
        {
            "kind": "eval",
            "log": log_key,
            "pose": variant.pose_setting,
            "evaluations": evaluations,
            "format": _EVAL_FORMAT,
            "code": digests["eval"],
            **({"eval_sets": list(eval_sets)} if eval_sets else {}),
        }
    )


def _init_worker() -> None:
    """Worker initialiser: one OpenCV thread per worker process (the pool provides the parallelism)."""
    import cv2

    cv2.setNumThreads(1)


def _error(exc: BaseException) -> str:
    if isinstance(exc, FslamError):
        return f"{type(exc).__name__}: {exc}"
    tb = traceback.extract_tb(exc.__traceback__)
    where = f" (at {Path(tb[-1].filename).name}:{tb[-1].lineno})" if tb else ""
    return f"{type(exc).__name__}: {exc}{where}"


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, sort_keys=True, allow_nan=False, default=str) + "\n")
    os.replace(tmp, path)


def _record_job(task: dict[str, Any]) -> dict[str, Any]:
    """Record one sequence into the cache (worker side)."""
    from fslam.pipeline import record
    from fslam.pipeline.runner import RunStatus

    t0 = time.perf_counter()
    final = Path(task["path"])
    tmp = final.with_name(f".{final.stem}.{os.getpid()}.tmp.mcap")
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp.unlink(missing_ok=True)
        result = record(
            pipeline_name=task["pipeline"],
            source_name=task["source"],
            recipes=task["recipes"],
            sets=task["sets"],
            out=tmp,
        )
        if result.status is not RunStatus.COMPLETE:
            raise BenchError(f"recording {result.status} after {result.frames} frames")
        os.replace(tmp, final)
        meta = {
            "key": task["key"],
            "frames": result.frames,
            "wall_s": time.perf_counter() - t0,
            "stage_wall_s": dict(result.stage_wall_s),
            "sequence": task["sequence"],
            "recorder": task["recorder"],
            "sets": task["sets"],
            "fslam": __version__,
        }
        _write_json(final.with_suffix(".json"), meta)
        return {"status": "ok", **meta}
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, KeyboardInterrupt):
            raise
        return {
            "status": "failed",
            "step": "record",
            "error": _error(exc),
            "wall_s": time.perf_counter() - t0,
        }


def _variant_job(task: dict[str, Any]) -> dict[str, Any]:
    """Replay (when the variant replays and the replay is not cached) and evaluate one run (worker side)."""
    from fslam.pipeline import load_recipe, replay
    from fslam.pipeline.config import find_recipe
    from fslam.pipeline.runner import RunStatus

    t0 = time.perf_counter()
    step = "replay"
    made_replay = False
    try:
        log_path = Path(task["log"])
        v = VariantSpec(**task["variant"])
        if v.replay and not (log_path.exists() and log_path.with_suffix(".json").exists()):
            tmp = log_path.with_name(f".{log_path.stem}.{os.getpid()}.tmp.mcap")
            tmp.unlink(missing_ok=True)
            recipes = task.get("recipe_objects") or [load_recipe(find_recipe(r)) for r in v.recipes]
            try:
                result = replay(
                    task["parent"],
                    out=tmp,
                    recipes=list(recipes),
                    sets=list(v.sets),
                    from_stage=v.from_stage or None,
                )
                if result.status is not RunStatus.COMPLETE:
                    raise BenchError(f"replay {result.status} after {result.frames} frames")
                os.replace(tmp, log_path)
            finally:
                tmp.unlink(missing_ok=True)
            made_replay = True
            _write_json(
                log_path.with_suffix(".json"),
                {"key": task["replay_key"], "variant": v.to_dict(), "wall_s": time.perf_counter() - t0},
            )
        replay_s = time.perf_counter() - t0
        step = "eval"
        ev = evaluate_run(
            log_path,
            pose_setting=v.pose_setting,
            evaluations=task["evaluations"],
            eval_sets=task.get("eval_sets", ()),
        )
        ev["eval_key"] = task["eval_key"]
        _write_json(Path(task["eval_path"]), ev)
        return {
            "status": "ok",
            "made_replay": made_replay,
            "replay_s": replay_s,
            "eval": ev,
            "wall_s": time.perf_counter() - t0,
        }
    except BaseException as exc:
        if isinstance(exc, KeyboardInterrupt):
            raise
        return {
            "status": "failed",
            "step": step,
            "error": _error(exc),
            "made_replay": made_replay,
            "wall_s": time.perf_counter() - t0,
        }


def _perturb_job(task: dict[str, Any]) -> dict[str, Any]:
    """The GT perturbation study of one recording's ground truth (worker side)."""
    from fslam.bench.perturb import perturbation_study
    from fslam.eval import log_eval
    from fslam.log import open_log

    t0 = time.perf_counter()
    try:
        gt = log_eval.log_ground_truth_graph(open_log(task["log"]))
        if gt is None:
            return {"status": "skipped", "note": "no ground-truth graph attached", "wall_s": 0.0}
        cfg = PerturbConfig.from_dict(task["config"])
        study = perturbation_study(gt, cfg, evaluator=_evaluator(), scene_id=task["sequence"])
        data = {
            "key": task["key"],
            "scene_id": gt.scene_id,
            "n_gt_nodes": len(gt.graph.nodes),
            "n_gt_relations": len(gt.graph.edges),
            "rows": [
                {
                    "kind": r.kind.value,
                    "level": r.level,
                    "n_eligible": r.n_eligible,
                    "n_perturbed": r.n_perturbed,
                    "results": [_slim(s.to_dict()) for s in r.results],
                }
                for r in study
            ],
        }
        _write_json(Path(task["path"]), data)
        return {"status": "ok", "study": data, "wall_s": time.perf_counter() - t0}
    except BaseException as exc:
        if isinstance(exc, KeyboardInterrupt):
            raise
        return {
            "status": "failed",
            "step": "perturbation",
            "error": _error(exc),
            "wall_s": time.perf_counter() - t0,
        }


def cached_recording(
    recorder: str, sets: Sequence[str], cache_dir: Path, *, say: Say = _quiet
) -> tuple[Path, dict[str, Any]]:
    """A recording of ``recorder`` with ``sets`` from the bench cache, recorded (in this process) if missing.

    The key and the cache layout are those of :func:`run_benchmark`'s recordings, so a suite sequence
    with the same resolved config shares the file.

    Returns:
        The ``record.mcap`` path and its metadata (``frames``, ``wall_s``, ``key``, ...).

    Raises:
        BenchError: The preset does not exist or the recording failed.
    """
    pipeline, source, recipes, cfg = _resolved_record(recorder, list(sets))
    key = _key(
        {
            "kind": "record",
            "pipeline": pipeline,
            "source": source,
            "config": cfg,
            "fslam": __version__,
            "code": _code_digests()["run"],
        }
    )
    rec = Path(cache_dir) / "runs" / key[:20] / "record.mcap"
    if rec.exists() and rec.with_suffix(".json").exists():
        try:
            return rec, {"cached": True, **json.loads(rec.with_suffix(".json").read_text())}
        except (OSError, json.JSONDecodeError):
            pass
    say(f"recording {recorder} ({', '.join(sets) or 'preset settings'})")
    res = _record_job(
        {
            "path": str(rec),
            "pipeline": pipeline,
            "source": source,
            "recipes": recipes,
            "sets": list(sets),
            "key": key,
            "sequence": recorder,
            "recorder": recorder,
        }
    )
    if res["status"] != "ok":
        raise BenchError(f"recording {recorder}: {res['error']}")
    return rec, {"cached": False, **res}


def _default_cache_dir(spec: SuiteSpec) -> Path:
    env = os.environ.get("FSLAM_BENCH_CACHE", "")
    if env:
        return Path(env)
    suite_file = Path(spec.path).resolve()
    if spec.cache_dir:
        p = Path(spec.cache_dir)
        return p if p.is_absolute() else suite_file.parent / p
    if suite_file.parent.name == "suites":
        return suite_file.parent.parent / ".cache"
    return suite_file.parent / ".cache"


def _pool(workers: int) -> cf.Executor:
    return cf.ProcessPoolExecutor(
        max_workers=workers, mp_context=multiprocessing.get_context("spawn"), initializer=_init_worker
    )


class _Inline(cf.Executor):
    """Runs jobs in the calling process (``workers = 1``): simplest to debug and to test."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> cf.Future[Any]:  # type: ignore[override]
        fut: cf.Future[Any] = cf.Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:
            fut.set_exception(exc)
        return fut
