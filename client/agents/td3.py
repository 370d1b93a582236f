"""TD3 baseline for N EV agents at once (§IV.E "TD3-MADRL"; Fujimoto et al. 2018).

Same network sizes and shared settings as SAC. Standard TD3 choices (the TD3 paper, SB3 and CleanRL):
* deterministic actor a = c + s * tanh(mu_phi(s)); exploration noise N(0, (0.1 s)^2), clipped to bounds;
* clipped double-Q: y = r + gamma (1 - done) min_k Q_hat_k(s', a'), both critics regress on y with MSE;
* target policy smoothing: a' = clip(mu_hat(s') + clip(N(0, (0.2 s)^2), -0.5 s, 0.5 s), low, high);
* delayed policy updates: the actor (loss -E[Q_1(s, mu(s))]) and all three targets are updated on every
  ``policy_delay``-th (2nd) critic update (SB3's counter convention); in between ``actor_loss`` is NaN.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from client.agents.base import BatchedAgent, ChunkParams, per_agent_noise, soft_update, squash_to_bounds
from client.agents.config import TD3Config
from client.agents.networks import Critic, DeterministicActor
from client.agents.replay import Batch


class TD3Agent(BatchedAgent):
    """N independent TD3 agents on one agent axis."""

    FEDERATED = ("actor", "critic1", "critic2")
    TARGETS = (("actor", "actor_target"), ("critic1", "critic1_target"), ("critic2", "critic2_target"))

    def __init__(
        self,
        config: TD3Config,
        agent_ids: Sequence[int] | int,
        seed: int,
        device: torch.device | str = "cpu",
        chunk_size: int | None = None,
    ) -> None:
        super().__init__(config, agent_ids, seed, device, chunk_size)
        self.config: TD3Config = config
        c, g = config, self.init_generators
        self.low, self.high, self.scale = c.action_low, c.action_high, (c.action_high - c.action_low) / 2.0
        self.nets.update(
            dict(
                actor=DeterministicActor(c.obs_dim, c.act_dim, c.actor_hidden, g),
                critic1=Critic(c.obs_dim, c.act_dim, c.critic_hidden, g),
                critic2=Critic(c.obs_dim, c.act_dim, c.critic_hidden, g),
                actor_target=DeterministicActor(c.obs_dim, c.act_dim, c.actor_hidden, g),
                critic1_target=Critic(c.obs_dim, c.act_dim, c.critic_hidden, g),
                critic2_target=Critic(c.obs_dim, c.act_dim, c.critic_hidden, g),
            )
        )
        self.nets.to(self.device)
        self.copy_online_to_targets()
        n = self.nets
        self.actor, self.critic1, self.critic2 = n["actor"], n["critic1"], n["critic2"]
        self.actor_target, self.critic1_target, self.critic2_target = (
            n["actor_target"],
            n["critic1_target"],
            n["critic2_target"],
        )
        self.optimizers = {
            "actor": self._optimizer(self.actor.parameters(), c.actor_lr),
            "critic": self._optimizer(iter([*self.critic1.parameters(), *self.critic2.parameters()]), c.critic_lr),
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
        """One TD3 step for every agent: both critics; every policy_delay-th step also actor and targets."""
        c = self.config
        n, b = batch.obs.shape[:2]
        if n != self.n_agents:
            raise ValueError(f"batch: {n} agents, this agent object has {self.n_agents}")
        smoothing = per_agent_noise(self.update_generators, (b, c.act_dim), self.device)
        q_loss = torch.empty(n, device=self.device)
        pi_loss = torch.full((n,), float("nan"), device=self.device)
        obs, next_obs, critics = batch.obs, batch.next_obs, ("critic1", "critic2")
        clip = c.noise_clip * self.scale
        for sl in self.chunks():
            p = self.chunk_params(sl, (*critics, "actor_target", "critic1_target", "critic2_target"))
            with torch.no_grad():
                noise = (smoothing[sl] * (c.policy_noise * self.scale)).clamp(-clip, clip)
                next_a = (self.policy(next_obs[sl], "actor_target", p) + noise).clamp(self.low, self.high)
                next_q = torch.minimum(
                    self.call("critic1_target", p, next_obs[sl], next_a),
                    self.call("critic2_target", p, next_obs[sl], next_a),
                )
                y = batch.rewards[sl] + c.gamma * (1.0 - batch.dones[sl]) * next_q
            act = batch.actions[sl]
            loss = (self.call("critic1", p, obs[sl], act) - y).pow(2).mean(-1) + (
                self.call("critic2", p, obs[sl], act) - y
            ).pow(2).mean(-1)
            self.store_grads(loss.sum(), p, critics, sl)
            q_loss[sl] = loss.detach()
        self.optimizers["critic"].step()
        self.n_updates += 1

        if self.n_updates % c.policy_delay == 0:
            for sl in self.chunks():
                p = self.chunk_params(sl, ("actor", "critic1"))
                frozen = {"critic1": {k: v.detach() for k, v in p["critic1"].items()}}
                loss = -self.call("critic1", frozen, obs[sl], self.policy(obs[sl], "actor", p)).mean(-1)
                self.store_grads(loss.sum(), p, ("actor",), sl)
                pi_loss[sl] = loss.detach()
            self.optimizers["actor"].step()
            soft_update(self.actor_target, self.actor, c.tau)
            soft_update(self.critic1_target, self.critic1, c.tau)
            soft_update(self.critic2_target, self.critic2, c.tau)
        return {"critic_loss": q_loss.cpu().numpy(), "actor_loss": pi_loss.cpu().numpy()}
