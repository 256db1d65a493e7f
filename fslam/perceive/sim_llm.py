"""A simulated LLM that answers the three prompts deterministically from the knowledge table.

It reads only the prompt text (the input block of :mod:`fslam.perceive.prompts`), as a real LLM would,
and answers in the chat-completions format. It honours ``max_tokens``: a reply longer than the budget
(at :attr:`SimulatedLlm.chars_per_token` characters per token) is cut off with ``finish_reason
"length"``, so the client's budget growth is exercised for real. Scene classification is a small
cue-counting model: each tag votes for the scene types whose cue list holds it, with the cue's weight;
too little evidence, or two scene types with similar scores, give ``unknown``.

With :attr:`SimLlmConfig.hierarchy_error_rate` above 0 it makes the hierarchy mistakes a real LLM
makes: in every atlas or incremental reply, each unit entry (a unit on a carrier, a direct unit, a
standalone unit) is, with that probability, listed under a wrong carrier or as a direct unit of a
wrong object of the same reply. The draws come from a generator seeded by the config's ``seed`` and a
hash of the prompt, so a reply is a function of its request and the run is deterministic.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fslam.config import check_range, setting
from fslam.msgs import LlmCallKind
from fslam.perceive.config import SCENE_TYPES, UNKNOWN_SCENE
from fslam.perceive.errors import PerceiveError
from fslam.perceive.knowledge import KNOWLEDGE, SceneKnowledge, canonical_label
from fslam.perceive.labels import normalize_label, strip_room_prefix
from fslam.perceive.llm_client import HttpReply
from fslam.perceive.prompts import parse_input_block, parse_list
from fslam.perceive.schema import ObjectEntry

__all__ = ["SimLlmConfig", "SimulatedLlm", "classify_tags", "unit_placements"]


@dataclass(frozen=True)
class SimLlmConfig:
    """Error knobs of the simulated LLM (the defaults answer exactly from the knowledge table)."""

    hierarchy_error_rate: float = setting(
        0.0,
        "Probability per unit entry per atlas / incremental reply that the unit is listed under a wrong "
        "carrier or object of the reply (0 = never).",
    )
    seed: int = setting(0, "Seed of the simulated LLM's errors; each reply draws from (seed, prompt hash).")

    def __post_init__(self) -> None:
        check_range("hierarchy_error_rate", self.hierarchy_error_rate, lo=0.0, hi=1.0)
        check_range("seed", self.seed, lo=0, hi=2**63 - 1)

    def model_suffix(self) -> str:
        """A suffix for the model name that tells error settings apart in cassette keys (empty by default).

        The simulated LLM reads only the prompt, so two error settings would otherwise share cassette
        entries; a stage that names the model ``base + model_suffix()`` keeps them apart.
        """
        if self.hierarchy_error_rate == 0.0:
            return ""
        return f"+hier{self.hierarchy_error_rate:g}-seed{self.seed}"


def unit_placements(objects: Sequence[Mapping[str, Any]]) -> list[tuple[str, str, str]]:
    """Every unit entry of a reply's ``objects`` as ``(object, carrier, unit)``, in reply order.

    ``carrier`` is empty for a direct unit; ``object`` and ``carrier`` are both empty for a
    standalone unit (an entry whose ``roles`` is ``["U"]``).
    """
    out: list[tuple[str, str, str]] = []
    for o in objects:
        name = str(o.get("object", ""))
        if _is_unit_entry(o):
            out.append(("", "", name))
            continue
        for c in o.get("functional_carriers", ()) or ():
            for u in c.get("interactive_units", ()) or ():
                out.append((name, str(c.get("carrier", "")), str(u.get("unit", ""))))
        for u in o.get("direct_interactive_units", ()) or ():
            out.append((name, "", str(u.get("unit", ""))))
    return out


def _is_unit_entry(entry: Mapping[str, Any]) -> bool:
    return list(entry.get("roles", ())) == ["U"]


def _misplace_units(
    objects: list[dict[str, Any]], rate: float, rng: np.random.Generator
) -> list[dict[str, Any]]:
    """Move each unit entry, with probability ``rate``, to a wrong carrier or object of the same reply.

    The slots are every object's direct-unit list and every carrier's unit list. A moved unit goes to a
    slot, drawn uniformly, that is not its own, does not already list its label and is not named like
    it; it keeps its relation texts (now describing the wrong parent). A standalone unit that is moved
    becomes a direct unit or a carrier unit and its own entry disappears. One draw per unit entry in
    reply order (plus one for the target when it moves), so the result depends only on the generator.
    """
    out = copy.deepcopy(objects)
    slots: list[tuple[int, int]] = []  # (object index, carrier index or -1 for the direct units)
    for i, o in enumerate(out):
        if _is_unit_entry(o):
            continue
        slots += [(i, j) for j in range(len(o.get("functional_carriers", ()) or ()))]
        slots.append((i, -1))

    def units_of(slot: tuple[int, int]) -> list[dict[str, Any]]:
        o = out[slot[0]]
        if slot[1] < 0:
            return o.setdefault("direct_interactive_units", [])
        return o["functional_carriers"][slot[1]].setdefault("interactive_units", [])

    def names_of(slot: tuple[int, int]) -> set[str]:
        o = out[slot[0]]
        owner = {str(o.get("object", ""))}
        if slot[1] >= 0:
            owner.add(str(o["functional_carriers"][slot[1]].get("carrier", "")))
        return owner | {str(u.get("unit", "")) for u in units_of(slot)}

    entries: list[tuple[tuple[int, int] | None, dict[str, Any], int]] = []
    for i, o in enumerate(out):
        if _is_unit_entry(o):
            entries.append((None, o, i))
            continue
        for j, c in enumerate(o.get("functional_carriers", ()) or ()):
            entries += [((i, j), u, i) for u in c.get("interactive_units", ()) or ()]
        entries += [((i, -1), u, i) for u in o.get("direct_interactive_units", ()) or ()]
    dropped: set[int] = set()
    for slot, unit, index in entries:
        if rng.random() >= rate:
            continue
        name = str(unit.get("object", "")) if slot is None else str(unit.get("unit", ""))
        targets = [t for t in slots if t != slot and name not in names_of(t)]
        if not targets:
            continue
        target = targets[int(rng.integers(0, len(targets)))]
        if slot is None:
            dropped.add(index)
            ou, cu = "", ""
        else:
            units_of(slot).remove(unit)
            ou = str(unit.get("ou_relation", ""))
            cu = str(unit.get("cu_relation", "")) or ou
        if target[1] < 0:
            units_of(target).append({"unit": name, "ou_relation": ou or cu})
        else:
            units_of(target).append({"unit": name, "cu_relation": cu, "ou_relation": ou})
    return [o for i, o in enumerate(out) if i not in dropped]


def classify_tags(
    tags: Sequence[str],
    knowledge: Mapping[str, SceneKnowledge] = KNOWLEDGE,
    *,
    min_score: float = 0.5,
    min_margin: float = 0.34,
) -> tuple[str, float, dict[str, list[str]]]:
    """Scene type, confidence and per-scene evidence from cue tags (the simulated classifier).

    A best score below ``min_score`` (too little evidence) or a relative margin over the runner-up
    below ``min_margin`` (mixed evidence) gives ``unknown`` with confidence 0. Otherwise the confidence grows with the best score ``s1`` and the margin ``m = (s1 - s2) / s1`` over the
    runner-up: ``min(0.99, 0.4 + 0.2 s1) · (0.5 + 0.5 m)``, rounded to two decimals. Two strong cues
    and no contrary ones give 0.8; three give 0.99.
    """
    scores = {s: 0.0 for s in knowledge}
    evidence: dict[str, list[str]] = {s: [] for s in SCENE_TYPES}
    for tag in tags:
        labels = {canonical_label(tag), canonical_label(strip_room_prefix(normalize_label(tag)))}
        for s, k in knowledge.items():
            weight = max((w for c, w in k.cues if c in labels), default=0.0)
            if weight > 0:
                scores[s] += weight
                evidence.setdefault(s, []).append(tag)
    ranked = sorted(scores.items(), key=lambda kv: (-kv[1], list(knowledge).index(kv[0])))
    if not ranked or ranked[0][1] < min_score:
        return UNKNOWN_SCENE, 0.0, evidence
    s1 = ranked[0][1]
    s2 = ranked[1][1] if len(ranked) > 1 else 0.0
    margin = (s1 - s2) / s1
    if margin < min_margin:
        return UNKNOWN_SCENE, 0.0, evidence
    conf = round(min(0.99, 0.4 + 0.2 * s1) * (0.5 + 0.5 * margin), 2)
    return ranked[0][0], conf, evidence


class SimulatedLlm:
    """Deterministic answers to the fslam prompts, in-process or behind :class:`SimulatedLlmServer`.

    Args:
        knowledge: The table it answers from.
        model: Model name it reports.
        chars_per_token: Characters per token when it measures a reply against ``max_tokens``.
        hallucinate: Add what a careless LLM adds (a structural label, an object that is not among the
            tags, a remote edge from a non-controller), for end-to-end sanitiser tests.
        min_scene_score: Least cue score for a scene answer (see :func:`classify_tags`).
        min_scene_margin: Least relative margin over the runner-up for a scene answer.
        cfg: Error knobs (hierarchy errors); the default makes none.
    """

    def __init__(
        self,
        knowledge: Mapping[str, SceneKnowledge] = KNOWLEDGE,
        *,
        model: str = "fslam-sim-llm",
        chars_per_token: int = 4,
        hallucinate: bool = False,
        min_scene_score: float = 0.5,
        min_scene_margin: float = 0.34,
        cfg: SimLlmConfig | None = None,
    ) -> None:
        self.cfg = cfg or SimLlmConfig()
        self.min_scene_score = min_scene_score
        self.min_scene_margin = min_scene_margin
        self.knowledge = knowledge
        self.model = model
        self.chars_per_token = chars_per_token
        self.hallucinate = hallucinate

    def answer(self, prompt: str) -> dict[str, Any]:
        """The JSON object answering a prompt (from its input block).

        Raises:
            PerceiveError: The prompt has no input block, or an unknown task.
        """
        fields = parse_input_block(prompt)
        task = fields.get("TASK", "")
        scene = fields.get("SCENE", UNKNOWN_SCENE)
        if task == LlmCallKind.SCENE_CLASSIFY.value:
            st, conf, evidence = classify_tags(
                parse_list(fields.get("TAGS", "")),
                self.knowledge,
                min_score=self.min_scene_score,
                min_margin=self.min_scene_margin,
            )
            return {"scene_type": st, "confidence": conf, "evidence": evidence}
        if task == LlmCallKind.ATLAS.value:
            return self._with_errors(self._atlas(scene), prompt)
        if task == LlmCallKind.INCREMENTAL.value:
            return self._with_errors(
                self._incremental(
                    scene, parse_list(fields.get("TAGS", "")), parse_list(fields.get("REMOTE_ENDPOINTS", ""))
                ),
                prompt,
            )
        raise PerceiveError(f"simulated LLM: unknown TASK {task!r} in the input block")

    def _with_errors(self, reply: dict[str, Any], prompt: str) -> dict[str, Any]:
        """The reply with hierarchy errors (unchanged when the rate is 0)."""
        rate = self.cfg.hierarchy_error_rate
        if rate <= 0.0:
            return reply
        digest = int.from_bytes(hashlib.sha256(prompt.encode()).digest()[:8], "big")
        rng = np.random.default_rng([self.cfg.seed, digest])
        return {**reply, "objects": _misplace_units(reply["objects"], rate, rng)}

    def _scenes(self, scene: str) -> list[SceneKnowledge]:
        return [self.knowledge[scene]] if scene in self.knowledge else list(self.knowledge.values())

    def _atlas(self, scene: str) -> dict[str, Any]:
        k = self.knowledge.get(scene)
        objects = [o.entry().to_json() for o in k.objects] if k else []
        remote = (
            [{"from_object": r.source, "to_object": r.target, "relation": r.relation} for r in k.remote]
            if k
            else []
        )
        return {"scene_type": scene, "objects": objects, "remote_relation_candidates": remote}

    def _incremental(self, scene: str, tags: Sequence[str], endpoints: Sequence[str]) -> dict[str, Any]:
        scenes = self._scenes(scene)
        objects: list[ObjectEntry] = []
        named: dict[str, str] = {}
        for tag in tags:
            label = canonical_label(strip_room_prefix(normalize_label(tag)))
            spec = next((s for k in scenes if (s := k.object(label)) is not None), None)
            if spec is None or label in named:
                continue
            named[label] = tag
            objects.append(spec.entry(tag))
        ends = {canonical_label(e): e for e in endpoints}
        remote: list[dict[str, str]] = []
        seen: set[tuple[str, str]] = set()
        for k in scenes:
            for r in k.remote:
                if (r.source, r.target) in seen or not (r.source in named or r.target in named):
                    continue
                src = named.get(r.source, ends.get(r.source))
                dst = named.get(r.target, ends.get(r.target))
                if src is None or dst is None:
                    continue
                seen.add((r.source, r.target))
                remote.append({"from_object": src, "to_object": dst, "relation": r.relation})
        out = {"objects": [o.to_json() for o in objects], "remote_relation_candidates": remote}
        if self.hallucinate:
            out["objects"] += [
                {"object": "wall", "roles": ["O"], "functional_carriers": [], "direct_interactive_units": []},
                {
                    "object": "robot arm",
                    "roles": ["O"],
                    "functional_carriers": [],
                    "direct_interactive_units": [{"unit": "gripper", "ou_relation": "close to grasp"}],
                },
            ]
            first = tags[0] if tags else "table"
            remote.append({"from_object": first, "to_object": "ceiling", "relation": "points at"})
            remote.append({"from_object": "sofa", "to_object": first, "relation": "sits next to"})
        return out

    def complete(self, body: Mapping[str, Any]) -> dict[str, Any]:
        """Answer a chat-completions request body with a chat-completions response body."""
        messages = body.get("messages")
        prompt = ""
        if isinstance(messages, list):
            users = [m.get("content") for m in messages if isinstance(m, Mapping) and m.get("role") == "user"]
            prompt = users[-1] if users and isinstance(users[-1], str) else ""
        try:
            content = json.dumps(self.answer(prompt), ensure_ascii=False)
        except PerceiveError:
            content = "I could not find an input block in your message, so I cannot answer."
        budget = body.get("max_tokens")
        finish = "stop"
        if isinstance(budget, int) and budget > 0 and len(content) > budget * self.chars_per_token:
            content = content[: budget * self.chars_per_token]
            finish = "length"
        prompt_tokens = math.ceil(len(prompt) / self.chars_per_token)
        completion_tokens = math.ceil(len(content) / self.chars_per_token)
        digest = hashlib.sha256(prompt.encode()).hexdigest()[:12]
        return {
            "id": f"chatcmpl-sim-{digest}",
            "object": "chat.completion",
            "created": 0,
            "model": self.model,
            "choices": [
                {"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": finish}
            ],
            "usage": {
                "prompt_tokens": prompt_tokens,
                "completion_tokens": completion_tokens,
                "total_tokens": prompt_tokens + completion_tokens,
            },
        }

    def transport(self, url: str, headers: Mapping[str, str], body: bytes, timeout_s: float) -> HttpReply:
        """An in-process :class:`~fslam.perceive.llm_client.Transport` (no socket, always HTTP 200)."""
        try:
            request = json.loads(body.decode("utf-8"))
        except ValueError:
            return HttpReply(400, {"content-type": "application/json"}, b'{"error":"invalid JSON body"}')
        reply = json.dumps(self.complete(request), ensure_ascii=False).encode()
        return HttpReply(200, {"content-type": "application/json"}, reply)
