"""A simulated LLM that answers the three prompts deterministically from the knowledge table.

It reads only the prompt text (the input block of :mod:`fslam.perceive.prompts`), as a real LLM would,
and answers in the chat-completions format. It honours ``max_tokens``: a reply longer than the budget
(at :attr:`SimulatedLlm.chars_per_token` characters per token) is cut off with ``finish_reason
"length"``, so the client's budget growth is exercised for real. Scene classification is a small
cue-counting model: each tag votes for the scene types whose cue list holds it, with the cue's weight;
too little evidence, or two scene types with similar scores, give ``unknown``.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

from fslam.msgs import LlmCallKind
from fslam.perceive.config import SCENE_TYPES, UNKNOWN_SCENE
from fslam.perceive.errors import PerceiveError
from fslam.perceive.knowledge import KNOWLEDGE, SceneKnowledge, canonical_label
from fslam.perceive.labels import normalize_label, strip_room_prefix
from fslam.perceive.llm_client import HttpReply
from fslam.perceive.prompts import parse_input_block, parse_list
from fslam.perceive.schema import ObjectEntry

__all__ = ["SimulatedLlm", "classify_tags"]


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
    ) -> None:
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
            return self._atlas(scene)
        if task == LlmCallKind.INCREMENTAL.value:
            return self._incremental(
                scene, parse_list(fields.get("TAGS", "")), parse_list(fields.get("REMOTE_ENDPOINTS", ""))
            )
        raise PerceiveError(f"simulated LLM: unknown TASK {task!r} in the input block")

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
