"""The perceive stage's LLM front end: OpenAI-compatible client, prompts, sanitiser, reasoning, knowledge.

* :class:`LlmClient` talks to any OpenAI-compatible chat-completions endpoint (DeepSeek, OpenAI, a local
  server) with retries; :func:`context_caller` routes it through a :class:`~fslam.external.CallServer`
  (the stage's context, over the run's cassette) so that every call is recorded and replays without a
  network.
* :class:`LlmReasoner` is the per-frame state machine: scene classification with a scene lock, one atlas
  per scene, incremental O-C-U reasoning for tags the atlas does not cover, merged into a
  :class:`FrameResult`.
* :mod:`~fslam.perceive.knowledge` is a functional knowledge table per scene type;
  :class:`SimulatedLlm` answers the prompts from it, in-process or behind :class:`SimulatedLlmServer` (a
  simulated LLM server on 127.0.0.1 for tests and offline use, not a model).

See ``docs/perceive-llm.md``.
"""

from __future__ import annotations

from fslam.perceive.config import (
    CONFIG_PREFIX,
    SCENE_TYPES,
    UNKNOWN_SCENE,
    LlmConfig,
    SanitizeConfig,
    SceneConfig,
)
from fslam.perceive.errors import (
    LlmAuthError,
    LlmCallError,
    MalformedReplyError,
    PerceiveError,
    parse_call_error,
)
from fslam.perceive.knowledge import (
    KNOWLEDGE,
    SYNONYMS,
    CarrierSpec,
    ObjectSpec,
    RemoteSpec,
    SceneKnowledge,
    UnitSpec,
    atlas,
    atlas_json,
    canonical_label,
    find_object,
    label_role,
    synonyms,
)
from fslam.perceive.labels import match_key, normalize_label, strip_room_prefix
from fslam.perceive.llm_client import (
    ENVELOPE_MEDIA_TYPE,
    LLM_SERVICE,
    HttpReply,
    LlmCall,
    LlmCaller,
    LlmClient,
    LlmReply,
    Transport,
    context_caller,
    decode_envelope,
    live_caller,
    parse_retry_after,
    urllib_transport,
)
from fslam.perceive.llm_server import Fault, ReceivedRequest, SimulatedLlmServer
from fslam.perceive.prompts import (
    ATLAS_TEMPLATE,
    INCREMENTAL_TEMPLATE,
    SCENE_TEMPLATE,
    SYSTEM_MESSAGE,
    LlmPrompts,
    PromptTemplate,
    build_request,
    parse_input_block,
)
from fslam.perceive.reasoning import (
    FrameResult,
    LlmReasoner,
    ReasoningStep,
    SceneState,
    exchanges_by_kind,
    merge_frame_result,
)
from fslam.perceive.sanitize import (
    is_banned,
    is_controller,
    normalize_scene,
    parse_reply_json,
    sanitize_atlas,
    sanitize_incremental,
    sanitize_scene,
)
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
from fslam.perceive.sim_llm import SimLlmConfig, SimulatedLlm, classify_tags

__all__ = [
    "ATLAS_TEMPLATE",
    "CONFIG_PREFIX",
    "ENVELOPE_MEDIA_TYPE",
    "INCREMENTAL_TEMPLATE",
    "KNOWLEDGE",
    "LLM_SERVICE",
    "SCENE_TEMPLATE",
    "SCENE_TYPES",
    "SYNONYMS",
    "SYSTEM_MESSAGE",
    "UNKNOWN_SCENE",
    "Atlas",
    "CarrierEntry",
    "CarrierSpec",
    "DirectUnitEntry",
    "Fault",
    "FrameResult",
    "HttpReply",
    "LlmAuthError",
    "LlmCall",
    "LlmCallError",
    "LlmCaller",
    "LlmClient",
    "LlmConfig",
    "LlmPrompts",
    "LlmReasoner",
    "LlmReply",
    "MalformedReplyError",
    "ObjectEntry",
    "ObjectSpec",
    "OcuStructure",
    "PerceiveError",
    "PromptTemplate",
    "ReasoningStep",
    "ReceivedRequest",
    "RemoteCandidate",
    "RemoteSpec",
    "SanitizeConfig",
    "SceneConfig",
    "SceneKnowledge",
    "SceneState",
    "SceneVote",
    "SimLlmConfig",
    "SimulatedLlm",
    "SimulatedLlmServer",
    "Transport",
    "UnitEntry",
    "UnitSpec",
    "atlas",
    "atlas_json",
    "build_request",
    "canonical_label",
    "classify_tags",
    "context_caller",
    "decode_envelope",
    "exchanges_by_kind",
    "find_object",
    "is_banned",
    "is_controller",
    "label_role",
    "live_caller",
    "match_key",
    "merge_frame_result",
    "normalize_label",
    "normalize_scene",
    "parse_call_error",
    "parse_input_block",
    "parse_reply_json",
    "parse_retry_after",
    "sanitize_atlas",
    "sanitize_incremental",
    "sanitize_scene",
    "strip_room_prefix",
    "synonyms",
    "urllib_transport",
]
