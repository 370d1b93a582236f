"""Same seed => the same weights after k updates, bit for bit; another seed => other weights."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from client.agents import DDPGConfig, DiscreteSACConfig, SACConfig, TD3Config, make_agent

pytestmark = pytest.mark.usefixtures("one_torch_thread")


CONFIGS = [SACConfig(batch_size=32), DiscreteSACConfig(batch_size=32), DDPGConfig(batch_size=32),
           TD3Config(batch_size=32)]


def train(config, seed: int, k: int = 4) -> dict[str, torch.Tensor]:
    agent = make_agent(config, 3, seed=seed)
    rng = np.random.default_rng(0)  # the same environment data for every seed
    for _ in range(40):
        obs = rng.standard_normal((3, 53), dtype=np.float32)
        agent.replay.add(obs, agent.act(obs), rng.standard_normal(3, dtype=np.float32), obs, np.zeros(3, np.float32))
    for _ in range(k):
        agent.update(agent.sample_batch())
    return agent.nets.state_dict()


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: c.algo)
def test_same_seed_same_weights_bit_for_bit(config) -> None:
    a, b = train(config, 42), train(config, 42)
    for k in a:
        assert torch.equal(a[k], b[k]), k


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: c.algo)
def test_other_seed_other_weights(config) -> None:
    a, b = train(config, 42), train(config, 43)
    assert not torch.equal(a["actor.trunk.layers.0.weight"], b["actor.trunk.layers.0.weight"])


def test_updates_change_the_weights_and_losses_are_finite() -> None:
    agent = make_agent(SACConfig(batch_size=32), 2, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(40):
        obs = rng.standard_normal((2, 53), dtype=np.float32)
        agent.replay.add(obs, agent.act(obs), rng.standard_normal(2, dtype=np.float32), obs, np.zeros(2, np.float32))
    before = {k: v.clone() for k, v in agent.nets.state_dict().items()}
    metrics = agent.update(agent.sample_batch())
    assert set(metrics) == {"critic_loss", "actor_loss", "alpha_loss", "alpha", "entropy"}
    assert all(v.shape == (2,) and np.isfinite(v).all() for v in metrics.values())
    after = agent.nets.state_dict()
    for name in ("actor.mu.weight", "critic1.q.weight", "critic2.q.weight", "temperature.log_alpha"):
        assert not torch.equal(before[name], after[name]), f"{name} not updated"
    # target critics move by tau only: theta_hat' = theta_hat + tau (theta' - theta_hat)
    t0, c1 = before["critic1_target.q.weight"], after["critic1.q.weight"]
    torch.testing.assert_close(after["critic1_target.q.weight"], t0 + 0.005 * (c1 - t0))
