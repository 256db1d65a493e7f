"""The LLM reasoning state machine of the perceive stage (pipeline.md §2.3).

Per frame, for the normalised tags of the frame:

1. **Scene.** Before the scene lock, classify the scene from the tags (one ``scene_classify`` call) and
   feed the lock: it locks after ``scene.lock_votes`` consecutive votes for the same scene type with
   confidence ≥ ``scene.lock_confidence`` (a vote that does not qualify resets the streak; a failed call
   leaves it as it is). ``scene.fixed_scene`` locks from the start. After the lock no classification
   runs, unless ``scene.switch_enabled`` (the reference's option): then the scene is re-checked every
   ``scene.recheck_every`` frames, and on every frame while contrary votes are pending; it switches after
   ``scene.switch_votes`` consecutive contrary votes ≥ ``scene.switch_confidence``, and no re-check runs
   for ``scene.switch_cooldown`` frames after a switch.
2. **Atlas.** Once a scene is locked, its atlas is fetched once (one ``atlas`` call per scene type per
   run; a failed fetch is tried again on the next frame).
3. **Incremental.** Tags not covered by the atlas's objects and carriers (space-insensitive,
   room-prefix-stripped matching) go to the ``incremental`` prompt with the atlas's remote endpoints and
   the scene type. Before the lock, with ``pre_atlas_mode = "all"``, all tags go, with scene ``unknown``.
4. **Merge** into a :class:`FrameResult`: every atlas object plus the incremental objects, merged per
   name; a label in several roles is kept only in its lowest role (U < C < O); standalone units
   (entries of role U: light switches, outlets, remote controls) stay entries; remote candidates are
   the union of incremental and atlas edges, deduplicated by direction, kept only if both endpoints are
   entries of ``present`` (objects or standalone units).

Calls go through a :data:`~fslam.perceive.llm_client.LlmCall` (a cassette in the stage), and every call
made is returned as a :class:`~fslam.msgs.LlmExchange`.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from fslam.external import REDACTED, CassetteResponse, canonical_json, request_key
from fslam.msgs import LlmCallKind, LlmExchange, Role
from fslam.perceive.config import UNKNOWN_SCENE, LlmConfig
from fslam.perceive.errors import MalformedReplyError, PerceiveError, parse_call_error
from fslam.perceive.labels import match_key, normalize_label, strip_room_prefix
from fslam.perceive.llm_client import LLM_SERVICE, LlmCall, LlmCaller, decode_envelope
from fslam.perceive.prompts import LlmPrompts, build_request, format_list
from fslam.perceive.sanitize import parse_reply_json, sanitize_atlas, sanitize_incremental, sanitize_scene
from fslam.perceive.schema import (
    Atlas,
    CarrierEntry,
    DirectUnitEntry,
    ObjectEntry,
    OcuStructure,
    RemoteCandidate,
    SceneVote,
    UnitEntry,
)

__all__ = [
    "FrameResult",
    "LlmReasoner",
    "ReasoningStep",
    "SceneState",
    "exchanges_by_kind",
    "merge_frame_result",
]


@dataclass(frozen=True)
class SceneState:
    """The scene lock after a frame.

    Attributes:
        scene_type: The locked scene type, ``unknown`` before the lock.
        locked: A scene is locked.
        candidate: Scene type of the current vote streak (lock, or switch once locked).
        streak: Length of that streak.
        source: ``fixed`` (config), ``lock`` (locked by votes), ``switch`` (switched), or empty.
        switches: Scene switches so far.
    """

    scene_type: str = UNKNOWN_SCENE
    locked: bool = False
    candidate: str = ""
    streak: int = 0
    source: str = ""
    switches: int = 0


@dataclass(frozen=True)
class FrameResult:
    """What the 2D front end gets from the LLM stage for one frame (pipeline.md §2.3 ``frame_result``).

    Attributes:
        scene_type: Locked scene type (``unknown`` before the lock).
        scene_locked: A scene is locked.
        present: Atlas objects and incremental objects, merged per name, each label in one role only;
            standalone units (role U, no carriers) are entries too.
        remote: Remote candidates whose two endpoints are entries of ``present``.
        known_tags: Atlas object names.
        unknown_tags: Observed tags that the atlas's objects and carriers do not cover.
        observed_tags: The frame's normalised tags, in tagger order.
        roles: Role of every label in ``present`` (object, carrier, unit), sorted by label.
    """

    scene_type: str
    scene_locked: bool
    present: tuple[ObjectEntry, ...]
    remote: tuple[RemoteCandidate, ...]
    known_tags: tuple[str, ...]
    unknown_tags: tuple[str, ...]
    observed_tags: tuple[str, ...]
    roles: tuple[tuple[str, Role], ...]

    def role_of(self, label: str) -> Role | None:
        """The role of a label of ``present`` (None if it is not there)."""
        return dict(self.roles).get(label)

    def to_json(self) -> dict[str, Any]:
        """The reference's ``frame_result`` dict (plus scene and roles)."""
        return {
            "scene_type": self.scene_type,
            "scene_locked": self.scene_locked,
            "present": [o.to_json() for o in self.present],
            "remote_relation_candidates": [r.to_json() for r in self.remote],
            "known_tags": list(self.known_tags),
            "unknown_tags": list(self.unknown_tags),
            "observed_tags": list(self.observed_tags),
            "roles": {k: v.value for k, v in self.roles},
        }


@dataclass(frozen=True)
class ReasoningStep:
    """The outcome of one frame.

    Attributes:
        frame: Frame index.
        stamp_ns: Source stamp.
        frame_result: The merged structure.
        scene: The scene lock after this frame.
        vote: This frame's scene vote (None when no classification ran or it failed).
        atlas: The atlas in use (None before the lock or when its fetch failed).
        incremental: The sanitised incremental reply (empty when none was asked or it failed).
        exchanges: The LLM calls made for this frame, in order.
    """

    frame: int
    stamp_ns: int
    frame_result: FrameResult
    scene: SceneState
    vote: SceneVote | None
    atlas: Atlas | None
    incremental: OcuStructure
    exchanges: tuple[LlmExchange, ...] = field(compare=False)


def _merge_units(a: tuple[UnitEntry, ...], b: tuple[UnitEntry, ...]) -> tuple[UnitEntry, ...]:
    names = {u.name for u in a}
    return a + tuple(u for u in b if u.name not in names)


def _merge_object(a: ObjectEntry, b: ObjectEntry) -> ObjectEntry:
    if a.standalone_unit or b.standalone_unit:  # the lowest role wins: a unit carries nothing
        return ObjectEntry(a.name, role=Role.U)
    carriers = list(a.carriers)
    index = {c.name: i for i, c in enumerate(carriers)}
    for c in b.carriers:
        if c.name in index:
            old = carriers[index[c.name]]
            carriers[index[c.name]] = CarrierEntry(
                old.name, old.oc_relation, _merge_units(old.units, c.units)
            )
        else:
            index[c.name] = len(carriers)
            carriers.append(c)
    dnames = {u.name for u in a.direct_units}
    direct = a.direct_units + tuple(u for u in b.direct_units if u.name not in dnames)
    return ObjectEntry(a.name, tuple(carriers), direct)


def _resolve_roles(objects: Sequence[ObjectEntry]) -> tuple[tuple[ObjectEntry, ...], dict[str, Role]]:
    """Keep each label in its lowest role (U < C < O).

    Standalone units (entries of role U) stay entries of ``present``, so that they can be remote
    endpoints; an object entry whose label is a unit or a carrier elsewhere is dropped.
    """
    standalone = {o.name for o in objects if o.standalone_unit}
    units = (
        {u.name for o in objects for c in o.carriers for u in c.units}
        | {u.name for o in objects for u in o.direct_units}
        | standalone
    )
    carriers = {c.name for o in objects for c in o.carriers} - units
    demoted_direct: dict[str, list[DirectUnitEntry]] = defaultdict(list)
    for o in objects:
        if o.name in carriers:  # an object that is also a carrier: its direct units move onto that carrier
            demoted_direct[o.name].extend(o.direct_units)
    out: list[ObjectEntry] = []
    for o in objects:
        if o.standalone_unit:
            out.append(o)
            continue
        if o.name in units or o.name in carriers:
            continue
        new_carriers: list[CarrierEntry] = []
        direct = list(o.direct_units)
        for c in o.carriers:
            if c.name in units:  # a carrier that is also a unit becomes a direct unit of its object
                if all(d.name != c.name for d in direct):
                    direct.append(DirectUnitEntry(c.name, c.oc_relation))
                continue
            extra = tuple(UnitEntry(d.name, d.ou_relation, "") for d in demoted_direct.get(c.name, ()))
            new_carriers.append(CarrierEntry(c.name, c.oc_relation, _merge_units(c.units, extra)))
        out.append(ObjectEntry(o.name, tuple(new_carriers), tuple(direct)))
    roles: dict[str, Role] = {o.name: o.role for o in out}
    for o in out:
        for c in o.carriers:
            roles[c.name] = Role.C
    for o in out:
        for c in o.carriers:
            for u in c.units:
                roles[u.name] = Role.U
        for u in o.direct_units:
            roles[u.name] = Role.U
    return tuple(out), roles


def merge_frame_result(
    *,
    atlas: Atlas | None,
    incremental: OcuStructure,
    observed_tags: Sequence[str],
    unknown_tags: Sequence[str],
    scene: SceneState,
) -> FrameResult:
    """Merge the atlas and the incremental reply into a :class:`FrameResult`."""
    merged: dict[str, ObjectEntry] = {}
    for o in (*(atlas.objects if atlas else ()), *incremental.objects):
        merged[o.name] = _merge_object(merged[o.name], o) if o.name in merged else o
    present, roles = _resolve_roles(list(merged.values()))
    names = {o.name for o in present}
    remote: list[RemoteCandidate] = []
    seen: set[tuple[str, str]] = set()
    for r in (*incremental.remote, *(atlas.remote if atlas else ())):
        if (r.source, r.target) in seen or r.source not in names or r.target not in names:
            continue
        seen.add((r.source, r.target))
        remote.append(r)
    return FrameResult(
        scene_type=scene.scene_type,
        scene_locked=scene.locked,
        present=present,
        remote=tuple(remote),
        known_tags=atlas.object_names() if atlas else (),
        unknown_tags=tuple(unknown_tags),
        observed_tags=tuple(observed_tags),
        roles=tuple(sorted(roles.items())),
    )


class LlmReasoner:
    """Scene lock, per-scene atlas and per-frame incremental O-C-U reasoning.

    Args:
        cfg: The LLM config (scene lock, sanitiser, token budgets, model).
        prompts: The prompt templates (replace one to try another prompt).
    """

    def __init__(self, cfg: LlmConfig, prompts: LlmPrompts | None = None) -> None:
        self.cfg = cfg
        self.prompts = prompts or LlmPrompts()
        self._atlases: dict[str, Atlas] = {}
        self._occurrences: dict[str, int] = defaultdict(int)
        self._scene = SceneState()
        self._steps_since_lock = 0
        if cfg.scene.fixed_scene:
            self._scene = SceneState(cfg.scene.fixed_scene, True, source="fixed")

    @property
    def scene(self) -> SceneState:
        """The current scene lock."""
        return self._scene

    def atlas(self, scene_type: str) -> Atlas | None:
        """The atlas fetched for a scene type, if any."""
        return self._atlases.get(scene_type)

    # -- requests ---------------------------------------------------------------------------------

    def scene_request(self, tags: Sequence[str]) -> dict[str, Any]:
        """The scene-classification request for a tag set (sorted, so tag order does not matter)."""
        return build_request(
            self.prompts.scene,
            {"TAGS": format_list(sorted(set(tags)))},
            model=self.cfg.model,
            max_tokens=self.cfg.scene_max_tokens,
            temperature=self.cfg.temperature,
            json_mode=self.cfg.json_mode,
        )

    def atlas_request(self, scene_type: str) -> dict[str, Any]:
        """The atlas request of a scene type."""
        return build_request(
            self.prompts.atlas,
            {"SCENE": scene_type},
            model=self.cfg.model,
            max_tokens=self.cfg.max_tokens,
            temperature=self.cfg.temperature,
            json_mode=self.cfg.json_mode,
            values={"scene": scene_type},
        )

    def incremental_request(
        self, tags: Sequence[str], remote_endpoints: Sequence[str], scene_type: str
    ) -> dict[str, Any]:
        """The incremental request for unknown tags, the atlas remote endpoints and the scene type."""
        s = self.cfg.sanitize
        return build_request(
            self.prompts.incremental,
            {
                "SCENE": scene_type,
                "TAGS": format_list(sorted(set(tags))),
                "REMOTE_ENDPOINTS": format_list(sorted(set(remote_endpoints))),
            },
            model=self.cfg.model,
            max_tokens=self.cfg.max_tokens,
            temperature=self.cfg.temperature,
            json_mode=self.cfg.json_mode,
            values={
                "max_objects": str(s.max_objects),
                "max_carriers": str(s.max_carriers_per_object),
                "max_units": str(s.max_units_per_carrier),
                "max_direct": str(s.max_direct_units),
                "max_remote": str(s.max_remote),
            },
        )

    # -- one frame --------------------------------------------------------------------------------

    def step(self, tags: Sequence[str], call: LlmCall, *, frame: int, stamp_ns: int = 0) -> ReasoningStep:
        """Reason about one frame's tags.

        Args:
            tags: The frame's tags (normalised here; duplicates dropped, order kept).
            call: Makes one LLM call (through the cassette in the stage).
            frame: Frame index (for the exchanges and errors).
            stamp_ns: Source stamp (for the exchanges).

        Raises:
            PerceiveError: A call failed with HTTP 401/403, or any call failed and ``strict`` is set.
        """
        observed = tuple(dict.fromkeys(n for n in (normalize_label(t) for t in tags) if n))
        ex: list[LlmExchange] = []
        vote: SceneVote | None = None
        if self._scene.locked:
            self._steps_since_lock += 1
            if self.cfg.scene.switch_enabled and observed and self._recheck_due():
                vote = self._classify(observed, call, ex, frame, stamp_ns)
                if vote is not None:
                    self._feed_switch(vote)
        elif observed:
            vote = self._classify(observed, call, ex, frame, stamp_ns)
            if vote is not None:
                self._feed_lock(vote)

        atlas: Atlas | None = None
        if self._scene.locked:
            atlas = self._ensure_atlas(self._scene.scene_type, call, ex, frame, stamp_ns)

        incremental = OcuStructure()
        unknown: tuple[str, ...] = ()
        if atlas is not None:
            index = {match_key(n): n for n in (*atlas.object_names(), *atlas.carrier_names())}
            unknown = tuple(
                t
                for t in observed
                if match_key(t) not in index
                and match_key(strip_room_prefix(t, self.cfg.sanitize.room_prefixes)) not in index
            )
            if unknown:
                incremental = self._incremental(
                    unknown, atlas.remote_endpoints(), self._scene.scene_type, call, ex, frame, stamp_ns
                )
        else:
            unknown = observed
            run = self._scene.locked or self.cfg.pre_atlas_mode == "all"
            if observed and run:
                incremental = self._incremental(
                    observed, (), self._scene.scene_type, call, ex, frame, stamp_ns
                )

        result = merge_frame_result(
            atlas=atlas,
            incremental=incremental,
            observed_tags=observed,
            unknown_tags=unknown,
            scene=self._scene,
        )
        return ReasoningStep(frame, stamp_ns, result, self._scene, vote, atlas, incremental, tuple(ex))

    # -- scene lock -------------------------------------------------------------------------------

    def _feed_lock(self, vote: SceneVote) -> None:
        s, c = self._scene, self.cfg.scene
        if vote.scene_type == UNKNOWN_SCENE or vote.confidence < c.lock_confidence:
            self._scene = SceneState(s.scene_type, False, "", 0, s.source, s.switches)
            return
        streak = s.streak + 1 if vote.scene_type == s.candidate else 1
        if streak >= c.lock_votes:
            self._scene = SceneState(vote.scene_type, True, "", 0, "lock", s.switches)
            self._steps_since_lock = 0
        else:
            self._scene = SceneState(s.scene_type, False, vote.scene_type, streak, s.source, s.switches)

    def _recheck_due(self) -> bool:
        c = self.cfg.scene
        if self._scene.streak > 0:
            return True
        if self._scene.switches > 0 and self._steps_since_lock < c.switch_cooldown:
            return False
        return self._steps_since_lock % c.recheck_every == 0

    def _feed_switch(self, vote: SceneVote) -> None:
        s, c = self._scene, self.cfg.scene
        contrary = (
            vote.scene_type not in (UNKNOWN_SCENE, s.scene_type) and vote.confidence >= c.switch_confidence
        )
        if not contrary:
            self._scene = SceneState(s.scene_type, True, "", 0, s.source, s.switches)
            return
        streak = s.streak + 1 if vote.scene_type == s.candidate else 1
        if streak >= c.switch_votes:
            self._scene = SceneState(vote.scene_type, True, "", 0, "switch", s.switches + 1)
            self._steps_since_lock = 0
        else:
            self._scene = SceneState(s.scene_type, True, vote.scene_type, streak, s.source, s.switches)

    # -- calls ------------------------------------------------------------------------------------

    def _call(
        self,
        kind: LlmCallKind,
        request: dict[str, Any],
        call: LlmCall,
        ex: list[LlmExchange],
        frame: int,
        stamp_ns: int,
        sanitise: Any,
    ) -> Any:
        """Make a call, sanitise its reply, record the exchange; None when it failed."""
        secrets = call.secrets if isinstance(call, LlmCaller) else ()
        request_json = _scrub(canonical_json(request), secrets)
        key = request_key(LLM_SERVICE, request_json)
        occurrence = self._occurrences[key]
        self._occurrences[key] += 1
        response: CassetteResponse = call(kind, request)
        content, result, parsed_json = "", None, ""
        if response.ok:
            try:
                envelope = decode_envelope(response.response)
            except (UnicodeDecodeError, ValueError):
                status, attempts = "malformed_body", 1
            else:
                content = _scrub(envelope["content"], secrets)
                attempts = int(envelope.get("attempts", 1))
                try:
                    result = sanitise(parse_reply_json(content))
                    status, parsed_json = "ok", canonical_json(result.to_json())
                except MalformedReplyError:
                    status = "malformed"
        else:
            status, attempts = parse_call_error(response.error)
        ex.append(
            LlmExchange(
                frame=frame,
                stamp_ns=stamp_ns,
                kind=kind,
                model=self.cfg.model,
                cassette_key=key,
                occurrence=occurrence,
                request_json=request_json,
                response_text=content,
                parsed_json=parsed_json,
                status=status,
                attempts=attempts,
            )
        )
        if result is None and (status in ("http_401", "http_403") or self.cfg.strict):
            why = _scrub(response.error, secrets) or f"reply {status}"
            raise PerceiveError(f"frame {frame}: LLM {kind.value} call (cassette key {key}) failed: {why}")
        return result

    def _classify(
        self, tags: Sequence[str], call: LlmCall, ex: list[LlmExchange], frame: int, stamp_ns: int
    ) -> SceneVote | None:
        vote: SceneVote | None = self._call(
            LlmCallKind.SCENE_CLASSIFY,
            self.scene_request(tags),
            call,
            ex,
            frame,
            stamp_ns,
            lambda raw: sanitize_scene(raw, self.cfg.sanitize),
        )
        return vote

    def _ensure_atlas(
        self, scene_type: str, call: LlmCall, ex: list[LlmExchange], frame: int, stamp_ns: int
    ) -> Atlas | None:
        if scene_type not in self._atlases:
            atlas: Atlas | None = self._call(
                LlmCallKind.ATLAS,
                self.atlas_request(scene_type),
                call,
                ex,
                frame,
                stamp_ns,
                lambda raw: sanitize_atlas(raw, scene_type, self.cfg.sanitize),
            )
            if atlas is None:
                return None
            self._atlases[scene_type] = atlas
        return self._atlases[scene_type]

    def _incremental(
        self,
        tags: Sequence[str],
        endpoints: Sequence[str],
        scene_type: str,
        call: LlmCall,
        ex: list[LlmExchange],
        frame: int,
        stamp_ns: int,
    ) -> OcuStructure:
        result: OcuStructure | None = self._call(
            LlmCallKind.INCREMENTAL,
            self.incremental_request(tags, endpoints, scene_type),
            call,
            ex,
            frame,
            stamp_ns,
            lambda raw: sanitize_incremental(
                raw, tags=tags, remote_endpoints=endpoints, scene_type=scene_type, cfg=self.cfg.sanitize
            ),
        )
        return result or OcuStructure()


def _scrub(text: str, secrets: Sequence[str]) -> str:
    for s in secrets:
        text = text.replace(s, REDACTED)
    return text


def exchanges_by_kind(steps: Sequence[ReasoningStep]) -> Mapping[LlmCallKind, int]:
    """How many calls of each kind a sequence of steps made (for summaries and tests)."""
    counts: dict[LlmCallKind, int] = defaultdict(int)
    for s in steps:
        for e in s.exchanges:
            counts[e.kind] += 1
    return dict(counts)
