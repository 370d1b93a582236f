"""Shapes, squashing bounds and log-prob of the agents' policies."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from client.agents import DDPGConfig, DiscreteSACConfig, SACAgent, SACConfig, TD3Config, make_agent
from client.agents.base import squash_to_bounds
from client.agents.sac import gaussian_log_prob, reparameterised_sample, tanh_log_det

pytestmark = pytest.mark.usefixtures("one_torch_thread")


LOW, HIGH = -0.2, 1.0
CONFIGS = [SACConfig(), DiscreteSACConfig(), DDPGConfig(), TD3Config()]


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: c.algo)
@pytest.mark.parametrize("deterministic", [False, True])
def test_act_shape_dtype_and_bounds(config, deterministic: bool) -> None:
    agent = make_agent(config, 5, seed=0)
    obs = np.random.default_rng(0).standard_normal((5, 53)).astype(np.float32) * 10
    a = agent.act(obs, deterministic=deterministic)
    assert a.shape == (5, 1) and a.dtype == np.float32
    assert np.all(a >= LOW) and np.all(a <= HIGH)


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: c.algo)
def test_act_rejects_wrong_obs_shape(config) -> None:
    agent = make_agent(config, 3, seed=0)
    with pytest.raises(ValueError, match=r"obs: shape \(2, 53\), expected \(3, 53\)"):
        agent.act(np.zeros((2, 53), np.float32))


def test_squash_maps_onto_bounds() -> None:
    y = torch.tensor([-1.0, 0.0, 1.0])
    out = squash_to_bounds(y, LOW, HIGH)
    assert torch.allclose(out, torch.tensor([LOW, 0.4, HIGH]))
    # float32 rounding of c - s would land just below -0.2 without the clamp
    assert out[0].item() >= torch.tensor(LOW).item()


def test_saturated_actions_hit_bounds_with_finite_log_prob() -> None:
    agent = SACAgent(SACConfig(), 2, seed=0)
    mu = torch.tensor([[[40.0]], [[-40.0]]])  # tanh rounds to +-1 in float32
    log_std = torch.zeros_like(mu)
    eps = torch.zeros_like(mu)
    u = reparameterised_sample(mu, log_std, eps)
    a = squash_to_bounds(torch.tanh(u), agent.low, agent.high)
    assert torch.equal(a.flatten(), torch.tensor([HIGH, LOW]))  # exactly the float32 bounds
    log_prob = gaussian_log_prob(u, mu, log_std) - tanh_log_det(u, agent.scale)
    assert torch.isfinite(log_prob).all()


def test_sampled_actions_within_bounds_under_extreme_weights() -> None:
    agent = SACAgent(SACConfig(), 3, seed=1)
    with torch.no_grad():
        for p in agent.actor.parameters():
            p.mul_(50.0)
    obs = torch.randn(3, 256, 53) * 5
    a, log_prob = agent.sample_action(obs, torch.randn(3, 256, 1))
    assert a.shape == (3, 256, 1) and log_prob.shape == (3, 256)
    assert (a >= LOW).all() and (a <= HIGH).all()
    assert torch.isfinite(log_prob).all()


def test_log_prob_is_density_of_squashed_action() -> None:
    """log pi(a) = log N(u) - log|da/du|: compare with torch's Normal and an autograd derivative."""
    mu, log_std = torch.tensor([[[0.3]]]), torch.tensor([[[-0.5]]])
    u = torch.tensor([[[1.7]]], requires_grad=True)
    ref = torch.distributions.Normal(mu, log_std.exp()).log_prob(u).sum(-1)
    assert torch.allclose(gaussian_log_prob(u, mu, log_std), ref)
    a = squash_to_bounds(torch.tanh(u), LOW, HIGH)
    (da_du,) = torch.autograd.grad(a.sum(), u)
    assert torch.allclose(tanh_log_det(u.detach(), 0.6), da_du.log().sum(-1), atol=1e-6)


def test_log_prob_integrates_to_one_over_the_action_range() -> None:
    """The squashed density integrates to 1 over [-0.2, 1.0] (numerical check of the correction)."""
    mu, log_std = torch.tensor(0.2), torch.tensor(-0.3)
    u = torch.linspace(-12, 12, 200_001, dtype=torch.float64)
    a = 0.4 + 0.6 * torch.tanh(u)
    log_p = gaussian_log_prob(u[:, None], mu.double(), log_std.double()) - tanh_log_det(u[:, None], 0.6)
    integral = torch.trapezoid(log_p.exp(), a).item()
    assert integral == pytest.approx(1.0, abs=1e-4)


def test_deterministic_action_is_squashed_mean() -> None:
    agent = SACAgent(SACConfig(), 4, seed=3)
    obs = np.random.default_rng(1).standard_normal((4, 53)).astype(np.float32)
    mu, _ = agent.actor(torch.from_numpy(obs).unsqueeze(1))
    expected = (0.4 + 0.6 * torch.tanh(mu)).squeeze(1).detach().numpy()
    np.testing.assert_allclose(agent.act(obs, deterministic=True), expected, rtol=0, atol=1e-7)
    # deterministic acting consumes no randomness and repeats itself
    state = [g.get_state() for g in agent.act_generators]
    np.testing.assert_array_equal(agent.act(obs, deterministic=True), agent.act(obs, deterministic=True))
    assert all(torch.equal(s, g.get_state()) for s, g in zip(state, agent.act_generators, strict=True))


def test_stochastic_actions_vary_and_have_entropy() -> None:
    agent = SACAgent(SACConfig(), 1, seed=0)
    obs = np.zeros((1, 53), np.float32)
    draws = np.array([agent.act(obs)[0, 0] for _ in range(200)])
    assert draws.std() > 0.05  # initial sigma ~ 1 before squashing


def test_network_sizes_are_the_papers() -> None:
    agent = SACAgent(SACConfig(), 2, seed=0)
    shapes = {k: tuple(v.shape) for k, v in agent.federated_arrays().items()}
    assert [s for k, s in shapes.items() if k.startswith("actor.trunk")] == [
        (2, 53, 128), (2, 1, 128), (2, 128, 128), (2, 1, 128), (2, 128, 128), (2, 1, 128), (2, 128, 128), (2, 1, 128),
    ]  # fmt: skip
    assert shapes["actor.mu.weight"] == (2, 128, 1) and shapes["actor.log_std.weight"] == (2, 128, 1)
    assert [s for k, s in shapes.items() if k.startswith("critic1.") and k.endswith("weight")] == [
        (2, 54, 128), (2, 128, 128), (2, 128, 128), (2, 128, 1),
    ]  # fmt: skip
    assert math.isclose(agent.target_entropy, -1.0)


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: c.algo)
def test_agents_satisfy_the_protocol(config) -> None:
    from client.agents import Agent

    assert isinstance(make_agent(config, 1, seed=0), Agent)
