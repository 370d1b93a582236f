"""One EV as a gymnasium.Env: EV `ev_index` of the configured fleet, talking to a pluggable grid link.

Same physics and rewards as FleetEnv (it is a FleetEnv of one EV). With the in-process grid link the
EV is alone on the network, so g_t = g_i,t and the grid reward (16) is 0; with the grid service link
g_t covers every EV of the world. By name: `gymnasium.make("fedv2g/EV-v0", **world)` (fedv2g.envs).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from client.envs.fleet_env import RENDER_MODES, FleetEnv
from client.envs.grid_link import GridLink, InProcessGridLink
from common.ev_world.config import EVWorldConfig
from common.ev_world.daily_prices import DailyPrices
from common.ev_world.scenarios import Scenario


class EVEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """Observation Box(53,) float32, action Box([-0.2], [1.0]) float32; info has every reward part."""

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 4}

    def __init__(self, config: EVWorldConfig | None = None, ev_index: int = 0, grid: GridLink | None = None,
                 scenario: Scenario | None = None, prices: DailyPrices | None = None,
                 render_mode: str | None = None) -> None:
        super().__init__()
        config = config or EVWorldConfig()
        # On its own (gymnasium.make, check_env) the EV's grid runs in this process: alone on it, its
        # grid reward (16) is 0, since g_t is then its own g_i,t.
        grid = grid if grid is not None else InProcessGridLink(config.fleet.case)
        self.fleet = FleetEnv(config, grid=grid, scenario=scenario, ev_indices=[ev_index], prices=prices,
                              render_mode=render_mode)
        self.render_mode = render_mode
        self.ev_index = ev_index
        self.observation_space = self.fleet.observation_space
        self.action_space = self.fleet.action_space

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[
            NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(2**63))
        obs = self.fleet.reset(seed=seed, options=options)
        return obs[0], {"date": self.fleet.start_date, "price_source": self.fleet.price_source}

    def step(self, action: NDArray[np.floating]) -> tuple[NDArray[np.float32], float, bool, bool,
                                                          dict[str, Any]]:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.size != 1:
            raise ValueError(f"action must hold one value, got shape {np.shape(action)}")
        obs, r, term, trunc, info = self.fleet.step(a)
        one = {k: (v[0] if isinstance(v, np.ndarray) and v.shape == (1,) else v) for k, v in info.items()}
        return obs[0], float(r[0]), bool(term[0]), bool(trunc[0]), one

    def render(self) -> NDArray[np.uint8] | None:  # type: ignore[override]
        """The last slot's picture (client.envs.render): an array in 'rgb_array' mode, a window in 'human'."""
        return self.fleet.render()

    def close(self) -> None:
        self.fleet.close()
