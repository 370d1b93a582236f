"""Distributed bench: the slot round trip of N real EV client processes against the grid service.

What runs: `fedv2g grid serve --num-evs N --secret-file ...` as a process on a free loopback port, then N
processes of bench.distributed_ev, each one EV with its own RemoteGridLink (one bidi Session
stream) and its own credential (grid.membership.ev_token of the secret, handed over in the process's
environment), running FleetEnv(ev_indices=[k]) through client.training.run_episode without
learning. Policy: SAC's deterministic action (squashed mean) of a freshly initialised actor,
make_agent(SACConfig(), [k], seed), one torch thread per process. So every slot includes each EV's
policy and env step, the barrier, the grid's batched solve (sweep by default) and the broadcast.

`--schedule planned` measures the other way an EV can meet the per-slot clock: it chooses its
episode's actions first (FleetEnv(episode_batching=True); g_t is not in the state, so they are the
actions per-slot stepping takes), then sends them slot by slot on the same per-slot barrier
(RemoteGridLink(episode_wire="slots")): the grid's side is unchanged, the EV's policy and physics
leave the slot's critical path. Its `evs_play_cpu_ms_per_slot` is the EVs' CPU in that slot-by-slot
play alone. `slot_max_ms_by_index` gives the worst round trip of each slot of the episode (slot 0
waits for every EV's reset; the last slot's broadcast races the early EVs' episode ends).

Measured, after `--warmup` episodes (the first also waits for every process to start and join) and
before one unmeasured cool-down episode (so that no measured slot races the processes exiting):
* slot round trip (`slot_p50_ms`, `slot_p99_ms`): per slot, from the first EV's submission being
  sent to the last EV receiving the slot's broadcast (time.perf_counter_ns, CLOCK_MONOTONIC on
  Linux, so stamps of different processes on one machine compare). It includes the spread of
  the EVs' own compute (the last submitter is the one the barrier waits for).
* per-client round trip (`client_p50_ms`, `client_p99_ms`): each EV's own submit-to-broadcast time.
* barrier (`barrier_p50_ms`, ...): from the slot's LAST submission to its last broadcast received:
  the grid's share (decode, solve, fan-out) without the EVs' compute spread.
* `grid_solve_ms_p50`: the grid's own solve time per slot (Health's solve_ms_p50).
* `overhead_vs_local`: the distributed path's wall time per episode (first EV starting the
  episode to the last one finishing it) over the local engine's per-episode time for the same fleet
  and policy (FleetEnv of N EVs with the in-process grid, one batched agent, run_episode with
  learn=False), measured in the same run after the distributed part, on one torch thread.
Also the load average before and after, since the machine is shared.

    .venv/bin/python -m bench.distributed [--num-evs 30] [--episodes 10] [--warmup 1] [--solver sweep]
                                          [--schedule per-slot|planned]

Progress goes to stderr; the last line printed is one JSON object. Every process started is stopped
on exit, error or Ctrl-C.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import json  # noqa: E402
import secrets  # noqa: E402
import signal  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from common.grpc_tuning import client_env  # noqa: E402
from common.processes import stop_tree  # noqa: E402
from common.run_spec import RunSpec  # noqa: E402
from fedv2g.loopback_launcher import free_ports  # noqa: E402
from grid.spawn import run_serve_command  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = {"unary_barrier_p50_ms": 23.0, "unary_barrier_p99_ms": 41.0}  # issue 5: 30 processes, no solve
TARGET = {"slot_p50_ms": 10.0, "slot_p99_ms": 30.0}


def say(msg: str) -> None:
    print(f"[bench.distributed] {msg}", file=sys.stderr, flush=True)


def tail(path: Path, n: int = 20) -> str:
    try:
        return "\n".join(path.read_text().splitlines()[-n:])
    except OSError:
        return "(no log)"


def wait_serving(target: str, proc: subprocess.Popen, log: Path, timeout_s: float = 120.0):
    import grpc

    from common.proto import grid_pb2 as pb
    from common.proto import grid_pb2_grpc as pb_grpc

    channel = grpc.insecure_channel(target)
    stub = pb_grpc.GridStub(channel)
    deadline = time.monotonic() + timeout_s
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"grid service exited with {proc.returncode}:\n{tail(log)}")
        try:
            stub.Health(pb.HealthRequest(), timeout=1)
            return channel, stub
        except grpc.RpcError:
            if time.monotonic() > deadline:
                raise RuntimeError(f"grid service at {target} not serving after {timeout_s} s:\n{tail(log)}") from None
            time.sleep(0.2)


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_distributed(args: argparse.Namespace, tmp: Path) -> dict:
    from common.proto import grid_pb2 as pb
    from grid.membership import ev_token

    secret = secrets.token_hex(32).encode()
    secret_file = tmp / "grid.secret"
    secret_file.write_bytes(secret)
    secret_file.chmod(0o600)
    port = free_ports(1)[0]
    target = f"127.0.0.1:{port}"
    # One more episode after the measured ones: the last slot of a run's final episode races the
    # 30 processes writing their results and exiting, which no running system does.
    episodes = args.warmup + args.episodes
    run_episodes = episodes + 1
    # The EVs run with the gRPC client settings every launcher gives them (GRPC_EXPERIMENTS="" in
    # this process's environment: gRPC's own defaults, to compare).
    env = {**client_env(os.environ), "PYTHONUNBUFFERED": "1", "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    procs: list[subprocess.Popen] = []
    logs = []
    try:
        grid_log = tmp / "grid.log"
        logs.append(open(grid_log, "w"))  # noqa: SIM115 - closed in finally
        run = RunSpec(num_evs=args.evs, seed=args.seed, slot_deadline_s=args.deadline,
                              first_slot_deadline_s=600, grid_address=target, num_server_rounds=1,
                              episodes_per_round=run_episodes)
        grid_cmd = run_serve_command(run, solver=args.solver, secret_file=secret_file)
        grid = subprocess.Popen(grid_cmd, cwd=ROOT, env=env, stdout=logs[-1], stderr=subprocess.STDOUT,
                                start_new_session=True)
        procs.append(grid)
        channel, stub = wait_serving(target, grid, grid_log)
        say(f"grid service serving on {target} (pid {grid.pid}); starting {args.evs} EV processes")
        outs = [tmp / f"ev-{k}.json" for k in range(args.evs)]
        ev_logs = [tmp / f"ev-{k}.log" for k in range(args.evs)]
        for k in range(args.evs):
            logs.append(open(ev_logs[k], "w"))  # noqa: SIM115 - closed in finally
            cmd = [sys.executable, "-m", "bench.distributed_ev", "--target", target, "--ev", str(k),
                   "--num-evs", str(args.evs), "--episodes", str(run_episodes), "--seed", str(args.seed),
                   "--out", str(outs[k]), "--nice", str(args.ev_nice), "--policy", args.policy,
                   "--schedule", args.schedule]
            procs.append(subprocess.Popen(cmd, cwd=ROOT, stdout=logs[-1], stderr=subprocess.STDOUT,
                                          env={**env, "FEDV2G_GRID_TOKEN": ev_token(secret, f"ev-{k}")},
                                          start_new_session=True))
        t_start = time.monotonic()
        evs = procs[1:]
        grid_cpu0: float | None = None
        grid_cpu1: float | None = None
        while any(p.poll() is None for p in evs):
            grid_episode = stub.Health(pb.HealthRequest(), timeout=5).episode
            if grid_cpu0 is None and grid_episode >= args.warmup:
                grid_cpu0 = process_cpu_s(grid.pid)  # the measured episodes start (within a poll)
            if grid_cpu1 is None and grid_episode >= episodes:
                grid_cpu1 = process_cpu_s(grid.pid)  # and end
            for k, p in enumerate(evs):
                if p.returncode not in (None, 0):
                    raise RuntimeError(f"EV {k} exited with {p.returncode}:\n{tail(ev_logs[k])}")
            if grid.poll() is not None:
                raise RuntimeError(f"grid service exited with {grid.returncode}:\n{tail(grid_log)}")
            if time.monotonic() - t_start > args.timeout:
                raise RuntimeError(f"EV processes still running after {args.timeout} s")
            time.sleep(0.05)
        for k, p in enumerate(evs):
            if p.returncode != 0:
                raise RuntimeError(f"EV {k} exited with {p.returncode}:\n{tail(ev_logs[k])}")
        say(f"{args.evs} EVs ran {run_episodes} episodes in {time.monotonic() - t_start:.1f} s (startup included)")
        health = stub.Health(pb.HealthRequest(), timeout=5)
        grid_cpu_ms = ((grid_cpu1 or process_cpu_s(grid.pid)) - (grid_cpu0 or 0.0)) * 1e3
        channel.close()
        results = [json.loads(o.read_text()) for o in outs]
    finally:
        stop_tree([p.pid for p in reversed(procs) if p.poll() is None], grace_s=5.0)
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(5)
        for f in logs:
            f.close()
    say("grid: " + " | ".join(line.split(" fedv2g.grid ")[-1] for line in grid_log.read_text().splitlines()
                              if "episode " in line and " EVs, " in line)[-400:])

    slot_rt, client_rt, barrier, first_reply, fanout, ep_ms, idle = [], [], [], [], [], [], 0
    first_slot: list[float] = []  # slot 0 waits for every EV's reset (Episode RPC, new price table)
    later_slots: list[float] = []
    by_index: dict[int, list[float]] = {}  # slot round trips by slot number within the episode
    ev_cpu: list[float] = []  # CPU ms of all EV processes together per slot
    play_cpu: list[float] = []  # planned schedule: the same, of the slot-by-slot play alone
    ev_csw: list[float] = []  # context switches of one EV process (all its threads) per slot
    for e in range(args.warmup, episodes):
        eps = [r["episodes"][e] for r in results]
        ep_ms.append((max(x["end_ns"] for x in eps) - min(x["start_ns"] for x in eps)) / 1e6)
        for s in range(len(eps[0]["send_ns"])):
            sends = [x["send_ns"][s] for x in eps]
            recvs = [x["recv_ns"][s] for x in eps]
            slot_rt.append((max(recvs) - min(sends)) / 1e6)
            (first_slot if s == 0 else later_slots).append(slot_rt[-1])
            by_index.setdefault(s, []).append(slot_rt[-1])
            barrier.append((max(recvs) - max(sends)) / 1e6)
            first_reply.append((min(recvs) - max(sends)) / 1e6)
            fanout.append((max(recvs) - min(recvs)) / 1e6)
            client_rt.extend((r - t) / 1e6 for r, t in zip(recvs, sends, strict=True))
            idle += max(x["idle"][s] for x in eps)
        ev_cpu.append(sum(x["cpu_s"] for x in eps) * 1e3 / len(eps[0]["send_ns"]))
        if eps[0].get("play_cpu_s") is not None:
            play_cpu.append(sum(x["play_cpu_s"] for x in eps) * 1e3 / len(eps[0]["send_ns"]))
        ev_csw.append(statistics.fmean(x["context_switches"] for x in eps) / len(eps[0]["send_ns"]))
    return {
        "slot_p50_ms": pct(slot_rt, 50), "slot_p99_ms": pct(slot_rt, 99), "slot_max_ms": max(slot_rt),
        "slot0_p50_ms": pct(first_slot, 50), "slot_p99_ms_without_slot0": pct(later_slots, 99),
        "client_p50_ms": pct(client_rt, 50), "client_p99_ms": pct(client_rt, 99),
        "barrier_p50_ms": pct(barrier, 50), "barrier_p99_ms": pct(barrier, 99),
        "last_submit_to_first_reply_p50_ms": pct(first_reply, 50), "fanout_p50_ms": pct(fanout, 50),
        "grid_solve_ms_p50": float(health.solve_ms_p50), "evs_cpu_ms_per_slot": statistics.median(ev_cpu),
        "ev_context_switches_per_slot": statistics.median(ev_csw),
        "evs_play_cpu_ms_per_slot": statistics.median(play_cpu) if play_cpu else None,
        "grid_cpu_ms_per_slot": grid_cpu_ms / len(slot_rt), "slots_measured": len(slot_rt),
        "idle_ev_slots": idle,
        # within the episode: neither the first slot (every EV's reset) nor the last (the early EVs'
        # episode ends and next resets run while the late ones still wait for its broadcast)
        "slot_p99_ms_inner": pct([x for i in sorted(by_index)[1:-1] for x in by_index[i]], 99),
        "slot_max_ms_by_index": [round(max(by_index[i]), 1) for i in sorted(by_index)],
        "episode_ms_distributed": statistics.median(ep_ms),
        "episode_sums": [statistics.fmean(r["episodes"][e]["sum"] for r in results) for e in range(episodes)],
    }


def run_local(args: argparse.Namespace) -> float:
    """The local engine's median wall time per episode: N EVs, one batched agent, in-process grid."""
    import torch

    from bench.distributed_ev import world_config
    from client.agents import SACConfig, make_agent
    from client.envs.fleet_env import FleetEnv
    from client.envs.grid_link import InProcessGridLink
    from client.training import LoopConfig, run_episode

    torch.set_num_threads(1)
    world = world_config(args.evs)
    env = FleetEnv(world, InProcessGridLink(world.fleet.case))
    agent = make_agent(SACConfig(), list(range(args.evs)), args.seed)
    times = []
    for e in range(args.warmup + args.episodes):
        t0 = time.perf_counter()
        run_episode(env, agent, args.seed, e, grid_reward=True, learn=False, loop=LoopConfig(), deterministic=True)
        if e >= args.warmup:
            times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="slot round trip of N EV processes against the grid service")
    p.add_argument("--num-evs", "--evs", dest="evs", type=int, default=RunSpec().num_evs,
                   help="EV client processes (default: the run's, %(default)s)")
    p.add_argument("--episodes", type=int, default=10, help="measured episodes of 24 slots (default 10)")
    p.add_argument("--warmup", type=int, default=1, help="episodes run first and not measured (default 1)")
    p.add_argument("--solver", choices=("sweep", "ipopt"), default="sweep", help="the grid's solver")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--slot-deadline-s", "--deadline", dest="deadline", type=float, default=30.0,
                   help="the grid's slot deadline, s: long, so that a loaded machine never counts an EV idle")
    p.add_argument("--policy", choices=("sac-numpy", "sac-torch"), default="sac-numpy",
                   help="EV policy: SAC's deterministic action in numpy (default) or in torch (same weights)")
    p.add_argument("--schedule", choices=("per-slot", "planned"), default="per-slot",
                   help="EV schedule: act then submit each slot, or choose the episode's actions first and "
                   "submit them slot by slot")
    p.add_argument("--ev-nice", type=int, default=0,
                   help="niceness added to each EV process (the grid service stays at 0)")
    p.add_argument("--timeout", type=float, default=900.0, help="give up after this many seconds")
    args = p.parse_args(argv)
    if args.evs < 1 or args.episodes < 1 or args.warmup < 1:
        p.error("--num-evs, --episodes and --warmup must be >= 1 (the first episode waits for every EV to join)")
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # run the finally blocks: stop every process
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="fedv2g-bench-dist-") as tmp:
        dist = run_distributed(args, Path(tmp))
    say(f"distributed: slot p50 {dist['slot_p50_ms']:.2f} ms, p99 {dist['slot_p99_ms']:.2f} ms; "
        f"running the local engine for comparison")
    local_ms = run_local(args)
    load_after = os.getloadavg()
    out = {
        "bench": "distributed", "evs": args.evs, "episodes": args.episodes, "warmup": args.warmup,
        "solver": args.solver, "ev_nice": args.ev_nice, "schedule": args.schedule,
        "policy": f"{args.policy}: SAC deterministic action of a fresh actor, 1 thread per process",
        **{k: (round(v, 3) if isinstance(v, float) else v) for k, v in dist.items() if k != "episode_sums"},
        "episode_ms_local": round(local_ms, 3),
        "overhead_vs_local": round(dist["episode_ms_distributed"] / local_ms, 3),
        "grpc_experiments": client_env(os.environ)["GRPC_EXPERIMENTS"],
        "cores": os.cpu_count(), "loadavg_before": [round(x, 2) for x in load_before],
        "loadavg_after": [round(x, 2) for x in load_after], **REFERENCE,
        "meets_target": dist["slot_p50_ms"] <= TARGET["slot_p50_ms"] and dist["slot_p99_ms"] <= TARGET["slot_p99_ms"],
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
