"""Configs: paper defaults, and bad values rejected with errors that name the field and the limit."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from client.agents import DDPGConfig, SACConfig, TD3Config, parse_agent_config


def test_paper_defaults() -> None:
    c = SACConfig()
    assert (c.actor_lr, c.critic_lr, c.alpha_lr, c.gamma, c.tau) == (1e-4, 3e-4, 2e-4, 0.99, 0.005)
    assert (c.buffer_size, c.batch_size, c.actor_hidden, c.critic_hidden) == (10_000, 512, (128,) * 4, (128,) * 3)
    assert (c.action_low, c.action_high, c.obs_dim) == (-0.2, 1.0, 53)
    assert c.resolved_target_entropy == -1.0
    t = TD3Config()
    assert (t.policy_noise, t.noise_clip, t.policy_delay, t.exploration_noise) == (0.2, 0.5, 2, 0.1)
    assert DDPGConfig().exploration_noise == 0.1


@pytest.mark.parametrize(
    ("model", "field", "value", "limit"),
    [
        (SACConfig, "tau", 2.0, "less than or equal to 1"),
        (SACConfig, "tau", 0.0, "greater than 0"),
        (SACConfig, "gamma", 1.5, "less than or equal to 1"),
        (SACConfig, "actor_lr", -1e-4, "greater than 0"),
        (SACConfig, "batch_size", 0, "greater than 0"),
        (SACConfig, "init_alpha", 0.0, "greater than 0"),
        (TD3Config, "policy_delay", 0, "greater than or equal to 1"),
        (DDPGConfig, "exploration_noise", -0.1, "greater than or equal to 0"),
    ],
)
def test_out_of_range_names_field_value_and_limit(model, field: str, value, limit: str) -> None:
    with pytest.raises(ValidationError) as err:
        model(**{field: value})
    msg = str(err.value)
    assert field in msg and limit in msg and str(value) in msg


def test_hidden_widths_must_be_positive() -> None:
    with pytest.raises(ValidationError, match=r"actor_hidden\.1\n.*greater than 0"):
        SACConfig(actor_hidden=(128, 0))


def test_unknown_field_is_named() -> None:
    with pytest.raises(ValidationError, match=r"lerning_rate\n.*Extra inputs are not permitted"):
        SACConfig(lerning_rate=1e-3)


def test_action_bounds_must_be_ordered() -> None:
    with pytest.raises(ValidationError, match=r"action_low \(1\.0\) must be less than action_high \(-0\.2\)"):
        SACConfig(action_low=1.0, action_high=-0.2)


def test_parse_picks_the_model_by_algo_and_rejects_unknown_algo() -> None:
    assert isinstance(parse_agent_config({"algo": "td3", "policy_delay": 3}), TD3Config)
    assert isinstance(parse_agent_config({"algo": "sac"}), SACConfig)
    with pytest.raises(ValidationError, match=r"'ppo'.*'sac', 'sac-discrete', 'ddpg', 'td3'"):
        parse_agent_config({"algo": "ppo"})
    with pytest.raises(ValidationError, match="policy_delay"):
        parse_agent_config({"algo": "sac", "policy_delay": 2})  # a TD3 field on SAC


def test_flower_run_config_carries_the_initial_temperature_to_sac_clients_only() -> None:
    from client.rounds import agent_for
    from common.run_spec import RunSpec

    sac = agent_for(RunSpec.from_flower({"init-alpha": 0.02, "num-evs": 3}), 0)
    assert sac.config.init_alpha == 0.02
    assert float(sac.temperature.alpha().detach()[0]) == pytest.approx(0.02)
    td3 = agent_for(RunSpec.from_flower({"init-alpha": 0.02, "algo": "td3-marl", "num-evs": 3}), 0)
    assert td3.config.algo == "td3"
    with pytest.raises(ValueError, match="init-alpha"):
        RunSpec.from_flower({"init-alpha": 0.0})
