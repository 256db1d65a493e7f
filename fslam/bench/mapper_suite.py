"""``fslam bench mapper``: graph quality of the functional mapper and its variants, and its speed.

Part 1, graph quality, is the suite file ``benchmarks/suites/mapper.toml`` run by the generic harness
(:mod:`fslam.bench.harness`): presets × seeds × (pose setting × mapper variant), node Recall@1/3/10 and
triplet Recall@1/5/10 in both evaluator profiles, the keyframe correction by loop closure, the final graph
size, and the stage time per frame, from which this module adds the perceive + lift + map time of each
variant (the runtime-optimised variant's speed-up).

Part 2, speed, runs in one worker process pinned to one core (``OMP_NUM_THREADS=1`` and friends, one
OpenCV thread), after part 1 so that nothing runs beside it, on a recording of the dense preset
(:attr:`SpeedConfig.recorder`, kept in the bench cache):

* lift and map time per frame (median / p95) from the ``/lift/timing`` and ``/map/timing`` channels of a
  replay from ``lift``, and the lift alone as a micro-benchmark (:func:`fslam.lift.bench.time_lift_log`);
* map time per frame against the size of the map (:func:`map_scaling`): the dense run's map at 60 % of
  the run is cut down to the few hundred nodes around the camera, copies of the whole run's final map are
  added far away (tiles on a grid, each copy with its own keyframes, nodes and edges) up to ~300 / 3,000 /
  30,000 nodes, and the next frames are mapped; ``update_frame`` + ``commit_keyframe`` and the whole
  mapper step are timed;
* a mapper-only replay (``--from map``) of the dense log in frames/s, reading and writing included.
"""

from __future__ import annotations

import concurrent.futures as cf
import copy
import dataclasses
import multiprocessing
import os
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fslam.bench.executor import ExecutorSpec
from fslam.bench.harness import (
    Progress,
    SuiteSpec,
    cached_recording,
    load_suite,
    run_benchmark,
    suite_markdown,
)
from fslam.bench.suites import BenchError, write_results

__all__ = ["QUICK_SPEED", "SpeedConfig", "map_scaling", "run", "speed_benchmarks"]

#: Thread-count variables set in the speed worker before numpy is imported.
_THREAD_ENV = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
)

#: Keyframe ids of the map copies: copy ``t`` uses ``kf + t · _KF_STRIDE``.
_KF_STRIDE = 1_000_000


def _quiet(_s: str) -> None:
    """Print nothing."""


@dataclass(frozen=True)
class SpeedConfig:
    """What part 2 (speed) measures.

    Attributes:
        recorder: The recording preset of the speed runs.
        record_sets: ``--set`` overrides of its recording (the seed, a frame limit).
        scaling_nodes: Map sizes of the scaling benchmark.
        scaling_local_nodes: Nodes of the mid-run map kept around the camera (at most the size), before
            the copies are added.
        scaling_warmup: Frames mapped untimed after the copies are added (the geometry index fills).
        scaling_frames: Frames timed per size.
        scaling_budget_s: Stop timing a size after this many seconds (at least one frame is timed).
        scaling_frame_timeout_s: Abandon a size when one frame (warm-up included) takes longer; the
            result says so and gives the timeout as a lower bound.
        scaling_spacing_m: Gap between map copies beyond the extent of the map (metres).
        lift_repeats: Passes of the lift micro-benchmark (fastest per frame).
        replay_repeats: Mapper-only replays (the fastest counts).
        subprocess: Run in a separate single-core worker process (False: in this process, for debugging).
    """

    recorder: str = "synthetic-dense"
    record_sets: tuple[str, ...] = ("run.seed=0", "source.seed=0")
    scaling_nodes: tuple[int, ...] = (300, 3000, 30000)
    scaling_local_nodes: int = 250
    scaling_warmup: int = 1
    scaling_frames: int = 20
    scaling_budget_s: float = 60.0
    scaling_frame_timeout_s: float = 60.0
    scaling_spacing_m: float = 10.0
    lift_repeats: int = 3
    replay_repeats: int = 2
    subprocess: bool = True

    def to_dict(self) -> dict[str, Any]:
        """Plain dict."""
        return {**dataclasses.asdict(self), "record_sets": list(self.record_sets)}


#: ``--quick``: the first 80 frames of the dense run, two map sizes, single passes.
QUICK_SPEED = SpeedConfig(
    record_sets=("run.seed=0", "source.seed=0", "run.max_frames=80"),
    scaling_nodes=(300, 3000),
    scaling_frames=8,
    scaling_budget_s=20.0,
    scaling_frame_timeout_s=20.0,
    lift_repeats=1,
    replay_repeats=1,
)


# -- statistics ---------------------------------------------------------------------------------------


def _stats(ms: Sequence[float]) -> dict[str, Any]:
    """Count, median, p95, mean and max of millisecond values (None when empty)."""
    a = np.asarray(ms, dtype=np.float64)
    if a.size == 0:
        return {"n": 0, "median_ms": None, "p95_ms": None, "mean_ms": None, "max_ms": None}
    return {
        "n": int(a.size),
        "median_ms": float(np.median(a)),
        "p95_ms": float(np.percentile(a, 95)),
        "mean_ms": float(a.mean()),
        "max_ms": float(a.max()),
    }


def _stage_ms(log: Any, stage: str, n_frames: int) -> tuple[list[float], list[float], float | None]:
    """Per-frame wall ms of a stage's timing channel: all frames, keyframes, and the end-of-run step."""
    topic = f"/{stage}/timing"
    if topic not in log.logical_topics():
        return [], [], None
    kf = {t.frame for t in log.read_topic("/track/result") if t.is_keyframe}
    frames, kfs, end = [], [], None
    for m in log.read_topic(topic):
        ms = m.wall_ns / 1e6
        if m.frame >= n_frames:
            end = ms
            continue
        frames.append(ms)
        if m.frame in kf:
            kfs.append(ms)
    return frames, kfs, end


# -- the map at scale ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class _MapInputs:
    """The map stage's inputs of a log, by frame."""

    frames: list[tuple[int, int]]
    track: dict[int, Any]
    observations: dict[int, Any]
    frame_results: dict[int, Any]
    poses: dict[int, Any]
    config: Any


def _map_inputs(path: Path) -> _MapInputs:
    from fslam.config import config_from_dict
    from fslam.log import open_log
    from fslam.map.config import MapConfig

    log = open_log(path)
    topics = log.logical_topics()
    missing = [t for t in ("/track/result", "/lift/observations") if t not in topics]
    if missing:
        raise BenchError(f"{path}: no {', '.join(missing)} (the mapper's inputs)")

    def by_frame(topic: str) -> dict[int, Any]:
        return {m.frame: m for m in log.read_topic(topic)} if topic in topics else {}

    track = by_frame("/track/result")
    poses: dict[int, Any] = {}
    for u in log.read_topic("/optimize/poses") if "/optimize/poses" in topics else []:
        poses[int(u.apply_at_frame)] = u
    cfg = config_from_dict(MapConfig, log.run_info.config.get("map", {}), source=f"{path} [map]")
    return _MapInputs(
        sorted((f, t.stamp_ns) for f, t in track.items()),
        track,
        by_frame("/lift/observations"),
        by_frame("/perceive/frame_result"),
        poses,
        cfg,
    )


@contextmanager
def _timed(module: Any, names: Sequence[str], sink: dict[str, float]) -> Iterator[None]:
    """Add the wall time of calls to ``module.<name>`` into ``sink[name]`` (seconds) while active."""
    saved = {n: getattr(module, n) for n in names}

    def wrap(name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                sink[name] = sink.get(name, 0.0) + time.perf_counter() - t0

        return timed

    try:
        for n, fn in saved.items():
            setattr(module, n, wrap(n, fn))
        yield
    finally:
        for n, fn in saved.items():
            setattr(module, n, fn)


class _FrameTimeoutError(Exception):
    """A mapper frame of the scaling benchmark ran past its deadline."""


@contextmanager
def _deadline(seconds: float) -> Iterator[None]:
    """Raise :class:`_FrameTimeoutError` in the block after ``seconds`` (main thread only; else no limit)."""
    import signal
    import threading

    if (
        seconds <= 0
        or threading.current_thread() is not threading.main_thread()
        or not hasattr(signal, "SIGALRM")
    ):
        yield
        return

    def fire(_sig: int, _frame: Any) -> None:
        raise _FrameTimeoutError

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _step(mapper: Any, inp: _MapInputs, frame: int, stamp_ns: int) -> Any:
    upd = inp.poses.get(frame)
    return mapper.step(
        frame,
        stamp_ns,
        inp.track[frame],
        inp.observations.get(frame),
        inp.frame_results.get(frame),
        [upd] if upd is not None else [],
    )


def _frozen_template(state: Any) -> tuple[dict[str, Any], Any, dict[int, np.ndarray], np.ndarray, np.ndarray]:
    """A frozen copy of a map's nodes, edges and keyframe poses, and the world box of its nodes."""
    nodes = copy.deepcopy(state.nodes)
    for n in nodes.values():
        for g in (n.candidate, n.provisional, n.anchor, *n.aux_anchors):
            if g is not None:
                for a in (g.points, g.centroid, g.box_min, g.box_max):
                    a.flags.writeable = False
    pts = [n.centroid_world_est for n in nodes.values() if n.centroid_world_est is not None]
    lo = np.min(pts, axis=0) if pts else np.zeros(3)
    hi = np.max(pts, axis=0) if pts else np.zeros(3)
    return nodes, copy.deepcopy(state.edges), dict(state.poses.latest), lo, hi


#: Frames before the base frame that a copy's whole history lies before (older than every recency
#: window of the mapper: the observation ring, co-visibility, recent boxes, tentative TTLs).
_COPY_HISTORY_GAP = 128


class _History:
    """Maps a template frame ``f`` in ``[0, last]`` into ``[0, end]`` monotonically (copies' history).

    The copies stand for parts of the map visited long before the base frame: their observations,
    sightings and edges must lie in the past, and outside the mapper's recency windows, as a large map's
    far-away parts do. Keeping the template's own frames would put them after the base frame.
    """

    def __init__(self, last: int, end: int) -> None:
        self.last, self.end = max(1, last), max(0, end)

    def __call__(self, f: int) -> int:
        return f if f < 0 else min(self.end, f * self.end // self.last)


def _add_copies(
    state: Any, template: tuple[Any, ...], n_nodes: int, spacing_m: float, base_frame: int = 1 << 62
) -> int:
    """Add copies of ``template`` on a grid of tiles (never at the origin) until the map has ``n_nodes``.

    Each copy ``t`` gets its own keyframes (``kf + t·_KF_STRIDE``, poses offset by the tile), node ids
    (``<id>~<t>``), world estimates, anchors (sharing the template's read-only point arrays) and the
    template's edges between its nodes, and its frame history compressed to before
    ``base_frame - _COPY_HISTORY_GAP`` (:class:`_History`). The last copy is cut to size (its edges to
    missing nodes dropped). Returns the copies added.
    """
    nodes, edges, poses, lo, hi = template
    last = max((max(n.observed_frames, default=n.last_seen_frame) for n in nodes.values()), default=0)
    hist = _History(last, base_frame - _COPY_HISTORY_GAP)
    step = float(np.max(hi[:2] - lo[:2])) + spacing_m
    per_copy = max(1, len(nodes))
    need = max(0, n_nodes - len(state.nodes))
    n_copies = -(-need // per_copy)
    side = int(np.ceil(np.sqrt(n_copies + 1)))
    tiles = [(i, j) for i in range(side + 1) for j in range(side + 1) if (i, j) != (0, 0)][:n_copies]
    ids = sorted(nodes)
    for t, (i, j) in enumerate(tiles, start=1):
        offset = np.array([i * step, j * step, 0.0])
        T_tile = np.eye(4)
        T_tile[:3, 3] = offset
        for k, T in poses.items():
            state.poses.latest[k + t * _KF_STRIDE] = T_tile @ T
            state.poses.tracking[k + t * _KF_STRIDE] = T_tile @ T
        keep = ids if len(state.nodes) + per_copy <= n_nodes else ids[: n_nodes - len(state.nodes)]
        kept = set(keep)
        for nid in keep:
            state.nodes[f"{nid}~{t}"] = _copy_node(nodes[nid], f"{nid}~{t}", t, offset, T_tile, hist)
        for table, put in ((edges.local, state.edges.local), (edges.remote, state.edges.remote)):
            for e in table.values():
                if e.src in kept and e.dst in kept:
                    c = dataclasses.replace(
                        e,
                        edge_id=f"{e.edge_id}~{t}",
                        src=f"{e.src}~{t}",
                        dst=f"{e.dst}~{t}",
                        first_seen_frame=hist(e.first_seen_frame),
                        last_seen_frame=hist(e.last_seen_frame),
                    )
                    put[c.src if table is edges.local else c.remote_key()] = c
    return len(tiles)


def _copy_node(
    n: Any, node_id: str, t: int, offset: np.ndarray, T_tile: np.ndarray, hist: _History | None = None
) -> Any:
    shared: dict[int, Any] = {}
    for g in (n.candidate, n.provisional, n.anchor, *n.aux_anchors):
        if g is not None:
            for a in (g.points, g.centroid, g.box_min, g.box_max):
                shared[id(a)] = a
    c = copy.deepcopy(n, memo=shared)
    c.node_id = node_id
    for name in ("centroid_world_est", "box_min_world_est", "box_max_world_est"):
        v = getattr(c, name)
        if v is not None:
            setattr(c, name, np.asarray(v, dtype=np.float64) + offset)
    if c.last_T_world_cam is not None:
        c.last_T_world_cam = T_tile @ c.last_T_world_cam
    for name in ("candidate", "provisional", "anchor"):
        g = getattr(c, name)
        if g is not None:
            setattr(c, name, _moved_geom(g, t))
    c.aux_anchors = [_moved_geom(g, t) for g in c.aux_anchors]
    if c.last_seen_kf >= 0:
        c.last_seen_kf += t * _KF_STRIDE
    if hist is not None:
        c.observed_frames = type(c.observed_frames)(
            sorted({hist(f) for f in c.observed_frames}), maxlen=c.observed_frames.maxlen
        )
        c.first_seen_frame = hist(c.first_seen_frame)
        c.last_seen_frame = hist(c.last_seen_frame)
        c.best_view_frame = hist(c.best_view_frame)
        for name in ("candidate", "provisional", "anchor"):
            g = getattr(c, name)
            if g is not None:
                setattr(c, name, dataclasses.replace(g, frame=hist(g.frame)))
        c.aux_anchors = [dataclasses.replace(g, frame=hist(g.frame)) for g in c.aux_anchors]
    return c


def _moved_geom(g: Any, t: int) -> Any:
    return dataclasses.replace(
        g, kf_id=g.kf_id + t * _KF_STRIDE, support_kfs=[k + t * _KF_STRIDE for k in g.support_kfs]
    )


def _time_frames(
    m: Any, inp: _MapInputs, frames: Sequence[tuple[int, int]], cfg: SpeedConfig
) -> tuple[list[float], list[float], list[int], bool]:
    """Map ``frames`` with ``m``, timing each: (update+commit ms, step ms, observations, timed out)."""
    from fslam.map import mapper as mapper_mod

    upd, step, n_obs = [], [], []
    t_start = time.perf_counter()
    try:
        for f, s in frames:
            sink: dict[str, float] = {}
            with (
                _timed(mapper_mod, ("update_frame", "commit_keyframe"), sink),
                _deadline(cfg.scaling_frame_timeout_s),
            ):
                t0 = time.perf_counter()
                _step(m, inp, f, s)
                step.append(1e3 * (time.perf_counter() - t0))
            upd.append(1e3 * sum(sink.values()))
            obs = inp.observations.get(f)
            n_obs.append(len(obs.observations) if obs is not None else 0)
            if time.perf_counter() - t_start > cfg.scaling_budget_s:
                break
    except _FrameTimeoutError:
        return upd, step, n_obs, True
    return upd, step, n_obs, False


def _keep_nearest(m: Any, frame: int, inp: _MapInputs, n_keep: int) -> None:
    """Delete every node of ``m`` but the ``n_keep`` nearest to the camera of ``frame`` (world estimates)."""
    from fslam.map.consolidation import delete_node
    from fslam.map.state import FrameRecords

    st = m.state
    if len(st.nodes) <= n_keep:
        return
    cam = np.asarray(inp.track[frame].T_world_cam, dtype=np.float64)[:3, 3]

    def dist(nid: str) -> float:
        c = st.nodes[nid].centroid_world_est
        return float("inf") if c is None else float(np.linalg.norm(np.asarray(c) - cam))

    ranked = sorted(st.nodes, key=lambda nid: (dist(nid), nid))
    rec = FrameRecords()
    for nid in ranked[n_keep:]:
        delete_node(st, nid, frame, "bench: outside the kept neighbourhood", rec)
    st.assoc_index = None  # a cache; association rebuilds it


def map_scaling(path: Path, cfg: SpeedConfig, *, say: Callable[[str], None] = _quiet) -> dict[str, Any]:
    """Map time per frame against the number of nodes.

    The log's frames are mapped once (the *run itself*: its frames ``F+1 …`` are timed as they come, as a
    reference, with ``F`` at 60 % of the run); the map after frame ``F`` is kept. For each size, that
    mid-run map (templates, posteriors and edges included) keeps only its ``scaling_local_nodes`` nodes
    nearest to the camera (the others deleted with :func:`fslam.map.consolidation.delete_node`), copies
    of the whole run's final map are added far away until the map has the size (:func:`_add_copies`),
    then after ``scaling_warmup`` untimed frames the same frames ``F+1 …`` are timed.

    Args:
        path: A log with the map stage's inputs (the dense preset).
        cfg: Sizes, frames and budget.
        say: Progress lines.

    Returns:
        ``template_nodes`` (nodes of the whole run's final map, the copied unit), ``local_frame`` (``F``),
        ``run`` (the run itself over the timed frames), and per size: nodes before and after the timed
        frames, copies, edges, observations per timed frame, ``update_commit`` and ``step`` statistics
        (ms), whether a frame timed out, and the growth factor of the medians from the smallest size.
    """
    from fslam.map.mapper import Mapper

    inp = _map_inputs(path)
    frames = inp.frames
    n_after = cfg.scaling_warmup + cfg.scaling_frames
    if len(frames) < n_after + 2:
        raise BenchError(f"{path}: too few frames for the scaling benchmark ({len(frames)})")
    split = min(int(0.6 * len(frames)), len(frames) - n_after)
    full = Mapper(inp.config)
    for f, s in frames[:split]:
        _step(full, inp, f, s)
    mid = copy.deepcopy(full)
    mid_nodes = len(full.state.nodes)
    for f, s in frames[split : split + cfg.scaling_warmup]:
        _step(full, inp, f, s)
    timed = frames[split + cfg.scaling_warmup :][: cfg.scaling_frames]
    run_nodes = len(full.state.nodes)
    upd, step, n_obs, _late = _time_frames(
        full, inp, timed, dataclasses.replace(cfg, scaling_frame_timeout_s=0)
    )
    run_row = {
        "nodes": run_nodes,
        "observations_mean": float(np.mean(n_obs)) if n_obs else None,
        "update_commit": _stats(upd),
        "step": _stats(step),
    }
    for f, s in frames[split + n_after :]:
        _step(full, inp, f, s)
    full.finish(frames[-1][0] + 1, frames[-1][1])
    template = _frozen_template(full.state)
    say(
        f"scaling: frame {frames[split - 1][0]} ({mid_nodes} nodes) is the base; template map of "
        f"{len(template[0])} nodes"
    )
    rows = []
    for size in cfg.scaling_nodes:
        m = copy.deepcopy(mid)
        _keep_nearest(m, frames[split - 1][0], inp, min(cfg.scaling_local_nodes, size))
        local = len(m.state.nodes)
        copies = _add_copies(m.state, template, size, cfg.scaling_spacing_m, frames[split - 1][0])
        before = len(m.state.nodes)
        edges = len(m.state.edges.local) + len(m.state.edges.remote)
        timed_out = False
        try:
            for f, s in frames[split : split + cfg.scaling_warmup]:
                with _deadline(cfg.scaling_frame_timeout_s):
                    _step(m, inp, f, s)
        except _FrameTimeoutError:
            timed_out = True
            upd, step, n_obs = [], [], []
        if not timed_out:
            upd, step, n_obs, timed_out = _time_frames(m, inp, timed, cfg)
        rows.append(
            {
                "target_nodes": size,
                "local_nodes": local,
                "nodes": before,
                "nodes_after": len(m.state.nodes),
                "copies": copies,
                "edges": edges,
                "observations_mean": float(np.mean(n_obs)) if n_obs else None,
                "observations_min": int(min(n_obs)) if n_obs else None,
                "timed_out": timed_out,
                "timeout_s": cfg.scaling_frame_timeout_s,
                "update_commit": _stats(upd),
                "step": _stats(step),
            }
        )
        med = rows[-1]["update_commit"]["median_ms"]
        say(
            f"scaling {before} nodes: "
            + (f"update+commit median {med:.1f} ms over {len(upd)} frames" if med is not None else "no frame")
            + (f"; a frame took over {cfg.scaling_frame_timeout_s:g} s" if timed_out else "")
        )
        del m
    base = rows[0]
    for r in rows:
        for what in ("update_commit", "step"):
            b, x = base[what]["median_ms"], r[what]["median_ms"]
            if x is None and r["timed_out"]:
                x = 1e3 * r["timeout_s"]  # a lower bound
            r[f"{what}_growth"] = x / b if b and x is not None else None
    return {
        "template_nodes": len(template[0]),
        "local_frame": frames[split - 1][0],
        "local_frame_nodes": mid_nodes,
        "frames": len(frames),
        "run": run_row,
        "sizes": rows,
    }


# -- the speed worker ---------------------------------------------------------------------------------


def _init_speed_worker() -> None:
    """One core: pin the process to one CPU and one OpenCV thread."""
    import cv2

    cv2.setNumThreads(1)
    if hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[-1]})


def _error(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _lift_map_stages(
    path: Path, target: Path, say: Callable[[str], None]
) -> tuple[dict[str, Any], dict[int, int]]:
    """Lift and map per-frame times from a replay from ``lift``; also the observations per frame."""
    from fslam.log import open_log
    from fslam.pipeline.runner import replay

    t0 = time.perf_counter()
    res = replay(path, out=target, from_stage="lift")
    wall = time.perf_counter() - t0
    log = open_log(target)
    out: dict[str, Any] = {"replay_s": wall, "replayed_frames": res.frames}
    for st in ("lift", "map"):
        frames, kfs, end = _stage_ms(log, st, res.frames)
        out[st] = {"all": _stats(frames), "keyframes": _stats(kfs), "end_of_run_ms": end}
    say(
        f"speed: map median {out['map']['all']['median_ms']:.1f} ms, p95 {out['map']['all']['p95_ms']:.1f} ms; "
        f"lift median {out['lift']['all']['median_ms']:.1f} ms"
    )
    return out, {m.frame: len(m.observations) for m in log.read_topic("/lift/observations")}


def _lift_micro(path: Path, cfg: SpeedConfig, logged: Mapping[int, int]) -> dict[str, Any]:
    """:func:`fslam.lift.bench.time_lift_log` with the stage's settings, checked against its observations."""
    from fslam.config import config_from_dict
    from fslam.lift.bench import time_lift_log
    from fslam.lift.config import LiftConfig
    from fslam.log import open_log

    rec = open_log(path)
    lift_cfg = config_from_dict(LiftConfig, rec.run_info.config.get("lift", {}), source=f"{path} [lift]")
    # time_lift_log applies the per-pointmap settings (LiftConfig.for_pointmap) as the stage does
    lt = time_lift_log(path, lift_cfg, repeats=cfg.lift_repeats)
    same = all(logged.get(int(f)) == int(n) for f, n in zip(lt.frames, lt.n_observations, strict=True))
    return {
        "matches_stage": bool(same and len(logged) == lt.frames.size),
        "repeats": cfg.lift_repeats,
        "wall": _stats(lt.wall_ms.tolist()),
        "cpu": _stats(lt.cpu_ms.tolist()),
        "keyframes": _stats(lt.wall_ms[lt.is_keyframe].tolist()),
        "detections_mean": float(lt.n_detections.mean()) if lt.frames.size else None,
        "observations_mean": float(lt.n_observations.mean()) if lt.frames.size else None,
    }


def _map_replay(path: Path, tmp: Path, cfg: SpeedConfig, say: Callable[[str], None]) -> dict[str, Any]:
    """Mapper-only replays (``from_stage="map"``), reading and writing included; the fastest counts."""
    from fslam.pipeline.runner import replay

    runs = []
    for i in range(max(1, cfg.replay_repeats)):
        target = tmp / f"map-{i}.mcap"
        t0 = time.perf_counter()
        r = replay(path, out=target, from_stage="map")
        wall = time.perf_counter() - t0
        runs.append(
            {
                "wall_s": wall,
                "frames": r.frames,
                "fps": r.frames / wall if wall > 0 else None,
                "recomputed": [st.name for st in r.stages if st.mode.value == "replayed"],
                "stage_ms_per_frame": {k: 1e3 * v / max(r.frames, 1) for k, v in r.stage_wall_s.items()},
                "size_mb": target.stat().st_size / 1e6,
            }
        )
        target.unlink()
    best = max(runs, key=lambda x: x["fps"] or 0.0)
    say(f"speed: mapper-only replay {best['fps']:.1f} frames/s")
    return {"best": best, "runs": runs}


def speed_benchmarks(path: Path, cfg: SpeedConfig, *, say: Callable[[str], None] = _quiet) -> dict[str, Any]:
    """Part 2 on one recording (see the module docstring); call it in a single-core process.

    A part that raises is reported as ``{"error": ...}`` and the others still run.
    """
    from fslam.log import open_log

    rec = open_log(path)
    n_frames = next((c.count for c in rec.channels() if c.logical_topic == "/source/frame"), 0)
    out: dict[str, Any] = {
        "frames": int(n_frames),
        "threads": {k: os.environ.get(k, "") for k in _THREAD_ENV},
        "cpus": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [],
    }
    with tempfile.TemporaryDirectory(prefix="fslam-bench-mapper-") as tmp:
        logged: dict[int, int] = {}
        try:
            out["stages"], logged = _lift_map_stages(path, Path(tmp) / "lift.mcap", say)
        except Exception as exc:
            out["stages"] = {"error": _error(exc)}
        try:
            out["lift_micro"] = _lift_micro(path, cfg, logged)
        except Exception as exc:
            out["lift_micro"] = {"error": _error(exc)}
        try:
            out["map_replay"] = _map_replay(path, Path(tmp), cfg, say)
        except Exception as exc:
            out["map_replay"] = {"error": _error(exc)}
    try:
        out["scaling"] = map_scaling(path, cfg, say=say)
    except Exception as exc:
        out["scaling"] = {"error": _error(exc)}
    for part in ("stages", "lift_micro", "map_replay", "scaling"):
        if "error" in out[part]:
            say(f"speed: {part} FAILED ({out[part]['error']})")
    return out


def _speed_job(path: str, cfg: dict[str, Any]) -> dict[str, Any]:
    """The speed worker's entry point (returns the results and its log lines)."""
    lines: list[str] = []
    scfg = SpeedConfig(
        **{**cfg, "record_sets": tuple(cfg["record_sets"]), "scaling_nodes": tuple(cfg["scaling_nodes"])}
    )
    res = speed_benchmarks(Path(path), scfg, say=lines.append)
    return {"results": res, "lines": lines}


@contextmanager
def _single_thread_env() -> Iterator[None]:
    """Thread-count variables at 1 while a worker process starts (it inherits the environment)."""
    saved = {k: os.environ.get(k) for k in _THREAD_ENV}
    try:
        for k in _THREAD_ENV:
            os.environ[k] = "1"
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _run_speed(path: Path, cfg: SpeedConfig, say: Callable[[str], None]) -> dict[str, Any]:
    """Part 2 in a fresh single-core worker process (or here, with ``cfg.subprocess`` False)."""
    if not cfg.subprocess:
        return speed_benchmarks(path, cfg, say=say)
    with _single_thread_env():  # the worker process starts at the first submit and inherits it
        pool = cf.ProcessPoolExecutor(
            max_workers=1, mp_context=multiprocessing.get_context("spawn"), initializer=_init_speed_worker
        )
        fut = pool.submit(_speed_job, str(path), cfg.to_dict())
    try:
        res = fut.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    for line in res["lines"]:
        say(line)
    return dict(res["results"])


# -- the suite ----------------------------------------------------------------------------------------


def _rt_table(spec: SuiteSpec, results: Mapping[str, Any]) -> tuple[list[dict[str, Any]], list[str]]:
    """Perceive + lift + map ms/frame per variant and its speed-up over the first variant of its group."""
    rt = results["summary"]["runtime"]
    rows: list[dict[str, Any]] = []
    first: dict[str, float] = {}
    for v in spec.variants:
        t = rt.get(v.name, {})
        per = t.get("ms_per_frame", {})
        parts = {st: per.get(st) for st in ("perceive", "lift", "map")}
        total = sum(x for x in parts.values() if x is not None) if t.get("runs") else None
        group = v.group_label()
        if total and group not in first:
            first[group] = total
        ref = first.get(group)
        rows.append(
            {
                "variant": v.name,
                "group": group,
                "runs": t.get("runs", 0),
                **{f"{k}_ms": x for k, x in parts.items()},
                "perceive_lift_map_ms": total,
                "speedup": ref / total if ref and total else None,
            }
        )
    lines = [
        "## Perceive + lift + map time per frame (the RT speed-up)",
        "",
        "Mean ms/frame of the three stages from the runs' `/<stage>/timing` channels (the runs of part 1, "
        f"{results.get('workers', '?')} worker process(es) side by side), and the speed-up over the first variant of the same pose setting (the full mapper). "
        "Every variant replays from `track`, so perception is recomputed from the recording's cassette in all "
        "of them: its column is the replayed stage's time (the cassette's responses, no live model calls).",
        "",
        "| Method | pose setting | runs | perceive | lift | map | perceive + lift + map | speed-up |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:

        def f(x: float | None) -> str:
            return "–" if x is None else f"{x:.1f}"

        sp = "–" if r["speedup"] is None else f"{r['speedup']:.2f}×"
        lines.append(
            f"| {r['variant']} | {r['group']} | {r['runs']} | {f(r['perceive_ms'])} | {f(r['lift_ms'])} | "
            f"{f(r['map_ms'])} | {f(r['perceive_lift_map_ms'])} | {sp} |"
        )
    return rows, lines


def _ms(x: float | None) -> str:
    return "–" if x is None else f"{x:.1f}"


def _target(x: float | None, limit: float) -> str:
    if x is None:
        return "–"
    return f"{x:.1f} ({'meets' if x <= limit else 'misses'} ≤ {limit:g})"


def _failed(part: Mapping[str, Any]) -> list[str]:
    return [f"Failed: `{part['error']}`.", ""]


def _stages_md(st: Mapping[str, Any], lm: Mapping[str, Any]) -> list[str]:
    if "error" in st:
        return _failed(st)
    L = [
        "| stage | frames | median ms | p95 ms | mean ms | max ms | keyframes: median ms | end of run ms |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, (t_med, t_p95) in (("map", (5.0, 20.0)), ("lift", (15.0, None))):
        s, k = st[name]["all"], st[name]["keyframes"]
        p95 = _target(s["p95_ms"], t_p95) if t_p95 else _ms(s["p95_ms"])
        L.append(
            f"| {name} | {s['n']} | {_target(s['median_ms'], t_med)} | {p95} | {_ms(s['mean_ms'])} | "
            f"{_ms(s['max_ms'])} | {_ms(k['median_ms'])} | {_ms(st[name]['end_of_run_ms'])} |"
        )
    if "error" in lm:
        return [*L, "", "Lift micro-benchmark: " + _failed(lm)[0], ""]
    w, c = lm["wall"], lm["cpu"]
    L += [
        f"| lift (micro-benchmark, wall) | {w['n']} | {_target(w['median_ms'], 15.0)} | {_ms(w['p95_ms'])} | "
        f"{_ms(w['mean_ms'])} | {_ms(w['max_ms'])} | {_ms(lm['keyframes']['median_ms'])} | – |",
        f"| lift (micro-benchmark, CPU) | {c['n']} | {_ms(c['median_ms'])} | {_ms(c['p95_ms'])} | "
        f"{_ms(c['mean_ms'])} | {_ms(c['max_ms'])} | – | – |",
        "",
        "Targets: map median ≤ 5 ms and p95 ≤ 20 ms, lift median ≤ 15 ms. Detections per frame: "
        f"{_ms(lm['detections_mean'])}, observations per frame: {_ms(lm['observations_mean'])}"
        + (
            "; the micro-benchmark produced the stage's observations on every frame."
            if lm["matches_stage"]
            else "; **the micro-benchmark's observation counts differ from the stage's** (its settings are "
            "not the stage's), so its rows do not time the stage."
        ),
        "",
    ]
    return L


def _scaling_md(sc: Mapping[str, Any], cfg: SpeedConfig) -> list[str]:
    if "error" in sc:
        return _failed(sc)
    run = sc["run"]
    L = [
        f"The `{cfg.recorder}` run is mapped up to frame {sc['local_frame']} ({sc['local_frame_nodes']} nodes, "
        f"60 % of the run). For each size, that map keeps at most its {cfg.scaling_local_nodes} nodes nearest to the "
        "camera (the others deleted, with their edges and posteriors), and copies of the whole run's final map "
        f"({sc['template_nodes']} nodes with their edges and keyframes, each copy with its own keyframe and "
        f"node ids) are added on a grid of tiles {cfg.scaling_spacing_m:g} m apart beyond the scene's extent "
        f"until the map has the size; after {cfg.scaling_warmup} untimed frame(s), up to {cfg.scaling_frames} "
        f"frames are timed within {cfg.scaling_budget_s:g} s, the same frames at every size. "
        "`update_frame + commit_keyframe` is the time in those two functions of `fslam.map.mapper`; `step` is "
        "the whole mapper step (pose updates, snapshot and signature on keyframes included). The first row is "
        "the run itself over the same frames, with its whole map.",
        "",
        "| nodes | local + copies | edges | timed frames | observations / frame | update + commit median ms "
        "| p95 ms | growth | step median ms | p95 ms | growth |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        f"| {run['nodes']:,} (the run itself) | – | – | {run['update_commit']['n']} | "
        f"{_ms(run['observations_mean'])} | {_ms(run['update_commit']['median_ms'])} | "
        f"{_ms(run['update_commit']['p95_ms'])} | – | {_ms(run['step']['median_ms'])} | "
        f"{_ms(run['step']['p95_ms'])} | – |",
    ]
    for r in sc["sizes"]:
        u, s = r["update_commit"], r["step"]
        late = r["timed_out"]
        over = f"> {1e3 * r['timeout_s']:,.0f}"

        def g(x: float | None, late: bool = late) -> str:
            return "–" if x is None else f"{'≥ ' if late else ''}{x:.1f}×"

        def t(x: float | None, late: bool = late, over: str = over) -> str:
            return over if x is None and late else _ms(x)

        obs = (
            "–"
            if r["observations_mean"] is None
            else f"{r['observations_mean']:.1f} (min {r['observations_min']})"
        )
        L.append(
            f"| {r['nodes']:,} | {r['local_nodes']} + {r['copies']} | {r['edges']:,} | {u['n']}"
            f"{' (then a frame timed out)' if late else ''} | {obs} | {t(u['median_ms'])} | {t(u['p95_ms'])} | "
            f"{g(r['update_commit_growth'])} | {t(s['median_ms'])} | {t(s['p95_ms'])} | {g(r['step_growth'])} |"
        )
    return [
        *L,
        "",
        "Growth: the median over the smallest size's median. A size whose frame (warm-up or timed) ran past "
        f"{cfg.scaling_frame_timeout_s:g} s was abandoned; its cells give that as a lower bound.",
        "",
    ]


def _map_replay_md(m: Mapping[str, Any]) -> list[str]:
    if "error" in m:
        return _failed(m)
    mr = m["best"]
    stages = ", ".join(f"{k} {v:.1f}" for k, v in mr["stage_ms_per_frame"].items())
    rest = 1e3 * mr["wall_s"] / max(mr["frames"], 1) - sum(mr["stage_ms_per_frame"].values())
    recomputed = ", ".join(mr.get("recomputed", ["map", "loop", "optimize"]))
    return [
        f'`replay(..., from_stage="map")` of the recording (`fslam replay --from map`; {recomputed} '
        f"recomputed), reading and writing included, fastest of {len(m['runs'])}: **{mr['fps']:.1f} frames/s** "
        f"({mr['frames']} frames in {mr['wall_s']:.1f} s; target ≥ 100 frames/s). Stage ms/frame: {stages}; "
        f"reading, writing and the rest {rest:.1f} ms/frame; overlay {mr['size_mb']:.1f} MB.",
        "",
    ]


def _speed_markdown(speed: Mapping[str, Any], cfg: SpeedConfig) -> list[str]:
    L = ["## Speed (one core)", ""]
    if "error" in speed:
        return [*L, *_failed(speed)]
    lm = speed["lift_micro"]
    return [
        *L,
        f"Recording `{cfg.recorder}` ({', '.join(f'`{s}`' for s in cfg.record_sets)}), {speed['frames']} "
        f"frames, in one worker process pinned to CPU {', '.join(str(c) for c in speed['cpus']) or '?'} with "
        "`OMP_NUM_THREADS=1` (and the other BLAS thread counts) and one OpenCV thread, after part 1.",
        "",
        "### Lift and map per frame",
        "",
        "From the `/lift/timing` and `/map/timing` channels of a replay from `lift` (the end-of-run step is "
        "left out and given separately), and the lift alone over the recorded inputs "
        f"(`fslam.lift.bench.time_lift_log`, fastest of {lm.get('repeats', cfg.lift_repeats)} per frame).",
        "",
        *_stages_md(speed["stages"], lm),
        "### Map time against the size of the map",
        "",
        *_scaling_md(speed["scaling"], cfg),
        "### Mapper-only replay",
        "",
        *_map_replay_md(speed["map_replay"]),
    ]


def _variants_part1_ran(spec: SuiteSpec, results: Mapping[str, Any]) -> SuiteSpec:
    """The suite without the variants that part 1's results lack (added to the suite file since part 1
    ran: they have no rows until part 1 is rerun); unchanged when the results name no variant."""
    ran = {name for sec in results.get("summary", {}).values() if isinstance(sec, dict) for name in sec}
    keep = tuple(v for v in spec.variants if v.name in ran)
    return dataclasses.replace(spec, variants=keep) if ran and keep != spec.variants else spec


def _previous_part1(out_dir: Path) -> dict[str, Any]:
    """Part 1's results from an earlier run's ``results.json`` (``--part speed``)."""
    import json

    path = out_dir / "results.json"
    try:
        payload = json.loads(path.read_text())
    except FileNotFoundError:
        raise BenchError(
            f"{path}: not found; --part speed keeps part 1 of an earlier run, so run it first"
        ) from None
    except (OSError, json.JSONDecodeError) as exc:
        raise BenchError(f"{path}: cannot read it ({exc})") from None
    res = payload.get("results") if isinstance(payload, dict) else None
    if payload.get("suite") != "mapper" or not isinstance(res, dict) or "runs" not in res:
        raise BenchError(f"{path}: not the results of fslam bench mapper (no part 1 runs)")
    return {k: v for k, v in res.items() if k not in ("speed", "perceive_lift_map", "code_part2")}


def run(
    out_dir: Path,
    *,
    quick: bool = False,
    say: Callable[[str], None] = _quiet,
    progress: Progress | None = None,
    suite: str | Path = "mapper",
    speed: SpeedConfig | None = None,
    cache_dir: Path | None = None,
    part: str = "all",
    executor: ExecutorSpec | None = None,
) -> Path:
    """``fslam bench mapper``: part 1 (the suite file) then part 2 (speed); results under ``out_dir``.

    Args:
        out_dir: Results directory (``benchmarks/results/mapper``).
        quick: The suite's ``[quick]`` subset and :data:`QUICK_SPEED`.
        say: Progress lines.
        progress: (jobs done, jobs in all, label) of part 1.
        suite: The suite file (by name or path).
        speed: Speed settings (default: :class:`SpeedConfig`, or :data:`QUICK_SPEED` with ``quick``).
        cache_dir: Bench cache (default: the harness's).
        part: ``all``; ``quality`` (part 1 alone, no speed section); or ``speed`` (part 2 alone: part 1's
            results are read back from ``out_dir/results.json`` and kept, the speed section replaced).
            Each part records the digests of the code it ran (``code_part1`` / ``code_part2``).
        executor: Where part 1's jobs run (an :class:`~fslam.bench.executor.ExecutorSpec`; default the
            local pool). Part 2 always runs in one local single-core worker process: it measures speed.
    """
    from fslam.bench.jobs import _code_digests, _default_cache_dir

    if part not in ("all", "quality", "speed"):
        raise BenchError(f"bench mapper: part {part!r} is not one of all, quality, speed")
    spec = load_suite(suite, quick=quick)
    scfg = speed if speed is not None else (QUICK_SPEED if quick else SpeedConfig())
    cache = Path(cache_dir) if cache_dir is not None else _default_cache_dir(spec)
    config = {"part": part, "quick": quick, "suite": spec.to_dict(), "speed": scfg.to_dict()}
    t0 = time.perf_counter()
    if part == "speed":
        results = _previous_part1(Path(out_dir))
        spec = _variants_part1_ran(spec, results)
    else:
        report = run_benchmark(
            spec, Path(out_dir), cache_dir=cache, say=say, progress=progress, executor=executor
        )
        results = dict(report.results)
        results["code_part1"] = _code_digests()
    rt_rows, rt_md = _rt_table(spec, results)
    results["perceive_lift_map"] = rt_rows
    if part == "quality":
        results["mapper_wall_s"] = time.perf_counter() - t0
        md = suite_markdown(spec, results).rstrip("\n").split("\n")
        md += ["", *rt_md, "", f"Part 1 took {results['wall_s']:.0f} s; part 2 (speed) was not run.", ""]
        write_results(Path(out_dir), "mapper", results, "\n".join(md), config=config)
        say(f"mapper: part 1 in {results['mapper_wall_s']:.0f} s; results in {out_dir}")
        return Path(out_dir)
    t1 = time.perf_counter()
    meta: dict[str, Any] = {}
    try:
        rec, meta = cached_recording(scfg.recorder, scfg.record_sets, cache, say=say)
        say("speed: running in one single-core worker process")
        sp = _run_speed(rec, scfg, say)
    except Exception as exc:  # a failed speed part is a result, like a failed run
        sp = {"error": _error(exc)}
        say(f"speed: FAILED ({sp['error']})")
    results["code_part2"] = _code_digests()
    results["speed"] = {
        "config": scfg.to_dict(),
        "recording": {k: meta.get(k) for k in ("key", "frames", "wall_s", "cached")},
        "wall_s": time.perf_counter() - t1,
        **sp,
    }
    results["mapper_wall_s"] = time.perf_counter() - t0
    md = suite_markdown(spec, results).rstrip("\n").split("\n")
    md += ["", *rt_md, "", *_speed_markdown(results["speed"], scfg)]
    same = results.get("code_part1") == results["code_part2"]
    md += [
        f"Part 1 took {results['wall_s']:.0f} s, part 2 {results['speed']['wall_s']:.0f} s "
        f"(the speed recording included, {'reused' if meta.get('cached') else 'made'}).",
        "",
    ]
    if not same:
        md += [
            "Part 2 ran alone (`fslam bench mapper --part speed`) on other code than part 1: the run-code "
            f"digest of part 1 is `{str(results.get('code_part1', {}).get('run', '?'))[:12]}`, of part 2 "
            f"`{results['code_part2']['run'][:12]}` (`results.json` keys `code_part1`, `code_part2`).",
            "",
        ]
    write_results(Path(out_dir), "mapper", results, "\n".join(md), config=config)
    say(f"mapper: {results['mapper_wall_s']:.0f} s; results in {out_dir}")
    return Path(out_dir)
