"""One EV's observation and action spaces (§IV.A), and the agent settings they fix.

The spaces are the source of every shape: the environment steps in them, and the agents take
their input size, output size and action bounds from them (`space_fields`), so no layer repeats
the 53 or the [-0.2, 1.0].
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from common.ev_config import EVWorldConfig

OBS_DIM_EXTRA = 5  # t_d, t_x, SoC, SoC^x, SoC^d
OBS_DIM_GRID = 2  # g_{t-1}, g_i,{t-1} (EVWorldConfig.observe_grid)


def observation_space(history_hours: int = 48, observe_grid: bool = False) -> gym.spaces.Box:
    """Box(history + 5 (+ 2),) float32: prices unbounded (normalised $/MWh), times and SoCs bounded, then
    with `observe_grid` the last broadcast g_{t-1} and the EV's own g_i,{t-1} (scaled, unbounded)."""
    extra = OBS_DIM_EXTRA + (OBS_DIM_GRID if observe_grid else 0)
    low = np.full(history_hours + extra, -np.inf, dtype=np.float32)
    high = np.full(history_hours + extra, np.inf, dtype=np.float32)
    h = history_hours
    low[h:h + 5], high[h:h + 5] = (0.0, -1.0, 0.0, 0.0, 0.0), (2.0, 1.0, 1.0, 1.0, 1.0)
    return gym.spaces.Box(low, high, dtype=np.float32)


def action_space(a_min: float, a_max: float) -> gym.spaces.Box:
    """Box(1,) float32: the charging rate a_t in SoC/h, V2G below 0 (eq. (8)'s rate bounds)."""
    return gym.spaces.Box(np.float32(a_min), np.float32(a_max), shape=(1,), dtype=np.float32)


def world_spaces(world: EVWorldConfig) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    """(observation space, action space) of one EV of the world: the source of the agents' shapes."""
    return (observation_space(world.prices.history_hours, world.observe_grid),
            action_space(world.battery.a_min, world.battery.a_max))


def space_fields(observation_space: gym.spaces.Box, action_space: gym.spaces.Box) -> dict[str, Any]:
    """The agent config fields an environment's spaces fix: obs_dim, act_dim and the action bounds."""
    if len(observation_space.shape) != 1 or len(action_space.shape) != 1:
        raise ValueError(f"agents take flat Box spaces, got {observation_space.shape} and {action_space.shape}")
    low, high = np.unique(action_space.low), np.unique(action_space.high)
    if low.size != 1 or high.size != 1:
        raise ValueError("agents take one action range for every action dimension")
    # A float32 Box holds -0.2 as -0.2000000030; its shortest decimal (str) is the configured -0.2.
    return {"obs_dim": int(observation_space.shape[0]), "act_dim": int(action_space.shape[0]),
            "action_low": float(str(low[0])), "action_high": float(str(high[0]))}
