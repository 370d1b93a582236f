"""SAC-Discrete (client.agents.discrete_sac): its levels, its seeded draws, the EV phase, and that it learns to idle."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from client.agents import DiscreteSACAgent, DiscreteSACConfig, make_agent
from client.agents.discrete_sac import discrete_actor_loss, discrete_soft_value
from common.run_profiles import build_spec
from common.task import agent_settings

pytestmark = pytest.mark.usefixtures("one_torch_thread")

LEVELS = (-0.2, 0.0, 0.5, 1.0)


def observations(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((n, 53)).astype(np.float32)


def test_actions_are_levels_and_the_mean_is_the_most_probable() -> None:
    agent = DiscreteSACAgent(DiscreteSACConfig(), 6, seed=3)
    obs = observations(6)
    for deterministic in (False, True):
        a = agent.act(obs, deterministic=deterministic)
        assert a.shape == (6, 1) and a.dtype == np.float32
        assert set(a.ravel().tolist()) <= set(np.float32(LEVELS).tolist())
    probs, _ = agent.policy(agent._obs_tensor(obs))
    np.testing.assert_array_equal(agent.act(obs, deterministic=True)[:, 0],
                                  np.float32(LEVELS)[probs[:, 0].argmax(-1).numpy()])


def test_the_idle_level_is_exactly_zero_and_the_stored_rate_reads_back_as_its_level() -> None:
    agent = DiscreteSACAgent(DiscreteSACConfig(), 1, seed=0)
    rates = torch.tensor(np.float32(LEVELS))[None, :, None]  # (1, 4, 1)
    assert agent.level_index(rates).tolist() == [[0, 1, 2, 3]]
    assert float(agent.levels[1]) == 0.0


def test_warm_up_draws_fall_on_each_level_alike() -> None:
    agent = DiscreteSACAgent(DiscreteSACConfig(), 1, seed=0)
    uniform = np.random.default_rng(1).uniform(-0.2, 1.0, (40_000, 1))
    counts = np.unique(agent.from_uniform(uniform), return_counts=True)[1]
    assert len(counts) == 4 and np.all(np.abs(counts / 40_000 - 0.25) < 0.01)


def test_sampled_test_actions_follow_the_evaluation_seed_alone() -> None:
    agent = DiscreteSACAgent(DiscreteSACConfig(), 8, seed=0)
    obs = observations(8)
    draws = []
    for seed in (7, 7, 8):
        agent.act(obs)  # training draws before the test change nothing
        agent.seed_test_actions(seed)
        draws.append(np.stack([agent.act(obs) for _ in range(20)]))
    np.testing.assert_array_equal(draws[0], draws[1])
    assert not np.array_equal(draws[0], draws[2])


def test_the_ev_phase_lets_one_averaged_policy_tell_evs_apart() -> None:
    obs = np.repeat(observations(1), 4, axis=0)  # four EVs in the same state
    for phase in (False, True):
        agent = DiscreteSACAgent(DiscreteSACConfig(ev_phase=phase), 4, seed=0)
        one = {k: np.repeat(v[:1], 4, axis=0) for k, v in agent.federated_arrays().items()}  # FedAvg's broadcast
        agent.set_federated_arrays(one)
        probs = agent.policy(agent._obs_tensor(obs))[0][:, 0]
        assert torch.allclose(probs[0], probs[1]) is not phase
    assert DiscreteSACConfig(ev_phase=True).net_obs_dim == 54


def test_soft_value_and_actor_loss_are_the_expectations_over_levels() -> None:
    probs = torch.tensor([[[0.25, 0.75]]])
    log_probs = probs.log()
    q1, q2 = torch.tensor([[[1.0, 2.0]]]), torch.tensor([[[0.5, 3.0]]])
    alpha = torch.tensor([0.1])
    v = 0.25 * (0.5 - 0.1 * math.log(0.25)) + 0.75 * (2.0 - 0.1 * math.log(0.75))
    assert discrete_soft_value(probs, log_probs, q1, q2, alpha).item() == pytest.approx(v, rel=1e-6)
    assert discrete_actor_loss(probs, log_probs, q1, q2, alpha).item() == pytest.approx(-v, rel=1e-6)


def test_it_learns_to_idle_where_idling_pays() -> None:
    """A one-slot task: the reward is -|a|, so the idle level 0 is the best; after training it is the mean."""
    agent = make_agent(DiscreteSACConfig(batch_size=64, init_alpha=0.05, gamma=0.0), 1, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(256):
        obs = rng.standard_normal((1, 53)).astype(np.float32)
        a = agent.from_uniform(rng.uniform(-0.2, 1.0, (1, 1)))
        agent.replay.add(obs, a.astype(np.float32), -np.abs(a[:, 0]).astype(np.float32), obs, np.ones(1, np.float32))
    for _ in range(300):
        agent.update(agent.sample_batch())
    test = np.stack([agent.act(observations(1, s), deterministic=True)[0, 0] for s in range(20)])
    assert np.mean(test == 0.0) >= 0.9, test


@pytest.mark.parametrize("levels, match", [((0.0, 0.5, 0.25), "increasing"), ((-0.2, 0.5, 1.0), "hold 0"),
                                           ((-0.5, 0.0, 1.0), "within")])
def test_bad_levels_are_refused_naming_why(levels, match) -> None:
    with pytest.raises(ValidationError, match=match):
        DiscreteSACConfig(levels=levels)


def test_the_run_spec_gives_the_discrete_head_its_levels_and_entropy() -> None:
    run = build_spec("quick", {"algo": "fedsac-discrete", "action_levels": "-0.2 0 0.25 1",
                               "target_entropy_scale": 0.5})
    settings = agent_settings(run)
    assert (settings["algo"], settings["levels"], settings["target_entropy_scale"]) == (
        "sac-discrete", (-0.2, 0.0, 0.25, 1.0), 0.5)
    agent = make_agent(DiscreteSACConfig(**{k: v for k, v in settings.items() if k != "algo"}), 1, seed=0)
    assert agent.target_entropy == pytest.approx(0.5 * math.log(4))
    with pytest.raises(ValueError, match="action-levels"):
        build_spec("quick", {"action_levels": "-0.2 0.5 1"})
    assert "levels" not in agent_settings(build_spec("quick"))  # the paper's fedsac stays Gaussian
