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
from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch import nn

from client.agents.base import BatchedAgent, ChunkParams, per_agent_noise, soft_update, squash_to_bounds
from client.agents.config import DiscreteSACConfig, SACConfig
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
    return (math.log(scale) + 2.0 * (_LOG_2 - u - nn.functional.softplus(-2.0 * u))).sum(-1)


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


class SoftActorCritic(BatchedAgent):
    """What both SAC heads share (SACAgent's Gaussian, client.agents.discrete_sac's levels): an actor, twin
    critics and their targets (built in that order from each agent's init stream), a per-agent temperature
    alpha_i, their optimisers, and the update's last steps."""

    CRITICS: tuple[str, ...] = ("critic1", "critic2")
    TARGET_CRITICS: tuple[str, ...] = ("critic1_target", "critic2_target")
    FEDERATED: tuple[str, ...] = ("actor", *CRITICS)
    TARGETS: tuple[tuple[str, str], ...] = tuple(zip(CRITICS, TARGET_CRITICS, strict=True))

    def __init__(
        self,
        config: SACConfig | DiscreteSACConfig,
        agent_ids: Sequence[int] | int,
        seed: int,
        device: torch.device | str = "cpu",
        chunk_size: int | None = None,
    ) -> None:
        super().__init__(config, agent_ids, seed, device, chunk_size)
        c = config
        actor, critic = self._networks()
        nets = {"actor": actor, **{name: critic() for name in (*self.CRITICS, *self.TARGET_CRITICS)}}
        self.nets.update({**nets, "temperature": Temperature(self.n_agents, c.init_alpha)})
        self.nets.to(self.device)
        self.copy_online_to_targets()
        self.actor = self.nets["actor"]
        self.temperature: Temperature = self.nets["temperature"]  # type: ignore[assignment]
        self.target_entropy = c.resolved_target_entropy
        self.optimizers = {
            "actor": self._optimizer(self.actor.parameters(), c.actor_lr),
            "critic": self._critic_optimizer(c.critic_lr),
            "temperature": self._optimizer(self.temperature.parameters(), c.alpha_lr),
        }

    def _networks(self) -> tuple[nn.Module, Callable[[], nn.Module]]:
        """The head's actor and a maker of one (batched) critic, from the agent's init streams."""
        raise NotImplementedError

    def _close_update(self, a_loss: torch.Tensor, stats: dict[str, torch.Tensor]) -> dict[str, np.ndarray]:
        """The update's last steps: alpha by its loss `a_loss` (N,), the targets' Polyak step; `stats` and the
        temperature's as arrays."""
        self.optimizers["temperature"].zero_grad(set_to_none=True)
        a_loss.sum().backward()
        self.optimizers["temperature"].step()
        for online, target in self.TARGETS:
            soft_update(self.nets[target], self.nets[online], self.config.tau)
        self.n_updates += 1
        return {name: value.detach().cpu().numpy() for name, value in {**stats, "alpha_loss": a_loss}.items()}


class SACAgent(SoftActorCritic):
    """N independent SAC agents (actor phi_i, twin critics theta_i^k, targets, alpha_i) on one agent axis."""

    config: SACConfig

    def _networks(self) -> tuple[nn.Module, Callable[[], nn.Module]]:
        c, g = self.config, self.init_generators
        self.low, self.high = c.action_low, c.action_high
        self.scale = (c.action_high - c.action_low) / 2.0
        return (GaussianActor(c.obs_dim, c.act_dim, c.actor_hidden, g, c.log_std_min, c.log_std_max),
                lambda: Critic(c.obs_dim, c.act_dim, c.critic_hidden, g, c.critic_layer_norm))

    # ---------------------------------------------------------------- policy
    def sample_action(
        self, obs: torch.Tensor, eps: torch.Tensor, params: ChunkParams | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Squashed reparameterised action and its log-prob.

        obs (n, B, obs_dim), eps (n, B, act_dim) -> a (n, B, act_dim) in [low, high], log pi (n, B);
        ``params`` (a chunk's views) replaces the actor's weights, for a chunk of n agents.
        """
        mu, log_std = self.actor(obs) if params is None else self.call("actor", params, obs)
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
        """One gradient step of Algorithm 1 (lines 19-28) for every agent: critics, actor, alpha, targets.

        Each phase runs chunk by chunk along the agent axis (see ``base``), then steps all agents at once.
        """
        c = self.config
        n, b = batch.obs.shape[:2]
        if n != self.n_agents:
            raise ValueError(f"batch: {n} agents, this agent object has {self.n_agents}")
        eps_next = per_agent_noise(self.update_generators, (b, c.act_dim), self.device)
        eps = per_agent_noise(self.update_generators, (b, c.act_dim), self.device)
        alpha = self.temperature.alpha().detach()
        q_loss = torch.empty(n, device=self.device)
        pi_loss = torch.empty(n, device=self.device)
        log_prob = torch.empty(n, b, device=self.device)
        obs, act, next_obs = batch.obs, batch.actions, batch.next_obs

        # Critics, Eq. (24), against the target value computed with the target critics.
        for sl in self.chunks():
            p = self.chunk_params(sl, ("actor", *self.CRITICS, *self.TARGET_CRITICS))
            with torch.no_grad():
                next_a, next_log_prob = self.sample_action(next_obs[sl], eps_next[sl], p)
                target = soft_q_target(
                    batch.rewards[sl],
                    batch.dones[sl],
                    self.call("critic1_target", p, next_obs[sl], next_a),
                    self.call("critic2_target", p, next_obs[sl], next_a),
                    next_log_prob,
                    alpha[sl],
                    c.gamma,
                )
            q1, q2 = self.call("critic1", p, obs[sl], act[sl]), self.call("critic2", p, obs[sl], act[sl])
            loss = critic_loss(q1, q2, target)
            self.store_grads(loss.sum(), p, self.CRITICS, sl)
            q_loss[sl] = loss.detach()
        self.optimizers["critic"].step()

        # Actor, Eqs. (22) and (25), with the updated critics. Their weights enter as constants so the
        # backward skips their weight gradients; the gradient still flows through the action a.
        for sl in self.chunks():
            p = self.chunk_params(sl, ("actor", *self.CRITICS))
            frozen = {net: {k: v.detach() for k, v in p[net].items()} for net in self.CRITICS}
            a, lp = self.sample_action(obs[sl], eps[sl], p)
            q1, q2 = self.call("critic1", frozen, obs[sl], a), self.call("critic2", frozen, obs[sl], a)
            loss = actor_loss(lp, q1, q2, alpha[sl])
            self.store_grads(loss.sum(), p, ("actor",), sl)
            pi_loss[sl], log_prob[sl] = loss.detach(), lp.detach()
        self.optimizers["actor"].step()

        # Temperature, Eq. (23), with the log-probs of the actor step.
        a_loss = temperature_loss(self.temperature.log_alpha, log_prob, self.target_entropy)
        return self._close_update(a_loss, {"critic_loss": q_loss, "actor_loss": pi_loss, "alpha": alpha,
                                           "entropy": -log_prob.mean(-1)})
