"""The environments by name, each with its grid in this process.

- `gymnasium.make("fedv2g/EV-v0", **world)`: one EV (client.envs.EVEnv) after `import fedv2g.envs`, or
  in one step `gymnasium.make("fedv2g.envs:fedv2g/EV-v0", **world)`. Alone on the grid, its grid
  reward (16) is 0: g_t is then its own g_i,t.
- `parallel_env(**world)`: the fleet as a PettingZoo ParallelEnv (client.envs.FleetParallelEnv), one
  agent per EV, every reward part in each agent's info.

`world` holds common.ev_world.config.EVWorldConfig's fields: `preset="table-i"`, `observe_grid=True`,
`battery={"min_rate": 0.05}`, ... (the `paper` world when empty).
"""

from __future__ import annotations

from typing import Any

import gymnasium

from client.envs import EVEnv, FleetEnv, FleetParallelEnv, InProcessGridLink
from common.ev_world.config import EVWorldConfig

EV_ENV_ID = "fedv2g/EV-v0"


def make_ev(ev_index: int = 0, render_mode: str | None = None, **world: Any) -> EVEnv:
    """EV `ev_index` of the fleet of `world`, alone on its grid."""
    return EVEnv(EVWorldConfig.model_validate(world), ev_index=ev_index, render_mode=render_mode)


def parallel_env(render_mode: str | None = None, **world: Any) -> FleetParallelEnv:
    """The fleet of `world` (PettingZoo's ParallelEnv), its grid in this process."""
    config = EVWorldConfig.model_validate(world)
    return FleetParallelEnv(FleetEnv(config, InProcessGridLink(config.fleet.case), render_mode=render_mode))


if EV_ENV_ID not in gymnasium.registry:
    gymnasium.register(EV_ENV_ID, entry_point=make_ev)
