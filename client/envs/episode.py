"""One episode of a FleetEnv played to its end, its rewards complete, whatever way its slots reach the grid.

A controller plays it: `choose(obs)` gives the fleet's actions (a policy's, a prior's, warm-up ones) and
`request(actions, obs)` what the EVs then ask the battery for (an agent's idle band and deadline guard).
Per slot the result holds the observation, the action, the reward parts of eq. (17) and the grid's answer.

Slot by slot, the grid answers each slot as it is stepped. With episode batching it answers once, after the
last slot (FleetEnv.settle_grid), and the grid reward of every slot is filled in then; a slot the grid did
not count (a late EV's) was at power 0, so the episode is played again from its start with the same actions,
at power 0 there (FleetEnv.rewind), before its rewards are final. The training loop
(client.training.run_episode) gets the finished episode either way.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from client.envs.fleet_env import FleetEnv


class SlotStep(NamedTuple):
    """One slot of an episode, arrays over the fleet's N EVs."""

    obs: np.ndarray  # (N, obs_dim) the state the action was chosen in
    action: np.ndarray  # (N, act_dim) the action chosen (the policy's or a warm-up one)
    reward: np.ndarray  # (N,) eq. (17) without the grid part: lambda_p r^p + lambda_a r^a
    reward_grid: np.ndarray  # (N,) the grid part lambda_g r^g
    next_obs: np.ndarray  # (N, obs_dim)
    terminated: np.ndarray  # (N,) bool: the return ends after this slot


class PlayedEpisode(NamedTuple):
    """What an episode played to its end holds."""

    steps: list[SlotStep]
    comps: dict[str, np.ndarray]  # 'r_power', 'r_anxiety': (N,) summed over slots, with the paper's weights
    g_mw: np.ndarray  # (L,) g_t
    v_min_pu: np.ndarray  # (L,) the lowest voltage
    counted: np.ndarray  # (L, N) whether the grid counted each EV's power


Choose = Callable[[np.ndarray], np.ndarray]  # (N, obs_dim) -> (N, act_dim)
Request = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (actions, obs) -> (N, 1) rates asked for


def play_episode(env: FleetEnv, obs: np.ndarray, choose: Choose, request: Request) -> PlayedEpisode:
    """Play the episode `env` was reset to (its first observation `obs`) to its end, rewards complete."""
    played = _step_slots(env, obs, choose, request)
    if not env.episode_batching:
        return played
    # One grid call for the whole episode; the rewards are complete before the loop sees them.
    settled = env.settle_grid()
    if not settled["counted"].all():
        # The grid closed the episode before this EV's batch arrived (a late EV): it took power 0 there,
        # so the episode is stepped again with the same actions at power 0 where not counted.
        actions = iter([s.action for s in played.steps])
        played = _step_slots(env, env.rewind(~settled["counted"]), lambda _obs: next(actions), request)
        settled = env.settle_grid()
    steps = [s._replace(reward_grid=settled["r_sum_grid"][t]) for t, s in enumerate(played.steps)]
    return PlayedEpisode(steps, played.comps, settled["g_mw"], settled["v_min_pu"], settled["counted"])


def _step_slots(env: FleetEnv, obs: np.ndarray, choose: Choose, request: Request) -> PlayedEpisode:
    """Step every slot from `obs`: each slot's step, the reward components summed, and per slot g_t, the
    lowest voltage and whether the grid counted each EV (as far as the grid has answered)."""
    slots = env.n_slots
    steps: list[SlotStep] = []
    g, v_min, counted = np.empty(slots), np.full(slots, np.inf), np.ones((slots, env.n), dtype=bool)
    comps = {k: np.zeros(env.n) for k in ("r_power", "r_anxiety")}
    w = env.config.reward
    for t in range(slots):
        a = choose(obs)
        next_obs, _, terminated, _, info = env.step(request(a, obs)[:, 0])
        r_power, r_anxiety = w.lambda_p * info["r_power"], w.lambda_a * info["r_anxiety"]
        comps["r_power"] += r_power
        comps["r_anxiety"] += r_anxiety
        # r = (lambda_p r^p + lambda_a r^a) + lambda_g r^g, eq. (17), added in the order sum_reward adds.
        steps.append(SlotStep(obs, a, r_power + r_anxiety, w.lambda_g * info["r_grid"], next_obs, terminated))
        g[t], v_min[t], counted[t] = info["g_mw"], info["v_min_pu"], info["grid_counted"]
        obs = next_obs
    return PlayedEpisode(steps, comps, g, v_min, counted)
