"""The stage protocol's declared optional methods and the run status enum."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from fslam import msgs
from fslam.config import setting
from fslam.log import open_log
from fslam.pipeline import (
    PipelineSpec,
    RunStatus,
    Stage,
    StageContext,
    StageEnv,
    StageError,
    StageSpec,
    record,
)

SOURCE_SETS = ["source.frames=6", "source.width=32", "source.height=24"]


@dataclass(frozen=True)
class TickConfig:
    """tick."""

    finish_empty: bool = setting(False, "Override finish with one that returns no outputs.")


def _tags(ctx: StageContext) -> msgs.Tags:
    return msgs.Tags(ctx.frame, ctx.stamp_ns, ("tick",), (float(ctx.frame),), "tick")


class Inherits(Stage):
    """Derives from Stage and keeps the default finish (no end-of-run step)."""

    def __init__(self, cfg: TickConfig, env: StageEnv) -> None:
        self.cfg = cfg

    def step(self, ctx: StageContext) -> Mapping[str, Any]:
        return {"/tick/tags": _tags(ctx)}


class EmptyFinish(Inherits):
    def finish(self, ctx: StageContext) -> Mapping[str, Any]:
        return {}


class Structural:
    """Implements the whole protocol without deriving from it."""

    def __init__(self, cfg: TickConfig, env: StageEnv) -> None:
        pass

    def step(self, ctx: StageContext) -> Mapping[str, Any]:
        return {"/tick/tags": _tags(ctx)}

    def finish(self, ctx: StageContext) -> Mapping[str, Any]:
        return {"/tick/tags": _tags(ctx)}


class StepOnly:
    """Neither derives from Stage nor implements finish."""

    def __init__(self, cfg: TickConfig, env: StageEnv) -> None:
        pass

    def step(self, ctx: StageContext) -> Mapping[str, Any]:
        return {}


def _pipeline(name: str, factory: Any) -> PipelineSpec:
    spec = StageSpec("tick", TickConfig, {"/tick/tags": msgs.Tags}, factory, inputs=("/sensor",))
    return PipelineSpec(name=f"tests.pipeline.test_stage_protocol:{name}", stages=(spec,))


INHERITS = _pipeline("INHERITS", Inherits)
EMPTY_FINISH = _pipeline("EMPTY_FINISH", EmptyFinish)
STRUCTURAL = _pipeline("STRUCTURAL", Structural)
STEP_ONLY = _pipeline("STEP_ONLY", StepOnly)


def _frames(log_path: Path, topic: str) -> list[int]:
    return [m.frame for m in open_log(log_path).read_topic(topic)]


def test_the_default_finish_writes_nothing_and_an_override_runs(tmp_path: Path) -> None:
    plain = tmp_path / "plain.mcap"
    res = record(pipeline_name=INHERITS.name, source_name="builtin", sets=SOURCE_SETS, out=plain)
    assert _frames(plain, "/tick/timing") == [0, 1, 2, 3, 4, 5]  # no record at the pseudo-frame 6
    assert res.status is RunStatus.COMPLETE
    empty = tmp_path / "empty.mcap"
    record(pipeline_name=EMPTY_FINISH.name, source_name="builtin", sets=SOURCE_SETS, out=empty)
    assert _frames(empty, "/tick/timing") == [0, 1, 2, 3, 4, 5, 6]  # an empty finish still ran
    assert _frames(empty, "/tick/tags") == [0, 1, 2, 3, 4, 5]
    structural = tmp_path / "structural.mcap"
    record(pipeline_name=STRUCTURAL.name, source_name="builtin", sets=SOURCE_SETS, out=structural)
    assert _frames(structural, "/tick/tags") == [0, 1, 2, 3, 4, 5, 6]


def test_a_stage_outside_the_protocol_is_refused_before_a_log_exists(tmp_path: Path) -> None:
    out = tmp_path / "step-only.mcap"
    with pytest.raises(StageError, match=r"stage 'tick': StepOnly does not implement the Stage protocol"):
        record(pipeline_name=STEP_ONLY.name, source_name="builtin", sets=SOURCE_SETS, out=out)
    assert not out.exists()


def test_run_status_is_an_enum_with_the_logged_strings(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    res = record(pipeline_name=INHERITS.name, source_name="builtin", sets=SOURCE_SETS, out=out)
    assert isinstance(res.status, RunStatus)
    assert open_log(out).files[0].end["status"] == "complete"
    assert json.dumps({"status": res.status}) == '{"status": "complete"}'
    assert f"{RunStatus.STOPPED}" == "stopped"
