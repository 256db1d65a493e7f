"""The Stage and Source protocols and the specs that describe them to the runner.

A stage is a small object with explicit state and a ``step`` that maps this frame's input messages to
output messages. It reads no clock and no global state; its only randomness is the generator the
runner seeds for it from the config, and its only external calls go through the cassette.

A stage may also override ``finish``, the end-of-run step (a pseudo-frame after the last frame; see
:class:`Stage`). A source's optional capabilities (a frame count, ``close``, a ``stop_reason``) are declared
as the protocols :class:`CountedSource`, :class:`ClosingSource` and :class:`StoppingSource`: sources live
in ``fslam.sources``, which does not import the pipeline and so cannot derive from a base class here.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from fslam.log.runinfo import BackendKind
from fslam.msgs import Frame
from fslam.pipeline.cassette import Cassette, CassetteResponse
from fslam.pipeline.errors import StageError

__all__ = [
    "ClosingSource",
    "CountedSource",
    "FinishingStage",
    "PipelineSpec",
    "ScheduledFeedback",
    "Source",
    "SourceEnv",
    "SourceSpec",
    "Stage",
    "StageContext",
    "StageEnv",
    "StageSpec",
    "StoppingSource",
]


@dataclass
class StageContext:
    """What a stage sees for one frame (or for the end-of-run step).

    Attributes:
        frame: Frame index; in ``finish`` the number of frames (one past the last frame index).
        stamp_ns: Source stamp of the frame; in ``finish`` the stamp of the last frame.
        inputs: Messages of this frame from earlier stages, by logical topic (recorded or recomputed);
            in ``finish`` the outputs of the earlier stages' ``finish``.
        feedback: Messages from later stages delivered at this frame (e.g. ``/optimize/poses`` with
            ``apply_at_frame`` equal to this frame), by logical topic; in ``finish`` the pending ones
            whose ``apply_at_frame`` is at or after the end.
        rng: The stage's generator (persistent across frames, seeded from the config).
        stage: Name of the stage.
    """

    frame: int
    stamp_ns: int
    inputs: Mapping[str, Any]
    feedback: Mapping[str, Any]
    rng: np.random.Generator
    stage: str
    _cassette: Cassette

    def call(
        self, service: str, request: Mapping[str, Any], live: Callable[[], tuple[bytes, str]] | None
    ) -> CassetteResponse:
        """Make an external call through the run's cassette (see :class:`~fslam.pipeline.Cassette`)."""
        return self._cassette.call(
            stage=self.stage, frame=self.frame, service=service, request=request, live=live
        )

    def add_secret(self, value: str) -> None:
        """Register a secret (an API key) so that it is scrubbed from anything logged."""
        self._cassette.add_secret(value)


@runtime_checkable
class Stage(Protocol):
    """A pipeline stage.

    A stage class derives from :class:`Stage` (and so inherits the defaults of the optional methods) or
    implements every method below; the runner checks that when it builds the stage and then calls them
    directly.

    Besides ``step``, a stage may override the end-of-run step ``finish``. After the last frame,
    ``record`` and ``replay`` call ``finish`` on every recomputed stage in pipeline order, as a
    pseudo-frame: ``ctx.frame`` is the number of frames and ``ctx.stamp_ns`` the last frame's stamp.
    Its outputs carry that frame and stamp, are checked like per-frame outputs, go to the stage's
    normal topics (no ``/source/frame`` tick is written for the pseudo-frame), and reach later stages'
    ``finish`` through ``ctx.inputs``. Feedback still pending at the end (``apply_at_frame`` at or after
    the frame count) is delivered to ``finish``; per topic the message with the greatest apply frame
    wins, and among equal ones the last produced. A run with no frames calls no ``finish``.
    """

    def step(self, ctx: StageContext) -> Mapping[str, Any]:
        """Process one frame; return output messages by logical topic (a subset of the declared ones)."""
        ...

    def finish(self, ctx: StageContext) -> Mapping[str, Any] | None:
        """The end-of-run step: output messages by logical topic, like ``step``.

        The default returns None: the stage has no end-of-run step, and nothing (no outputs, no
        cassette or timing record) is written for it at the pseudo-frame. An override that returns an
        empty mapping still gets its cassette and timing records.
        """
        return None


class FinishingStage(Stage, Protocol):
    """A stage with an end-of-run step (for type checking stage implementations)."""

    def finish(self, ctx: StageContext) -> Mapping[str, Any]:
        """Run once after the last frame; return output messages by logical topic, like ``step``."""
        ...


@dataclass(frozen=True)
class StageEnv:
    """What a stage factory receives besides its config."""

    seed: int
    live: bool  # the stage runs while recording (live backends allowed) rather than in a replay


def _no_backends(cfg: Any) -> tuple[tuple[str, BackendKind], ...]:
    return ()


@dataclass(frozen=True)
class StageSpec:
    """A stage as the runner knows it.

    Attributes:
        name: Stage name (``track``, ``perceive`` ...); also its config section and topic prefix.
        config_type: Frozen config dataclass of the stage.
        outputs: Logical output topics and their message types.
        inputs: Topics of earlier stages it reads (documentation and replay checks).
        feedback: Topics of later stages it consumes at the frame they apply.
        factory: Builds the stage from its config.
        doc: One line on what the stage does.
        backends: The back ends of a config of the stage and what answers each
            (``(("tagger", BackendKind.SIMULATED), ("LLM", BackendKind.REAL))``), recorded in the log's
            run info so that ``fslam info`` can say so.
        reads: The ``inputs`` a config of the stage actually reads (default: all of them). A replay
            re-runs a stage after its start stage only when one of these, a feedback topic or its config
            section comes out changed; otherwise its recorded outputs are its outputs (docs/replay.md).
    """

    name: str
    config_type: type
    outputs: Mapping[str, type]
    factory: Callable[[Any, StageEnv], Stage]
    inputs: tuple[str, ...] = ()
    feedback: tuple[str, ...] = ()
    doc: str = ""
    backends: Callable[[Any], tuple[tuple[str, BackendKind], ...]] = _no_backends
    reads: Callable[[Any], tuple[str, ...]] | None = None

    def read_topics(self, config: Any) -> tuple[str, ...]:
        """The inputs this config of the stage reads (:attr:`reads`, else every declared input)."""
        if self.reads is None:
            return self.inputs
        got = tuple(self.reads(config))
        extra = [t for t in got if t not in self.inputs]
        if extra:
            raise StageError(
                f"stage '{self.name}': reads {', '.join(extra)}, which it does not declare as inputs"
            )
        return got


class Source(Protocol):
    """A sensor source."""

    def frames(self) -> Iterator[Frame | tuple[Frame, Mapping[str, Any]]]:
        """Frames in order, with strictly increasing stamps.

        A source with more per-frame outputs (ground-truth masks) yields ``(frame, {topic: message})``
        for the topics its spec declares in ``outputs``.
        """
        ...

    def describe(self) -> dict[str, Any]:
        """A JSON-serialisable description of the source (kind, path, sizes)."""
        ...

    def attachments(self) -> list[tuple[str, str, bytes]]:
        """Ground truth and other files to attach to the log: ``(name, media type, data)``."""
        ...


@runtime_checkable
class CountedSource(Protocol):
    """A source that knows how many frames it has (for progress)."""

    def num_frames(self) -> int | None:
        """Frames the source will yield, or None when it does not know (a live camera)."""
        ...


@runtime_checkable
class ClosingSource(Protocol):
    """A source holding resources (a capture device, a video file) that ``close`` releases."""

    def close(self) -> None:
        """Release the source's resources; the runner calls it once, after the last frame or a failure."""
        ...


@runtime_checkable
class StoppingSource(Protocol):
    """A source that may end early (Ctrl-C on a camera) and says so: a non-empty reason marks the run stopped."""

    stop_reason: str | None


@runtime_checkable
class ScheduledFeedback(Protocol):
    """A feedback message that names the frame it applies at (default: the frame after it was produced)."""

    apply_at_frame: int


@dataclass(frozen=True)
class SourceEnv:
    """What a source factory receives besides its config."""

    seed: int


@dataclass(frozen=True)
class SourceSpec:
    """A source kind (``synthetic``, ``tum``, ``camera`` ...).

    Attributes:
        name: Source kind.
        config_type: Frozen config dataclass (the ``source`` section).
        factory: Builds the source from its config.
        doc: One line on the source.
        outputs: Per-frame topics besides ``/sensor`` and their message types.
        expand: Maps a config naming a preset (e.g. ``source.preset = "kitchen"``) to the full base
            config of that preset, onto which recipes and ``--set`` are applied again.
        default_pipeline: Pipeline of ``fslam record <kind>`` when no preset names one.
    """

    name: str
    config_type: type
    factory: Callable[[Any, SourceEnv], Source]
    doc: str = ""
    outputs: Mapping[str, type] = field(default_factory=dict)
    expand: Callable[[Any], Any] | None = None
    default_pipeline: str = "slam"


@dataclass(frozen=True)
class PipelineSpec:
    """An ordered list of stages after the source."""

    name: str
    stages: tuple[StageSpec, ...]
    doc: str = ""

    def stage_names(self) -> list[str]:
        """Stage names in order."""
        return [s.name for s in self.stages]
