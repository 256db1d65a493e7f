"""The runner: record a pipeline live, or replay a log from a chosen stage.

Recording runs the source and every stage and logs all their outputs. Replaying from stage S reads
the outputs of the stages before S from the parent log and recomputes S and everything after it for
every frame from the first, so stateful stages see exactly what they saw live. The replay is written
as an overlay (the recomputed topics plus a reference to the parent with its content hash) or, with
``standalone``, as a full copy.

After the last frame both call the optional ``finish`` of every recomputed stage (the end-of-run
pseudo-frame, see :class:`~fslam.pipeline.stage.Stage`). Its outputs are written with frame = the
number of frames and the last frame's stamp, and without a ``/source/frame`` tick; the ``fslam.end``
record names the pseudo-frame (``finish_frame``) once it completed. A replay hands the parent's
tick-less bundle of that frame (the finish outputs of the stages it does not recompute) to the
recomputed stages' ``finish`` as ``ctx.inputs``.
"""

from __future__ import annotations

import dataclasses
import enum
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
from fslam.errors import ConfigError, FslamError
from fslam.log import (
    LogWriter,
    ParentRef,
    RunInfo,
    StageMode,
    StageRun,
    file_sha256,
    open_log,
)
from fslam.log.damage import DAMAGE_METADATA, DamagedChunk, DamagedChunkError, DamageRecord, merge_chunks
from fslam.log.reader import FrameBundle, Log, OnDamaged
from fslam.log.runinfo import END_FINISH_FRAME
from fslam.pipeline.cassette import Cassette, CassetteMode
from fslam.pipeline.config import Recipe, default_config, resolve_config, run_config_type
from fslam.pipeline.errors import PipelineError, StageError
from fslam.pipeline.registry import get_pipeline, get_source
from fslam.pipeline.stage import (
    ClosingSource,
    CountedSource,
    PipelineSpec,
    ScheduledFeedback,
    SourceEnv,
    SourceSpec,
    Stage,
    StageContext,
    StageEnv,
    StageSpec,
    StoppingSource,
)

__all__ = [
    "RunResult",
    "RunStatus",
    "derive_seed",
    "record",
    "replay",
    "resolve_record_config",
    "stage_topics",
]

FRAME_TOPIC = "/source/frame"
SENSOR_TOPIC = "/sensor"

Progress = Callable[[int, int | None], None]


class RunStatus(enum.StrEnum):
    """How a record or replay ended (also the ``status`` of the log's ``fslam.end`` record)."""

    COMPLETE = "complete"
    STOPPED = "stopped"  # interrupted (Ctrl-C, or a live source that stopped early); the log is complete


@dataclass(frozen=True)
class RunResult:
    """What a record or replay produced.

    Attributes:
        path: The log written.
        frames: Frames processed.
        status: :attr:`RunStatus.COMPLETE` or :attr:`RunStatus.STOPPED` (interrupted; the log is still
            complete).
        stages: Stages and their modes.
        stage_wall_s: Wall-clock seconds spent in each stage's ``step``.
    """

    path: Path
    frames: int
    status: RunStatus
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


def _apply_frame(msg: Any, frame: int) -> int:
    """The frame a feedback message produced at ``frame`` applies at (its own, else the next frame)."""
    return int(msg.apply_at_frame) if isinstance(msg, ScheduledFeedback) else frame + 1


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
            stage = spec.factory(getattr(cfg, spec.name), StageEnv(seed=stage_seed, live=live))
            if not isinstance(stage, Stage):
                raise StageError(
                    f"stage '{spec.name}': {type(stage).__name__} does not implement the Stage protocol (step, "
                    "finish); derive it from fslam.pipeline.Stage to inherit the default finish"
                )
            self.stages.append(stage)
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
        delivered: dict[str, Any] = {}
        for at in sorted(a for a in self.pending if a <= frame):  # earlier than `frame`: skipped frames
            delivered.update(self.pending.pop(at))
        for spec, stage, rng in zip(self.specs, self.stages, self.rngs, strict=True):
            self._run(spec, stage.step, rng, frame, stamp_ns, available, delivered)

    def schedule(self, frame: int, messages: Mapping[str, Any]) -> None:
        """Schedule feedback a stage kept from the log recorded at ``frame`` (its recorded apply frame)."""
        for topic, msg in messages.items():
            self.pending.setdefault(_apply_frame(msg, frame), {})[topic] = msg

    def finish(self, frame_count: int, stamp_ns: int, available: dict[str, Any]) -> None:
        """The end-of-run step: ``finish`` of every recomputed stage that has one, in pipeline order.

        Args:
            frame_count: Frames processed; the pseudo-frame's index.
            stamp_ns: Stamp of the last frame.
            available: Finish outputs of the stages that are not recomputed (from the parent log).
        """
        delivered = self._pending_at_end(frame_count)
        for spec, stage, rng in zip(self.specs, self.stages, self.rngs, strict=True):
            self._run(spec, stage.finish, rng, frame_count, stamp_ns, available, delivered, end_of_run=True)

    def _pending_at_end(self, frame_count: int) -> dict[str, Any]:
        """Feedback that applies at or after the end, one per topic: the greatest apply frame wins.

        Among messages with the same apply frame the last produced one is kept already (``pending``
        holds one message per apply frame and topic, later ones replacing earlier ones).
        """
        out: dict[str, Any] = {}
        for at in sorted(self.pending):
            if at >= frame_count:
                out.update(self.pending[at])
        self.pending.clear()
        return out

    def _run(
        self,
        spec: StageSpec,
        fn: Callable[[StageContext], Mapping[str, Any] | None],
        rng: np.random.Generator,
        frame: int,
        stamp_ns: int,
        available: dict[str, Any],
        delivered: Mapping[str, Any],
        *,
        end_of_run: bool = False,
    ) -> None:
        """Call ``step`` or ``finish`` of one stage, check its outputs, and write them.

        A ``finish`` that returns None (the default: no end-of-run step) writes nothing.
        """
        writer = self.writer
        if writer is None:
            raise PipelineError("the engine has no log writer")
        inputs = available if not spec.inputs else {t: available[t] for t in spec.inputs if t in available}
        feedback = {t: delivered[t] for t in spec.feedback if t in delivered}
        ctx = StageContext(frame, stamp_ns, inputs, feedback, rng, spec.name, self.cassette)
        t0 = time.perf_counter_ns()
        out = fn(ctx)
        dt = time.perf_counter_ns() - t0
        where = f"stage '{spec.name}', frame {frame}" + (" (end of run)" if end_of_run else "")
        if out is None:
            if not end_of_run:
                raise StageError(f"{where}: step returned None, not a mapping of output messages")
            return
        self.wall_ns[spec.name] += dt
        for topic, msg in out.items():
            want = spec.outputs.get(topic)
            if want is None:
                raise StageError(
                    f"{where}: output topic {topic} is not declared (declared: {', '.join(spec.outputs)})"
                )
            if type(msg) is not want:
                raise StageError(f"{where}: {topic} must be {want.__name__}, got {type(msg).__name__}")
            if msg.frame != frame or msg.stamp_ns != stamp_ns:
                raise StageError(
                    f"{where}: {topic} carries frame {msg.frame} / stamp "
                    f"{msg.stamp_ns}, expected {frame} / {stamp_ns}"
                )
            msgs.freeze_arrays(msg)  # live outputs are read-only, exactly like decoded ones
            writer.write(topic, msg, stage=spec.name)
            available[topic] = msg
            if topic in self.feedback_topics:
                at = _apply_frame(msg, frame)
                if at <= frame:
                    raise StageError(f"{where}: {topic} applies at frame {at}, which is not in the future")
                self.pending.setdefault(at, {})[topic] = msg
        entries = self.cassette.take(spec.name, out)  # a response the stage outputs as is is stored once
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
    """Record a run live: every frame, then the stages' end-of-run step (``finish``).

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
        [StageRun("source", StageMode.LIVE)]
        + [StageRun(s.name, StageMode.LIVE, s.backends(getattr(cfg, s.name))) for s in pipeline.stages]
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
        _check_depth(pipeline, cfg, source_name, info.source)
        engine = _Engine(pipeline, cfg, pipeline.stages, cassette, None, live=True)
    except BaseException:
        if isinstance(source, ClosingSource):
            source.close()
        raise
    writer = LogWriter(out, info, cfg.log)
    engine.writer = writer
    status = RunStatus.COMPLETE
    n = 0
    end: dict[str, str] = {}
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
        if last_stamp is not None:
            engine.finish(n, last_stamp, {})
            end[END_FINISH_FRAME] = str(n)
    except KeyboardInterrupt:
        status = RunStatus.STOPPED
    except BaseException as exc:
        writer.close({"frames": str(n), "status": f"error: {exc}"})
        raise
    finally:
        if isinstance(source, ClosingSource):
            source.close()
    if isinstance(source, StoppingSource) and source.stop_reason:
        status = RunStatus.STOPPED  # a live source ended on Ctrl-C after its last complete frame
    writer.close({"frames": str(n), "status": status.value, **end})
    wall = {k: v / 1e9 for k, v in engine.wall_ns.items()}
    return RunResult(Path(out), n, status, stages, wall)


def _check_depth(pipeline: PipelineSpec, cfg: Any, source_name: str, described: Mapping[str, Any]) -> None:
    """Refuse an RGB-only source for the RGB-D tracker before a log is created, naming what works."""
    if described.get("has_depth") is not False or "track" not in pipeline.stage_names():
        return
    if str(cfg.track.backbone) != "rgbd":
        return
    path = described.get("path")
    what = f"{source_name}:{path}" if path else source_name
    if described.get("frames_with_gt"):
        hint = "record it with --set track.backbone=ground_truth (the source has ground-truth poses)"
    else:
        hint = (
            "the source has no ground-truth poses either, and an RGB-only backbone is not implemented in "
            "this build; record a source with depth (tum:<folder>, fungraph3d:<folder>, scenefun3d:<folder>, "
            "images:<folder> with source.reader.depth_dir) or a synthetic preset"
        )
    raise PipelineError(f"source {what} has no depth, but track.backbone = rgbd needs it; {hint}")


def _total(source: Any, max_frames: int) -> int | None:
    total = source.num_frames() if isinstance(source, CountedSource) else None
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
    skip_damaged: bool = False,
    recompute_all: bool = False,
    progress: Progress | None = None,
) -> RunResult:
    """Replay a log from a stage, recomputing that stage and every later stage whose inputs change.

    A stage after the start stage is re-run when its config section differs from the parent's, or
    when a topic it reads (:meth:`StageSpec.read_topics` under the new config) or a feedback topic it
    consumes is written by a re-run stage; otherwise its recorded outputs are what it would compute
    (same inputs and config, same bytes), so they stay the parent's and its feedback is delivered
    from the parent's messages at their recorded apply frames. ``recompute_all`` re-runs every later
    stage anyway.

    Every frame is replayed, then the recomputed stages' ``finish``, which sees the parent's end-of-run
    outputs of the stages that are not recomputed.

    A damaged chunk the replay needs raises :class:`~fslam.log.DamagedChunkError` (naming the file,
    offset, channels and frames); the output is then removed, so the same ``-o`` can be used again.
    With ``skip_damaged`` the replay skips every frame whose stamp a damaged chunk of its inputs
    covers (the recomputed stages do not run on it, and no outputs are written for it; the end-of-run
    step is skipped when the last frame is), and records the chunks and frames in a ``fslam.damage``
    metadata record of the output (docs/replay.md).

    Args:
        parent_path: The recorded (or replayed) log.
        out: Output log path (must not exist).
        recipes: Replay recipes applied in order (a ``[replay] from`` in them sets the start stage).
        sets: ``key=value`` overrides applied last.
        from_stage: First recomputed stage (default: a recipe's ``from``, else ``map`` if the pipeline
            has it, else the first stage).
        standalone: Write a full copy instead of an overlay.
        recompute_all: Re-run every stage from the start stage on, changed inputs or not.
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
    before = pipeline.stages[:start]
    base_d, new_d = config_to_dict(base), config_to_dict(cfg)
    rerun = _stages_to_rerun(pipeline, cfg, start, base_d, new_d, recompute_all=recompute_all)
    kept = [s for s in pipeline.stages if s not in rerun]
    for section in ["run", "source", *[s.name for s in before]]:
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
    recorded = {s.name: s.backends for s in info.stages}
    stages = tuple(
        [StageRun("source", StageMode.FROM_LOG)]
        + [
            StageRun(s.name, StageMode.REPLAYED, s.backends(getattr(cfg, s.name)))
            if s in rerun
            else StageRun(s.name, StageMode.FROM_LOG, recorded.get(s.name, ()))
            for s in pipeline.stages
        ]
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
    found: list[DamagedChunk] = []
    on_damaged = found.append if skip_damaged else None
    with_tape = [s for s in rerun if f"/{s.name}/cassette" in parent.logical_topics()]
    tape = _CassetteTape(
        parent,
        [f"/{s.name}/cassette" for s in rerun],
        found if skip_damaged else None,
        referents=[t for s in with_tape for t in s.outputs],
    )
    cassette = Cassette(mode, secrets=_secrets_of(cfg), census=tape.census)
    tape.cassette = cassette
    read_topics = {FRAME_TOPIC}
    order = {s.name: i for i, s in enumerate(pipeline.stages)}
    for s in rerun:  # what each re-run stage reads of the log: outputs of the source and earlier kept stages
        earlier = {SENSOR_TOPIC, *source_spec.outputs}
        earlier |= {t for k in kept if order[k.name] < order[s.name] for t in k.outputs}
        read_topics |= (set(s.inputs) if s.inputs else earlier) & earlier
    # feedback from stages kept from the log (map's pose updates when optimize is not re-run)
    kept_feedback = {t for s in rerun for t in s.feedback} & {t for k in kept for t in k.outputs}
    read_topics |= kept_feedback
    if not skip_damaged:
        lost = parent.lost(p for lt in read_topics for p in _physical(parent, lt))
        if lost:
            raise DamagedChunkError(lost[0], _lost_hint(parent))
    engine = _Engine(pipeline, cfg, rerun, cassette, None, live=False)
    writer = LogWriter(out_path, run_info, cfg.log)
    engine.writer = writer
    n = 0
    status = RunStatus.COMPLETE
    end: dict[str, str] = {}
    done: list[int] = []
    passed: list[int] = []  # frames skipped so far for damage
    try:
        _config_attachment(writer, cfg)
        if standalone:
            _copy_channels(parent, writer, exclude=set(owned) | {"config.toml"}, on_damaged=on_damaged)
        total = _frame_count(parent)
        last_stamp: int | None = None
        finish_inputs: dict[str, Any] = {}
        finish_damaged = False
        for bundle in _frames(parent, read_topics, total, on_damaged):
            tape.advance(bundle.frame)
            # the frames of a lost cassette record are skipped too
            damaged = bundle.damaged or any(d.covers(bundle.stamp_ns) for d in tape.damage)
            available = {t: m for t, m in bundle.messages.items() if t != FRAME_TOPIC}
            if FRAME_TOPIC not in bundle.messages and not damaged:  # the parent's end-of-run step
                finish_inputs = available
                continue
            if damaged:  # --skip-damaged: the frame's inputs may be incomplete; it is not replayed
                finish_damaged = finish_damaged or bundle.frame == total
                passed.append(bundle.frame)
                continue
            recorded_feedback = {t: available.pop(t) for t in kept_feedback if t in available}
            engine.step(bundle.frame, bundle.stamp_ns, available)
            engine.schedule(bundle.frame, recorded_feedback)
            writer.end_frame(bundle.frame)
            done.append(bundle.frame)
            last_stamp = bundle.stamp_ns
            n += 1
            if progress:
                progress(n, total)
        if skip_damaged:
            skipped = sorted(set(range(total or 0)) - set(done))
            finish_damaged = finish_damaged or (total is not None and total - 1 in skipped)
            chunks = merge_chunks(
                [found, parent.lost(p for lt in read_topics for p in _physical(parent, lt))]
            )
            if chunks or skipped:
                record_ = DamageRecord("replay", chunks, tuple(skipped), finish_skipped=finish_damaged)
                writer.add_metadata(DAMAGE_METADATA, record_.to_metadata())
                end["skipped_frames"] = str(len(skipped))
        else:
            finish_damaged = False
        if last_stamp is not None and not finish_damaged:
            tape.advance(total if skip_damaged and total is not None else n)
            engine.finish(total if skip_damaged and total is not None else n, last_stamp, finish_inputs)
            end[END_FINISH_FRAME] = str(total if skip_damaged and total is not None else n)
    except KeyboardInterrupt:
        status = RunStatus.STOPPED
    except DamagedChunkError as exc:
        writer.close({"frames": str(n), "status": f"error: {exc}"})
        out_path.unlink(missing_ok=True)  # our own partial output: leave -o free for a rerun
        raise DamagedChunkError(exc.chunk, "replay with --skip-damaged to skip the frames it holds") from None
    except FslamError as exc:
        writer.close({"frames": str(n), "status": f"error: {exc}"})
        if not passed:
            raise
        out_path.unlink(missing_ok=True)
        raise PipelineError(
            f"{exc} (after --skip-damaged skipped frames {', '.join(map(str, passed))}: outputs of the stages "
            f"kept from {parent.path} may refer to them; replay from an earlier stage, e.g. --from "
            f"{names[0]})"
        ) from None
    except BaseException as exc:
        writer.close({"frames": str(n), "status": f"error: {exc}"})
        raise
    writer.close({"frames": str(len(done)) if skip_damaged else str(n), "status": status.value, **end})
    wall = {k: v / 1e9 for k, v in engine.wall_ns.items()}
    return RunResult(out_path, n, status, stages, wall)


def _stages_to_rerun(
    pipeline: PipelineSpec,
    cfg: Any,
    start: int,
    base_d: Mapping[str, Any],
    new_d: Mapping[str, Any],
    *,
    recompute_all: bool,
) -> list[StageSpec]:
    """The start stage and every later stage whose config, read inputs or feedback change (a fixpoint)."""
    later = pipeline.stages[start:]
    if recompute_all:
        return list(later)
    rerun = [later[0]]
    changed = True
    while changed:
        changed = False
        written = {t for s in rerun for t in s.outputs}
        for s in later[1:]:
            if s in rerun:
                continue
            reads = set(s.read_topics(getattr(cfg, s.name))) | set(s.feedback)
            if base_d.get(s.name) != new_d.get(s.name) or reads & written or not s.inputs:
                rerun.append(s)
                changed = True
    return sorted(rerun, key=pipeline.stages.index)


#: Frames of cassette records a streaming replay loads ahead of the frame it steps, and how long an
#: entry no call has used is kept after the frame it was recorded at (docs/replay.md, "Cassette").
CASSETTE_AHEAD_FRAMES = 8
CASSETTE_BEHIND_FRAMES = 64


class _CassetteTape:
    """The parent's ``/<stage>/cassette`` records of the recomputed stages, read in step with the frames.

    Entries are recorded at the frame whose call used them, so a replay that asks what the recording
    asked finds each entry at its own frame; the tape loads records up to
    :data:`CASSETTE_AHEAD_FRAMES` ahead of the frame being stepped into the cassette and makes it
    forget unused ones :data:`CASSETTE_BEHIND_FRAMES` after their frame, so memory does not grow with
    the length of the log. Reading ahead also reports a damaged cassette chunk (with ``found``, a
    ``--skip-damaged`` list) before the frames it covers are stepped.
    """

    def __init__(
        self,
        parent: Log,
        topics: Sequence[str],
        found: list[DamagedChunk] | None,
        referents: Sequence[str] = (),
    ) -> None:
        self.parent = parent
        self.topics = list(topics)
        self.damage: list[DamagedChunk] = []
        self.cassette: Cassette | None = None
        self._found = found
        # the outputs cassette entries may reference (Cassette.load resolves them from the same frame)
        read = [*self.topics, *(t for t in referents if t not in self.topics)]
        self._bundles = parent.iter_frames(read, on_damaged=self._seen if found is not None else None)
        self._next: FrameBundle | None = None
        self._done = False

    def _seen(self, chunk: DamagedChunk) -> None:
        self.damage.append(chunk)
        if self._found is not None:
            self._found.append(chunk)

    def advance(self, frame: int) -> None:
        """Load the records of frames up to ``frame`` + the look-ahead; forget those far behind ``frame``."""
        cassette = self.cassette
        if cassette is None:
            raise PipelineError("the cassette tape has no cassette")
        cassette.forget_before(frame - CASSETTE_BEHIND_FRAMES)
        limit = frame + CASSETTE_AHEAD_FRAMES
        while not self._done:
            if self._next is None:
                self._next = next(self._bundles, None)
                if self._next is None:
                    self._done = True
                    break
            if self._next.frame > limit:
                break
            bundle, self._next = self._next, None
            for topic in self.topics:
                rec = bundle.messages.get(topic)
                if rec is not None:
                    cassette.load(bundle.frame, rec.entries, bundle.messages, damaged=bundle.damaged)

    def census(self, key: str) -> dict[int, int]:
        """``{occurrence: frame}`` of every entry of ``key`` in the log (a full streaming pass; for misses)."""
        out: dict[int, int] = {}
        for bundle in self.parent.iter_frames(self.topics, on_damaged=lambda _chunk: None):
            for rec in bundle.messages.values():
                for e in rec.entries:
                    if e.key == key:
                        out.setdefault(e.occurrence, bundle.frame)
        return out


def _physical(log: Log, logical: str) -> list[str]:
    return log.codec(logical).primary_topics() if logical in log.logical_topics() else []


def _lost_hint(parent: Log) -> str:
    by = [f"{lf.path} ({r.by})" for lf in parent.files for r in lf.damage_records]
    return f"{', '.join(by)} was written without it; replay with --skip-damaged to skip the frames it held"


def _frames(
    parent: Log, topics: set[str], total: int | None, on_damaged: OnDamaged | None = None
) -> Iterator[FrameBundle]:
    """The parent's frame bundles; a tick-less one is only allowed as the end-of-run step.

    The end-of-run step is the bundle of frame ``total`` (the number of ticks), and only when a file
    of the parent chain records that its end-of-run step ran at that frame (``fslam.end``
    ``finish_frame``), which tells it apart from a frame cut short by an interrupted recording.
    Bundles marked ``damaged`` (only with ``on_damaged``) are passed on unchecked.
    """
    finished = {lf.end.get(END_FINISH_FRAME) for lf in parent.files}
    for bundle in parent.iter_frames(sorted(topics), on_damaged=on_damaged):
        if FRAME_TOPIC in bundle.messages or bundle.damaged:
            yield bundle
            continue
        if total is not None and bundle.frame == total and str(total) in finished:
            yield bundle
            continue
        if total is None:
            what = f"(the log has no {FRAME_TOPIC} channel)"
        elif bundle.frame == total:
            what = "and the log records no end-of-run step at that frame (a recording cut short?)"
        else:
            what = f"and is not the end-of-run step (frame {total})"
        raise PipelineError(f"{parent.path}: frame {bundle.frame} has no {FRAME_TOPIC} tick {what}")


def _frame_count(log: Log) -> int | None:
    for c in log.channels():
        if c.topic == FRAME_TOPIC:
            return c.count
    return None


def _copy_channels(
    parent: Log, writer: LogWriter, *, exclude: set[str], on_damaged: OnDamaged | None = None
) -> None:
    """Copy every channel of the resolved parent that the replay does not recompute, byte for byte."""
    defs = {c.topic: c.to_def() for c in parent.channels() if c.logical_topic not in exclude}
    for m in parent.iter_raw(defs, on_damaged=on_damaged):
        writer.write_raw(defs[m.topic], m.log_time, m.sequence, m.data)
    for a in parent.attachments().values():
        if a.name not in exclude:
            writer.add_attachment(a.name, a.media_type, a.data, log_time=a.log_time)
