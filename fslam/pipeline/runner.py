"""The runner: record a pipeline live, or replay a log from a chosen stage.

Recording runs the source and every stage and logs all their outputs. Replaying from stage S reads
the outputs of the stages before S from the parent log and recomputes S and everything after it for
every frame from the first, so stateful stages see exactly what they saw live. The replay is written
as an overlay (the recomputed topics plus a reference to the parent with its content hash) or, with
``standalone``, as a full copy.
"""

from __future__ import annotations

import dataclasses
import os
import time
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from fslam import __version__, msgs
from fslam.config import config_to_dict, iter_settings, strip_redacted
from fslam.errors import ConfigError
from fslam.log import (
    LogWriter,
    ParentRef,
    RunInfo,
    StageMode,
    StageRun,
    file_sha256,
    open_log,
)
from fslam.log.reader import Log
from fslam.pipeline.cassette import Cassette, CassetteMode
from fslam.pipeline.config import Recipe, default_config, resolve_config, run_config_type
from fslam.pipeline.errors import PipelineError, StageError
from fslam.pipeline.registry import get_pipeline, get_source
from fslam.pipeline.stage import PipelineSpec, SourceEnv, SourceSpec, Stage, StageContext, StageEnv, StageSpec

__all__ = ["RunResult", "derive_seed", "record", "replay", "resolve_record_config", "stage_topics"]

FRAME_TOPIC = "/source/frame"
SENSOR_TOPIC = "/sensor"

Progress = Callable[[int, int | None], None]


@dataclass(frozen=True)
class RunResult:
    """What a record or replay produced.

    Attributes:
        path: The log written.
        frames: Frames processed.
        status: ``complete`` or ``stopped`` (interrupted; the log is still complete).
        stages: Stages and their modes.
        stage_wall_s: Wall-clock seconds spent in each stage's ``step``.
    """

    path: Path
    frames: int
    status: str
    stages: tuple[StageRun, ...]
    stage_wall_s: Mapping[str, float] = field(default_factory=dict)


def derive_seed(root: int, name: str) -> int:
    """A stable 32-bit seed for ``name`` derived from the root seed."""
    return int(np.random.SeedSequence([root & 0xFFFFFFFF, zlib.crc32(name.encode())]).generate_state(1)[0])


def _seeds(pipeline: PipelineSpec, root: int) -> dict[str, int]:
    return {name: derive_seed(root, name) for name in ["source", *pipeline.stage_names()]}


def stage_topics(spec: StageSpec) -> list[str]:
    """Every logical topic a stage writes: its outputs, cassette and timing."""
    return [*spec.outputs, f"/{spec.name}/cassette", f"/{spec.name}/timing"]


def _secrets_of(cfg: Any) -> list[str]:
    return [str(s.default) for s in iter_settings(cfg) if s.secret and s.default]


def _toml_ready(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _toml_ready(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, list):
        return [_toml_ready(v) for v in obj]
    return obj


class _Engine:
    """Steps the recomputed stages of one run frame by frame and writes their outputs."""

    def __init__(
        self,
        pipeline: PipelineSpec,
        cfg: Any,
        run_stages: Sequence[StageSpec],
        cassette: Cassette,
        writer: LogWriter | None,
        *,
        live: bool,
    ) -> None:
        self.pipeline = pipeline
        self.cfg = cfg
        self.specs = list(run_stages)
        self.cassette = cassette
        self.writer = writer
        self.write_timing = cfg.log.write_timing
        self.live = live
        seed = cfg.run.seed
        self.stages: list[Stage] = []
        self.rngs: list[np.random.Generator] = []
        for spec in self.specs:
            stage_seed = derive_seed(seed, spec.name)
            self.stages.append(spec.factory(getattr(cfg, spec.name), StageEnv(seed=stage_seed, live=live)))
            self.rngs.append(np.random.default_rng(stage_seed))
        consumers: dict[str, list[str]] = {}
        for spec in pipeline.stages:
            for t in spec.feedback:
                consumers.setdefault(t, []).append(spec.name)
        self.feedback_topics = set(consumers)
        self.pending: dict[int, dict[str, Any]] = {}
        self.wall_ns: dict[str, int] = {s.name: 0 for s in self.specs}

    def step(self, frame: int, stamp_ns: int, available: dict[str, Any]) -> None:
        """Run the recomputed stages on one frame; ``available`` holds the recorded inputs."""
        writer = self.writer
        if writer is None:
            raise PipelineError("the engine has no log writer")
        delivered = self.pending.pop(frame, {})
        for spec, stage, rng in zip(self.specs, self.stages, self.rngs, strict=True):
            inputs = (
                available if not spec.inputs else {t: available[t] for t in spec.inputs if t in available}
            )
            feedback = {t: delivered[t] for t in spec.feedback if t in delivered}
            ctx = StageContext(frame, stamp_ns, inputs, feedback, rng, spec.name, self.cassette)
            t0 = time.perf_counter_ns()
            out = stage.step(ctx)
            dt = time.perf_counter_ns() - t0
            self.wall_ns[spec.name] += dt
            for topic, msg in out.items():
                want = spec.outputs.get(topic)
                if want is None:
                    raise StageError(
                        f"stage '{spec.name}', frame {frame}: output topic {topic} is not declared "
                        f"(declared: {', '.join(spec.outputs)})"
                    )
                if type(msg) is not want:
                    raise StageError(
                        f"stage '{spec.name}', frame {frame}: {topic} must be {want.__name__}, "
                        f"got {type(msg).__name__}"
                    )
                if msg.frame != frame or msg.stamp_ns != stamp_ns:
                    raise StageError(
                        f"stage '{spec.name}', frame {frame}: {topic} carries frame {msg.frame} / stamp "
                        f"{msg.stamp_ns}, expected {frame} / {stamp_ns}"
                    )
                msgs.freeze_arrays(msg)  # live outputs are read-only, exactly like decoded ones
                writer.write(topic, msg, stage=spec.name)
                available[topic] = msg
                if topic in self.feedback_topics:
                    at = int(getattr(msg, "apply_at_frame", frame + 1))
                    if at <= frame:
                        raise StageError(
                            f"stage '{spec.name}', frame {frame}: {topic} applies at frame {at}, "
                            "which is not in the future"
                        )
                    self.pending.setdefault(at, {})[topic] = msg
            entries = self.cassette.take(spec.name)
            if entries:
                rec = msgs.CassetteRecord(frame, stamp_ns, spec.name, entries)
                writer.write(f"/{spec.name}/cassette", rec, stage=spec.name)
            if self.write_timing:
                timing = msgs.StageTiming(frame, stamp_ns, spec.name, dt, not self.live)
                writer.write(f"/{spec.name}/timing", timing, stage=spec.name)


def resolve_record_config(
    pipeline: PipelineSpec, source_spec: SourceSpec, recipes: Sequence[Recipe] = (), sets: Sequence[str] = ()
) -> Any:
    """The config a recording uses: defaults, the source preset's base (``expand``), recipes, ``--set``."""
    default = default_config(pipeline, source_spec)
    cfg = resolve_config(default, recipes, sets)
    if source_spec.expand is not None:
        cfg = resolve_config(
            dataclasses.replace(default, source=source_spec.expand(cfg.source)), recipes, sets
        )
    return cfg


def _config_attachment(writer: LogWriter, cfg: Any) -> None:
    text = tomli_w.dumps(_toml_ready(config_to_dict(cfg)))
    writer.add_attachment("config.toml", "application/toml", text.encode())


def record(
    *,
    pipeline_name: str,
    source_name: str,
    recipes: Sequence[Recipe] = (),
    sets: Sequence[str] = (),
    out: str | Path,
    progress: Progress | None = None,
) -> RunResult:
    """Record a run live.

    Args:
        pipeline_name: Registered pipeline name or import path.
        source_name: Registered source kind or import path.
        recipes: Presets/recipes applied in order.
        sets: ``key=value`` overrides applied last.
        out: Output log path (must not exist).
        progress: Called with (frames done, total or None).
    """
    pipeline = get_pipeline(pipeline_name)
    source_spec = get_source(source_name)
    cfg = resolve_record_config(pipeline, source_spec, recipes, sets)
    mode = cfg.cassette.mode
    mode = CassetteMode.RECORD if mode is CassetteMode.AUTO else mode
    source = source_spec.factory(cfg.source, SourceEnv(seed=derive_seed(cfg.run.seed, "source")))
    stages = tuple(
        [StageRun("source", StageMode.LIVE)] + [StageRun(s.name, StageMode.LIVE) for s in pipeline.stages]
    )
    info = RunInfo(
        fslam_version=__version__,
        created_by="record",
        pipeline=pipeline_name,
        config=config_to_dict(cfg),
        seed=cfg.run.seed,
        seeds=_seeds(pipeline, cfg.run.seed),
        source={"kind": source_name, **source.describe()},
        stages=stages,
        schema_versions={n: msgs.schema_version(c) for n, c in sorted(msgs.MESSAGE_TYPES.items())},
        owned_topics=tuple(
            [SENSOR_TOPIC, FRAME_TOPIC, *source_spec.outputs]
            + [t for s in pipeline.stages for t in stage_topics(s)]
        ),
    )
    cassette = Cassette(mode, secrets=_secrets_of(cfg))
    try:
        # Stages are built before the log is created: a back end that cannot start leaves no file.
        engine = _Engine(pipeline, cfg, pipeline.stages, cassette, None, live=True)
    except BaseException:
        close = getattr(source, "close", None)
        if close is not None:
            close()
        raise
    writer = LogWriter(out, info, cfg.log)
    engine.writer = writer
    status = "complete"
    n = 0
    try:
        _config_attachment(writer, cfg)
        for name, media_type, data in source.attachments():
            writer.add_attachment(name, media_type, data)
        total = _total(source, cfg.run.max_frames)
        last_stamp: int | None = None
        for item in source.frames():
            if cfg.run.max_frames and n >= cfg.run.max_frames:
                break
            frame_msg, extras = item if isinstance(item, tuple) else (item, {})
            if frame_msg.frame != n:
                raise PipelineError(f"source: frame {frame_msg.frame} arrived where frame {n} was expected")
            if last_stamp is not None and frame_msg.stamp_ns <= last_stamp:
                raise PipelineError(
                    f"source: frame {n} has stamp {frame_msg.stamp_ns} ns, not after the previous {last_stamp} ns"
                )
            last_stamp = frame_msg.stamp_ns
            msgs.freeze_arrays(frame_msg)
            writer.write(SENSOR_TOPIC, frame_msg, stage="source")
            available = {SENSOR_TOPIC: frame_msg}
            for topic, extra in extras.items():
                want = source_spec.outputs.get(topic)
                if want is None or type(extra) is not want or extra.frame != n:
                    raise PipelineError(
                        f"source {source_name}: frame {n} has an undeclared or wrong {topic} output"
                    )
                msgs.freeze_arrays(extra)
                writer.write(topic, extra, stage="source")
                available[topic] = extra
            engine.step(n, frame_msg.stamp_ns, available)
            # The tick goes last: a recovered tick means every message of its frame was written.
            writer.write(FRAME_TOPIC, msgs.FrameTick(n, frame_msg.stamp_ns), stage="source")
            writer.end_frame(n)
            n += 1
            if progress:
                progress(n, total)
    except KeyboardInterrupt:
        status = "stopped"
    except BaseException as exc:
        writer.close({"frames": str(n), "status": f"error: {exc}"})
        raise
    finally:
        close = getattr(source, "close", None)
        if close is not None:
            close()
    if getattr(source, "stop_reason", ""):
        status = "stopped"  # a live source ended on Ctrl-C after its last complete frame
    writer.close({"frames": str(n), "status": status})
    wall = {k: v / 1e9 for k, v in engine.wall_ns.items()}
    return RunResult(Path(out), n, status, stages, wall)


def _total(source: Any, max_frames: int) -> int | None:
    n = getattr(source, "num_frames", None)
    total = n() if callable(n) else None
    if max_frames:
        return max_frames if total is None else min(total, max_frames)
    return total


def replay(
    parent_path: str | Path,
    *,
    out: str | Path,
    recipes: Sequence[Recipe] = (),
    sets: Sequence[str] = (),
    from_stage: str | None = None,
    standalone: bool = False,
    progress: Progress | None = None,
) -> RunResult:
    """Replay a log from a stage, recomputing that stage and everything after it.

    Args:
        parent_path: The recorded (or replayed) log.
        out: Output log path (must not exist).
        recipes: Replay recipes applied in order (a ``[replay] from`` in them sets the start stage).
        sets: ``key=value`` overrides applied last.
        from_stage: First recomputed stage (default: a recipe's ``from``, else ``map`` if the pipeline
            has it, else the first stage).
        standalone: Write a full copy instead of an overlay.
        progress: Called with (frames done, total or None).
    """
    parent = open_log(parent_path)
    if parent.truncated:
        raise PipelineError(f"{parent.path}: the log is truncated; run `fslam repair` on it first")
    info = parent.run_info
    pipeline = get_pipeline(info.pipeline)
    source_spec = get_source(str(info.source.get("kind", "")))
    cls = run_config_type(pipeline, source_spec)
    base = resolve_config(
        cls(), [Recipe(f"{parent.path} (recorded config)", strip_redacted(info.config), {}, {})]
    )
    cfg = resolve_config(base, recipes, sets)
    names = pipeline.stage_names()
    if from_stage is None:
        for r in recipes:
            from_stage = r.replay.get("from", from_stage)
    if from_stage is None:
        from_stage = "map" if "map" in names else names[0]
    if from_stage not in names:
        raise ConfigError(f"--from {from_stage!r}: pipeline {info.pipeline!r} has stages {', '.join(names)}")
    start = names.index(from_stage)
    kept = pipeline.stages[:start]
    rerun = pipeline.stages[start:]
    base_d, new_d = config_to_dict(base), config_to_dict(cfg)
    for section in ["run", "source", *[s.name for s in kept]]:
        if base_d[section] != new_d[section]:
            changed = sorted(k for k in new_d[section] if base_d[section].get(k) != new_d[section].get(k))
            raise ConfigError(
                f"{section}.{changed[0] if changed else '?'} changed, but '{section}' is not recomputed when "
                f"replaying from '{from_stage}' (its outputs come from the log); replay from an earlier stage"
            )
    mode = cfg.cassette.mode
    mode = CassetteMode.REPLAY if mode is CassetteMode.AUTO else mode
    parent_file = Path(parent_path)
    out_path = Path(out)
    digest = file_sha256(parent_file)
    rel = os.path.relpath(parent_file.resolve(), out_path.resolve().parent)
    stages = tuple(
        [StageRun("source", StageMode.FROM_LOG)]
        + [StageRun(s.name, StageMode.FROM_LOG) for s in kept]
        + [StageRun(s.name, StageMode.REPLAYED) for s in rerun]
    )
    owned = tuple(t for s in rerun for t in stage_topics(s))
    run_info = RunInfo(
        fslam_version=__version__,
        created_by="replay",
        pipeline=info.pipeline,
        config=config_to_dict(cfg),
        seed=cfg.run.seed,
        seeds=_seeds(pipeline, cfg.run.seed),
        source=dict(info.source),
        stages=stages,
        schema_versions={n: msgs.schema_version(c) for n, c in sorted(msgs.MESSAGE_TYPES.items())},
        replay_of=ParentRef(rel, digest, from_stage),
        overlay=not standalone,
        owned_topics=owned,
    )
    entries = [e for s in rerun for rec in parent.read_topic(f"/{s.name}/cassette") for e in rec.entries]
    cassette = Cassette(mode, entries, secrets=_secrets_of(cfg))
    read_topics = {FRAME_TOPIC}
    kept_outputs = {SENSOR_TOPIC, *source_spec.outputs, *[t for s in kept for t in s.outputs]}
    for s in rerun:
        read_topics |= (set(s.inputs) if s.inputs else kept_outputs) & kept_outputs
    engine = _Engine(pipeline, cfg, rerun, cassette, None, live=False)
    writer = LogWriter(out_path, run_info, cfg.log)
    engine.writer = writer
    n = 0
    status = "complete"
    try:
        _config_attachment(writer, cfg)
        if standalone:
            _copy_channels(parent, writer, exclude=set(owned) | {"config.toml"})
        total = _frame_count(parent)
        for bundle in _frames(parent, read_topics):
            available = {t: m for t, m in bundle.messages.items() if t != FRAME_TOPIC}
            engine.step(bundle.frame, bundle.stamp_ns, available)
            writer.end_frame(bundle.frame)
            n += 1
            if progress:
                progress(n, total)
    except KeyboardInterrupt:
        status = "stopped"
    except BaseException as exc:
        writer.close({"frames": str(n), "status": f"error: {exc}"})
        raise
    writer.close({"frames": str(n), "status": status})
    wall = {k: v / 1e9 for k, v in engine.wall_ns.items()}
    return RunResult(out_path, n, status, stages, wall)


def _frames(parent: Log, topics: set[str]) -> Iterator[Any]:
    for bundle in parent.iter_frames(sorted(topics)):
        if FRAME_TOPIC not in bundle.messages:
            raise PipelineError(f"{parent.path}: frame {bundle.frame} has no {FRAME_TOPIC} tick")
        yield bundle


def _frame_count(log: Log) -> int | None:
    for c in log.channels():
        if c.topic == FRAME_TOPIC:
            return c.count
    return None


def _copy_channels(parent: Log, writer: LogWriter, *, exclude: set[str]) -> None:
    """Copy every channel of the resolved parent that the replay does not recompute, byte for byte."""
    defs = {c.topic: c.to_def() for c in parent.channels() if c.logical_topic not in exclude}
    for m in parent.iter_raw(defs):
        writer.write_raw(defs[m.topic], m.log_time, m.sequence, m.data)
    for a in parent.attachments().values():
        if a.name not in exclude:
            writer.add_attachment(a.name, a.media_type, a.data, log_time=a.log_time)
