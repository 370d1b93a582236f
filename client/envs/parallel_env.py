"""The fleet as a PettingZoo ParallelEnv (`FleetParallelEnv`): agents 'ev_0'..'ev_{n-1}', per-agent dicts over
client.envs.fleet_env.FleetEnv, whose docstring gives the model."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from pettingzoo import ParallelEnv

from client.envs.fleet_env import RENDER_MODES, FleetEnv


class FleetParallelEnv(ParallelEnv):  # type: ignore[misc]
    """PettingZoo ParallelEnv face of FleetEnv: agents 'ev_0'..'ev_{n-1}', per-agent dicts."""

    metadata = {"name": "fedv2g_fleet_v0", "render_modes": list(RENDER_MODES)}

    def __init__(self, fleet: FleetEnv) -> None:
        self.fleet = fleet
        self.possible_agents = [f"ev_{int(k)}" for k in self.fleet.ev_indices]
        self.agents: list[str] = []
        self.render_mode = fleet.render_mode

    def render(self) -> NDArray[np.uint8] | None:
        return self.fleet.render()

    def close(self) -> None:
        self.fleet.close()

    def observation_space(self, agent: str) -> gym.spaces.Box:
        return self.fleet.observation_space

    def action_space(self, agent: str) -> gym.spaces.Box:
        return self.fleet.action_space

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[
            dict[str, NDArray[np.float32]], dict[str, dict[str, Any]]]:
        obs = self.fleet.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        return ({a: obs[i] for i, a in enumerate(self.agents)},
                {a: {"date": self.fleet.start_date, "price_source": self.fleet.price_source}
                 for a in self.agents})

    def step(self, actions: dict[str, Any]) -> tuple[dict[str, Any], dict[str, float], dict[str, bool],
                                                     dict[str, bool], dict[str, dict[str, Any]]]:
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for agents {missing}")
        acts = np.array([np.asarray(actions[a], dtype=np.float64).reshape(-1)[0] for a in self.possible_agents])
        obs, r, term, trunc, info = self.fleet.step(acts)
        names = self.possible_agents
        per = {a: {k: (v[i] if isinstance(v, np.ndarray) and v.shape == (len(names),) else v)
                   for k, v in info.items()} for i, a in enumerate(names)}
        out = ({a: obs[i] for i, a in enumerate(names)}, {a: float(r[i]) for i, a in enumerate(names)},
               {a: bool(term[i]) for i, a in enumerate(names)}, {a: bool(trunc[i]) for i, a in enumerate(names)},
               per)
        if trunc.any() or term.any():
            self.agents = []
        return out
