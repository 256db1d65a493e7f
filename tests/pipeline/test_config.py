"""Resolving run configs: moved keys are read at their new place (recipes, --set, older logs' configs)."""

from __future__ import annotations

import copy
import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest

from fslam.config import config_to_dict
from fslam.diff import diff_logs
from fslam.errors import ConfigError
from fslam.log import open_log
from fslam.log.runinfo import RunInfo
from fslam.pipeline import (
    CassetteMissError,
    Recipe,
    find_preset,
    get_pipeline,
    get_source,
    load_recipe,
    record,
    replay,
    resolve_config,
)
from fslam.pipeline.config import MOVED_KEYS, default_config, migrate_moved_keys


def _default() -> Any:
    return default_config(get_pipeline("functional-slam"), get_source("synthetic"))


def _old_layout(config: Mapping[str, Any]) -> dict[str, Any]:
    """A resolved config as fslam wrote it before the rules moved: under ``perceive.sim_segmenter.rules``."""
    out = copy.deepcopy(dict(config))
    perceive = out["perceive"]
    perceive["sim_segmenter"]["rules"] = perceive.pop("rules")
    return out


def _new_layout(config: Mapping[str, Any]) -> dict[str, Any]:
    """The inverse of :func:`_old_layout`."""
    out = copy.deepcopy(dict(config))
    perceive = out["perceive"]
    perceive["rules"] = perceive["sim_segmenter"].pop("rules")
    return out


def test_the_rules_moved_out_of_the_simulated_segmenter() -> None:
    assert MOVED_KEYS["perceive.sim_segmenter.rules"] == "perceive.rules"
    cfg = _default()
    assert not hasattr(cfg.perceive.sim_segmenter, "rules")
    assert cfg.perceive.rules.score_thr_c == 0.5  # the reference default


def test_migration_moves_the_section_and_keeps_the_rest() -> None:
    old = {
        "perceive": {
            "hint_only": ["cabinet"],
            "sim_segmenter": {"miss_base": 0.1, "rules": {"score_thr_c": 0.6}},
        },
        "map": {"skip_labels": ["stove"]},
    }
    before = copy.deepcopy(old)
    new = migrate_moved_keys(old, source="a.mcap")
    assert new == {
        "perceive": {
            "hint_only": ["cabinet"],
            "sim_segmenter": {"miss_base": 0.1},
            "rules": {"score_thr_c": 0.6},
        },
        "map": {"skip_labels": ["stove"]},
    }
    assert old == before  # the input is not modified
    unmoved = {"perceive": {"rules": {"nms_iou": 0.8}, "sim_segmenter": {"miss_base": 0.1}}}
    assert migrate_moved_keys(unmoved, source="b.toml") == unmoved


def test_migration_refuses_a_key_set_at_both_places() -> None:
    both = {"perceive": {"rules": {"nms_iou": 0.8}, "sim_segmenter": {"rules": {"nms_iou": 0.7}}}}
    with pytest.raises(
        ConfigError, match=r"both\.toml: .*'perceive\.sim_segmenter\.rules' and 'perceive\.rules'"
    ):
        migrate_moved_keys(both, source="both.toml")


def test_recipes_and_sets_with_the_old_key_resolve_to_the_new_one() -> None:
    recipe = Recipe(
        "old.toml", {"perceive": {"sim_segmenter": {"miss_base": 0.1, "rules": {"score_thr_c": 0.6}}}}, {}, {}
    )
    cfg = resolve_config(_default(), [recipe], ["perceive.sim_segmenter.rules.nms_iou=0.8"])
    assert cfg.perceive.rules.score_thr_c == 0.6
    assert cfg.perceive.rules.nms_iou == 0.8
    assert cfg.perceive.sim_segmenter.miss_base == 0.1
    whole = resolve_config(_default(), (), ["perceive.sim_segmenter.rules={ score_thr_u = 0.7 }"])
    assert whole.perceive.rules.score_thr_u == 0.7
    moved = r"--set perceive\.sim_segmenter\.rules\.score_thr_c \(moved to perceive\.rules\.score_thr_c\): "
    with pytest.raises(ConfigError, match=moved + r"'perceive\.rules\.score_thr_c' must be <= 1\.0"):
        resolve_config(_default(), (), ["perceive.sim_segmenter.rules.score_thr_c=2.0"])


def test_an_older_logs_recorded_config_resolves_with_the_rules_at_the_new_place() -> None:
    recorded = _old_layout(
        config_to_dict(resolve_config(_default(), (), ["perceive.rules.coverage_thr=0.9"]))
    )
    assert "rules" not in recorded["perceive"]
    cfg = resolve_config(_default(), [Recipe("old.mcap (recorded config)", recorded, {}, {})])
    assert cfg.perceive.rules.coverage_thr == 0.9
    assert config_to_dict(cfg) == _new_layout(recorded)


def test_a_log_recorded_with_the_old_key_replays_from_perceive(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A log whose recorded config has ``perceive.sim_segmenter.rules`` (as older fslam wrote it) replays from
    perceive with every channel identical: the rules are read at ``perceive.rules`` and the segmenter's
    cassette requests, which hold them, still match."""
    parent = tmp_path / "old.mcap"
    preset = find_preset("synthetic-tiny")
    assert preset is not None
    to_metadata = RunInfo.to_metadata

    def old_metadata(self: RunInfo) -> dict[str, str]:
        return to_metadata(dataclasses.replace(self, config=_old_layout(self.config)))

    with monkeypatch.context() as m:
        m.setattr(RunInfo, "to_metadata", old_metadata)
        record(
            pipeline_name="functional-slam",
            source_name="synthetic",
            recipes=[load_recipe(preset)],
            sets=["run.max_frames=9", "perceive.rules.score_thr_c=0.55"],
            out=parent,
        )
    log = open_log(parent)
    assert log.run_info.config["perceive"]["sim_segmenter"]["rules"]["score_thr_c"] == 0.55
    assert "rules" not in log.run_info.config["perceive"]
    requests = [
        json.loads(e.request_json)
        for r in log.read_topic("/perceive/cassette")
        for e in r.entries
        if e.service == "segmenter"
    ]
    assert requests
    # the layout of the segmenter request older logs hold: the rules inside the segmenter's config
    assert all(q["config"]["rules"]["score_thr_c"] == 0.55 and "miss_base" in q["config"] for q in requests)

    out = tmp_path / "replay.mcap"
    replay(parent, out=out, from_stage="perceive")  # cassette mode replay: a changed request is a miss
    res = diff_logs(log, open_log(out))
    assert res.identical, [(c.topic, c.first_frame, c.reason) for c in res.differing()]
    replayed = open_log(out).run_info.config["perceive"]
    assert replayed["rules"]["score_thr_c"] == 0.55
    assert "rules" not in replayed["sim_segmenter"]

    # the rules feed the segmenter's requests (a change is a cassette miss) and its output
    nothing_passes = [f"perceive.rules.score_thr_{r}=1.0" for r in "ocu"]
    with pytest.raises(CassetteMissError):
        replay(parent, out=tmp_path / "miss.mcap", from_stage="perceive", sets=nothing_passes)
    filled = tmp_path / "fill.mcap"
    replay(parent, out=filled, from_stage="perceive", sets=[*nothing_passes, 'cassette.mode="fill"'])
    assert sum(len(s.detections) for s in log.read_topic("/perceive/detections")) > 0
    assert sum(len(s.detections) for s in open_log(filled).read_topic("/perceive/detections")) == 0
