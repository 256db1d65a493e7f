"""Sanitising LLM replies (pipeline.md §2.3, §8): parse, normalise, filter, cap.

Rules, each governed by a field of :class:`~fslam.perceive.config.SanitizeConfig`:

* labels are normalised (:func:`~fslam.perceive.labels.normalize_label`); empty or over-long labels are
  dropped;
* generic / category labels, room-structure labels and the scene's extra ban list are dropped at every
  level (object, carrier, unit, remote endpoint);
* incremental replies keep only objects named by an input tag (matched space-insensitively; the tag's
  spelling is kept);
* an entry whose ``roles`` holds ``"U"`` and that lists no carriers and no units is a standalone unit
  (a light switch, an outlet, a remote control); any other entry is an object;
* sizes are capped (objects, carriers per object, units per carrier, direct units, remote pairs);
* a remote edge is kept only when its source looks like a controller (a switch, panel, outlet, socket,
  faucet, tap, valve or remote control, matched as whole words), its target is not structural or
  generic, and, for incremental replies, one endpoint is an input tag and the other an input tag or an
  atlas remote endpoint; atlas edges pointing the wrong way are repaired;
* scene names are normalised (``"Living Room"`` → ``livingroom``); anything else becomes ``unknown``
  with confidence 0 and a reason.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from fslam.msgs.base import Role
from fslam.perceive.config import SCENE_TYPES, UNKNOWN_SCENE, SanitizeConfig
from fslam.perceive.errors import MalformedReplyError
from fslam.perceive.labels import contains_phrase, match_key, normalize_label, strip_room_prefix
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
    "is_banned",
    "is_controller",
    "normalize_scene",
    "parse_reply_json",
    "sanitize_atlas",
    "sanitize_incremental",
    "sanitize_scene",
]

_FENCE = re.compile(r"```[ \t]*(?:json|JSON)?[ \t]*\r?\n?(.*?)```", re.S)


def parse_reply_json(text: str) -> dict[str, Any]:
    """The JSON object in an assistant reply.

    Markdown fences are stripped first; if the rest is not JSON, the outermost ``{`` … ``}`` span is
    tried (prose around the object).

    Raises:
        MalformedReplyError: No JSON object can be read.
    """
    s = text.strip()
    m = _FENCE.search(s)
    if m:
        s = m.group(1).strip()
    elif s.startswith("```"):
        s = s.split("\n", 1)[1] if "\n" in s else ""
    try:
        value = json.loads(s)
    except ValueError:
        i, j = s.find("{"), s.rfind("}")
        if i < 0 or j <= i:
            raise MalformedReplyError(f"reply holds no JSON object: {_snippet(text)}") from None
        try:
            value = json.loads(s[i : j + 1])
        except ValueError as exc:
            raise MalformedReplyError(f"reply is not valid JSON ({exc.msg}): {_snippet(text)}") from None
    if not isinstance(value, dict):
        raise MalformedReplyError(f"reply is JSON but not an object: {_snippet(text)}")
    return value


def _snippet(text: str, n: int = 80) -> str:
    t = " ".join(text.split())
    return repr(t if len(t) <= n else t[:n] + "…")


def normalize_scene(value: Any) -> str | None:
    """``"Living Room"`` / ``"living_room"`` → ``livingroom``; None when it is no scene type."""
    if not isinstance(value, str):
        return None
    s = re.sub(r"[^a-z]", "", value.lower())
    return s if s in (*SCENE_TYPES, UNKNOWN_SCENE) else None


def sanitize_scene(raw: Any, cfg: SanitizeConfig | None = None) -> SceneVote:
    """A scene-classification reply as a :class:`SceneVote` (invalid → unknown, confidence 0)."""
    cap = (cfg or SanitizeConfig()).max_evidence_per_scene
    if not isinstance(raw, Mapping):
        return SceneVote(UNKNOWN_SCENE, 0.0, reason="reply is not a JSON object")
    reasons: list[str] = []
    scene = normalize_scene(raw.get("scene_type"))
    if scene is None:
        reasons.append(f"invalid scene_type {raw.get('scene_type')!r}")
        scene = UNKNOWN_SCENE
    conf_raw = raw.get("confidence")
    if isinstance(conf_raw, bool) or not isinstance(conf_raw, (int, float)) or not math.isfinite(conf_raw):
        if scene != UNKNOWN_SCENE:
            reasons.append(f"invalid confidence {conf_raw!r}")
        conf = 0.0
    else:
        conf = min(1.0, max(0.0, float(conf_raw)))
    if scene == UNKNOWN_SCENE:
        conf = 0.0
    evidence: list[tuple[str, tuple[str, ...]]] = []
    ev_raw = raw.get("evidence")
    for s in SCENE_TYPES:
        items = ev_raw.get(s, ()) if isinstance(ev_raw, Mapping) else ()
        labels = [normalize_label(x) for x in items if isinstance(x, str)] if isinstance(items, list) else []
        evidence.append((s, tuple(dict.fromkeys(x for x in labels if x))[:cap]))
    return SceneVote(scene, conf, tuple(evidence), "; ".join(reasons))


def is_banned(label: str, scene_type: str, cfg: SanitizeConfig) -> bool:
    """Generic, structural or banned in this scene (also after stripping a room prefix)."""
    banned = {*cfg.generic_labels, *cfg.structural_labels, *cfg.extra_banned(scene_type)}
    return label in banned or strip_room_prefix(label, cfg.room_prefixes) in banned


def is_controller(label: str, cfg: SanitizeConfig) -> bool:
    """The label looks like a remote controller (contains a controller keyword as whole words)."""
    return any(contains_phrase(label, k) for k in cfg.controller_keywords)


@dataclass(frozen=True)
class _Caps:
    objects: int
    carriers: int
    units: int
    direct: int
    remote: int


class _Cleaner:
    def __init__(self, cfg: SanitizeConfig, scene_type: str) -> None:
        self.cfg = cfg
        self.scene = scene_type

    def label(self, value: Any) -> str | None:
        if not isinstance(value, str):
            return None
        s = normalize_label(value)
        if not s or len(s) > self.cfg.max_label_chars or is_banned(s, self.scene, self.cfg):
            return None
        return s

    def text(self, value: Any) -> str:
        if not isinstance(value, str):
            return ""
        return " ".join(value.split())[: self.cfg.max_relation_chars]

    def objects(self, raw: Any, caps: _Caps, allowed: Mapping[str, str] | None) -> tuple[ObjectEntry, ...]:
        out: list[ObjectEntry] = []
        seen: set[str] = set()
        for item in _as_list(raw):
            if len(out) >= caps.objects:
                break
            if not isinstance(item, Mapping):
                continue
            name = self.label(item.get("object"))
            if name is None:
                continue
            if allowed is not None:
                name = allowed.get(match_key(name))
                if name is None:
                    continue
            if name in seen:
                continue
            seen.add(name)
            carriers = self.carriers(item.get("functional_carriers"), name, caps)
            direct = self.direct_units(item.get("direct_interactive_units"), name, caps)
            unit = _says_unit(item.get("roles")) and not carriers and not direct
            out.append(ObjectEntry(name, carriers, direct, Role.U if unit else Role.O))
        return tuple(out)

    def carriers(self, raw: Any, owner: str, caps: _Caps) -> tuple[CarrierEntry, ...]:
        out: list[CarrierEntry] = []
        seen = {owner}
        for item in _as_list(raw):
            if len(out) >= caps.carriers:
                break
            if not isinstance(item, Mapping):
                continue
            name = self.label(item.get("carrier"))
            if name is None or name in seen:
                continue
            seen.add(name)
            units: list[UnitEntry] = []
            useen = {owner, name}
            for u in _as_list(item.get("interactive_units")):
                if len(units) >= caps.units:
                    break
                if not isinstance(u, Mapping):
                    continue
                uname = self.label(u.get("unit"))
                if uname is None or uname in useen:
                    continue
                useen.add(uname)
                units.append(
                    UnitEntry(uname, self.text(u.get("cu_relation")), self.text(u.get("ou_relation")))
                )
            out.append(CarrierEntry(name, self.text(item.get("oc_relation")), tuple(units)))
        return tuple(out)

    def direct_units(self, raw: Any, owner: str, caps: _Caps) -> tuple[DirectUnitEntry, ...]:
        out: list[DirectUnitEntry] = []
        seen = {owner}
        for u in _as_list(raw):
            if len(out) >= caps.direct:
                break
            if not isinstance(u, Mapping):
                continue
            name = self.label(u.get("unit"))
            if name is None or name in seen:
                continue
            seen.add(name)
            out.append(DirectUnitEntry(name, self.text(u.get("ou_relation"))))
        return tuple(out)

    def remote(
        self,
        raw: Any,
        caps: _Caps,
        *,
        repair: bool,
        tags: Mapping[str, str] | None,
        whitelist: Mapping[str, str],
    ) -> tuple[RemoteCandidate, ...]:
        out: list[RemoteCandidate] = []
        seen: set[tuple[str, str]] = set()
        for item in _as_list(raw):
            if len(out) >= caps.remote:
                break
            if not isinstance(item, Mapping):
                continue
            src, dst = self.label(item.get("from_object")), self.label(item.get("to_object"))
            if src is None or dst is None or src == dst:
                continue
            if repair and not is_controller(src, self.cfg) and is_controller(dst, self.cfg):
                src, dst = dst, src
            if not is_controller(src, self.cfg):
                continue
            if tags is not None:
                ks, kd = match_key(src), match_key(dst)
                if ks not in tags and kd not in tags:
                    continue
                known = {**whitelist, **tags}
                if ks not in known or kd not in known:
                    continue
                src, dst = known[ks], known[kd]
            if (src, dst) in seen:
                continue
            seen.add((src, dst))
            out.append(RemoteCandidate(src, dst, self.text(item.get("relation"))))
        return tuple(out)


def _says_unit(roles: Any) -> bool:
    """The entry's ``roles`` list names the interaction-unit role."""
    return any(isinstance(r, str) and r.strip().upper() == Role.U.value for r in _as_list(roles))


def _as_list(value: Any) -> list[Any]:
    return value if isinstance(value, list) else []


def _keyed(labels: Iterable[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for label in labels:
        n = normalize_label(label)
        if n:
            out.setdefault(match_key(n), n)
    return out


def sanitize_atlas(raw: Any, scene_type: str, cfg: SanitizeConfig) -> Atlas:
    """An atlas reply as an :class:`Atlas` of ``scene_type`` (the scene it was asked for)."""
    if not isinstance(raw, Mapping):
        return Atlas(scene_type)
    caps = _Caps(
        cfg.atlas_max_objects,
        cfg.atlas_max_carriers_per_object,
        cfg.atlas_max_units_per_carrier,
        cfg.atlas_max_direct_units,
        cfg.atlas_max_remote,
    )
    c = _Cleaner(cfg, scene_type)
    objects = c.objects(raw.get("objects"), caps, None)
    remote = c.remote(
        raw.get("remote_relation_candidates"),
        caps,
        repair=cfg.repair_atlas_remote_direction,
        tags=None,
        whitelist={},
    )
    return Atlas(scene_type, objects, remote)


def sanitize_incremental(
    raw: Any,
    *,
    tags: Iterable[str],
    remote_endpoints: Iterable[str],
    scene_type: str,
    cfg: SanitizeConfig,
) -> OcuStructure:
    """An incremental reply, restricted to the input tags and the atlas remote endpoints.

    Args:
        raw: The parsed reply.
        tags: The tags the prompt asked about (objects must be among them).
        remote_endpoints: The atlas remote-endpoint whitelist the prompt carried.
        scene_type: Scene type the prompt named (selects the extra ban list).
        cfg: Sanitiser settings.
    """
    if not isinstance(raw, Mapping):
        return OcuStructure()
    caps = _Caps(
        cfg.max_objects,
        cfg.max_carriers_per_object,
        cfg.max_units_per_carrier,
        cfg.max_direct_units,
        cfg.max_remote,
    )
    c = _Cleaner(cfg, scene_type)
    allowed = _keyed(tags)
    objects = c.objects(raw.get("objects"), caps, allowed)
    remote = c.remote(
        raw.get("remote_relation_candidates"),
        caps,
        repair=False,
        tags=allowed,
        whitelist=_keyed(remote_endpoints),
    )
    return OcuStructure(objects, remote)
