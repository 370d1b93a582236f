"""One EV client process of bench.distributed: FleetEnv(ev_indices=[k]) over a RemoteGridLink.

Started by bench.distributed, not by hand. Its credential comes in the environment variable
FEDV2G_GRID_TOKEN (the launcher hands each EV only its own token, as a deployment does). It runs
`--episodes` episodes of client.training.run_episode without learning, the policy being SAC's
deterministic action (the squashed mean of a freshly initialised actor, make_agent(SAC, [k], seed)),
evaluated in numpy from the actor's weights (`--policy sac-numpy`, default) or by torch (`sac-torch`),
and writes one JSON file: per episode its start and end, per slot the time its submission was put
on the stream and the time the slot's broadcast came back (the link's slot_log,
time.perf_counter_ns, which is CLOCK_MONOTONIC on Linux, so the parent can compare the stamps of
all processes). `--schedule planned`: the episode's actions are chosen first, then sent slot by
slot on the grid's per-slot barrier (FleetEnv(episode_batching=True), episode_wire "slots").

    python -m bench.distributed_ev --target 127.0.0.1:P --ev K --num-evs 30 --episodes E --out FILE
"""

from __future__ import annotations

import os

# One thread per EV process: 30 processes share a few cores (2 in docs/benchmarks.md); set before numpy /
# torch load their pools.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from client.agents import SACConfig, make_agent  # noqa: E402
from client.envs.fleet_env import FleetEnv  # noqa: E402
from client.envs.grid_link import GridReply  # noqa: E402
from client.envs.remote_grid import RemoteGridLink  # noqa: E402
from client.training import LoopConfig, run_episode  # noqa: E402
from common.ev_world.config import EVWorldConfig  # noqa: E402
from common.files import atomic_write  # noqa: E402
from common.run_spec import RunSpec  # noqa: E402


def world_config(num_evs: int) -> EVWorldConfig:
    """The world of bench.distributed's run (its grid reads the same run config)."""
    return RunSpec(num_evs=num_evs).world_config()


class TimedLink:
    """The link with a stopwatch (its slot_log): when each slot's submission left and its broadcast
    came back, and the CPU time of each episode's slot-by-slot play (planned schedule)."""

    def __init__(self, link: RemoteGridLink):
        self.link = link
        self.slot_log: list[tuple[int, int, int]] = []
        link.slot_log = self.slot_log
        self.play_cpu_s: list[float] = []

    @property
    def station_bus_ids(self) -> np.ndarray:
        return self.link.station_bus_ids

    def begin_episode(self, episode: int, n_slots: int):
        return self.link.begin_episode(episode, n_slots)

    def exchange(self, episode: int, slot: int, ev_bus_ids: np.ndarray, ev_power_mw: np.ndarray) -> GridReply:
        return self.link.exchange(episode, slot, ev_bus_ids, ev_power_mw)

    def exchange_episode(self, episode: int, ev_bus_ids: np.ndarray, ev_power_mw: np.ndarray) -> list[GridReply]:
        cpu0 = time.process_time()
        replies = self.link.exchange_episode(episode, ev_bus_ids, ev_power_mw)
        self.play_cpu_s.append(time.process_time() - cpu0)
        return replies


class NumpyActor:
    """SAC's deterministic action c + s tanh(mu(obs)) of one agent, with its weights copied to numpy.

    The same function as agent.act(obs, deterministic=True) (checked on the first call, float32
    rounding apart), without torch's per-op dispatch: with 30 processes taking turns on 2 cores,
    each process runs cache-cold, and the torch forward measured ~0.7 ms CPU per slot there
    against ~0.1 ms alone.
    """

    def __init__(self, agent) -> None:
        actor = agent.actor
        self.layers = [(lay.weight.detach()[0].numpy().copy(), lay.bias.detach()[0].numpy().copy())
                       for lay in actor.trunk.layers]
        self.mu = (actor.mu.weight.detach()[0].numpy().copy(), actor.mu.bias.detach()[0].numpy().copy())
        self.low, self.high = float(agent.low), float(agent.high)
        self._torch_act = agent.act
        self._checked = False

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        if not deterministic:
            raise ValueError("the bench's numpy actor gives the deterministic action only")
        h = np.asarray(obs, dtype=np.float32)
        for w, b in self.layers:
            h = np.maximum(h @ w + b, 0.0)
        mu = h @ self.mu[0] + self.mu[1]
        c, s = (self.high + self.low) / 2.0, (self.high - self.low) / 2.0
        a = np.clip(c + s * np.tanh(mu), self.low, self.high).astype(np.float32)
        if not self._checked:
            ref = self._torch_act(obs, deterministic=True)
            if not np.allclose(a, ref, atol=1e-5):
                raise AssertionError(f"numpy actor {a} differs from the torch actor {ref}")
            self._checked = True
        return a


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--target", required=True)
    p.add_argument("--ev", type=int, required=True)
    p.add_argument("--num-evs", "--n-evs", type=int, required=True)
    p.add_argument("--episodes", type=int, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--policy", choices=("sac-numpy", "sac-torch"), default="sac-numpy",
                   help="the SAC actor's deterministic action evaluated in numpy (same weights) or torch")
    p.add_argument("--schedule", choices=("per-slot", "planned"), default="per-slot",
                   help="per-slot: act, then submit, slot by slot; planned: choose the episode's actions first "
                   "(g_t is not in the state), then submit them slot by slot")
    p.add_argument("--nice", type=int, default=0, help="raise this process's niceness by this much")
    args = p.parse_args(argv)
    if args.nice:
        os.nice(args.nice)
    torch.set_num_threads(1)
    world = world_config(args.num_evs)
    k = args.ev
    agent = make_agent(SACConfig(), [k], args.seed)
    if args.policy == "sac-numpy":
        agent.act = NumpyActor(agent).act  # type: ignore[method-assign]
    token = os.environ.get("FEDV2G_GRID_TOKEN", "")
    loop = LoopConfig()
    episodes = []
    with RemoteGridLink(args.target, f"ev-{k}", None, token, timeout_s=600.0,
                        episode_wire="slots") as remote:
        link = TimedLink(remote)
        env = FleetEnv(world, grid=link, ev_indices=[k], episode_batching=args.schedule == "planned")  # type: ignore[arg-type]
        for e in range(args.episodes):
            first = len(link.slot_log)
            ru = resource.getrusage(resource.RUSAGE_SELF)
            cpu0, csw0 = ru.ru_utime + ru.ru_stime, ru.ru_nvcsw + ru.ru_nivcsw
            start = time.perf_counter_ns()
            m = run_episode(env, agent, args.seed, e, grid_reward=True, learn=False, loop=loop, deterministic=True)
            end = time.perf_counter_ns()
            ru = resource.getrusage(resource.RUSAGE_SELF)
            episodes.append({
                "episode": e, "start_ns": start, "end_ns": end, "cpu_s": ru.ru_utime + ru.ru_stime - cpu0,
                "play_cpu_s": link.play_cpu_s[-1] if link.play_cpu_s else None,
                "context_switches": ru.ru_nvcsw + ru.ru_nivcsw - csw0,  # all threads: wake-ups and preemptions
                "date": m.date, "sum": m.sum,
                **{key: [x[i] for x in link.slot_log[first:]]
                   for i, key in enumerate(("send_ns", "recv_ns", "idle"))},
            })
    atomic_write(args.out, json.dumps({"ev": k, "episodes": episodes}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
