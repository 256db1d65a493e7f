"""Bad config values are ConfigErrors naming the key; every field is documented."""

from __future__ import annotations

import pytest

from fslam.config import apply_set, iter_settings
from fslam.errors import ConfigError
from fslam.perceive import LlmConfig, SanitizeConfig, SceneConfig


@pytest.mark.parametrize(
    ("build", "key"),
    [
        (lambda: LlmConfig(timeout_s=-1.0), "perceive.llm.timeout_s"),
        (lambda: LlmConfig(max_attempts=0), "perceive.llm.max_attempts"),
        (lambda: LlmConfig(parse_attempts=0), "perceive.llm.parse_attempts"),
        (lambda: LlmConfig(token_growth=0.5), "perceive.llm.token_growth"),
        (lambda: LlmConfig(max_tokens_cap=100), "perceive.llm.max_tokens_cap"),
        (lambda: LlmConfig(base_url="api.deepseek.com"), "perceive.llm.base_url"),
        (lambda: LlmConfig(api_key_env=" "), "perceive.llm.api_key_env"),
        (lambda: LlmConfig(retry_statuses=(429, 42)), "perceive.llm.retry_statuses"),
        (lambda: SceneConfig(fixed_scene="garage"), "perceive.llm.scene.fixed_scene"),
        (lambda: SceneConfig(lock_votes=0), "perceive.llm.scene.lock_votes"),
        (lambda: SceneConfig(lock_confidence=1.5), "perceive.llm.scene.lock_confidence"),
        (lambda: SanitizeConfig(max_objects=-1), "perceive.llm.sanitize.max_objects"),
    ],
)
def test_bad_values_name_the_key(build, key: str) -> None:  # type: ignore[no-untyped-def]
    """Each invalid value raises ConfigError with the dotted key."""
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        build()


def test_set_overrides_are_checked() -> None:
    """--set style overrides go through the same checks (and unknown scene types are named)."""
    with pytest.raises(ConfigError, match=r"perceive\.llm\.scene\.fixed_scene.*garage"):
        apply_set(LlmConfig(), ["scene.fixed_scene=garage"])
    with pytest.raises(ConfigError, match=r"perceive\.llm\.timeout_s"):
        apply_set(LlmConfig(), ["timeout_s=-3"])
    cfg = apply_set(LlmConfig(), ["base_url=https://api.deepseek.com", "scene.switch_enabled=true"])
    assert cfg.base_url == "https://api.deepseek.com" and cfg.scene.switch_enabled


def test_every_setting_is_documented_and_defaults_match_the_reference() -> None:
    """Every field has a doc line; the reference's constants are the defaults."""
    settings = list(iter_settings(LlmConfig))
    assert settings and all(s.doc for s in settings)
    cfg = LlmConfig()
    assert (cfg.temperature, cfg.max_tokens, cfg.scene_max_tokens, cfg.max_tokens_cap) == (
        0.0,
        1600,
        320,
        4096,
    )
    assert (cfg.token_growth, cfg.timeout_s, cfg.max_attempts, cfg.api_key_env) == (
        1.5,
        60.0,
        3,
        "DEEPSEEK_API_KEY",
    )
    assert (cfg.scene.lock_votes, cfg.scene.lock_confidence, cfg.scene.switch_enabled) == (2, 0.8, False)
    assert (
        cfg.scene.recheck_every,
        cfg.scene.switch_votes,
        cfg.scene.switch_confidence,
        cfg.scene.switch_cooldown,
    ) == (
        10,
        2,
        0.85,
        20,
    )
    s = cfg.sanitize
    assert (
        s.max_objects,
        s.max_carriers_per_object,
        s.max_units_per_carrier,
        s.max_direct_units,
        s.max_remote,
    ) == (
        12,
        2,
        2,
        3,
        8,
    )
    assert cfg.base_url == ""  # no remote endpoint is ever contacted by default
