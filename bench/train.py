"""Bench: one batched SAC update of N agents against N updates of Stable-Baselines3's SAC.

Both use the paper's networks (actor 4 x 128 with mu / log sigma heads, twin critics 3 x 128 on [s, a]),
batch 512 per agent, replay sampling included, on the same threads, measured in the same run:
warm-up, then the median of ``--reps`` interleaved repetitions. Our update runs twice side by side: with
the hand-batched eager kernels (``torch.baddbmm`` per layer, what training uses) and with every network
through ``torch.compile`` (``BatchedAgent.compile_networks``). Also reports the achieved GFLOP/s of the
eager update (matmul FLOPs of forward + backward, counted by torch's FlopCounterMode on one update)
against this machine's float32 matmul rate measured in the same run on two shapes: ``torch.mm`` of two
2048 x 2048 matrices (``matmul_gflops``, the machine's peak) and ``torch.bmm`` of the update's own hidden
layer, (chunk, batch, 128) x (chunk, 128, 128) (``bmm_gflops``, the peak for this work's shapes).

    python bench/train.py [--agents 30] [--batch 512] [--reps 7] [--threads 2] [--device cpu] [--no-compile]

Last output line: one JSON object (update_30_ms, update_30_compiled_ms, sb3_30_ms, speedup_vs_sb3, gflops,
matmul_gflops, fraction_of_matmul_peak, bmm_gflops, fraction_of_bmm_peak, ...).
"""

from __future__ import annotations

import os

# Passive OpenMP waiting: on 2 cores shared with other processes, spinning OpenMP threads make every
# op wait for a descheduled partner (measured: a small update 10 ms passive vs ~850 ms active under
# load). Set before torch loads OpenMP; applies to ours and SB3 alike.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

from client.agents import SACAgent, SACConfig  # noqa: E402
from common.ev_world.config import EVWorldConfig  # noqa: E402
from common.ev_world.spaces import space_fields, world_spaces  # noqa: E402

OBS_SPACE, ACT_SPACE = world_spaces(EVWorldConfig())  # one EV's spaces, as training has them
SHAPES = space_fields(OBS_SPACE, ACT_SPACE)
OBS_DIM, LOW, HIGH = SHAPES["obs_dim"], SHAPES["action_low"], SHAPES["action_high"]
FILL = 2_000  # transitions in each replay buffer before timing (>= batch)


class _DummyEV(gym.Env):
    """Only the EV spaces: SB3 needs an env to build its SAC; it is never stepped while timing."""

    observation_space = OBS_SPACE
    action_space = ACT_SPACE

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return np.zeros(OBS_DIM, np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        return np.zeros(OBS_DIM, np.float32), 0.0, False, False, {}


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _timed(fn: Callable[[], object], device: torch.device) -> float:
    return _timed_both(fn, device)[0]


def _timed_both(fn: Callable[[], object], device: torch.device) -> tuple[float, float]:
    """(wall seconds, process CPU seconds of all threads); CPU time is the less load-sensitive of the two
    on a shared machine, since it does not count time spent descheduled."""
    _sync(device)
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    _sync(device)
    return time.perf_counter() - t0, time.process_time() - c0


def build_ours(n_agents: int, batch: int, device: torch.device, rng: np.random.Generator) -> SACAgent:
    agent = SACAgent(SACConfig(batch_size=batch, **SHAPES), n_agents, seed=0, device=device)
    for _ in range(FILL):
        obs = rng.standard_normal((n_agents, OBS_DIM), dtype=np.float32)
        act = rng.uniform(LOW, HIGH, (n_agents, 1)).astype(np.float32)
        rew = rng.standard_normal(n_agents, dtype=np.float32)
        agent.replay.add(obs, act, rew, obs[::-1].copy(), np.zeros(n_agents, np.float32))
    return agent


def build_sb3(batch: int, device: torch.device, rng: np.random.Generator):  # noqa: ANN201 (SB3 type)
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import configure

    model = SAC(
        "MlpPolicy",
        _DummyEV(),
        learning_rate=3e-4,
        buffer_size=10_000,
        batch_size=batch,
        learning_starts=0,
        gamma=0.99,
        tau=0.005,
        policy_kwargs={"net_arch": {"pi": [128] * 4, "qf": [128] * 3}},
        device=device,
        seed=0,
    )
    model._logger = configure(None, [])
    for _ in range(FILL):
        obs = rng.standard_normal((1, OBS_DIM), dtype=np.float32)
        act = rng.uniform(LOW, HIGH, (1, 1)).astype(np.float32)
        rew = rng.standard_normal(1, dtype=np.float32)
        model.replay_buffer.add(obs, obs[:, ::-1].copy(), act, rew, np.zeros(1), [{}])
    return model


def matmul_gflops(device: torch.device, size: int = 2048, reps: int = 7) -> float:
    """Measured float32 torch.mm rate of two size x size matrices (median of reps)."""
    a = torch.randn(size, size, device=device)
    b = torch.randn(size, size, device=device)
    for _ in range(2):
        a @ b
    times = [_timed(lambda: a @ b, device) for _ in range(reps)]
    return 2.0 * size**3 / statistics.median(times) / 1e9


def bmm_gflops(device: torch.device, chunk: int, batch: int, width: int = 128, reps: int = 21) -> float:
    """Measured float32 torch.bmm rate of (chunk, batch, width) x (chunk, width, width): one hidden layer."""
    x = torch.randn(chunk, batch, width, device=device)
    w = torch.randn(chunk, width, width, device=device)
    for _ in range(3):
        torch.bmm(x, w)
    times = [_timed(lambda: torch.bmm(x, w), device) for _ in range(reps)]
    return 2.0 * chunk * batch * width * width / statistics.median(times) / 1e9


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agents", type=int, default=30)
    p.add_argument("--batch", type=int, default=512)
    p.add_argument("--reps", type=int, default=7)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--threads", type=int, default=2,
                   help="torch intra-op threads (default 2: the 2 CPU cores of docs/benchmarks.md)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--no-compile", action="store_true", help="skip the torch.compile variant")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    rng = np.random.default_rng(0)

    ours = build_ours(args.agents, args.batch, device, rng)
    compiled = None if args.no_compile else build_ours(args.agents, args.batch, device, rng).compile_networks()
    sb3 = build_sb3(args.batch, device, rng)

    def ours_step() -> None:
        ours.update(ours.sample_batch())

    def compiled_step() -> None:
        assert compiled is not None
        compiled.update(compiled.sample_batch())

    compile_s = 0.0
    if compiled is not None:
        t0 = time.perf_counter()
        compiled_step()  # the first call compiles
        compile_s = time.perf_counter() - t0

    def sb3_steps() -> None:
        sb3.train(gradient_steps=args.agents, batch_size=args.batch)

    for _ in range(args.warmup):
        ours_step()
        sb3_steps()
        if compiled is not None:
            compiled_step()
    t_ours, t_sb3, c_ours, c_sb3, t_comp = [], [], [], [], []
    chunk = min(ours.chunk_size, args.agents)  # agents per update chunk: the shape of the layer's bmm
    mm_rates: list[float] = []  # the peaks, measured between the updates so that load hits all alike
    bmm_rates: list[float] = []
    for _ in range(args.reps):  # interleaved, so load changes hit all alike
        wall, cpu = _timed_both(ours_step, device)
        t_ours.append(wall)
        c_ours.append(cpu)
        if compiled is not None:
            t_comp.append(_timed(compiled_step, device))
        wall, cpu = _timed_both(sb3_steps, device)
        t_sb3.append(wall)
        c_sb3.append(cpu)
        mm_rates.append(matmul_gflops(device, reps=3))
        bmm_rates.append(bmm_gflops(device, chunk, args.batch, reps=5))

    counter = FlopCounterMode(display=False)
    with counter:
        ours_step()
    flops = counter.get_total_flops()
    ours_s, sb3_s = statistics.median(t_ours), statistics.median(t_sb3)
    mm, bmm = statistics.median(mm_rates), statistics.median(bmm_rates)
    comp_s = statistics.median(t_comp) if t_comp else float("nan")
    result = {
        "update_30_ms": round(ours_s * 1e3, 2),
        "update_30_compiled_ms": round(comp_s * 1e3, 2) if t_comp else None,  # None: --no-compile
        "compiled_vs_eager": round(ours_s / comp_s, 3) if t_comp else None,
        "compile_s": round(compile_s, 1),
        "sb3_30_ms": round(sb3_s * 1e3, 2),
        "speedup_vs_sb3": round(sb3_s / ours_s, 3),
        "gflops": round(flops / ours_s / 1e9, 1),
        "matmul_gflops": round(mm, 1),
        "update_30_cpu_ms": round(statistics.median(c_ours) * 1e3, 1),
        "sb3_30_cpu_ms": round(statistics.median(c_sb3) * 1e3, 1),
        "cpu_time_speedup_vs_sb3": round(statistics.median(c_sb3) / statistics.median(c_ours), 3),
        "fraction_of_matmul_peak": round(flops / ours_s / 1e9 / mm, 3),
        "matmul_shape": "torch.mm 2048x2048 @ 2048x2048 float32",
        "bmm_gflops": round(bmm, 1),
        "fraction_of_bmm_peak": round(flops / ours_s / 1e9 / bmm, 3),
        "bmm_shape": f"torch.bmm ({chunk}, {args.batch}, 128) @ ({chunk}, 128, 128) float32",
        "update_gflop": round(flops / 1e9, 3),
        "agents": args.agents,
        "batch": args.batch,
        "reps": args.reps,
        "threads": torch.get_num_threads(),
        "device": str(device),
        "ours_ms_all": [round(t * 1e3, 1) for t in t_ours],
        "sb3_ms_all": [round(t * 1e3, 1) for t in t_sb3],
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
        "load_avg_1min": round(os.getloadavg()[0], 2),
        "torch": torch.__version__,
        "machine": platform.processor() or platform.machine(),
    }
    print(f"ours: one update of {args.agents} agents: {result['update_30_ms']} ms (median of {args.reps})")
    print(f"SB3:  {args.agents} updates: {result['sb3_30_ms']} ms -> speedup {result['speedup_vs_sb3']}x")
    print(f"ours compiled (torch.compile): {result['update_30_compiled_ms']} ms, first call {result['compile_s']} s")
    print(f"ours: {result['update_gflop']} GFLOP/update, {result['gflops']} GFLOP/s; mm peak {result['matmul_gflops']}"
          f" ({result['fraction_of_matmul_peak']}), bmm of the layer {result['bmm_gflops']}"
          f" ({result['fraction_of_bmm_peak']})")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
