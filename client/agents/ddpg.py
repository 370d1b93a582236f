"""DDPG baseline for N EV agents at once (§IV.E "DDPG-MADRL"; Lillicrap et al. 2016).

Same network sizes as SAC (actor 4 x 128, critic 3 x 128 on [s, a]) and the paper's shared settings
(lr 1e-4 / 3e-4, batch 512, buffer 10,000, gamma 0.99). Standard choices, as in SB3/CleanRL:
* deterministic actor a = c + s * tanh(mu_phi(s)) on [low, high] (c, s as in ``squash_to_bounds``);
* exploration: a + N(0, (exploration_noise * s)^2), clipped to [low, high] (0.1 of the half-range);
* one critic with MSE loss (Q - y)^2, y = r + gamma (1 - done) Q_hat(s', mu_hat(s'));
* actor loss -E[Q(s, mu(s))]; target actor and target critic soft-updated with tau every update.
The paper's "two actor and two critic networks" are the online and target copies.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from client.agents.base import BatchedAgent, ChunkParams, per_agent_noise, soft_update, squash_to_bounds
from client.agents.config import DDPGConfig
from client.agents.networks import Critic, DeterministicActor
from client.agents.replay import Batch


class DDPGAgent(BatchedAgent):
    """N independent DDPG agents on one agent axis."""

    FEDERATED = ("actor", "critic")
    TARGETS = (("actor", "actor_target"), ("critic", "critic_target"))

    def __init__(
        self,
        config: DDPGConfig,
        agent_ids: Sequence[int] | int,
        seed: int,
        device: torch.device | str = "cpu",
        chunk_size: int | None = None,
    ) -> None:
        super().__init__(config, agent_ids, seed, device, chunk_size)
        self.config: DDPGConfig = config
        c, g = config, self.init_generators
        self.low, self.high, self.scale = c.action_low, c.action_high, (c.action_high - c.action_low) / 2.0
        self.nets.update(
            dict(
                actor=DeterministicActor(c.obs_dim, c.act_dim, c.actor_hidden, g),
                critic=Critic(c.obs_dim, c.act_dim, c.critic_hidden, g),
                actor_target=DeterministicActor(c.obs_dim, c.act_dim, c.actor_hidden, g),
                critic_target=Critic(c.obs_dim, c.act_dim, c.critic_hidden, g),
            )
        )
        self.nets.to(self.device)
        self.copy_online_to_targets()
        self.actor, self.critic = self.nets["actor"], self.nets["critic"]
        self.actor_target, self.critic_target = self.nets["actor_target"], self.nets["critic_target"]
        self.optimizers = {
            "actor": self._optimizer(self.actor.parameters(), c.actor_lr),
            "critic": self._optimizer(self.critic.parameters(), c.critic_lr),
        }

    def policy(self, obs: torch.Tensor, net: str = "actor", params: ChunkParams | None = None) -> torch.Tensor:
        """Deterministic action in [low, high] of ``net`` (actor or actor_target): (n, B, obs) -> (n, B, act)."""
        raw = self.nets[net](obs) if params is None else self.call(net, params, obs)
        return squash_to_bounds(torch.tanh(raw), self.low, self.high)

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """obs (N, obs_dim) -> actions (N, act_dim); exploration noise unless deterministic."""
        a = self.policy(self._obs_tensor(obs))
        if not deterministic:
            noise = per_agent_noise(self.act_generators, (1, self.config.act_dim), self.device)
            a = (a + noise * (self.config.exploration_noise * self.scale)).clamp(self.low, self.high)
        return a.squeeze(1).cpu().numpy()

    def update(self, batch: Batch) -> dict[str, np.ndarray]:
        """One DDPG gradient step for every agent: critic, actor, then both targets (chunked, see base)."""
        c = self.config
        n = batch.n_agents
        if n != self.n_agents:
            raise ValueError(f"batch: {n} agents, this agent object has {self.n_agents}")
        q_loss = torch.empty(n, device=self.device)
        pi_loss = torch.empty(n, device=self.device)
        obs, next_obs = batch.obs, batch.next_obs
        for sl in self.chunks():
            p = self.chunk_params(sl, ("critic", "actor_target", "critic_target"))
            with torch.no_grad():
                next_a = self.policy(next_obs[sl], "actor_target", p)
                next_q = self.call("critic_target", p, next_obs[sl], next_a)
                y = batch.rewards[sl] + c.gamma * (1.0 - batch.dones[sl]) * next_q
            loss = (self.call("critic", p, obs[sl], batch.actions[sl]) - y).pow(2).mean(-1)
            self.store_grads(loss.sum(), p, ("critic",), sl)
            q_loss[sl] = loss.detach()
        self.optimizers["critic"].step()

        for sl in self.chunks():
            p = self.chunk_params(sl, ("actor", "critic"))
            frozen = {"critic": {k: v.detach() for k, v in p["critic"].items()}}
            loss = -self.call("critic", frozen, obs[sl], self.policy(obs[sl], "actor", p)).mean(-1)
            self.store_grads(loss.sum(), p, ("actor",), sl)
            pi_loss[sl] = loss.detach()
        self.optimizers["actor"].step()

        soft_update(self.actor_target, self.actor, c.tau)
        soft_update(self.critic_target, self.critic, c.tau)
        self.n_updates += 1
        return {"critic_loss": q_loss.cpu().numpy(), "actor_loss": pi_loss.cpu().numpy()}
