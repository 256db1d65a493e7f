"""Run metadata: what produced a log, from which config, and (for replays) from which parent."""

from __future__ import annotations

import enum
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from fslam.log.errors import LogError, SchemaVersionError

__all__ = [
    "END_FINISH_FRAME",
    "FORMAT_VERSION",
    "BackendKind",
    "ParentRef",
    "RunInfo",
    "StageMode",
    "StageRun",
]

#: Version of the fslam log layout (channels, metadata records). Readers refuse newer ones.
FORMAT_VERSION = 1

RUN_METADATA = "fslam.run"
END_METADATA = "fslam.end"
#: Key of the ``fslam.end`` record naming the end-of-run pseudo-frame once the stages' ``finish`` completed.
END_FINISH_FRAME = "finish_frame"
PROFILE = "fslam"


class StageMode(enum.StrEnum):
    """How a stage's outputs came into a log."""

    LIVE = "live"  # computed while recording
    REPLAYED = "replayed"  # recomputed by a replay
    FROM_LOG = "from_log"  # read from the parent log


class BackendKind(enum.StrEnum):
    """What answers a stage's back end (a tagger, an LLM, a segmenter), as the log's run info names it."""

    REAL = "real"  # a model or a service (weights, an HTTP endpoint)
    FILES = "files"  # precomputed outputs read from files
    ORACLE = "oracle"  # derived from hand-made ground truth of real data
    SIMULATED = "simulated"  # the synthetic world's ground truth through a noise model, or a knowledge table


@dataclass(frozen=True)
class StageRun:
    """One stage of the run and how its outputs were obtained.

    Attributes:
        name: Stage name.
        mode: How its outputs came into the log.
        backends: The stage's back ends and their kind when it was recorded, in the stage's order
            (``(("tagger", SIMULATED), ("LLM", REAL), ...)``); empty for stages without back ends. Logs
            written before fslam kept the kinds list only their simulated back ends.
    """

    name: str
    mode: StageMode
    backends: tuple[tuple[str, BackendKind], ...] = ()

    @property
    def simulated(self) -> tuple[str, ...]:
        """The back ends that were simulated."""
        return tuple(n for n, k in self.backends if k is BackendKind.SIMULATED)


@dataclass(frozen=True)
class ParentRef:
    """The parent of a replay.

    Attributes:
        path: Path of the parent, relative to the directory of this log when possible.
        sha256: Content hash of the parent file when the replay ran.
        from_stage: First recomputed stage.
    """

    path: str
    sha256: str
    from_stage: str


@dataclass(frozen=True)
class RunInfo:
    """The ``fslam.run`` metadata record of a log.

    Attributes:
        fslam_version: Version of fslam that wrote the log.
        created_by: ``record``, ``replay``, ``repair`` or ``bench``.
        pipeline: Pipeline name.
        config: Resolved config as a nested dict (secrets redacted).
        seed: Root seed.
        seeds: The seed each stage (and the source) derived from it.
        source: Description of the source.
        stages: Stages in order with their mode.
        schema_versions: Schema version per schema name written by this fslam.
        replay_of: Parent reference, for replays.
        overlay: The log holds only the recomputed channels; the rest is read from the parent.
        owned_topics: Logical topics this log is authoritative for (all of its stage outputs).
        format_version: Log layout version.
    """

    fslam_version: str
    created_by: str
    pipeline: str
    config: Mapping[str, Any]
    seed: int
    source: Mapping[str, Any]
    stages: tuple[StageRun, ...]
    schema_versions: Mapping[str, int]
    replay_of: ParentRef | None = None
    seeds: Mapping[str, int] = field(default_factory=dict)
    overlay: bool = False
    owned_topics: tuple[str, ...] = field(default_factory=tuple)
    format_version: int = FORMAT_VERSION

    def to_metadata(self) -> dict[str, str]:
        """The MCAP metadata record (string values; structured ones as canonical JSON)."""

        def dump(v: Any) -> str:
            return json.dumps(v, sort_keys=True, separators=(",", ":"))

        return {
            "fslam_version": self.fslam_version,
            "format_version": str(self.format_version),
            "created_by": self.created_by,
            "pipeline": self.pipeline,
            "config": dump(self.config),
            "seed": str(self.seed),
            "seeds": dump(dict(self.seeds)),
            "source": dump(self.source),
            "stages": dump(
                [
                    {
                        "name": s.name,
                        "mode": s.mode.value,
                        **({"simulated": list(s.simulated)} if s.simulated else {}),
                        **({"backends": [[n, k.value] for n, k in s.backends]} if s.backends else {}),
                    }
                    for s in self.stages
                ]
            ),
            "schema_versions": dump(dict(self.schema_versions)),
            "replay_of": dump(
                None
                if self.replay_of is None
                else {
                    "path": self.replay_of.path,
                    "sha256": self.replay_of.sha256,
                    "from_stage": self.replay_of.from_stage,
                }
            ),
            "overlay": "true" if self.overlay else "false",
            "owned_topics": dump(list(self.owned_topics)),
        }

    @staticmethod
    def from_metadata(data: Mapping[str, str], *, path: str) -> RunInfo:
        """Parse the metadata record of the log at ``path``."""
        try:
            fmt = int(data.get("format_version", "0"))
        except ValueError:
            raise LogError(
                f"{path}: run metadata has a bad format_version {data.get('format_version')!r}"
            ) from None
        if fmt > FORMAT_VERSION:
            raise SchemaVersionError(
                f"{path}: log format version {fmt} is newer than this fslam reads ({FORMAT_VERSION}); "
                "upgrade fslam"
            )
        try:
            parent = json.loads(data.get("replay_of", "null"))
            return RunInfo(
                fslam_version=data["fslam_version"],
                created_by=data.get("created_by", ""),
                pipeline=data.get("pipeline", ""),
                config=json.loads(data.get("config", "{}")),
                seed=int(data.get("seed", "0")),
                seeds={k: int(v) for k, v in json.loads(data.get("seeds", "{}")).items()},
                source=json.loads(data.get("source", "{}")),
                stages=tuple(_stage_run(s) for s in json.loads(data.get("stages", "[]"))),
                schema_versions={k: int(v) for k, v in json.loads(data.get("schema_versions", "{}")).items()},
                replay_of=None
                if parent is None
                else ParentRef(parent["path"], parent["sha256"], parent["from_stage"]),
                overlay=data.get("overlay", "false") == "true",
                owned_topics=tuple(json.loads(data.get("owned_topics", "[]"))),
                format_version=fmt,
            )
        except (KeyError, ValueError, TypeError) as exc:
            raise LogError(f"{path}: run metadata record '{RUN_METADATA}' is malformed ({exc})") from None


def _stage_run(d: Mapping[str, Any]) -> StageRun:
    if "backends" in d:
        backends = tuple((str(n), BackendKind(k)) for n, k in d["backends"])
    else:  # written before the kinds were kept: only the simulated back ends are known
        backends = tuple((str(n), BackendKind.SIMULATED) for n in d.get("simulated", ()))
    return StageRun(d["name"], StageMode(d["mode"]), backends)
