"""TD3 for N EV agents at once (§IV.E "TD3-MADRL"; Fujimoto et al. 2018), and DDPG as its special case.

Same network sizes and shared settings as SAC. Standard TD3 choices (the TD3 paper, SB3 and CleanRL):
* deterministic actor a = c + s * tanh(mu_phi(s)); exploration noise N(0, (0.1 s)^2), clipped to bounds;
* clipped double-Q: y = r + gamma (1 - done) min_k Q_hat_k(s', a'), both critics regress on y with MSE;
* target policy smoothing: a' = clip(mu_hat(s') + clip(N(0, (0.2 s)^2), -0.5 s, 0.5 s), low, high);
* delayed policy updates: the actor (loss -E[Q_1(s, mu(s))]) and all three targets are updated on every
  ``policy_delay``-th (2nd) critic update (SB3's counter convention); in between ``actor_loss`` is NaN.

DDPG (Lillicrap et al. 2016) is the same algorithm with one critic, no target smoothing and no delay,
as Stable-Baselines3 writes it: ``DDPGAgent`` only sets those three.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from client.agents.base import BatchedAgent, ChunkParams, per_agent_noise, soft_update, squash_to_bounds
from client.agents.config import DDPGConfig, TD3Config
from client.agents.networks import Critic, DeterministicActor
from client.agents.replay import Batch


class TD3Agent(BatchedAgent):
    """N independent TD3 agents on one agent axis."""

    CRITICS: tuple[str, ...] = ("critic1", "critic2")
    FEDERATED: tuple[str, ...] = ("actor", *CRITICS)
    TARGETS: tuple[tuple[str, str], ...] = (("actor", "actor_target"), *((k, f"{k}_target") for k in CRITICS))

    def __init__(
        self,
        config: TD3Config | DDPGConfig,
        agent_ids: Sequence[int] | int,
        seed: int,
        device: torch.device | str = "cpu",
        chunk_size: int | None = None,
    ) -> None:
        super().__init__(config, agent_ids, seed, device, chunk_size)
        self.config = config
        c, g = config, self.init_generators
        self.low, self.high, self.scale = c.action_low, c.action_high, (c.action_high - c.action_low) / 2.0
        nets: dict[str, torch.nn.Module] = {"actor": DeterministicActor(c.obs_dim, c.act_dim, c.actor_hidden, g)}
        critic = lambda: Critic(c.obs_dim, c.act_dim, c.critic_hidden, g, c.critic_layer_norm)  # noqa: E731
        nets.update({k: critic() for k in self.CRITICS})
        nets["actor_target"] = DeterministicActor(c.obs_dim, c.act_dim, c.actor_hidden, g)
        nets.update({f"{k}_target": critic() for k in self.CRITICS})
        self.nets.update(nets)
        self.nets.to(self.device)
        self.copy_online_to_targets()
        self.actor, self.actor_target = self.nets["actor"], self.nets["actor_target"]
        self.optimizers = {
            "actor": self._optimizer(self.actor.parameters(), c.actor_lr),
            "critic": self._critic_optimizer(c.critic_lr),
        }

    # What sets DDPG apart (DDPGAgent overrides these three).
    def _policy_noise(self) -> float:
        return self.config.policy_noise  # type: ignore[union-attr]

    def _policy_delay(self) -> int:
        return self.config.policy_delay  # type: ignore[union-attr]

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
        """One step for every agent: the critics; every policy_delay-th step also the actor and the targets."""
        c = self.config
        n, b = batch.obs.shape[:2]
        if n != self.n_agents:
            raise ValueError(f"batch: {n} agents, this agent object has {self.n_agents}")
        smoothing_sd = self._policy_noise() * self.scale
        # No smoothing (DDPG) draws no noise, so the update stream holds only what the algorithm uses.
        smoothing = per_agent_noise(self.update_generators, (b, c.act_dim), self.device) if smoothing_sd else None
        q_loss = torch.empty(n, device=self.device)
        pi_loss = torch.full((n,), float("nan"), device=self.device)
        obs, next_obs, critics = batch.obs, batch.next_obs, self.CRITICS
        targets = tuple(f"{k}_target" for k in critics)
        for sl in self.chunks():
            p = self.chunk_params(sl, (*critics, "actor_target", *targets))
            with torch.no_grad():
                next_a = self.policy(next_obs[sl], "actor_target", p)
                if smoothing is not None:
                    clip = c.noise_clip * self.scale  # type: ignore[union-attr]
                    next_a = (next_a + (smoothing[sl] * smoothing_sd).clamp(-clip, clip)).clamp(self.low, self.high)
                next_qs = [self.call(k, p, next_obs[sl], next_a) for k in targets]
                next_q = next_qs[0] if len(next_qs) == 1 else torch.minimum(*next_qs)
                y = batch.rewards[sl] + c.gamma * (1.0 - batch.dones[sl]) * next_q
            act = batch.actions[sl]
            loss = sum((self.call(k, p, obs[sl], act) - y).pow(2).mean(-1) for k in critics)
            assert isinstance(loss, torch.Tensor)
            self.store_grads(loss.sum(), p, critics, sl)
            q_loss[sl] = loss.detach()
        self.optimizers["critic"].step()
        self.n_updates += 1

        if self.n_updates % self._policy_delay() == 0:
            first = critics[0]
            for sl in self.chunks():
                p = self.chunk_params(sl, ("actor", first))
                frozen = {first: {k: v.detach() for k, v in p[first].items()}}
                loss = -self.call(first, frozen, obs[sl], self.policy(obs[sl], "actor", p)).mean(-1)
                self.store_grads(loss.sum(), p, ("actor",), sl)
                pi_loss[sl] = loss.detach()
            self.optimizers["actor"].step()
            for online, target in self.TARGETS:
                soft_update(self.nets[target], self.nets[online], c.tau)
        return {"critic_loss": q_loss.cpu().numpy(), "actor_loss": pi_loss.cpu().numpy()}


class DDPGAgent(TD3Agent):
    """N independent DDPG agents: TD3 with one critic ("critic"), no target smoothing and no delay.

    The paper's "two actor and two critic networks" are the online and target copies.
    """

    CRITICS = ("critic",)
    FEDERATED = ("actor", "critic")
    TARGETS = (("actor", "actor_target"), ("critic", "critic_target"))

    def _policy_noise(self) -> float:
        return 0.0

    def _policy_delay(self) -> int:
        return 1
