"""Per-agent replay buffers D_i with a leading agent axis (§III.A; capacity 10,000 in the paper).

All N agents' transitions are stored in one array per field, shape (N, capacity, ...). Every ``add``
stores one transition for every agent (the fleet environment steps all EVs together, and an EV client
is N = 1), so the agents share one write pointer; a full buffer overwrites its oldest transition (FIFO).

Sampling is uniform with replacement (as SB3's buffer), ``batch_size`` indices per agent, drawn from
agent i's own ``numpy.random.Generator``: agent i's batch does not depend on how many agents are
stored beside it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

_FIELDS = ("obs", "actions", "rewards", "next_obs", "dones")


@dataclass(frozen=True)
class Batch:
    """A mini-batch for N agents: obs/next_obs (N, B, obs_dim), actions (N, B, act_dim), rewards/dones (N, B).

    ``dones`` is 1.0 where the episode *terminated* at that transition (no bootstrap); a time-limit
    truncation must be stored as 0.0.
    """

    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_obs: torch.Tensor
    dones: torch.Tensor

    @property
    def n_agents(self) -> int:
        return int(self.obs.shape[0])


class ReplayBuffer:
    """FIFO replay memory for N agents with seeded per-agent sampling."""

    def __init__(self, n_agents: int, obs_dim: int, act_dim: int, capacity: int, seeds: Sequence[int]) -> None:
        if len(seeds) != n_agents:
            raise ValueError(f"seeds: got {len(seeds)} seeds for n_agents={n_agents}")
        if capacity <= 0:
            raise ValueError(f"capacity: must be > 0, got {capacity}")
        self.n_agents, self.obs_dim, self.act_dim, self.capacity = n_agents, obs_dim, act_dim, capacity
        self.obs = np.zeros((n_agents, capacity, obs_dim), np.float32)
        self.actions = np.zeros((n_agents, capacity, act_dim), np.float32)
        self.rewards = np.zeros((n_agents, capacity), np.float32)
        self.next_obs = np.zeros((n_agents, capacity, obs_dim), np.float32)
        self.dones = np.zeros((n_agents, capacity), np.float32)
        self.rngs = [np.random.default_rng(s) for s in seeds]
        self.pos = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        dones: np.ndarray,
    ) -> None:
        """Store one transition per agent.

        obs/next_obs (N, obs_dim), actions (N, act_dim), rewards/dones (N,).
        """
        n, o, a = self.n_agents, self.obs_dim, self.act_dim
        expected = {"obs": (n, o), "actions": (n, a), "rewards": (n,), "next_obs": (n, o), "dones": (n,)}
        values = {"obs": obs, "actions": actions, "rewards": rewards, "next_obs": next_obs, "dones": dones}
        for name, shape in expected.items():
            got = np.shape(values[name])
            if got != shape:
                raise ValueError(f"ReplayBuffer.add: '{name}' has shape {got}, expected {shape}")
        i = self.pos
        self.obs[:, i] = obs
        self.actions[:, i] = actions
        self.rewards[:, i] = rewards
        self.next_obs[:, i] = next_obs
        self.dones[:, i] = dones
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int, device: torch.device | str = "cpu") -> Batch:
        """``batch_size`` transitions per agent, uniformly with replacement, from each agent's own RNG."""
        if self.size == 0:
            raise ValueError("ReplayBuffer.sample: the buffer is empty; add transitions first")
        if batch_size <= 0:
            raise ValueError(f"batch_size: must be > 0, got {batch_size}")
        idx = np.stack([rng.integers(0, self.size, batch_size) for rng in self.rngs])
        rows = np.arange(self.n_agents)[:, None]

        def take(arr: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(arr[rows, idx]).to(device)

        return Batch(*(take(getattr(self, f)) for f in _FIELDS))

    def state_dict(self) -> dict[str, Any]:
        """Stored transitions (filled part only), pointer, RNG states; safe for torch.load(weights_only)."""
        state: dict[str, Any] = {f: torch.from_numpy(getattr(self, f)[:, : self.size].copy()) for f in _FIELDS}
        state.update(
            capacity=self.capacity,
            pos=self.pos,
            size=self.size,
            rng_states=[rng.bit_generator.state for rng in self.rngs],
        )
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        if int(state["capacity"]) != self.capacity:
            raise ValueError(
                f"replay buffer capacity: checkpoint has {state['capacity']}, this agent has {self.capacity}"
            )
        size = int(state["size"])
        for f in _FIELDS:
            arr = np.asarray(state[f])
            target = getattr(self, f)
            want = (self.n_agents, size, *target.shape[2:])
            if arr.shape != want:
                raise ValueError(f"replay buffer '{f}': checkpoint shape {arr.shape}, expected {want}")
            target[:, :size] = arr
            target[:, size:] = 0.0
        self.size, self.pos = size, int(state["pos"])
        if len(state["rng_states"]) != self.n_agents:
            raise ValueError(
                f"replay buffer rng_states: checkpoint has {len(state['rng_states'])}, expected {self.n_agents}"
            )
        for rng, s in zip(self.rngs, state["rng_states"], strict=True):
            rng.bit_generator.state = s
