"""Configuration of the LLM front end: client, scene lock, sanitiser.

The stage mounts :class:`LlmConfig` at ``perceive.llm``; errors name keys under that prefix
(``perceive.llm.timeout_s``, ``perceive.llm.scene.fixed_scene``, ``perceive.llm.sanitize.max_objects``).
Defaults are the reference's values (pipeline.md §5.2, §5.4) unless the field says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from fslam.config import check_range, setting
from fslam.errors import ConfigError
from fslam.perceive.labels import ROOM_PREFIXES

__all__ = [
    "CONFIG_PREFIX",
    "SCENE_TYPES",
    "UNKNOWN_SCENE",
    "LlmConfig",
    "SanitizeConfig",
    "SceneConfig",
]

#: Where the stage mounts :class:`LlmConfig`; used in error messages.
CONFIG_PREFIX = "perceive.llm"

#: The scene types the classifier may answer, besides ``unknown``.
SCENE_TYPES: tuple[str, ...] = ("kitchen", "bathroom", "livingroom", "bedroom")
UNKNOWN_SCENE = "unknown"

_GENERIC_LABELS = (
    "object",
    "objects",
    "item",
    "items",
    "thing",
    "things",
    "stuff",
    "furniture",
    "appliance",
    "appliances",
    "home appliance",
    "household appliance",
    "kitchen appliance",
    "device",
    "electronics",
    "equipment",
    "fixture",
    "container",
    "decoration",
    "product",
    "tool",
    "machine",
    "interior",
    "interior design",
    "indoor",
    "scene",
    "home",
    "house",
    "apartment",
    "building",
    "person",
    "man",
    "woman",
    "hand",
    "light",
    "white",
    "black",
    "wood",
    "wooden",
    "metal",
    "glass",
    "plastic",
)

_STRUCTURAL_LABELS = (
    "room",
    "kitchen",
    "bathroom",
    "bedroom",
    "living room",
    "livingroom",
    "dining room",
    "wall",
    "walls",
    "floor",
    "flooring",
    "wood floor",
    "tile floor",
    "ceiling",
    "corner",
    "hallway",
    "corridor",
    "doorway",
    "door frame",
    "window frame",
    "stairs",
    "staircase",
    "baseboard",
    "beam",
    "pillar",
    "column",
)


def _check_choice(key: str, value: str, options: tuple[str, ...]) -> None:
    if value not in options:
        raise ConfigError(f"'{key}' = {value!r} is not one of {list(options)}")


@dataclass(frozen=True)
class SceneConfig:
    """Scene classification and the scene lock (``perceive.llm.scene``)."""

    lock_votes: int = setting(2, "Consecutive scene votes for one scene needed to lock it (--scene-lock-m).")
    lock_confidence: float = setting(
        0.8, "Minimum vote confidence counted towards the lock (--scene-lock-thresh)."
    )
    fixed_scene: str = setting(
        "", "Lock this scene type from the first frame and never classify (empty: classify from the tags)."
    )
    switch_enabled: bool = setting(
        False,
        "Reference option: keep re-checking the scene after the lock and switch on strong contrary votes.",
    )
    recheck_every: int = setting(
        10, "With switching on: re-check the scene every this many frames after a lock."
    )
    switch_votes: int = setting(2, "With switching on: consecutive contrary votes needed to switch.")
    switch_confidence: float = setting(0.85, "With switching on: minimum confidence of a contrary vote.")
    switch_cooldown: int = setting(
        20, "With switching on: frames after a switch during which no re-check runs."
    )

    def __post_init__(self) -> None:
        p = f"{CONFIG_PREFIX}.scene"
        check_range(f"{p}.lock_votes", self.lock_votes, lo=1)
        check_range(f"{p}.lock_confidence", self.lock_confidence, lo=0.0, hi=1.0)
        if self.fixed_scene:
            _check_choice(f"{p}.fixed_scene", self.fixed_scene, SCENE_TYPES)
        check_range(f"{p}.recheck_every", self.recheck_every, lo=1)
        check_range(f"{p}.switch_votes", self.switch_votes, lo=1)
        check_range(f"{p}.switch_confidence", self.switch_confidence, lo=0.0, hi=1.0)
        check_range(f"{p}.switch_cooldown", self.switch_cooldown, lo=0)


@dataclass(frozen=True)
class SanitizeConfig:
    """What the sanitiser keeps of an LLM reply (``perceive.llm.sanitize``; pipeline.md §8)."""

    max_objects: int = setting(12, "Incremental reply: at most this many objects.")
    max_carriers_per_object: int = setting(2, "Incremental reply: at most this many carriers per object.")
    max_units_per_carrier: int = setting(2, "Incremental reply: at most this many units per carrier.")
    max_direct_units: int = setting(3, "Incremental reply: at most this many direct units per object.")
    max_remote: int = setting(8, "Incremental reply: at most this many remote relation candidates.")
    atlas_max_objects: int = setting(
        32, "Atlas reply: at most this many objects (fslam; the reference has no cap)."
    )
    atlas_max_carriers_per_object: int = setting(
        4, "Atlas reply: at most this many carriers per object (fslam)."
    )
    atlas_max_units_per_carrier: int = setting(4, "Atlas reply: at most this many units per carrier (fslam).")
    atlas_max_direct_units: int = setting(
        6, "Atlas reply: at most this many direct units per object (fslam)."
    )
    atlas_max_remote: int = setting(24, "Atlas reply: at most this many remote relation candidates (fslam).")
    max_label_chars: int = setting(48, "Labels longer than this (characters) are dropped as prose (fslam).")
    max_relation_chars: int = setting(120, "Relation texts are cut to this many characters (fslam).")
    max_evidence_per_scene: int = setting(
        16, "Scene reply: at most this many evidence tags per scene type (fslam)."
    )
    room_prefixes: tuple[str, ...] = setting(
        ROOM_PREFIXES, "Room words stripped from the front of a label for ban-list and atlas matching."
    )
    generic_labels: tuple[str, ...] = setting(
        _GENERIC_LABELS, "Generic / category labels never kept as nodes."
    )
    structural_labels: tuple[str, ...] = setting(
        _STRUCTURAL_LABELS, "Room-structure labels never kept as nodes nor as remote targets."
    )
    extra_banned_kitchen: tuple[str, ...] = setting(
        ("countertop", "counter", "backsplash", "kitchen island", "cutlery", "food"),
        "Extra labels dropped in a kitchen.",
    )
    extra_banned_bathroom: tuple[str, ...] = setting(
        ("tile", "towel", "bath mat", "shower curtain", "toilet paper", "toiletries"),
        "Extra labels dropped in a bathroom.",
    )
    extra_banned_livingroom: tuple[str, ...] = setting(
        ("rug", "carpet", "cushion", "pillow", "curtain", "picture frame", "painting"),
        "Extra labels dropped in a living room.",
    )
    extra_banned_bedroom: tuple[str, ...] = setting(
        ("pillow", "blanket", "duvet", "bed sheet", "curtain", "carpet", "rug"),
        "Extra labels dropped in a bedroom.",
    )
    controller_keywords: tuple[str, ...] = setting(
        ("switch", "panel", "outlet", "socket", "faucet", "tap", "valve", "remote control", "remote"),
        "A remote edge is kept only if its source contains one of these words.",
    )
    repair_atlas_remote_direction: bool = setting(
        True, "Atlas: swap a remote edge whose target, not its source, looks like a controller."
    )

    def __post_init__(self) -> None:
        p = f"{CONFIG_PREFIX}.sanitize"
        for name in (
            "max_objects",
            "max_carriers_per_object",
            "max_units_per_carrier",
            "max_direct_units",
            "max_remote",
            "atlas_max_objects",
            "atlas_max_carriers_per_object",
            "atlas_max_units_per_carrier",
            "atlas_max_direct_units",
            "atlas_max_remote",
        ):
            check_range(f"{p}.{name}", getattr(self, name), lo=0)
        check_range(f"{p}.max_label_chars", self.max_label_chars, lo=1)
        check_range(f"{p}.max_relation_chars", self.max_relation_chars, lo=0)
        check_range(f"{p}.max_evidence_per_scene", self.max_evidence_per_scene, lo=0)

    def extra_banned(self, scene_type: str) -> tuple[str, ...]:
        """The per-scene extra ban list (empty for ``unknown``)."""
        return {
            "kitchen": self.extra_banned_kitchen,
            "bathroom": self.extra_banned_bathroom,
            "livingroom": self.extra_banned_livingroom,
            "bedroom": self.extra_banned_bedroom,
        }.get(scene_type, ())


@dataclass(frozen=True)
class LlmConfig:
    """The LLM front end (``perceive.llm``): endpoint, retries, token budgets, scene lock, sanitiser.

    No endpoint is configured by default: a recording that needs a live LLM call fails with a
    :class:`~fslam.errors.ConfigError` naming ``perceive.llm.base_url`` until it is set.
    """

    base_url: str = setting(
        "", "OpenAI-compatible base URL, e.g. https://api.deepseek.com (empty: no live endpoint)."
    )
    model: str = setting(
        "deepseek-chat", "Model name sent in every request (paper: a DeepSeek-V4-Flash deployment)."
    )
    api_key_env: str = setting("DEEPSEEK_API_KEY", "Environment variable holding the bearer API key.")
    require_api_key: bool = setting(
        True, "A live call without the key variable set is an error (false: no auth)."
    )
    timeout_s: float = setting(60.0, "Socket timeout of one HTTP attempt in seconds (--deepseek-timeout).")
    max_attempts: int = setting(3, "HTTP attempts per endpoint path for one reply (1 + --deepseek-retries).")
    backoff_initial_s: float = setting(1.0, "Sleep before the first retry in seconds.")
    backoff_factor: float = setting(1.5, "Growth of the retry sleep per attempt (reference: 1.5^attempt s).")
    backoff_max_s: float = setting(30.0, "Upper bound of one retry sleep in seconds (before jitter).")
    backoff_jitter: float = setting(
        0.25, "Relative jitter added to a retry sleep, drawn deterministically from the request hash."
    )
    retry_after_max_s: float = setting(120.0, "Upper bound on an honoured Retry-After header in seconds.")
    retry_statuses: tuple[int, ...] = setting((429, 500, 502, 503, 504), "HTTP statuses that are retried.")
    v1_fallback: bool = setting(
        True, "On HTTP 404 at <base>/chat/completions, try <base>/v1/chat/completions."
    )
    temperature: float = setting(0.0, "Sampling temperature.")
    max_tokens: int = setting(1600, "Token budget of atlas and incremental replies.")
    scene_max_tokens: int = setting(320, "Token budget of scene-classification replies.")
    max_tokens_cap: int = setting(4096, "Upper bound of a grown token budget.")
    token_growth: float = setting(1.5, "Budget growth factor after a truncated or unparseable reply.")
    parse_attempts: int = setting(
        3, "Atlas / incremental: replies requested until one parses (1 + 2 retries)."
    )
    scene_parse_attempts: int = setting(
        1, "Scene classification: replies requested until one parses (reference: 1)."
    )
    json_mode: bool = setting(
        False, "Send response_format {type: json_object} (DeepSeek and OpenAI support it)."
    )
    pre_atlas_mode: Literal["all", "none"] = setting(
        "all", "Before the scene lock: run the incremental prompt on all tags (all) or not at all (none)."
    )
    strict: bool = setting(False, "Raise on a failed LLM call instead of going on with an empty result.")
    scene: SceneConfig = setting(SceneConfig(), "Scene classification and lock.")
    sanitize: SanitizeConfig = setting(SanitizeConfig(), "Reply sanitising.")

    def __post_init__(self) -> None:
        p = CONFIG_PREFIX
        check_range(f"{p}.timeout_s", self.timeout_s, lo=1e-3)
        check_range(f"{p}.max_attempts", self.max_attempts, lo=1)
        check_range(f"{p}.backoff_initial_s", self.backoff_initial_s, lo=0.0)
        check_range(f"{p}.backoff_factor", self.backoff_factor, lo=1.0)
        check_range(f"{p}.backoff_max_s", self.backoff_max_s, lo=0.0)
        check_range(f"{p}.backoff_jitter", self.backoff_jitter, lo=0.0, hi=1.0)
        check_range(f"{p}.retry_after_max_s", self.retry_after_max_s, lo=0.0)
        check_range(f"{p}.temperature", self.temperature, lo=0.0, hi=2.0)
        check_range(f"{p}.max_tokens", self.max_tokens, lo=1)
        check_range(f"{p}.scene_max_tokens", self.scene_max_tokens, lo=1)
        check_range(
            f"{p}.max_tokens_cap", self.max_tokens_cap, lo=max(self.max_tokens, self.scene_max_tokens)
        )
        check_range(f"{p}.token_growth", self.token_growth, lo=1.0)
        check_range(f"{p}.parse_attempts", self.parse_attempts, lo=1)
        check_range(f"{p}.scene_parse_attempts", self.scene_parse_attempts, lo=1)
        for status in self.retry_statuses:
            check_range(f"{p}.retry_statuses", status, lo=100, hi=599)
        _check_choice(f"{p}.pre_atlas_mode", self.pre_atlas_mode, ("all", "none"))
        if not self.model.strip():
            raise ConfigError(f"'{p}.model' must name the model to call")
        if not self.api_key_env.strip():
            raise ConfigError(f"'{p}.api_key_env' must name an environment variable")
        url = self.base_url.strip()
        if url and "://" not in url:
            raise ConfigError(
                f"'{p}.base_url' = {self.base_url!r} is not a URL (expected http:// or https://)"
            )
