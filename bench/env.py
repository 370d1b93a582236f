"""Fleet-steps per second of the EV world: 30 EVs on case74ds, each step one 31-scenario grid solve.

    python bench/env.py [--num-evs 30] [--episodes 40] [--prices synthetic|auto]

Random actions in [-0.2, 1.0]; resets are counted in the time (one per 24 steps). Also times the env
alone (a grid link that answers zeros) and the grid call alone, to show where the time goes.

Peer, measured in the same run: the same 30 EVs the way gymnasium runs many environments,
`gymnasium.vector.SyncVectorEnv` over 30 one-EV `EVEnv`s, each with the in-process grid. Each of
those solves its own EV's power flows (2 scenarios: with and without it) in its own call, so it
does less grid work per fleet step than FleetEnv's one call of 31 scenarios (g_t over every EV);
`speedup_vs_gymnasium_vector` is fleet-steps per second over the vector env's steps per second.
Last line: a JSON object with fleet_steps_per_s and speedup_vs_gymnasium_vector.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

# Small matrices (74 buses x 31 scenarios): BLAS threads only contend on a 2-core machine.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402

from client.envs import FleetEnv, GridReply, InProcessGridLink  # noqa: E402
from client.envs.ev_env import EVEnv  # noqa: E402
from common.ev_world.config import EVWorldConfig, FleetConfig, PriceConfig  # noqa: E402


class _ZeroGrid:
    """Answers g = 0: isolates the env's own cost from the power flow's."""

    def __init__(self, station_bus_ids: np.ndarray) -> None:
        self.station_bus_ids = station_bus_ids

    def begin_episode(self, episode: int, n_slots: int) -> None:
        return None

    def exchange(self, episode: int, slot: int, ev_bus_ids: np.ndarray, ev_power_mw: np.ndarray) -> GridReply:
        return GridReply(0.0, np.zeros(ev_power_mw.size))

    def exchange_episode(self, episode: int, ev_bus_ids: np.ndarray, ev_power_mw: np.ndarray) -> list[GridReply]:
        return [self.exchange(episode, t, ev_bus_ids[t], ev_power_mw[t]) for t in range(len(ev_power_mw))]


def run(env: FleetEnv, episodes: int, actions: np.ndarray) -> tuple[float, list[tuple[np.ndarray, np.ndarray]]]:
    calls = []
    t0 = time.perf_counter()
    steps = 0
    for ep in range(episodes):
        env.reset(seed=ep)
        for t in range(env.n_slots):
            _, _, _, _, info = env.step(actions[ep % len(actions), t])
            steps += 1
            if ep == 0:
                calls.append((env._bus[t], info["power_mw"]))
    return steps / (time.perf_counter() - t0), calls


def run_vector(cfg: EVWorldConfig, grid: InProcessGridLink, episodes: int, actions: np.ndarray,
               prices: object) -> float:
    """Steps per second of SyncVectorEnv over one EVEnv per EV (one step = every EV one slot)."""
    vec = gym.vector.SyncVectorEnv(
        [lambda k=k: EVEnv(cfg, k, grid=grid, prices=prices) for k in range(cfg.fleet.num_evs)],  # type: ignore[misc]
        autoreset_mode=gym.vector.AutoresetMode.DISABLED)
    steps = 0
    t0 = time.perf_counter()
    for ep in range(episodes):
        vec.reset(seed=ep)
        for t in range(24):
            vec.step(actions[ep % len(actions), t][:, None].astype(np.float32))
            steps += 1
    vec.close()
    return steps / (time.perf_counter() - t0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--num-evs", "--evs", dest="evs", type=int, default=FleetConfig().num_evs)
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--prices", default="synthetic", choices=["synthetic", "auto", "isone"])
    args = ap.parse_args()
    cfg = EVWorldConfig(prices=PriceConfig(source=args.prices), fleet=FleetConfig(num_evs=args.evs))
    grid = InProcessGridLink(cfg.fleet.case)
    env = FleetEnv(cfg, grid=grid)
    bare = FleetEnv(cfg, grid=_ZeroGrid(grid.station_bus_ids), prices=env.prices)
    space = env.action_space
    actions = np.random.default_rng(0).uniform(space.low[0], space.high[0], size=(8, 24, args.evs))
    run(env, 2, actions)  # warm-up
    sps, calls = run(env, args.episodes, actions)
    bare_sps, _ = run(bare, args.episodes, actions)
    t0 = time.perf_counter()
    reps = 0
    for _ in range(max(1, args.episodes // 4)):
        for bus, p in calls:
            grid.exchange(0, 0, bus, p)
            reps += 1
    grid_ms = (time.perf_counter() - t0) / reps * 1e3
    run_vector(cfg, grid, 1, actions, env.prices)  # warm-up
    vector_sps = run_vector(cfg, grid, max(2, args.episodes // 4), actions, env.prices)
    result = {
        "bench": "env", "case": cfg.fleet.case, "num_evs": args.evs, "scenarios_per_step": args.evs + 1,
        "episodes": args.episodes, "steps": args.episodes * 24, "price_source": env.price_source,
        "fleet_steps_per_s": round(sps, 1), "env_only_steps_per_s": round(bare_sps, 1),
        "grid_call_ms": round(grid_ms, 4), "env_overhead_ms": round(1e3 / bare_sps, 4),
        "gymnasium_vector_steps_per_s": round(vector_sps, 1),
        "speedup_vs_gymnasium_vector": round(sps / vector_sps, 2), "gymnasium": gym.__version__,
        "cpu_count": os.cpu_count(), "blas_threads": os.environ["OPENBLAS_NUM_THREADS"],
        "python": platform.python_version(),
    }
    print(f"{args.evs} EVs on {cfg.fleet.case}: {sps:.0f} fleet-steps/s (env alone {bare_sps:.0f}/s, "
          f"grid call {grid_ms:.3f} ms); gymnasium SyncVectorEnv of {args.evs} EVEnvs {vector_sps:.0f} steps/s: "
          f"{sps / vector_sps:.1f}x")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
