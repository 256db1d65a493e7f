"""The three prompts of the LLM front end, their JSON schemas, and the chat-completions request.

Every user prompt ends with a machine-readable input block::

    ### INPUT
    TASK: incremental
    SCENE: kitchen
    TAGS: kettle, light switch
    REMOTE_ENDPOINTS: ceiling light, light switch
    ### END INPUT

so that the simulated LLM (:mod:`fslam.perceive.sim_llm`) answers from the very prompt a real LLM gets.
Each template has a digest (SHA-256 of its whitespace-normalised text); the digest and the template
name go into the cassette request, so editing a template changes every cassette key that used it.
"""

from __future__ import annotations

import hashlib
import re
import string
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from fslam.msgs import LlmCallKind
from fslam.perceive.errors import PerceiveError

__all__ = [
    "ATLAS_TEMPLATE",
    "INCREMENTAL_TEMPLATE",
    "INPUT_BEGIN",
    "INPUT_END",
    "SCENE_TEMPLATE",
    "SYSTEM_MESSAGE",
    "LlmPrompts",
    "PromptTemplate",
    "build_request",
    "format_list",
    "parse_input_block",
    "parse_list",
    "request_body",
    "request_kind",
]

INPUT_BEGIN = "### INPUT"
INPUT_END = "### END INPUT"
_NONE = "(none)"

SYSTEM_MESSAGE = (
    "You are a precise assistant for robot scene understanding. Answer with exactly one JSON object and "
    "nothing else: no prose before or after it, no Markdown code fences, no comments."
)


@dataclass(frozen=True)
class PromptTemplate:
    """A user-prompt template (``string.Template`` syntax: ``$tags``, ``$scene`` ...).

    Attributes:
        name: Template name (recorded in the request).
        kind: Which call it serves.
        text: The template text.
    """

    name: str
    kind: LlmCallKind
    text: str

    @property
    def digest(self) -> str:
        """16-hex SHA-256 of the whitespace-normalised text (a template edit changes it)."""
        norm = " ".join(self.text.split())
        return hashlib.sha256(norm.encode()).hexdigest()[:16]

    def render(self, **values: str) -> str:
        """Fill the placeholders; a missing one is a :class:`PerceiveError` naming it."""
        try:
            return string.Template(self.text).substitute(values)
        except KeyError as exc:
            raise PerceiveError(
                f"prompt template '{self.name}': no value for placeholder ${exc.args[0]}"
            ) from None


SCENE_TEMPLATE = PromptTemplate(
    "scene_classify_v1",
    LlmCallKind.SCENE_CLASSIFY,
    """\
You help a mobile robot recognise which room it is in. An image tagger looked at one camera frame and
produced the tags in the input block below.

Decide the room type. Pick exactly one scene_type from: kitchen, bathroom, livingroom, bedroom, unknown.
- Rely on room-specific cues: appliances, sanitary fixtures and characteristic furniture. Ignore tags
  that fit any room (wall, floor, ceiling, room, interior, lamp, window, cabinet, person).
- Answer unknown when the cues are missing, too weak, or point to two or more room types about equally.
- confidence is a number between 0 and 1. Use about 0.9 or higher when three or more strong cues agree,
  0.6 to 0.85 when one or two cues support the answer, and below 0.5 when you are unsure.
  unknown always has confidence 0.
- evidence lists, for every room type, the input tags that point to it (empty lists are fine).

Answer with JSON of this shape and nothing else:
{"scene_type": "kitchen", "confidence": 0.9,
 "evidence": {"kitchen": ["stove"], "bathroom": [], "livingroom": [], "bedroom": []}}

$input_block
""",
)

ATLAS_TEMPLATE = PromptTemplate(
    "global_atlas_v2",
    LlmCallKind.ATLAS,
    """\
You help a robot that must operate things in a $scene. Write a compact prior of what is typically
operable in a $scene, as a functional hierarchy:
- objects (O): concrete things a person operates, e.g. a cabinet, an appliance, a fixture;
- functional carriers (C): moving parts of an object that carry interaction elements, e.g. a drawer
  or a door;
- interactive units (U): the elements a hand touches, e.g. a handle, a knob, a button, a faucet, a lid.
Give every link a short relation text saying what the interaction does ("pull to open or close",
"rotate to adjust heat"). Units may sit on a carrier or directly on an object.
Also list remote relations: a controller that operates a different object from a distance
(a light switch turns on a ceiling light, an electric outlet powers an appliance, a remote control
operates a tv). from_object is always the controller, to_object the operated target.
A controller that is not part of any object (a light switch, an electric outlet, a remote control) is
itself an interactive unit: list it as an entry with "roles": ["U"] and no carriers or units.
Do not list room structure (wall, floor, ceiling, doorway) or generic categories (furniture,
appliance, device). Use short lower-case English names.

Answer with JSON of this shape and nothing else:
{"scene_type": "$scene",
 "objects": [{"object": "cabinet", "roles": ["O"],
              "functional_carriers": [{"carrier": "drawer", "oc_relation": "slides out for storage",
                                       "interactive_units": [{"unit": "handle",
                                                              "cu_relation": "pull to open or close",
                                                              "ou_relation": "pull to open the drawer"}]}],
              "direct_interactive_units": []},
             {"object": "light switch", "roles": ["U"], "functional_carriers": [],
              "direct_interactive_units": []}],
 "remote_relation_candidates": [{"from_object": "light switch", "to_object": "ceiling light",
                                 "relation": "toggle to turn on or off"}]}

$input_block
""",
)

INCREMENTAL_TEMPLATE = PromptTemplate(
    "incremental_ocu_v2",
    LlmCallKind.INCREMENTAL,
    """\
You help a robot build a functional map of a room (scene type in the input block; unknown means it is
not decided yet). An image tagger produced the tags in the input block; they are noisy.

1. Keep only tags that name a concrete, operable object that plausibly belongs in this scene. Drop
   generic or category words (object, furniture, appliance, device), room structure (wall, floor,
   ceiling, room, doorway) and things nobody operates. Object names must be copied exactly from TAGS.
2. For each kept object (at most $max_objects), describe its functional carriers (at most
   $max_carriers per object, e.g. drawer, door) with their interactive units (at most $max_units per
   carrier, e.g. handle, knob), and units directly on the object (at most $max_direct), each with a short
   relation text ("pull to open or close", "rotate to control the water flow").
3. Propose at most $max_remote remote relations, conservatively: from_object must be a controller (a
   switch, panel, outlet, socket, faucet, tap, valve or remote control), to_object the object it operates.
   At least one end must come from TAGS, the other from TAGS or REMOTE_ENDPOINTS. A controller from TAGS
   that is not part of any object (a light switch, an outlet, a remote control) is itself an interactive
   unit: list it with "roles": ["U"] and no carriers or units.
Return empty lists when nothing qualifies.

Answer with JSON of this shape and nothing else:
{"objects": [{"object": "kettle", "roles": ["O"], "functional_carriers": [],
              "direct_interactive_units": [{"unit": "handle", "ou_relation": "lift to pour water"}]},
             {"object": "electric outlet", "roles": ["U"], "functional_carriers": [],
              "direct_interactive_units": []}],
 "remote_relation_candidates": [{"from_object": "electric outlet", "to_object": "kettle",
                                 "relation": "plug in to power"}]}

$input_block
""",
)


@dataclass(frozen=True)
class LlmPrompts:
    """The templates a reasoner uses (replace one to try another prompt; its cassette keys change)."""

    scene: PromptTemplate = field(default=SCENE_TEMPLATE)
    atlas: PromptTemplate = field(default=ATLAS_TEMPLATE)
    incremental: PromptTemplate = field(default=INCREMENTAL_TEMPLATE)

    def for_kind(self, kind: LlmCallKind) -> PromptTemplate:
        """The template of a call kind."""
        return {
            LlmCallKind.SCENE_CLASSIFY: self.scene,
            LlmCallKind.ATLAS: self.atlas,
            LlmCallKind.INCREMENTAL: self.incremental,
        }[kind]


def format_list(items: Iterable[str]) -> str:
    """A comma-separated list for the input block (``(none)`` when empty)."""
    items = list(items)
    return ", ".join(items) if items else _NONE


def parse_list(value: str) -> tuple[str, ...]:
    """Inverse of :func:`format_list`."""
    value = value.strip()
    if not value or value == _NONE:
        return ()
    return tuple(p.strip() for p in value.split(",") if p.strip())


def input_block(task: LlmCallKind, fields: Mapping[str, str]) -> str:
    """The machine-readable input block of a prompt."""
    lines = [INPUT_BEGIN, f"TASK: {task.value}"]
    for k, v in fields.items():
        if "\n" in v:
            raise PerceiveError(f"input block field {k} must be one line")
        lines.append(f"{k}: {v}")
    lines.append(INPUT_END)
    return "\n".join(lines)


_FIELD = re.compile(r"^([A-Z][A-Z_]*):[ ]?(.*)$")


def parse_input_block(prompt: str) -> dict[str, str]:
    """The fields of the last input block in a prompt (``TASK``, ``SCENE``, ``TAGS`` ...).

    Raises:
        PerceiveError: The prompt has no complete input block.
    """
    start = prompt.rfind(INPUT_BEGIN)
    end = prompt.find(INPUT_END, start + 1) if start >= 0 else -1
    if start < 0 or end < 0:
        raise PerceiveError("prompt has no '### INPUT' ... '### END INPUT' block")
    out: dict[str, str] = {}
    for line in prompt[start + len(INPUT_BEGIN) : end].splitlines():
        m = _FIELD.match(line.strip())
        if m:
            out[m.group(1)] = m.group(2).strip()
    return out


def build_request(
    template: PromptTemplate,
    fields: Mapping[str, str],
    *,
    model: str,
    max_tokens: int,
    temperature: float,
    json_mode: bool = False,
    values: Mapping[str, str] | None = None,
) -> dict[str, Any]:
    """The cassette request of one call: the chat-completions body plus the prompt identity.

    Args:
        template: The user-prompt template.
        fields: Input-block fields besides ``TASK`` (in order).
        model: Model name.
        max_tokens: Initial token budget (the client may grow it on a truncated reply).
        temperature: Sampling temperature.
        json_mode: Ask for ``response_format`` ``json_object``.
        values: Other template placeholders (caps, scene name).

    Returns:
        ``{"body": <chat-completions body>, "prompt": {"kind", "template", "digest"}}``. No secret is
        ever part of it; the API key travels only in the HTTP header.
    """
    user = template.render(input_block=input_block(template.kind, fields), **dict(values or {}))
    body: dict[str, Any] = {
        "model": model,
        "messages": [{"role": "system", "content": SYSTEM_MESSAGE}, {"role": "user", "content": user}],
        "temperature": temperature,
        "max_tokens": max_tokens,
        "stream": False,
    }
    if json_mode:
        body["response_format"] = {"type": "json_object"}
    return {
        "body": body,
        "prompt": {"kind": template.kind.value, "template": template.name, "digest": template.digest},
    }


def request_body(request: Mapping[str, Any]) -> dict[str, Any]:
    """The chat-completions body of a cassette request."""
    body = request.get("body")
    if not isinstance(body, Mapping):
        raise PerceiveError("LLM request has no 'body' object")
    return dict(body)


def request_kind(request: Mapping[str, Any]) -> LlmCallKind:
    """The call kind of a cassette request."""
    try:
        return LlmCallKind(request["prompt"]["kind"])
    except (KeyError, TypeError, ValueError):
        raise PerceiveError("LLM request has no valid 'prompt.kind'") from None
