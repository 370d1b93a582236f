"""Soft Actor-Critic for N EV agents at once (§III.A, Algorithm 1; settings of §IV.A).

Eq. (18) is the maximum-entropy objective the losses below optimise; no single function evaluates it
(it is an expectation over whole trajectories). Each other equation is one function:

* Eq. (21) ``gaussian_log_prob``  -- log-density of the Gaussian policy N(mu, sigma^2) (pre-squash).
* Eq. (22) ``reparameterised_sample`` -- u = mu + eps * sigma, eps ~ N(0, 1).
* Eq. (19)/(24) ``critic_loss`` -- soft Bellman residual of both critics against ``soft_q_target``.
* Eq. (20)/(25) ``actor_loss`` -- E[alpha log pi - min_k Q_k].
* Eq. (23) ``temperature_loss`` -- E[-alpha (log pi + H)].

Squashing (the paper's Gaussian is unbounded; the action is a charging rate in [-0.2, 1.0]):
    u ~ N(mu, sigma^2),   a = c + s * tanh(u),   c = (high + low) / 2 = 0.4,   s = (high - low) / 2 = 0.6.
By the change of variables, per action dimension,
    log pi(a|s) = log N(u; mu, sigma^2) - log s - log(1 - tanh(u)^2),
and log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)) is evaluated in that exact, stable form, so the
log-prob stays finite even where tanh(u) rounds to +-1 in float32 (actions exactly at the bounds).
The deterministic (evaluation) action is the squashed mean c + s * tanh(mu).

Reductions: every loss is a mean over the agent's batch, and the agents' losses are *summed*, so each
agent's gradient is exactly its single-agent gradient (a mean over agents would scale it by 1/N).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from client.agents.base import BatchedAgent, per_agent_noise, soft_update, squash_to_bounds
from client.agents.config import SACConfig
from client.agents.networks import Critic, GaussianActor
from client.agents.replay import Batch

_LOG_2PI = math.log(2.0 * math.pi)
_LOG_2 = math.log(2.0)


def gaussian_log_prob(u: torch.Tensor, mu: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """Eq. (21): log N(u; mu, sigma^2), summed over the action dimension -> (N, B).

    (The paper prints the normaliser as 1/sqrt(2 pi sigma); the density is 1/sqrt(2 pi sigma^2).)
    """
    z = (u - mu) * torch.exp(-log_std)
    return (-0.5 * z.pow(2) - log_std - 0.5 * _LOG_2PI).sum(-1)


def reparameterised_sample(mu: torch.Tensor, log_std: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
    """Eq. (22): f_phi(eps; s) = mu_phi(s) + eps * sigma_phi(s), differentiable in phi."""
    return mu + eps * torch.exp(log_std)


def tanh_log_det(u: torch.Tensor, scale: float) -> torch.Tensor:
    """log |da/du| of a = c + scale * tanh(u), summed over the action dimension -> (N, B)."""
    return (math.log(scale) + 2.0 * (_LOG_2 - u - F.softplus(-2.0 * u))).sum(-1)


def soft_q_target(
    rewards: torch.Tensor,
    dones: torch.Tensor,
    next_q1: torch.Tensor,
    next_q2: torch.Tensor,
    next_log_prob: torch.Tensor,
    alpha: torch.Tensor,
    gamma: float,
) -> torch.Tensor:
    """Q_hat of Eqs. (19)/(24): r + gamma (1 - done) [min_k Q_hat_k(s', a') - alpha log pi(a'|s')].

    The bracket is the soft state value V(s') (unnumbered, §III.A). alpha has shape (N,), the rest (N, B).
    """
    next_v = torch.minimum(next_q1, next_q2) - alpha[:, None] * next_log_prob
    return rewards + gamma * (1.0 - dones) * next_v


def critic_loss(q1: torch.Tensor, q2: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Eqs. (19)/(24): sum_k E[1/2 (Q_k(s, a) - Q_hat)^2], per agent -> (N,)."""
    return 0.5 * ((q1 - target).pow(2).mean(-1) + (q2 - target).pow(2).mean(-1))


def actor_loss(log_prob: torch.Tensor, q1: torch.Tensor, q2: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """Eqs. (20)/(25): E[alpha log pi(a|s) - min_k Q_k(s, a)], a from Eq. (22); per agent -> (N,)."""
    return (alpha[:, None] * log_prob - torch.minimum(q1, q2)).mean(-1)


def temperature_loss(log_alpha: torch.Tensor, log_prob: torch.Tensor, target_entropy: float) -> torch.Tensor:
    """Eq. (23): E[-alpha log pi - alpha H] with alpha = exp(log_alpha); per agent -> (N,).

    Optimised in log alpha (keeps alpha > 0); log pi is treated as a constant, as in the SAC paper.
    """
    return (-log_alpha.exp()[:, None] * (log_prob.detach() + target_entropy)).mean(-1)


class Temperature(nn.Module):
    """Per-agent entropy temperature alpha_i, stored as log alpha (shape (N,))."""

    def __init__(self, n_agents: int, init_alpha: float) -> None:
        super().__init__()
        self.log_alpha = nn.Parameter(torch.full((n_agents,), math.log(init_alpha)))

    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()


class SACAgent(BatchedAgent):
    """N independent SAC agents (actor phi_i, twin critics theta_i^k, targets, alpha_i) on one agent axis."""

    FEDERATED = ("actor", "critic1", "critic2")
    TARGETS = (("critic1", "critic1_target"), ("critic2", "critic2_target"))

    def __init__(
        self,
        config: SACConfig,
        agent_ids: Sequence[int] | int,
        seed: int,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__(config, agent_ids, seed, device)
        self.config: SACConfig = config
        c, g = config, self.init_generators
        self.low, self.high = c.action_low, c.action_high
        self.scale = (c.action_high - c.action_low) / 2.0
        actor = GaussianActor(c.obs_dim, c.act_dim, c.actor_hidden, g, c.log_std_min, c.log_std_max)
        critic1 = Critic(c.obs_dim, c.act_dim, c.critic_hidden, g)
        critic2 = Critic(c.obs_dim, c.act_dim, c.critic_hidden, g)
        self.nets.update(
            actor=actor,
            critic1=critic1,
            critic2=critic2,
            critic1_target=Critic(c.obs_dim, c.act_dim, c.critic_hidden, g),
            critic2_target=Critic(c.obs_dim, c.act_dim, c.critic_hidden, g),
            temperature=Temperature(self.n_agents, c.init_alpha),
        )
        self.nets.to(self.device)
        for online, target in self.TARGETS:
            self.nets[target].load_state_dict(self.nets[online].state_dict())
            self.nets[target].requires_grad_(False)
        self.actor, self.critic1, self.critic2 = self.nets["actor"], self.nets["critic1"], self.nets["critic2"]
        self.critic1_target, self.critic2_target = self.nets["critic1_target"], self.nets["critic2_target"]
        self.temperature: Temperature = self.nets["temperature"]  # type: ignore[assignment]
        self.target_entropy = c.resolved_target_entropy
        self.optimizers = {
            "actor": self._optimizer(actor.parameters(), c.actor_lr),
            "critic": self._optimizer(iter([*critic1.parameters(), *critic2.parameters()]), c.critic_lr),
            "temperature": self._optimizer(self.temperature.parameters(), c.alpha_lr),
        }

    # ---------------------------------------------------------------- policy
    def sample_action(self, obs: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Squashed reparameterised action and its log-prob: obs (N, B, obs_dim) -> a (N, B, act), logp (N, B)."""
        mu, log_std = self.actor(obs)
        u = reparameterised_sample(mu, log_std, eps)
        log_prob = gaussian_log_prob(u, mu, log_std) - tanh_log_det(u, self.scale)
        return squash_to_bounds(torch.tanh(u), self.low, self.high), log_prob

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """obs (N, obs_dim) -> actions (N, act_dim) in [low, high]; deterministic = squashed mean."""
        x = self._obs_tensor(obs)
        if deterministic:
            mu, _ = self.actor(x)
            a = squash_to_bounds(torch.tanh(mu), self.low, self.high)
        else:
            eps = per_agent_noise(self.act_generators, (1, self.config.act_dim), self.device)
            a, _ = self.sample_action(x, eps)
        return a.squeeze(1).cpu().numpy()

    # ---------------------------------------------------------------- learning
    def update(self, batch: Batch) -> dict[str, np.ndarray]:
        """One gradient step of Algorithm 1 (lines 19-28) for every agent: critics, actor, alpha, targets."""
        c = self.config
        n, b = batch.obs.shape[:2]
        if n != self.n_agents:
            raise ValueError(f"batch: {n} agents, this agent object has {self.n_agents}")
        eps_next = per_agent_noise(self.update_generators, (b, c.act_dim), self.device)
        eps = per_agent_noise(self.update_generators, (b, c.act_dim), self.device)
        alpha = self.temperature.alpha().detach()

        # Critics, Eq. (24), against the target value computed with the target critics.
        with torch.no_grad():
            next_a, next_log_prob = self.sample_action(batch.next_obs, eps_next)
            target = soft_q_target(
                batch.rewards,
                batch.dones,
                self.critic1_target(batch.next_obs, next_a),
                self.critic2_target(batch.next_obs, next_a),
                next_log_prob,
                alpha,
                c.gamma,
            )
        q_loss = critic_loss(self.critic1(batch.obs, batch.actions), self.critic2(batch.obs, batch.actions), target)
        self.optimizers["critic"].zero_grad(set_to_none=True)
        q_loss.sum().backward()
        self.optimizers["critic"].step()

        # Actor, Eqs. (22) and (25). Critic weights are frozen here so backward skips their weight
        # gradients (about a third of the critic backward); the gradient still flows through a.
        a, log_prob = self.sample_action(batch.obs, eps)
        self.critic1.requires_grad_(False)
        self.critic2.requires_grad_(False)
        pi_loss = actor_loss(log_prob, self.critic1(batch.obs, a), self.critic2(batch.obs, a), alpha)
        self.optimizers["actor"].zero_grad(set_to_none=True)
        pi_loss.sum().backward()
        self.optimizers["actor"].step()
        self.critic1.requires_grad_(True)
        self.critic2.requires_grad_(True)

        # Temperature, Eq. (23), with the log-probs of the actor step.
        a_loss = temperature_loss(self.temperature.log_alpha, log_prob, self.target_entropy)
        self.optimizers["temperature"].zero_grad(set_to_none=True)
        a_loss.sum().backward()
        self.optimizers["temperature"].step()

        soft_update(self.critic1_target, self.critic1, c.tau)
        soft_update(self.critic2_target, self.critic2, c.tau)
        self.n_updates += 1
        return {
            "critic_loss": q_loss.detach().cpu().numpy(),
            "actor_loss": pi_loss.detach().cpu().numpy(),
            "alpha_loss": a_loss.detach().cpu().numpy(),
            "alpha": alpha.cpu().numpy(),
            "entropy": (-log_prob.detach().mean(-1)).cpu().numpy(),
        }
