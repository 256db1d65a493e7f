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

The graph metrics of a run are computed whenever its log has a ``/map/graph`` channel (the mapper's
output) and a ground-truth graph; until then they read "n/a".
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import hashlib
import itertools
import json
import multiprocessing
import os
import statistics
import time
import tomllib
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import fslam
from fslam import __version__
from fslam.bench.perturb import PerturbConfig
from fslam.bench.suites import BenchError, write_results
from fslam.errors import FslamError

__all__ = [
    "DEFAULT_EVALUATIONS",
    "EVALUATIONS",
    "BenchReport",
    "PresetSpec",
    "SuiteSpec",
    "VariantSpec",
    "cached_recording",
    "channel_digests",
    "find_suite",
    "keyframe_correction",
    "load_suite",
    "run_benchmark",
    "run_toml_suite",
    "suite_dirs",
    "suite_markdown",
]

#: Evaluations a suite may ask for.
EVALUATIONS = ("ate", "graph", "runtime", "perturbation", "correction", "mapper")

#: Evaluations of a suite that names none.
DEFAULT_EVALUATIONS = ("ate", "graph", "runtime", "perturbation")

#: Bumped when the cached evaluation JSON changes shape.
_EVAL_FORMAT = 1

Say = Callable[[str], None]
Progress = Callable[[int, int, str], None]


def _quiet(_s: str) -> None:
    """The default ``say``: print nothing."""


# -- suite definitions --------------------------------------------------------------------------------


@dataclass(frozen=True)
class PresetSpec:
    """A recording preset of a suite.

    Attributes:
        name: Name in tables and sequence ids.
        recorder: A recording preset (``recorders/<name>.toml``) by name, or a preset file path.
        sets: ``--set`` overrides for this preset (after the suite's).
        description: One line for the README.
    """

    name: str
    recorder: str
    sets: tuple[str, ...] = ()
    description: str = ""


@dataclass(frozen=True)
class VariantSpec:
    """One way to obtain a log from a recording.

    Attributes:
        name: Name in tables (the "Method" column).
        label: Longer description for the README.
        replay: False: evaluate the recording itself; True: replay it with the settings below.
        from_stage: First recomputed stage (empty: a recipe's ``[replay] from``, else the replay default).
        recipes: Replay recipes (``replays/<name>.toml`` by name, or paths).
        sets: ``--set`` overrides of the replay.
        pose_setting: ``gt`` (graph metrics without alignment: the run used ground-truth poses) or
            ``estimated`` (aligned with the ATE Sim(3)); also the row group of the graph tables.
        group: Row group of the graph tables (empty: "GT pose" / "Estimated pose" from ``pose_setting``),
            e.g. to tell two drift levels of the estimated pose apart.
    """

    name: str
    label: str = ""
    replay: bool = True
    from_stage: str = ""
    recipes: tuple[str, ...] = ()
    sets: tuple[str, ...] = ()
    pose_setting: str = "estimated"
    group: str = ""

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (``group`` only when set)."""
        d = dataclasses.asdict(self)
        if not self.group:
            del d["group"]
        return d

    def group_label(self) -> str:
        """The row group of the graph tables."""
        return self.group or _POSE_GROUP[self.pose_setting]


@dataclass(frozen=True)
class SuiteSpec:
    """A parsed benchmark suite.

    Attributes:
        name: Suite name (results go to ``benchmarks/results/<name>/``).
        path: The TOML file.
        description: What the suite measures (README).
        presets: Recording presets.
        seeds: Seeds; each is written to every key of ``seed_keys``.
        seed_keys: Config keys a seed sets (default ``run.seed`` and ``source.seed``).
        sets: ``--set`` overrides applied to every recording (e.g. a smaller resolution).
        variants: Variants, in table order.
        evaluations: Which of :data:`EVALUATIONS` to run.
        workers: Worker processes (0: ``min(2, cpu count)``).
        cache_dir: Cache directory (empty: ``benchmarks/.cache`` next to the suites folder).
        perturbation: GT perturbation study settings (None: no study).
        quick: True when the ``[quick]`` overrides were applied.
        eval_sets: ``--set`` overrides of the evaluation (``fslam eval``'s keys, e.g.
            ``graph.openfungraph.node_ks=[1,3,10]``).
        graph_per_preset: Also tabulate the graph metrics of each preset (over its seeds).
    """

    name: str
    path: str
    description: str
    presets: tuple[PresetSpec, ...]
    seeds: tuple[int, ...]
    variants: tuple[VariantSpec, ...]
    seed_keys: tuple[str, ...] = ("run.seed", "source.seed")
    sets: tuple[str, ...] = ()
    evaluations: tuple[str, ...] = EVALUATIONS
    workers: int = 0
    cache_dir: str = ""
    perturbation: PerturbConfig | None = None
    quick: bool = False
    eval_sets: tuple[str, ...] = ()
    graph_per_preset: bool = False

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for ``results.json``; ``eval_sets`` and ``graph_per_preset`` only when set)."""
        extra: dict[str, Any] = {}
        if self.eval_sets:
            extra["eval_sets"] = list(self.eval_sets)
        if self.graph_per_preset:
            extra["graph_per_preset"] = True
        return {
            "name": self.name,
            "path": self.path,
            "description": self.description,
            "presets": [dataclasses.asdict(p) for p in self.presets],
            "seeds": list(self.seeds),
            "seed_keys": list(self.seed_keys),
            "sets": list(self.sets),
            "variants": [v.to_dict() for v in self.variants],
            "evaluations": list(self.evaluations),
            "perturbation": None if self.perturbation is None else self.perturbation.to_dict(),
            "quick": self.quick,
            **extra,
        }


def suite_dirs() -> list[Path]:
    """Where suites are searched by name: ``./benchmarks/suites``, then the project's."""
    cands = [
        Path.cwd() / "benchmarks" / "suites",
        Path(fslam.__file__).resolve().parent.parent / "benchmarks" / "suites",
    ]
    out: list[Path] = []
    for d in cands:
        if d.is_dir() and d.resolve() not in [o.resolve() for o in out]:
            out.append(d)
    return out


def find_suite(name: str | Path) -> Path:
    """The suite file given by path or by name (``benchmarks/suites/<name>.toml``).

    Raises:
        BenchError: Neither a file nor a known suite name (the message lists the known ones).
    """
    p = Path(name)
    if p.suffix == ".toml":
        if p.is_file():
            return p
        raise BenchError(f"{p}: no such suite file")
    for d in suite_dirs():
        cand = d / f"{name}.toml"
        if cand.is_file():
            return cand
    known = sorted({q.stem for d in suite_dirs() for q in d.glob("*.toml")})
    raise BenchError(f"no suite {str(name)!r} in benchmarks/suites/ (known: {', '.join(known) or 'none'})")


def _check_keys(where: str, table: Mapping[str, Any], allowed: Sequence[str]) -> None:
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise BenchError(f"{where}: unknown key(s) {', '.join(unknown)} (allowed: {', '.join(allowed)})")


def _strs(where: str, value: Any) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise BenchError(f"{where}: expected a list of strings, got {value!r}")
    return tuple(value)


def _preset(where: str, item: Any) -> PresetSpec:
    if isinstance(item, str):
        return PresetSpec(item, item)
    if not isinstance(item, dict):
        raise BenchError(f"{where}: a preset is a recorder name or a table, got {item!r}")
    _check_keys(where, item, ("name", "recorder", "sets", "description"))
    if "recorder" not in item and "name" not in item:
        raise BenchError(f"{where}: a preset table needs 'recorder' (a recorders/ preset name or path)")
    recorder = str(item.get("recorder", item.get("name")))
    return PresetSpec(
        str(item.get("name", Path(recorder).stem)),
        recorder,
        _strs(f"{where}.sets", item.get("sets", [])),
        str(item.get("description", "")),
    )


def _variant(where: str, item: Any) -> VariantSpec:
    if not isinstance(item, dict):
        raise BenchError(f"{where}: a variant is a table, got {item!r}")
    _check_keys(where, item, ("name", "label", "replay", "from", "recipes", "sets", "pose_setting", "group"))
    if "name" not in item:
        raise BenchError(f"{where}: a variant needs a 'name'")
    pose = str(item.get("pose_setting", "estimated"))
    if pose not in ("gt", "estimated"):
        raise BenchError(f"{where}.pose_setting: 'gt' or 'estimated', got {pose!r}")
    replay = bool(item.get("replay", True))
    recipes = _strs(f"{where}.recipes", item.get("recipes", []))
    sets = _strs(f"{where}.sets", item.get("sets", []))
    if not replay and (recipes or sets or item.get("from")):
        raise BenchError(
            f"{where}: 'replay = false' evaluates the recording; it takes no recipes, sets or from"
        )
    return VariantSpec(
        str(item["name"]),
        str(item.get("label", "")),
        replay,
        str(item.get("from", "")),
        recipes,
        sets,
        pose,
        str(item.get("group", "")),
    )


def load_suite(name: str | Path, *, quick: bool = False) -> SuiteSpec:
    """Parse a suite file (by name or path); ``quick`` applies its ``[quick]`` overrides.

    Raises:
        BenchError: A missing file, invalid TOML, an unknown key, or an empty preset / seed / variant list.
    """
    path = find_suite(name)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise BenchError(f"{path}: invalid TOML ({exc})") from None
    _check_keys(str(path), data, ("suite", "presets", "variants", "perturbation", "quick"))
    head = data.get("suite", {})
    _check_keys(
        f"{path} [suite]",
        head,
        (
            "name",
            "description",
            "seeds",
            "seed_keys",
            "sets",
            "evaluations",
            "workers",
            "cache_dir",
            "eval_sets",
            "graph_per_preset",
        ),
    )
    presets = tuple(_preset(f"{path} presets[{i}]", p) for i, p in enumerate(data.get("presets", [])))
    variants = tuple(_variant(f"{path} variants[{i}]", v) for i, v in enumerate(data.get("variants", [])))
    seeds = head.get("seeds", [0])
    sets = list(_strs(f"{path} suite.sets", head.get("sets", [])))
    workers = int(head.get("workers", 0))
    pert = data.get("perturbation")
    if quick and "quick" in data:
        q = data["quick"]
        _check_keys(f"{path} [quick]", q, ("seeds", "presets", "variants", "sets", "workers", "levels"))
        seeds = q.get("seeds", seeds)
        sets += _strs(f"{path} quick.sets", q.get("sets", []))
        workers = int(q.get("workers", workers))
        if "presets" in q:
            keep = _strs(f"{path} quick.presets", q["presets"])
            presets = tuple(p for p in presets if p.name in keep)
        if "variants" in q:
            keep = _strs(f"{path} quick.variants", q["variants"])
            variants = tuple(v for v in variants if v.name in keep)
        if "levels" in q and pert is not None:
            pert = {**pert, "levels": q["levels"]}
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) for s in seeds):
        raise BenchError(f"{path}: 'seeds' must be a non-empty list of integers, got {seeds!r}")
    if not presets:
        raise BenchError(f"{path}: no presets")
    if not variants:
        raise BenchError(f"{path}: no variants")
    for what, names in (("preset", [p.name for p in presets]), ("variant", [v.name for v in variants])):
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise BenchError(f"{path}: {what} name(s) {', '.join(dup)} appear twice")
    evaluations = _strs(f"{path} suite.evaluations", head.get("evaluations", list(DEFAULT_EVALUATIONS)))
    bad = sorted(set(evaluations) - set(EVALUATIONS))
    if bad:
        raise BenchError(f"{path}: unknown evaluation(s) {', '.join(bad)} (known: {', '.join(EVALUATIONS)})")
    eval_sets = _strs(f"{path} suite.eval_sets", head.get("eval_sets", []))
    try:
        _eval_config("estimated", eval_sets)
    except FslamError as exc:
        raise BenchError(f"{path} suite.eval_sets: {exc}") from None
    perturbation = None
    if pert is not None and "perturbation" in evaluations:
        try:
            perturbation = PerturbConfig.from_dict(dict(pert))
        except (ValueError, TypeError) as exc:
            raise BenchError(f"{path} [perturbation]: {exc}") from None
        except BenchError as exc:
            raise BenchError(f"{path} [perturbation]: {exc}") from None
    elif "perturbation" in evaluations:
        perturbation = PerturbConfig()
    return SuiteSpec(
        name=str(head.get("name", path.stem)),
        path=str(path),
        description=str(head.get("description", "")),
        presets=presets,
        seeds=tuple(int(s) for s in seeds),
        variants=variants,
        seed_keys=_strs(f"{path} suite.seed_keys", head.get("seed_keys", ["run.seed", "source.seed"])),
        sets=tuple(sets),
        evaluations=evaluations,
        workers=workers,
        cache_dir=str(head.get("cache_dir", "")),
        perturbation=perturbation,
        quick=quick,
        eval_sets=eval_sets,
        graph_per_preset=bool(head.get("graph_per_preset", False)),
    )


# -- cache keys ---------------------------------------------------------------------------------------

_RUN_CODE_EXCLUDE = ("bench/", "eval/", "viz/", "diff/", "cli.py", "demo.py")
_EVAL_CODE = ("eval/", "graph/", "bench/harness.py", "bench/perturb.py")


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
    from fslam.config import config_to_dict, strip_redacted
    from fslam.log import open_log
    from fslam.pipeline import Recipe, get_pipeline, get_source, load_recipe, resolve_config
    from fslam.pipeline.config import find_recipe, run_config_type

    info = open_log(parent).run_info
    cls = run_config_type(get_pipeline(info.pipeline), get_source(str(info.source.get("kind", ""))))
    base = resolve_config(cls(), [Recipe(f"{parent} (recorded config)", strip_redacted(info.config), {}, {})])
    recipes = [load_recipe(find_recipe(r)) for r in variant.recipes]
    cfg = resolve_config(base, recipes, list(variant.sets))
    return recipes, config_to_dict(cfg)


# -- worker side --------------------------------------------------------------------------------------

_EVALUATORS: dict[str, Any] = {}


def _evaluator(config: Any = None) -> Any:
    """The process's graph evaluator for an :class:`~fslam.eval.profiles.EvalConfig` (default: the defaults).

    One evaluator per distinct config and process, so the text encoders load once per process.
    """
    from fslam.eval.profiles import EvalConfig
    from fslam.eval.protocol import GraphEvaluator

    key = "default" if config is None or config == EvalConfig() else repr(config)
    if key not in _EVALUATORS:
        _EVALUATORS[key] = GraphEvaluator(EvalConfig() if config is None else config)
    return _EVALUATORS[key]


def _eval_config(pose_setting: str, eval_sets: Sequence[str] = ()) -> Any:
    """The :class:`~fslam.eval.log_eval.LogEvalConfig` of a run: its pose setting, then the suite's sets."""
    from fslam.config import apply_set
    from fslam.eval import log_eval

    cfg = log_eval.LogEvalConfig(pose_setting=log_eval.PoseSetting(pose_setting))
    return apply_set(cfg, list(eval_sets)) if eval_sets else cfg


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


def _slim(scene: dict[str, Any]) -> dict[str, Any]:
    """A scene result dict without its per-match lists (kept out of results.json)."""
    out = dict(scene)
    out["nodes"] = [{**n, "matches": {}} for n in scene["nodes"]]
    out["triplets"] = [{**t, "matches": []} for t in scene["triplets"]]
    return out


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, sort_keys=True, allow_nan=False, default=str) + "\n")
    os.replace(tmp, path)


def _timing(log: Any) -> dict[str, Any]:
    modes = {s.name: str(s.mode.value) for s in log.run_info.stages}
    out: dict[str, Any] = {}
    topics = log.logical_topics()
    for stage, mode in modes.items():
        topic = f"/{stage}/timing"
        if topic not in topics:
            continue
        ms = [m.wall_ns / 1e6 for m in log.read_topic(topic)]
        if ms:
            out[stage] = {
                "ms_per_frame": float(np.mean(ms)),
                "ms_median": float(np.median(ms)),
                "frames": len(ms),
                "mode": mode,
            }
    return out


def keyframe_correction(log: Any) -> dict[str, Any]:
    """How far loop closure moved the keyframes of a log.

    Per keyframe, the distance between its tracking-time position (``T_world_cam`` of the
    ``/track/result`` that created it) and its final position (:func:`fslam.eval.log_eval.keyframe_poses`:
    the last optimised pose, else its reference chain), in millimetres, and the rotation between the two
    in degrees. Returns the count, max, mean and median distance, the max rotation and how many keyframes
    moved 5 cm or more.
    """
    from fslam.eval import log_eval

    topics = log.logical_topics()
    tracks = log.read_topic("/track/result") if "/track/result" in topics else []
    updates = log.read_topic("/optimize/poses") if "/optimize/poses" in topics else []
    final = log_eval.keyframe_poses(tracks, updates)
    dist, rot = [], []
    for t in tracks:
        pose = final.get(t.new_kf_id) if t.is_keyframe else None
        if pose is None:
            continue
        T = np.asarray(t.T_world_cam, dtype=np.float64)
        dist.append(1e3 * float(np.linalg.norm(pose.t - T[:3, 3])))
        c = (np.trace(T[:3, :3].T @ pose.R) - 1.0) / 2.0
        rot.append(float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))))
    d = np.asarray(dist)
    return {
        "keyframes": int(d.size),
        "max_mm": float(d.max()) if d.size else 0.0,
        "mean_mm": float(d.mean()) if d.size else 0.0,
        "median_mm": float(np.median(d)) if d.size else 0.0,
        "max_deg": float(max(rot)) if rot else 0.0,
        "moved_5cm": int(np.count_nonzero(d >= 50.0)),
    }


def channel_digests(log: Any, prefix: str = "/map/") -> dict[str, str]:
    """SHA-256 of every logical topic under ``prefix`` (timing channels excluded): frame, log time, bytes."""
    out: dict[str, str] = {}
    for topic, infos in sorted(log.logical_topics().items()):
        if not topic.startswith(prefix) or topic.endswith("/timing"):
            continue
        h = hashlib.sha256()
        for m in log.iter_raw([c.topic for c in infos]):
            h.update(f"{m.topic}:{m.sequence}:{m.log_time}:{len(m.data)}:".encode())
            h.update(m.data)
        out[topic] = h.hexdigest()
    return out


def _graph_size(log: Any) -> dict[str, Any]:
    """The final ``/map/graph`` snapshot's size: nodes per role, edges per type and status."""
    from fslam.eval import log_eval

    if "/map/graph" not in log.logical_topics():
        return {"available": False}
    s = log_eval.final_snapshot(log.read_topic("/map/graph"))
    if s is None:
        return {"available": False}
    roles: dict[str, int] = {}
    for n in s.nodes:
        roles[str(n.role.value)] = roles.get(str(n.role.value), 0) + 1
    edges: dict[str, int] = {}
    for e in s.edges:
        key = f"{e.edge_type.value}:{e.status.value}"
        edges[key] = edges.get(key, 0) + 1
    return {
        "available": True,
        "nodes": len(s.nodes),
        "roles": dict(sorted(roles.items())),
        "edges": dict(sorted(edges.items())),
        "committed_edges": sum(1 for e in s.edges if e.status.value == "committed"),
    }


def evaluate_run(
    path: Path,
    *,
    pose_setting: str = "estimated",
    evaluations: Sequence[str] = DEFAULT_EVALUATIONS,
    eval_sets: Sequence[str] = (),
) -> dict[str, Any]:
    """Evaluate one log as ``fslam eval`` does, sharing the process's graph evaluator.

    Args:
        path: The log.
        pose_setting: ``gt`` or ``estimated`` (graph alignment).
        evaluations: What to compute (:data:`EVALUATIONS`).
        eval_sets: ``fslam eval --set`` overrides (K values, profiles, ...).

    Returns a JSON-ready dict: ``ate`` (optimised / odometry, with the aligned trajectories for plots),
    ``graph`` (one slim scene result per profile, or a note saying why there is none), ``timing`` (mean
    ms/frame per stage), ``frames``, ``keyframes`` and ``pose_updates``; with ``correction``
    :func:`keyframe_correction`, with ``mapper`` the final graph's size and the ``/map/*`` channel digests
    (:func:`channel_digests`).
    """
    from fslam.eval import log_eval
    from fslam.eval.ate import AlignMode, compute_ate
    from fslam.log import open_log

    log = open_log(path)
    cfg = _eval_config(pose_setting, eval_sets)
    traj = log_eval.log_trajectories(log, frames=cfg.frames)
    ate: dict[str, Any] = {}
    ate_results = {}
    trajectory: dict[str, Any] = {}
    if traj.ground_truth is not None:
        for name, est in (("optimized", traj.optimized), ("odometry", traj.odometry)):
            r = compute_ate(est, traj.ground_truth, cfg.ate)
            ate_results[name] = r
            ate[name] = {
                "rmse_mm": r.rmse_mm,
                "mean_mm": r.mean_m * 1e3,
                "median_mm": r.median_m * 1e3,
                "max_mm": r.max_m * 1e3,
                "n_pairs": r.n_pairs,
                "scale": float(r.alignment.scale),
                "align": r.align.value,
            }
            est_xyz = r.alignment.apply(est.T_world_cam[r.est_index, :3, 3])
            trajectory[name] = np.round(est_xyz, 4).tolist()
        gt_xyz = traj.ground_truth.T_world_cam[ate_results["optimized"].gt_index, :3, 3]
        trajectory["ground_truth"] = np.round(gt_xyz, 4).tolist()
    graph: dict[str, Any] = {"available": False, "note": "", "profiles": {}}
    if "graph" in evaluations:
        pred = (
            log_eval.log_predicted_graph(log)
            if cfg.readout is log_eval.GraphReadout.OU
            else log_eval.log_predicted_graph(log, cfg.readout)
        )
        if pred is None:
            graph["note"] = "no /map/graph channel: the log has no mapper output to evaluate"
        else:
            gt = log_eval.log_ground_truth_graph(log)
            if gt is None:
                graph["note"] = "no ground-truth graph attached (ground_truth/fungraph/*)"
            else:
                T, scale = None, 1.0
                if (
                    cfg.pose_setting is log_eval.PoseSetting.ESTIMATED
                    and "optimized" in ate_results
                    and cfg.ate.align is not AlignMode.NONE
                ):
                    S = ate_results["optimized"].alignment
                    T, scale = S.rigid(), float(S.scale)
                results = _evaluator(cfg.graph).evaluate_scene_profiles(gt, pred, T_gt_pred=T, scale=scale)
                graph = {
                    "available": True,
                    "note": "",
                    "profiles": {r.profile: _slim(r.to_dict()) for r in results},
                }
    else:
        graph["note"] = "graph evaluation not requested by the suite"
    frames = next((c.count for c in log.channels() if c.logical_topic == "/source/frame"), 0)
    out = {
        "format": _EVAL_FORMAT,
        "ate": ate,
        "trajectory": trajectory,
        "graph": graph,
        "timing": _timing(log) if "runtime" in evaluations else {},
        "frames": int(frames),
        "keyframes": len(traj.optimized),
        "pose_updates": traj.n_pose_updates,
        "source": dict(log.run_info.source),
    }
    if "correction" in evaluations:
        out["correction"] = keyframe_correction(log)
    if "mapper" in evaluations:
        out["mapper"] = {**_graph_size(log), "digests": channel_digests(log)}
    return out


def _record_job(task: dict[str, Any]) -> dict[str, Any]:
    """Record one sequence into the cache (worker side)."""
    from fslam.pipeline import record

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
        if result.status != "complete":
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

    t0 = time.perf_counter()
    step = "replay"
    made_replay = False
    try:
        log_path = Path(task["log"])
        v = VariantSpec(**task["variant"])
        if v.replay and not (log_path.exists() and log_path.with_suffix(".json").exists()):
            tmp = log_path.with_name(f".{log_path.stem}.{os.getpid()}.tmp.mcap")
            tmp.unlink(missing_ok=True)
            try:
                result = replay(
                    task["parent"],
                    out=tmp,
                    recipes=[load_recipe(find_recipe(r)) for r in v.recipes],
                    sets=list(v.sets),
                    from_stage=v.from_stage or None,
                )
                if result.status != "complete":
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


# -- the runner ---------------------------------------------------------------------------------------


@dataclass
class _Seq:
    preset: PresetSpec
    seed: int
    id: str
    sets: list[str]
    dir: Path | None = None
    key: str = ""
    record: dict[str, Any] = field(default_factory=dict)
    runs: dict[str, dict[str, Any]] = field(default_factory=dict)
    perturbation: dict[str, Any] = field(default_factory=dict)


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


def run_benchmark(
    spec: SuiteSpec,
    out_dir: Path,
    *,
    cache_dir: Path | None = None,
    workers: int | None = None,
    say: Say = _quiet,
    progress: Progress | None = None,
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
    """
    t_start = time.perf_counter()
    cache = Path(cache_dir) if cache_dir is not None else _default_cache_dir(spec)
    n_workers = workers or spec.workers or min(2, os.cpu_count() or 1)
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

    executor: cf.Executor | None = None
    pending: dict[cf.Future[Any], tuple[str, _Seq, str]] = {}

    def submit(
        fn: Callable[[dict[str, Any]], dict[str, Any]], task: dict[str, Any], kind: str, seq: _Seq, name: str
    ) -> None:
        nonlocal executor
        if executor is None:
            executor = _Inline() if n_workers <= 1 else _pool(n_workers)
        pending[executor.submit(fn, task)] = (kind, seq, name)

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
                    rkey = _key(
                        {
                            "kind": "replay",
                            "parent": seq.key,
                            "config": cfg,
                            "from": v.from_stage,
                            "recipes": v.recipes,
                            "fslam": __version__,
                            "code": digests["run"],
                        }
                    )
                    log_path = seq.dir / f"replay-{rkey[:16]}.mcap"
                else:
                    rkey = seq.key
                    log_path = parent
                ekey = _key(
                    {
                        "kind": "eval",
                        "log": rkey,
                        "pose": v.pose_setting,
                        "evaluations": spec.evaluations,
                        "format": _EVAL_FORMAT,
                        "code": digests["eval"],
                        **({"eval_sets": list(spec.eval_sets)} if spec.eval_sets else {}),
                    }
                )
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
        if executor is not None:
            executor.shutdown(wait=True, cancel_futures=True)

    wall = time.perf_counter() - t_start
    results = _results(spec, seqs, counters, wall, n_workers, cache)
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
) -> Path:
    """Load a suite file by name or path and run it (the shape of a ``SUITES`` entry)."""
    spec = load_suite(name, quick=quick)
    return run_benchmark(spec, Path(out_dir), say=say, progress=progress).path


# -- summaries ----------------------------------------------------------------------------------------


def _mean(values: Sequence[float]) -> float | None:
    return float(statistics.fmean(values)) if values else None


#: Thresholds of the cumulative ATE success curve (mm).
ATE_THRESHOLDS_MM = tuple(float(t) for t in np.arange(0.0, 60.0 + 1e-9, 0.5))


def success_curve(
    rmse_mm: Sequence[float | None], thresholds: Sequence[float] = ATE_THRESHOLDS_MM
) -> list[float]:
    """Fraction of sequences whose ATE RMSE is ≤ each threshold (a failed run, None, never succeeds)."""
    n = len(rmse_mm)
    if n == 0:
        return [0.0 for _ in thresholds]
    vals = np.array([np.inf if v is None else v for v in rmse_mm])
    return [float(np.count_nonzero(vals <= t)) / n for t in thresholds]


def _aggregate_profile(scene_dicts: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """The profile's primary aggregate of slim scene results: nodes / triplets per K."""
    from fslam.eval.protocol import aggregate
    from fslam.eval.results import TRIPLET_METRICS, SceneResult

    if not scene_dicts:
        return None
    ds = aggregate([SceneResult.from_dict(d) for d in scene_dicts])
    micro = ds.primary_aggregation == "micro"
    nodes: dict[str, dict[str, float | None]] = {}
    trips: dict[str, dict[str, float | None]] = {}
    if micro:
        for n in ds.micro_nodes:
            nodes[str(n.k)] = {c: r.value for c, r in n.categories.items()}
        for t in ds.micro_triplets:
            trips[str(t.k)] = {m: t.metric(m).value for m in TRIPLET_METRICS}
    else:
        for m in ds.macro_nodes:
            nodes[str(m.k)] = dict(m.values)
        for m in ds.macro_triplets:
            trips[str(m.k)] = dict(m.values)
    return {
        "profile": ds.profile,
        "aggregation": ds.primary_aggregation,
        "label_encoder": ds.label_encoder,
        "relation_encoder": ds.relation_encoder,
        "scenes": len(scene_dicts),
        "nodes": nodes,
        "triplets": trips,
    }


def _results(
    spec: SuiteSpec, seqs: Sequence[_Seq], counters: dict[str, int], wall: float, workers: int, cache: Path
) -> dict[str, Any]:
    sequences = []
    runs = []
    for s in seqs:
        rec = s.record
        src = {}
        for r in s.runs.values():
            if r.get("status") == "ok":
                src = r["eval"].get("source", {})
                break
        sequences.append(
            {
                "id": s.id,
                "preset": s.preset.name,
                "recorder": s.preset.recorder,
                "seed": s.seed,
                "sets": s.sets,
                "key": s.key,
                "status": rec.get("status", "failed"),
                "error": rec.get("error", ""),
                "cached": bool(rec.get("cached", False)),
                "record_s": rec.get("wall_s"),
                "frames": rec.get("frames"),
                "source": src,
            }
        )
        for v in spec.variants:
            r = s.runs.get(v.name, {"status": "failed", "error": "not run"})
            row: dict[str, Any] = {"sequence": s.id, "variant": v.name, "status": r.get("status")}
            if r.get("status") == "ok":
                ev = r["eval"]
                row.update(
                    {
                        "cached": bool(r.get("cached", False)),
                        "ate": ev["ate"],
                        "graph": ev["graph"],
                        "timing": ev["timing"],
                        "frames": ev["frames"],
                        "keyframes": ev["keyframes"],
                        "pose_updates": ev["pose_updates"],
                        "wall_s": r.get("wall_s"),
                        **{k: ev[k] for k in ("correction", "mapper") if k in ev},
                    }
                )
            else:
                row.update({"step": r.get("step", ""), "error": r.get("error", "")})
            runs.append(row)

    summary: dict[str, Any] = {"ate": {}, "graph": {}, "runtime": {}}
    encoders: dict[str, str] = {}
    for v in spec.variants:
        vr = [r for r in runs if r["variant"] == v.name]
        ok = [r for r in vr if r["status"] == "ok"]
        opt = [
            r["ate"]["optimized"]["rmse_mm"] if r["status"] == "ok" and "optimized" in r["ate"] else None
            for r in vr
        ]
        odo = [
            r["ate"]["odometry"]["rmse_mm"] if r["status"] == "ok" and "odometry" in r["ate"] else None
            for r in vr
        ]
        valid = [x for x in opt if x is not None]
        curve = success_curve(opt)
        summary["ate"][v.name] = {
            "sequences": len(vr),
            "valid": len(valid),
            "rmse_mm": opt,
            "odometry_rmse_mm": odo,
            "mean_mm": _mean(valid),
            "median_mm": float(np.median(valid)) if valid else None,
            "odometry_mean_mm": _mean([x for x in odo if x is not None]),
            "auc_60mm": float(np.trapezoid(curve, ATE_THRESHOLDS_MM) / 60.0) if valid else 0.0,
            "success_curve": curve,
            "odometry_success_curve": success_curve(odo),
        }
        profiles: dict[str, list[dict[str, Any]]] = {}
        notes = sorted({r["graph"]["note"] for r in ok if not r["graph"]["available"] and r["graph"]["note"]})
        for r in ok:
            for p, d in r["graph"]["profiles"].items():
                profiles.setdefault(p, []).append(d)
        agg = {p: _aggregate_profile(ds) for p, ds in profiles.items()}
        for a in agg.values():
            if a:
                encoders = {"labels": a["label_encoder"], "relations": a["relation_encoder"]}
        summary["graph"][v.name] = {
            "profiles": agg,
            "runs_with_graph": max((len(d) for d in profiles.values()), default=0),
            "notes": notes,
        }
        stages: dict[str, list[float]] = {}
        for r in ok:
            for st, t in r["timing"].items():
                stages.setdefault(st, []).append(t["ms_per_frame"])
        per_stage = {st: float(np.mean(ms)) for st, ms in stages.items()}
        total_ms = sum(per_stage.values())
        summary["runtime"][v.name] = {
            "ms_per_frame": per_stage,
            "total_ms_per_frame": total_ms,
            "fps": 1000.0 / total_ms if total_ms > 0 else None,
            "runs": len(ok),
        }
        if "correction" in spec.evaluations:
            summary.setdefault("correction", {})[v.name] = _correction_summary(
                [r["correction"] for r in ok if "correction" in r]
            )
        if "mapper" in spec.evaluations:
            sizes = [r["mapper"] for r in ok if r.get("mapper", {}).get("available")]
            summary.setdefault("mapper", {})[v.name] = {
                "runs": len(sizes),
                "nodes": _mean([x["nodes"] for x in sizes]),
                "committed_edges": _mean([x["committed_edges"] for x in sizes]),
                "roles": {
                    role: _mean([x["roles"].get(role, 0) for x in sizes])
                    for role in sorted({k for x in sizes for k in x["roles"]})
                },
            }
    preset_of = {s.id: s.preset.name for s in seqs}
    if "correction" in spec.evaluations:
        summary["correction_by_preset"] = {
            pr.name: {
                v.name: _correction_summary(
                    [
                        r["correction"]
                        for r in runs
                        if r["variant"] == v.name
                        and r["status"] == "ok"
                        and "correction" in r
                        and preset_of[r["sequence"]] == pr.name
                    ]
                )
                for v in spec.variants
            }
            for pr in spec.presets
        }
    if spec.graph_per_preset:
        by_preset: dict[str, Any] = {}
        for pr in spec.presets:
            by_preset[pr.name] = {}
            for v in spec.variants:
                profiles = {}
                for r in runs:
                    if r["variant"] == v.name and r["status"] == "ok" and preset_of[r["sequence"]] == pr.name:
                        for p, d in r["graph"]["profiles"].items():
                            profiles.setdefault(p, []).append(d)
                by_preset[pr.name][v.name] = {p: _aggregate_profile(ds) for p, ds in profiles.items()}
        summary["graph_by_preset"] = by_preset

    perturbation: dict[str, Any] | None = None
    if spec.perturbation is not None and "perturbation" in spec.evaluations:
        studies = [s.perturbation["study"] for s in seqs if s.perturbation.get("status") == "ok"]
        table: dict[str, Any] = {}
        for kind in spec.perturbation.kinds:
            for level in spec.perturbation.levels:
                rows = [
                    r for st in studies for r in st["rows"] if r["kind"] == kind.value and r["level"] == level
                ]
                by_profile: dict[str, list[dict[str, Any]]] = {}
                for r in rows:
                    for sc in r["results"]:
                        by_profile.setdefault(sc["profile"], []).append(sc)
                entry = {
                    "n_eligible": sum(r["n_eligible"] for r in rows),
                    "n_perturbed": sum(r["n_perturbed"] for r in rows),
                    "profiles": {p: _aggregate_profile(ds) for p, ds in by_profile.items()},
                }
                for a in entry["profiles"].values():
                    if a and not encoders:
                        encoders = {"labels": a["label_encoder"], "relations": a["relation_encoder"]}
                table.setdefault(kind.value, {})[f"{level:g}"] = entry
        perturbation = {
            "config": spec.perturbation.to_dict(),
            "scenes": [
                {
                    "sequence": s.id,
                    "scene_id": s.perturbation["study"]["scene_id"],
                    "n_gt_nodes": s.perturbation["study"]["n_gt_nodes"],
                    "n_gt_relations": s.perturbation["study"]["n_gt_relations"],
                }
                for s in seqs
                if s.perturbation.get("status") == "ok"
            ],
            "failed": [
                {"sequence": s.id, "error": s.perturbation.get("error", s.perturbation.get("note", ""))}
                for s in seqs
                if s.perturbation.get("status") != "ok"
            ],
            "table": table,
            "monotone": _monotone(table),
        }
    return {
        "suite": spec.to_dict(),
        "wall_s": wall,
        "workers": workers,
        "cache_dir": str(cache),
        "cache": dict(counters),
        "encoders": encoders,
        "sequences": sequences,
        "runs": runs,
        "summary": summary,
        "perturbation": perturbation,
    }


def _correction_summary(items: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Keyframe correction over runs: the max over all keyframes, the keyframe-weighted mean, per-run maxima."""
    n = sum(x["keyframes"] for x in items)
    return {
        "runs": len(items),
        "keyframes": n,
        "max_mm": max((x["max_mm"] for x in items), default=None),
        "mean_mm": sum(x["mean_mm"] * x["keyframes"] for x in items) / n if n else None,
        "mean_run_max_mm": _mean([x["max_mm"] for x in items]),
        "min_run_max_mm": min((x["max_mm"] for x in items), default=None),
        "max_deg": max((x["max_deg"] for x in items), default=None),
        "moved_5cm": sum(x["moved_5cm"] for x in items),
    }


def _monotone(table: Mapping[str, Mapping[str, Any]]) -> dict[str, bool]:
    """Per kind: is every recall (Edge Pred., a conditional ratio, excluded) non-increasing with the level?"""
    out: dict[str, bool] = {}
    for kind, levels in table.items():
        series: dict[tuple[str, ...], list[float]] = {}
        for lv in sorted(levels, key=float):
            for p, a in levels[lv]["profiles"].items():
                if not a:
                    continue
                for k, cats in a["nodes"].items():
                    for c, val in cats.items():
                        if val is not None:
                            series.setdefault((p, "node", k, c), []).append(val)
                for k, mets in a["triplets"].items():
                    for m, val in mets.items():
                        if val is not None and m != "edge_pred":
                            series.setdefault((p, "triplet", k, m), []).append(val)
        out[kind] = all(all(b <= a + 1e-12 for a, b in itertools.pairwise(xs)) for xs in series.values())
    return out


def _trajectories(spec: SuiteSpec, seqs: Sequence[_Seq]) -> list[dict[str, Any]]:
    out = []
    for s in seqs:
        est: dict[str, list[list[float]]] = {}
        gt: list[list[float]] = []
        for v in spec.variants:
            r = s.runs.get(v.name, {})
            if r.get("status") != "ok":
                continue
            tr = r["eval"].get("trajectory", {})
            if "optimized" in tr:
                est[v.name] = tr["optimized"]
                if len(tr.get("ground_truth", [])) > len(gt):
                    gt = tr["ground_truth"]
        if gt:
            out.append({"title": s.id, "ground_truth": gt, "estimates": est})
    return out


# -- Markdown -----------------------------------------------------------------------------------------


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{100.0 * v:.2f}"


def _mm(v: float | None) -> str:
    return "–" if v is None else f"{v:.1f}"


_POSE_GROUP = {"gt": "GT pose", "estimated": "Estimated pose"}
_NODE_CATS = {
    "openfungraph": (("object", "Objects"), ("element", "Inter. Elements"), ("overall", "Overall Nodes")),
    "hhofg": (("O", "O"), ("C", "C"), ("U", "U"), ("overall", "Overall Nodes")),
}
_TRIP = (("node_assoc", "Node Assoc."), ("edge_pred", "Edge Pred."), ("overall", "Overall Triplets"))
_AGG_NAME = {
    "per_scene": "per-sequence recall averaged over the sequences, the OpenFunGraph profile's aggregation",
    "micro": "hits and totals pooled over the sequences (micro), the HH profile's aggregation",
}


def _ks(aggs: Sequence[dict[str, Any] | None], what: str) -> list[str]:
    for a in aggs:
        if a:
            return sorted(a[what], key=int)
    return []


def _graph_tables(
    rows: Sequence[tuple[str, str, dict[str, Any] | None]],
    profile: str,
    first_col: str,
    default_ks: tuple[list[str], list[str]],
    second_col: str = "Method",
) -> list[str]:
    """Node and triplet tables (paper layout) for one profile; rows are (group, name, aggregate or None)."""
    aggs = [a for _g, _n, a in rows]
    nks = _ks(aggs, "nodes") or default_ks[0]
    tks = _ks(aggs, "triplets") or default_ks[1]
    cats = _NODE_CATS.get(profile, _NODE_CATS["openfungraph"])
    lines = [
        f"| {first_col} | {second_col} | "
        + " | ".join(f"{label} R@{k}" for _c, label in cats for k in nks)
        + " |",
        "|---|---|" + "---|" * (len(cats) * len(nks)),
    ]
    for group, name, a in rows:
        cells = [("n/a" if a is None else _pct(a["nodes"].get(k, {}).get(c))) for c, _l in cats for k in nks]
        lines.append(f"| {group} | {name} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"| {first_col} | {second_col} | "
        + " | ".join(f"{label} R@{k}" for _m, label in _TRIP for k in tks)
        + " |",
        "|---|---|" + "---|" * (len(_TRIP) * len(tks)),
    ]
    for group, name, a in rows:
        cells = [
            ("n/a" if a is None else _pct(a["triplets"].get(k, {}).get(m))) for m, _l in _TRIP for k in tks
        ]
        lines.append(f"| {group} | {name} | " + " | ".join(cells) + " |")
    return lines


def _num(v: float | None) -> str:
    return "–" if v is None else f"{v:.1f}"


def _graph_rows(
    spec: SuiteSpec, profiles: Mapping[str, Mapping[str, Any]], profile: str
) -> list[tuple[str, str, dict[str, Any] | None]]:
    """Graph table rows (group, variant, aggregate): GT-pose variants first, then estimated-pose ones."""
    rows = []
    for pose in ("gt", "estimated"):
        for v in spec.variants:
            if v.pose_setting == pose:
                rows.append((v.group_label(), v.name, profiles.get(v.name, {}).get(profile)))
    return rows


def _encoder_line(results: dict[str, Any]) -> str:
    enc = results.get("encoders") or {}
    if not enc:
        return "Text encoders: none loaded (no graph was evaluated)."
    return (
        f"Text encoders: labels `{enc['labels']}`, relations `{enc['relations']}`"
        + (
            ""
            if "clip" in enc["labels"].lower()
            else " (the offline substitute: numbers are not comparable with published ones)"
        )
        + "."
    )


def _markdown(spec: SuiteSpec, r: dict[str, Any]) -> str:
    L: list[str] = []
    seqs = r["sequences"]
    L += [spec.description.strip(), ""] if spec.description else []
    c = r["cache"]
    L += [
        f"Suite `{spec.path and Path(spec.path).name}`{' (quick)' if spec.quick else ''}: {len(spec.presets)} presets × "
        f"{len(spec.seeds)} seeds = {len(seqs)} sequences, {len(spec.variants)} variants; {r['workers']} worker processes; "
        f"wall time {r['wall_s']:.0f} s (recordings made / reused: {c['recordings_made']} / {c['recordings_reused']}, "
        f"replays {c['replays_made']} / {c['replays_reused']}, evaluations {c['evals_made']} / {c['evals_reused']}).",
        "",
        _encoder_line(r),
        "",
    ]
    if spec.sets:
        L += [
            "Settings applied to every recording: "
            + ", ".join(f"`{s}`" for s in spec.sets)
            + "; each seed sets "
            + ", ".join(f"`{k}`" for k in spec.seed_keys)
            + ".",
            "",
        ]
    L += [
        "## Sequences",
        "",
        "| sequence | preset | scene | frames | size | GT nodes | GT relations | status |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in seqs:
        src = s.get("source") or {}
        size = "×".join(str(x) for x in src.get("size", [])) or "–"
        status = (
            "ok" + (" (cached)" if s["cached"] else "") if s["status"] == "ok" else f"failed: {s['error']}"
        )
        L.append(
            f"| {s['id']} | {s['recorder']} | {src.get('scene_id', '–')} | {s.get('frames') or src.get('frames', '–')} | "
            f"{size} | {src.get('nodes', '–')} | {src.get('relations', '–')} | {status} |"
        )
    L += ["", "## Variants", "", "| variant | pose setting | how | description |", "|---|---|---|---|"]
    for v in spec.variants:
        if not v.replay:
            how = "the recording itself"
        else:
            parts = [f"replay from `{v.from_stage}`" if v.from_stage else "replay (default start)"]
            parts += [f"recipe `{x}`" for x in v.recipes] + [f"`{x}`" for x in v.sets]
            how = ", ".join(parts) if (v.recipes or v.sets) else parts[0] + ", nothing changed"
        L.append(f"| {v.name} | {v.group_label()} | {how} | {v.label} |")

    if "ate" in spec.evaluations:
        ate = r["summary"]["ate"]
        L += [
            "",
            "## Localization (ATE RMSE)",
            "",
            "Keyframe trajectory, Sim(3)-aligned to the ground truth (evaluation.md §4). Loop-closed = the "
            "optimised keyframe poses; odometry = the same keyframes composed from tracking alone. AUC is the area "
            "under the success curve over 0–60 mm, normalised to 1; a failed run counts as a failure at every threshold.",
            "",
            "| Method | valid / sequences | ATE RMSE mean (mm) | median (mm) | odometry mean (mm) | AUC 0–60 mm |",
            "|---|---|---|---|---|---|",
        ]
        for v in spec.variants:
            a = ate[v.name]
            L.append(
                f"| {v.name} | {a['valid']} / {a['sequences']} | {_mm(a['mean_mm'])} | {_mm(a['median_mm'])} | "
                f"{_mm(a['odometry_mean_mm'])} | {a['auc_60mm']:.3f} |"
            )
        L += [
            "",
            "Per sequence, loop-closed / odometry ATE RMSE (mm):",
            "",
            "| sequence | " + " | ".join(v.name for v in spec.variants) + " |",
            "|---|" + "---|" * len(spec.variants),
        ]
        for s in seqs:
            cells = []
            for v in spec.variants:
                run = next(x for x in r["runs"] if x["sequence"] == s["id"] and x["variant"] == v.name)
                if run["status"] != "ok":
                    cells.append("failed")
                elif "optimized" not in run["ate"]:
                    cells.append("no GT")
                else:
                    cells.append(
                        f"{run['ate']['optimized']['rmse_mm']:.1f} / {run['ate']['odometry']['rmse_mm']:.1f}"
                    )
            L.append(f"| {s['id']} | " + " | ".join(cells) + " |")
        for name, title in (
            ("ate_success.png", "Cumulative ATE success"),
            ("trajectories.png", "Trajectories (top-down)"),
        ):
            if name in r.get("plots", []):
                L += ["", f"![{title}]({name})"]

    if "graph" in spec.evaluations:
        g = r["summary"]["graph"]
        L += ["", "## Functional scene graph", "", _encoder_line(r), ""]
        notes = sorted({n for v in spec.variants for n in g[v.name]["notes"]})
        if notes:
            L += ["n/a: " + "; ".join(notes) + ".", ""]
        for profile in ("openfungraph", "hhofg"):
            rows = _graph_rows(spec, {v.name: g[v.name]["profiles"] for v in spec.variants}, profile)
            agg = next(
                (a["aggregation"] for _g, _n, a in rows if a),
                "per_scene" if profile == "openfungraph" else "micro",
            )
            L += [
                f"### Profile `{profile}`: nodes and triplets",
                "",
                f"Aggregation: {_AGG_NAME.get(agg, agg)}.",
                "",
            ]
            dks = (["3", "10"], ["5", "10"]) if profile == "openfungraph" else (["3"], ["5"])
            L += [*_graph_tables(rows, profile, "Pose setting", dks), ""]
        if "graph_by_preset" in r["summary"]:
            L += [
                "### Per preset",
                "",
                "The same tables for each preset, over its seeds (each profile's own aggregation).",
                "",
            ]
            for preset, per_variant in r["summary"]["graph_by_preset"].items():
                for profile in ("openfungraph", "hhofg"):
                    rows = _graph_rows(spec, per_variant, profile)
                    dks = (["3", "10"], ["5", "10"]) if profile == "openfungraph" else (["3"], ["5"])
                    L += [
                        f"<details><summary>{preset}: profile <code>{profile}</code></summary>",
                        "",
                        *_graph_tables(rows, profile, "Pose setting", dks),
                        "",
                        "</details>",
                        "",
                    ]
        L += [
            "### Ablation (rows = variants; profile `openfungraph`)",
            "",
            "| Method | ATE RMSE (mm) | Overall Nodes R@3 | Overall Nodes R@10 | Overall Triplets R@5 | Overall Triplets R@10 |",
            "|---|---|---|---|---|---|",
        ]
        for v in spec.variants:
            a = g[v.name]["profiles"].get("openfungraph")
            mean = r["summary"]["ate"].get(v.name, {}).get("mean_mm") if "ate" in spec.evaluations else None

            def cell(what: str, k: str, m: str, a: dict[str, Any] | None = a) -> str:
                return "n/a" if a is None else _pct(a[what].get(k, {}).get(m))

            L.append(
                f"| {v.name} | {_mm(mean)} | {cell('nodes', '3', 'overall')} | {cell('nodes', '10', 'overall')} | "
                f"{cell('triplets', '5', 'overall')} | {cell('triplets', '10', 'overall')} |"
            )

    if "mapper" in spec.evaluations and "mapper" in r["summary"]:
        m = r["summary"]["mapper"]
        roles = sorted({role for v in spec.variants for role in m[v.name]["roles"]})
        L += [
            "",
            "## Final graph size",
            "",
            "Nodes and committed edges of the final `/map/graph` snapshot, mean over runs.",
            "",
            "| Method | runs | nodes | " + " | ".join(f"{x} nodes" for x in roles) + " | committed edges |",
            "|---|---|---|" + "---|" * len(roles) + "---|",
        ]
        for v in spec.variants:
            x = m[v.name]
            cells = [
                str(x["runs"]),
                _num(x["nodes"]),
                *[_num(x["roles"].get(role)) for role in roles],
                _num(x["committed_edges"]),
            ]
            L.append(f"| {v.name} | " + " | ".join(cells) + " |")

    if "correction" in spec.evaluations and "correction" in r["summary"]:
        c = r["summary"]["correction"]
        L += [
            "",
            "## Keyframe correction by loop closure",
            "",
            "Per keyframe, the distance between its tracking-time position and its final optimised position "
            "(`fslam.bench.harness.keyframe_correction`); max over all keyframes of all runs, keyframe-weighted "
            "mean, and the smallest / mean per-run maximum.",
            "",
            "| Method | runs | keyframes | max (mm) | mean (mm) | per-run max: min / mean (mm) | max rotation (°) "
            "| keyframes moved ≥ 5 cm |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for v in spec.variants:
            x = c[v.name]
            if not x["runs"]:
                L.append(f"| {v.name} | 0 | – | – | – | – | – | – |")
                continue
            L.append(
                f"| {v.name} | {x['runs']} | {x['keyframes']} | {_mm(x['max_mm'])} | {_mm(x['mean_mm'])} | "
                f"{_mm(x['min_run_max_mm'])} / {_mm(x['mean_run_max_mm'])} | {x['max_deg']:.2f} | "
                f"{x['moved_5cm']} |"
            )
        by = r["summary"].get("correction_by_preset", {})
        if len(by) > 1:
            L += [
                "",
                "Per preset, max / mean (mm) over its runs' keyframes:",
                "",
                "| Method | " + " | ".join(by) + " |",
                "|---|" + "---|" * len(by),
            ]
            for v in spec.variants:
                cells = [
                    "–"
                    if not by[pr][v.name]["runs"]
                    else f"{_mm(by[pr][v.name]['max_mm'])} / {_mm(by[pr][v.name]['mean_mm'])}"
                    for pr in by
                ]
                L.append(f"| {v.name} | " + " | ".join(cells) + " |")

    p = r.get("perturbation")
    if p:
        cfg = p["config"]
        L += [
            "",
            "## GT perturbation study",
            "",
            f"The ground-truth graph of each recording ({len(p['scenes'])} scenes) is the prediction (the oracle), "
            f"perturbed at levels {', '.join(f'{100 * x:g} %' for x in cfg['levels'])} of the eligible nodes (edges "
            "for reassign_edges); the perturbed sets are nested, seeded (seed "
            f"{cfg['seed']}). move: boxes shifted along an axis by {cfg['move_box_fraction']:g}× their extent"
            + (f" (or {cfg['move_m']:g} m)" if cfg["move_m"] else "")
            + " to where they overlap no GT box; relabel_synonym: a synonym from the knowledge table; "
            "relabel_unrelated: an unrelated word; drop: node and its edges removed; reassign_edges: the object "
            "end moves to the nearest other node of the same role."
            + (
                " Nodes without an edge keep an empty self-loop so that they stay in the candidate pool "
                "(the protocol scores only edge-incident predictions)."
                if cfg["attach_isolated"]
                else ""
            ),
            "",
            _encoder_line(r),
            "",
            "Recall is non-increasing with the level for every kind: "
            + ", ".join(f"{k} {'yes' if ok else '**no**'}" for k, ok in p["monotone"].items())
            + " (Edge Pred. is a conditional ratio and is not expected to fall).",
            "",
        ]
        for profile in ("openfungraph", "hhofg"):
            rows = []
            for kind, levels in p["table"].items():
                for lv, entry in levels.items():
                    rows.append(
                        (
                            kind,
                            f"{100 * float(lv):g} % ({entry['n_perturbed']}/{entry['n_eligible']})",
                            entry["profiles"].get(profile),
                        )
                    )
            agg = next((a["aggregation"] for _g, _n, a in rows if a), "")
            L += [f"### Profile `{profile}`", "", f"Aggregation: {_AGG_NAME.get(agg, agg)}.", ""]
            dks = (["3", "10"], ["5", "10"]) if profile == "openfungraph" else (["3"], ["5"])
            L += [*_graph_tables(rows, profile, "Perturbation", dks, "Level (perturbed / eligible)"), ""]
        if "perturbation.png" in r.get("plots", []):
            L += ["![GT perturbation](perturbation.png)", ""]
        if p["failed"]:
            L += ["Not studied: " + "; ".join(f"{f['sequence']} ({f['error']})" for f in p["failed"]), ""]

    if "runtime" in spec.evaluations:
        rt = r["summary"]["runtime"]
        stages = sorted(
            {st for v in spec.variants for st in rt[v.name]["ms_per_frame"]},
            key=lambda s: (
                ["track", "perceive", "lift", "map", "loop", "optimize"].index(s)
                if s in ("track", "perceive", "lift", "map", "loop", "optimize")
                else 99
            ),
        )
        L += [
            "",
            "## Runtime per module (mean ms/frame)",
            "",
            f"Wall-clock stage time from the `/<stage>/timing` channels, mean over runs, measured with {r['workers']} "
            "runs in parallel on this machine (absolute times are noisy).",
            "",
            "| Method | " + " | ".join(stages) + " | total | FPS |",
            "|---|" + "---|" * (len(stages) + 2),
        ]
        for v in spec.variants:
            t = rt[v.name]
            if not t["runs"]:
                L.append(f"| {v.name} | " + " | ".join("–" for _ in stages) + " | – | – |")
                continue
            cells = [f"{t['ms_per_frame'][st]:.1f}" if st in t["ms_per_frame"] else "–" for st in stages]
            fps = f"{t['fps']:.1f}" if t["fps"] else "–"
            L.append(f"| {v.name} | " + " | ".join(cells) + f" | {t['total_ms_per_frame']:.1f} | {fps} |")
        if "runtime.png" in r.get("plots", []):
            L += ["", "![Runtime per module](runtime.png)"]

    failed = [x for x in r["runs"] if x["status"] != "ok"]
    if failed:
        L += ["", "## Failures", "", "| sequence | variant | step | error |", "|---|---|---|---|"]
        for x in failed:
            err = str(x.get("error", "")).replace("|", "\\|").replace("\n", " ")
            L.append(f"| {x['sequence']} | {x['variant']} | {x.get('step', '')} | {err} |")
    L.append("")
    return "\n".join(L)
