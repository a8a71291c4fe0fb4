"""Configs: frozen, JSON round trip, loud failures."""

from __future__ import annotations

import dataclasses
import json

import pytest

from shared.vlwa.config import ExpertConfig, FASTConfig, PolicyConfig, WMConfig, differences, from_dict, to_dict


@pytest.mark.parametrize(
    "config",
    [
        PolicyConfig(),
        PolicyConfig(wm=None),
        PolicyConfig(action_space="padded", wm=WMConfig(latent_conditioning=False)),
    ],
)
def test_json_round_trip(config: PolicyConfig) -> None:
    assert from_dict(PolicyConfig, json.loads(json.dumps(to_dict(config)))) == config


def test_frozen_and_strict() -> None:
    cfg = PolicyConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.lambda_fm = 2.0  # type: ignore[misc]
    data = to_dict(cfg)
    data["expert"]["depth"] = 3
    with pytest.raises(ValueError, match="unknown fields \\['depth'\\]"):
        from_dict(PolicyConfig, data)
    data = to_dict(cfg)
    del data["expert"]["layers"]
    with pytest.raises(ValueError, match="missing fields \\['layers'\\]"):
        from_dict(PolicyConfig, data)
    data = to_dict(cfg)
    del data["expert"]["train_prefix_delay"], data["expert"]["train_prefix_prob"]  # saved before they existed
    assert from_dict(PolicyConfig, data) == cfg
    data = to_dict(cfg)
    data["action_space"] = "native"
    with pytest.raises(ValueError, match="action_space"):
        from_dict(PolicyConfig, data)
    with pytest.raises(ValueError, match="horizon"):
        PolicyConfig(expert=ExpertConfig(horizon=8), fast=FASTConfig(horizon=16))


@pytest.mark.parametrize("config", [ExpertConfig, WMConfig])
def test_an_unknown_tau_schedule_is_refused_when_the_config_is_built(config: type) -> None:
    with pytest.raises(ValueError, match="tau_schedule"):
        config(tau_schedule="cosine")


def test_differences_names_every_changed_leaf_and_nothing_else() -> None:
    base = PolicyConfig()
    expert = dataclasses.replace(base.expert, wm_drop=0.5, layers=base.expert.layers + 1)
    changed = dataclasses.replace(base, expert=expert)
    assert differences(base, base) == []
    assert differences(base, changed) == [
        ("expert.layers", base.expert.layers, base.expert.layers + 1),
        ("expert.wm_drop", 0.0, 0.5),
    ]
