"""One EV's observation and action spaces (§IV.A), and the agent settings they fix.

The spaces are the source of every shape: the environment steps in them, and the agents take
their input size, output size and action bounds from them (`space_fields`), so no layer repeats
the 53 or the [-0.2, 1.0]. `ObservationLayout` is the one place that says where each part of the
observation lies; the environment writes each part, and its readers read it, at the layout's indices.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from common.ev_world.config import EVWorldConfig

_EV_PARTS = ("departure", "onset", "soc", "soc_x", "soc_d")  # t_d, t_x, SoC, SoC^x, SoC^d, in this order
OBS_DIM_EXTRA = len(_EV_PARTS)
OBS_DIM_GRID = 2  # g_{t-1}, g_i,{t-1} (EVWorldConfig.observe_grid)
# Bounds of the EV's values (ObservationLayout.ev), in _EV_PARTS' order: t_d and t_x in days, the SoCs.
_EV_LOW, _EV_HIGH = (0.0, -1.0, 0.0, 0.0, 0.0), (2.0, 1.0, 1.0, 1.0, 1.0)


@dataclass(frozen=True)
class ObservationLayout:
    """Where each part of one EV's observation lies, for H = `history_hours` past prices:

    ==========  ==============  ==========================================================
    prices      [0, H)          normalised prices xi_{t-H+1..t} of the EV's (destination) station
    price_now   H - 1           xi_t, the slot's own price (the last of `prices`)
    departure   H               (t_d - t) / 24 clipped to [0, 2]
    onset       H + 1           (t_x - t) / 24 clipped to [-1, 1]
    soc         H + 2           SoC_t
    soc_x       H + 3           SoC^x_t (eq. (10)) on [t_x, t_d), else 0
    soc_d       H + 4           SoC^d = beta1 of the current or next session
    grid        [H + 5, H + 7)  with `observe_grid` (else empty): g_fleet, g_own
    g_fleet     H + 5           g_{t-1} / (N P_max), the last broadcast
    g_own       H + 6           g_i,{t-1} / P_max, the EV's own
    ==========  ==============  ==========================================================

    `ev` is [H, H + 5), the five EV values from `departure` to `soc_d`; `dim` the observation's size.
    """

    history_hours: int
    observe_grid: bool = False
    prices: slice = field(init=False, compare=False)
    price_now: int = field(init=False, compare=False)
    ev: slice = field(init=False, compare=False)
    departure: int = field(init=False, compare=False)
    onset: int = field(init=False, compare=False)
    soc: int = field(init=False, compare=False)
    soc_x: int = field(init=False, compare=False)
    soc_d: int = field(init=False, compare=False)
    grid: slice = field(init=False, compare=False)
    dim: int = field(init=False, compare=False)

    def __post_init__(self) -> None:
        h = self.history_hours
        ev = slice(h, h + OBS_DIM_EXTRA)
        grid = slice(ev.stop, ev.stop + (OBS_DIM_GRID if self.observe_grid else 0))
        parts = {"prices": slice(0, h), "price_now": h - 1, "ev": ev, "grid": grid, "dim": grid.stop,
                 **dict(zip(_EV_PARTS, range(ev.start, ev.stop), strict=True))}
        for name, index in parts.items():
            object.__setattr__(self, name, index)  # derived from the two fields above, past frozen

    @property
    def g_fleet(self) -> int:
        return self._grid_index(0)

    @property
    def g_own(self) -> int:
        return self._grid_index(1)

    def _grid_index(self, k: int) -> int:
        if not self.observe_grid:
            raise ValueError("the grid readings are in the observation only with observe_grid")
        return self.grid.start + k


def observation_layout(world: EVWorldConfig) -> ObservationLayout:
    """The layout of one EV's observation in the world (its price history, observe_grid)."""
    return ObservationLayout(world.prices.history_hours, world.observe_grid)


def observation_space(layout: ObservationLayout) -> gym.spaces.Box:
    """Box(layout.dim,) float32: prices unbounded (normalised $/MWh), the EV's times and SoCs bounded, then
    with `observe_grid` the last broadcast g_{t-1} and the EV's own g_i,{t-1} (scaled, unbounded)."""
    low = np.full(layout.dim, -np.inf, dtype=np.float32)
    high = np.full(layout.dim, np.inf, dtype=np.float32)
    low[layout.ev], high[layout.ev] = _EV_LOW, _EV_HIGH
    return gym.spaces.Box(low, high, dtype=np.float32)


def action_space(a_min: float, a_max: float) -> gym.spaces.Box:
    """Box(1,) float32: the charging rate a_t in SoC/h, V2G below 0 (eq. (8)'s rate bounds)."""
    return gym.spaces.Box(np.float32(a_min), np.float32(a_max), shape=(1,), dtype=np.float32)


def world_spaces(world: EVWorldConfig) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    """(observation space, action space) of one EV of the world: the source of the agents' shapes."""
    return (observation_space(observation_layout(world)),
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
