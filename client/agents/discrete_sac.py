"""SAC-Discrete for N EV agents at once: SAC over a set of charging levels that holds exactly 0.

Beyond the paper, whose policy is a squashed Gaussian: a Gaussian never requests exactly 0, and eq. (16)
charges any non-zero request the full penalty of its sign, so idling, the grid's free choice, is out of
its reach. Here the policy pi(.|s) is a categorical distribution over K levels (config.levels, e.g.
-0.2, 0, 0.5, 1.0) and idling is one of them. The losses are SAC's with the expectation over actions
taken exactly instead of by the reparameterisation of Eq. (22), as Christodoulou (2019), CleanRL's
``sac_atari.py`` and Tianshou's ``DiscreteSACPolicy`` write them; each is one function:

* ``discrete_soft_value``     -- V(s) = sum_a pi(a|s) [min_k Q_k(s, a) - alpha log pi(a|s)], the bracket of
  Eqs. (19)/(24) in expectation over a' ~ pi;
* ``critic_loss`` (client.agents.sac) -- Eqs. (19)/(24) on Q_k(s, a) of the stored level;
* ``discrete_actor_loss``     -- Eqs. (20)/(25): sum_a pi(a|s) [alpha log pi(a|s) - min_k Q_k(s, a)];
* ``discrete_temperature_loss`` -- Eq. (23): sum_a pi(a|s) [-alpha (log pi(a|s) + H)], H = scale * log K.

The critics map a state to the K values Q(s, .) at once. Replay stores the level's rate, as it stores
the Gaussian's action, and the update reads the level's index back (the level nearest the stored rate).
With ``config.ev_phase`` each agent's networks also see its own fixed phase, a number in [0, 1) drawn
from (seed, agent id): an input that differs between EVs in the same state, so that one averaged policy
can send them to different slots. Acting: the test action is the most probable level (``deterministic``)
or a draw from pi, by inverse CDF on one uniform number from each agent's own generator. Reductions follow
client.agents.sac: means over each agent's batch, sums over agents.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from client.agents.base import STREAM_PHASE, agent_seed
from client.agents.config import DiscreteSACConfig
from client.agents.networks import CategoricalActor, LevelCritic
from client.agents.replay import Batch
from client.agents.sac import SoftActorCritic, critic_loss


def discrete_soft_value(probs: torch.Tensor, log_probs: torch.Tensor, q1: torch.Tensor, q2: torch.Tensor,
                        alpha: torch.Tensor) -> torch.Tensor:
    """V(s) = E_{a ~ pi}[min_k Q_k(s, a) - alpha log pi(a|s)]; all inputs (N, B, K), alpha (N,) -> (N, B)."""
    return (probs * (torch.minimum(q1, q2) - alpha[:, None, None] * log_probs)).sum(-1)


def discrete_actor_loss(probs: torch.Tensor, log_probs: torch.Tensor, q1: torch.Tensor, q2: torch.Tensor,
                        alpha: torch.Tensor) -> torch.Tensor:
    """Eqs. (20)/(25) in expectation over the levels: E_s[sum_a pi (alpha log pi - min_k Q_k)], per agent -> (N,)."""
    return (probs * (alpha[:, None, None] * log_probs - torch.minimum(q1, q2))).sum(-1).mean(-1)


def discrete_temperature_loss(log_alpha: torch.Tensor, probs: torch.Tensor, log_probs: torch.Tensor,
                              target_entropy: float) -> torch.Tensor:
    """Eq. (23) in expectation over the levels: E_s[sum_a pi (-alpha (log pi + H))], pi held constant -> (N,)."""
    inner = (probs * (log_probs + target_entropy)).sum(-1).detach()
    return (-log_alpha.exp()[:, None] * inner).mean(-1)


class DiscreteSACAgent(SoftActorCritic):
    """N independent SAC-Discrete agents (categorical actor, twin Q(s, .) critics, targets, alpha_i)."""

    config: DiscreteSACConfig

    def _networks(self) -> tuple[nn.Module, Callable[[], nn.Module]]:
        c, g = self.config, self.init_generators
        k = len(c.levels)
        self.levels = torch.tensor(c.levels, dtype=torch.float32, device=self.device)
        # (N, 1, 1): agent i's phase from its own (seed, id) stream, so it does not depend on its neighbours
        phases = [np.random.default_rng(agent_seed(self.seed, i, STREAM_PHASE)).random() for i in self.agent_ids]
        self.phase = torch.tensor(phases, dtype=torch.float32, device=self.device)[:, None, None]
        return (CategoricalActor(c.net_obs_dim, k, c.actor_hidden, g),
                lambda: LevelCritic(c.net_obs_dim, k, c.critic_hidden, g, c.critic_layer_norm))

    # ---------------------------------------------------------------- levels
    def level_index(self, actions: torch.Tensor) -> torch.Tensor:
        """The index of the level each stored rate is (the nearest level): (N, B, 1) -> (N, B) int64."""
        return (actions - self.levels).abs().argmin(-1)

    def from_uniform(self, actions: np.ndarray) -> np.ndarray:
        """The level of a warm-up draw uniform over [action_low, action_high]: uniform over the K levels."""
        c, k = self.config, len(self.config.levels)
        u = (np.asarray(actions, dtype=np.float64) - c.action_low) / (c.action_high - c.action_low)
        return np.asarray(c.levels, dtype=np.float32)[np.clip(np.floor(u * k).astype(np.int64), 0, k - 1)]

    def inputs(self, obs: torch.Tensor, sl: slice = slice(None)) -> torch.Tensor:
        """The networks' input for agents `sl`: the state, and each agent's phase beside it (config.ev_phase)."""
        if not self.config.ev_phase:
            return obs
        return torch.cat([obs, self.phase[sl].expand(-1, obs.shape[1], 1)], dim=-1)

    # ---------------------------------------------------------------- policy
    def policy(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """pi(.|s) and log pi(.|s): obs (N, B, obs_dim) -> two (N, B, K)."""
        log_probs = torch.log_softmax(self.actor(self.inputs(obs)), dim=-1)
        return log_probs.exp(), log_probs

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """obs (N, obs_dim) -> rates (N, 1), each one of the levels: the most probable, or a draw from pi."""
        probs, _ = self.policy(self._obs_tensor(obs))
        probs = probs[:, 0]  # (N, K)
        if deterministic:
            index = probs.argmax(-1)
        else:
            u = torch.stack([torch.rand((1,), generator=g) for g in self.act_generators]).to(self.device)
            # inverse CDF; the clamp keeps float round-off in the last cumulative sum off the end
            index = (torch.cumsum(probs, -1) <= u).sum(-1).clamp(max=probs.shape[-1] - 1)
        return self.levels[index][:, None].cpu().numpy()

    # ---------------------------------------------------------------- learning
    def update(self, batch: Batch) -> dict[str, np.ndarray]:
        """One gradient step for every agent: critics, actor, alpha, targets (chunked as in client.agents.base)."""
        c = self.config
        n, b = batch.obs.shape[:2]
        if n != self.n_agents:
            raise ValueError(f"batch: {n} agents, this agent object has {self.n_agents}")
        alpha = self.temperature.alpha().detach()
        q_loss = torch.empty(n, device=self.device)
        pi_loss = torch.empty(n, device=self.device)
        probs_all = torch.empty(n, b, len(c.levels), device=self.device)
        log_probs_all = torch.empty_like(probs_all)
        index = self.level_index(batch.actions)[..., None]  # (N, B, 1)
        obs, next_obs = self.inputs(batch.obs), self.inputs(batch.next_obs)

        # Critics, Eqs. (19)/(24): the target's soft value is an exact expectation over the next levels.
        for sl in self.chunks():
            p = self.chunk_params(sl, ("actor", *self.CRITICS, *self.TARGET_CRITICS))
            with torch.no_grad():
                next_log_probs = torch.log_softmax(self.call("actor", p, next_obs[sl]), dim=-1)
                next_v = discrete_soft_value(next_log_probs.exp(), next_log_probs,
                                             self.call("critic1_target", p, next_obs[sl]),
                                             self.call("critic2_target", p, next_obs[sl]), alpha[sl])
                target = batch.rewards[sl] + c.gamma * (1.0 - batch.dones[sl]) * next_v
            q1 = self.call("critic1", p, obs[sl]).gather(-1, index[sl]).squeeze(-1)
            q2 = self.call("critic2", p, obs[sl]).gather(-1, index[sl]).squeeze(-1)
            loss = critic_loss(q1, q2, target)
            self.store_grads(loss.sum(), p, self.CRITICS, sl)
            q_loss[sl] = loss.detach()
        self.optimizers["critic"].step()

        # Actor, Eqs. (20)/(25), against the updated critics' values of every level (no gradient to them).
        for sl in self.chunks():
            p = self.chunk_params(sl, ("actor", *self.CRITICS))
            with torch.no_grad():
                q1, q2 = self.call("critic1", p, obs[sl]), self.call("critic2", p, obs[sl])
            log_probs = torch.log_softmax(self.call("actor", p, obs[sl]), dim=-1)
            probs = log_probs.exp()
            loss = discrete_actor_loss(probs, log_probs, q1, q2, alpha[sl])
            self.store_grads(loss.sum(), p, ("actor",), sl)
            pi_loss[sl], probs_all[sl], log_probs_all[sl] = loss.detach(), probs.detach(), log_probs.detach()
        self.optimizers["actor"].step()

        # Temperature, Eq. (23), with the actor step's policy.
        a_loss = discrete_temperature_loss(self.temperature.log_alpha, probs_all, log_probs_all, self.target_entropy)
        return self._close_update(a_loss, {"critic_loss": q_loss, "actor_loss": pi_loss, "alpha": alpha,
                                           "entropy": -(probs_all * log_probs_all).sum(-1).mean(-1)})
