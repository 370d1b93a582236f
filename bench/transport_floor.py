"""The gRPC floor under bench.distributed: a slot barrier of N client processes with nothing else.

What runs: one grpc.aio server process and N client processes on loopback, each client holding
one bidirectional stream, as an EV holds its Session with the grid. Per round the server sends
every stream one small message (a broadcast) and waits until every client has answered (its
submission): the slot barrier without the grid's world, solve or protobuf schema. Each client
answers at once (`--work none`), or after one real EV step (`--work env`: FleetEnv(ev_indices=[k])
with SAC's deterministic action in numpy, what a bench.distributed EV computes per slot, the
grid's reply replaced by a constant).

So `--work none` is what gRPC Python itself costs with N processes on the host it runs on, and
`--work env` adds the EV's own compute, under the same contention. Both bound what
bench.distributed can reach. Round trip: from the server sending a round's first message to its
last answer arriving (the server's clock).

    .venv/bin/python -m bench.transport_floor [--clients 30] [--rounds 400] [--work none|env]

Progress goes to stderr; the last line printed is one JSON object.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import asyncio  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import AsyncIterator, Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import grpc  # noqa: E402

from common.grpc_tuning import client_env  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
METHOD = "/fedv2g.bench.Floor/Session"
WARMUP_ROUNDS = 20


def say(msg: str) -> None:
    print(f"[bench.transport_floor] {msg}", file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- server
async def serve(port: int, clients: int, rounds: int, out: Path) -> None:
    queues: list[asyncio.Queue[bytes | None]] = []
    state: dict[str, Any] = {"arrived": 0, "done": None}

    async def session(requests: AsyncIterator[bytes], context: Any) -> AsyncIterator[bytes]:
        queue: asyncio.Queue[bytes | None] = asyncio.Queue()
        queues.append(queue)

        async def read() -> None:
            async for _ in requests:
                state["arrived"] += 1
                if state["done"] is not None and state["arrived"] == len(queues):
                    state["done"].set()

        reader = asyncio.get_running_loop().create_task(read())
        try:
            while (item := await queue.get()) is not None:
                yield item
        finally:
            reader.cancel()

    server = grpc.aio.server(options=[("grpc.http2.bdp_probe", 0)])
    handler = grpc.method_handlers_generic_handler(
        "fedv2g.bench.Floor", {"Session": grpc.stream_stream_rpc_method_handler(session)})
    server.add_generic_rpc_handlers((handler,))
    server.add_insecure_port(f"127.0.0.1:{port}")
    await server.start()
    while len(queues) < clients:
        await asyncio.sleep(0.01)
    # every client sent its hello: start counting from zero
    await asyncio.sleep(0.2)
    payload = b"\x09" + b"\x00" * 8 + b"x" * 48  # about a broadcast's size
    latencies, cpu0 = [], 0.0
    for r in range(WARMUP_ROUNDS + rounds):
        if r == WARMUP_ROUNDS:
            cpu0 = time.process_time()
        state["arrived"], state["done"] = 0, asyncio.Event()
        t0 = time.perf_counter()
        for q in queues:
            q.put_nowait(payload)
        await state["done"].wait()
        if r >= WARMUP_ROUNDS:
            latencies.append((time.perf_counter() - t0) * 1e3)
    cpu_ms = (time.process_time() - cpu0) * 1e3 / rounds
    for q in queues:
        q.put_nowait(None)
    out.write_text(json.dumps({"latencies_ms": latencies, "server_cpu_ms_per_round": cpu_ms}))
    await asyncio.sleep(0.5)
    await server.stop(1.0)


# ----------------------------------------------------------------------------- client
def env_step(k: int, num_evs: int) -> Callable[[], None]:
    """One EV's per-slot compute of bench.distributed: FleetEnv step plus the numpy SAC actor."""
    import numpy as np
    import torch

    from bench.distributed_ev import NumpyActor, world_config
    from client.agents import SACConfig, make_agent
    from client.envs.fleet_env import FleetEnv
    from client.envs.grid_link import GridReply
    from grid.physics.network import load_case

    torch.set_num_threads(1)

    class ConstantGrid:
        station_bus_ids = np.asarray(load_case("case74ds").station_bus_ids, dtype=np.int64)

        def begin_episode(self, episode: int, n_slots: int) -> None:
            return None

        def exchange(self, episode: int, slot: int, bus: Any, power: Any) -> GridReply:
            return GridReply(0.01, np.array([0.005]), 0.95, 1.0)

        def exchange_episode(self, episode: int, bus: Any, power: Any) -> list[GridReply]:
            return [self.exchange(episode, t, bus[t], power[t]) for t in range(len(power))]

    agent = make_agent(SACConfig(), [k], 0)
    actor = NumpyActor(agent)
    env = FleetEnv(world_config(num_evs), grid=ConstantGrid(), ev_indices=[k])  # type: ignore[arg-type]
    episode = [0]
    obs = [env.reset(seed=0, options={"episode": 0})]

    def step() -> None:
        if env.slot >= env.n_slots:
            episode[0] += 1
            obs[0] = env.reset(seed=episode[0], options={"episode": episode[0]})
        obs[0] = env.step(actor.act(obs[0], deterministic=True)[:, 0])[0]

    return step


async def client(port: int, rounds: int, work: Callable[[], None] | None, out: Path) -> None:
    async with grpc.aio.insecure_channel(f"127.0.0.1:{port}", options=[("grpc.http2.bdp_probe", 0)]) as ch:
        call = ch.stream_stream(METHOD)()
        await call.write(b"hello")
        n, cpu0, ru0 = 0, 0.0, resource.getrusage(resource.RUSAGE_SELF)
        while (msg := await call.read()) is not grpc.aio.EOF:
            if n == WARMUP_ROUNDS:
                cpu0, ru0 = time.process_time(), resource.getrusage(resource.RUSAGE_SELF)
            n += 1
            if work is not None:
                work()
            await call.write(b"\x08\x01" + msg[:8])
        ru1 = resource.getrusage(resource.RUSAGE_SELF)
        measured = max(n - WARMUP_ROUNDS, 1)
        out.write_text(json.dumps({
            "cpu_ms_per_round": (time.process_time() - cpu0) * 1e3 / measured,
            "context_switches_per_round": (ru1.ru_nvcsw + ru1.ru_nivcsw - ru0.ru_nvcsw - ru0.ru_nivcsw) / measured,
        }))


# ----------------------------------------------------------------------------- parent
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="gRPC slot-barrier floor: N client processes, nothing else")
    p.add_argument("--clients", type=int, default=30)
    p.add_argument("--rounds", type=int, default=400, help="measured rounds (after 20 unmeasured)")
    p.add_argument("--work", choices=("none", "env"), default="none",
                   help="what a client computes per round before answering")
    p.add_argument("--role", choices=("parent", "server", "client"), default="parent", help=argparse.SUPPRESS)
    p.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--index", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--out", type=Path, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.clients < 1 or args.rounds < 1:
        p.error("--clients and --rounds must be >= 1")
    if args.role == "server":
        asyncio.run(serve(args.port, args.clients, args.rounds, args.out))
        return 0
    if args.role == "client":
        work = env_step(args.index, args.clients) if args.work == "env" else None
        asyncio.run(client(args.port, args.rounds, work, args.out))
        return 0

    from bench.distributed import pct  # the same percentile as the distributed figures it bounds
    from fedv2g.loopback_launcher import free_ports

    port = free_ports(1)[0]
    base = [sys.executable, "-m", "bench.transport_floor", "--clients", str(args.clients), "--rounds",
            str(args.rounds), "--work", args.work, "--port", str(port)]
    # The clients get the gRPC client setting the EVs get (GRPC_EXPERIMENTS="" here: gRPC's defaults).
    env = {**client_env(os.environ),
           "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="fedv2g-bench-floor-") as tmp:
        server_out = Path(tmp) / "server.json"
        procs = [subprocess.Popen([*base, "--role", "server", "--out", str(server_out)], cwd=ROOT, env=env)]
        try:
            time.sleep(1.0)
            outs = [Path(tmp) / f"client-{k}.json" for k in range(args.clients)]
            procs += [subprocess.Popen([*base, "--role", "client", "--index", str(k), "--out", str(outs[k])],
                                       cwd=ROOT, env=env) for k in range(args.clients)]
            say(f"{args.clients} clients on 127.0.0.1:{port}, work={args.work}, {args.rounds} rounds")
            for proc in procs:
                if proc.wait(timeout=900) != 0:
                    raise RuntimeError(f"process {proc.args[-3:]} exited with {proc.returncode}")
        finally:
            for proc in procs:
                if proc.poll() is None:
                    proc.kill()
        srv = json.loads(server_out.read_text())
        cli = [json.loads(o.read_text()) for o in outs]
    lat = srv["latencies_ms"]
    result = {
        "bench": "transport_floor", "clients": args.clients, "rounds": args.rounds, "work": args.work,
        "floor_p50_ms": round(pct(lat, 50), 3), "floor_p99_ms": round(pct(lat, 99), 3),
        "server_cpu_ms_per_round": round(srv["server_cpu_ms_per_round"], 3),
        "client_cpu_ms_per_round": round(statistics.fmean(c["cpu_ms_per_round"] for c in cli), 3),
        "client_context_switches_per_round": round(
            statistics.fmean(c["context_switches_per_round"] for c in cli), 2),
        "grpcio": grpc.__version__, "grpc_experiments": env["GRPC_EXPERIMENTS"], "cores": os.cpu_count(),
        "loadavg_before": [round(x, 2) for x in load_before],
    }
    say(f"floor p50 {result['floor_p50_ms']} ms, p99 {result['floor_p99_ms']} ms")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
