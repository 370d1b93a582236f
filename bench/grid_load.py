"""Load bench: one real `fedv2g grid serve` process under many light EV clients, and under hostile ones.

What runs: the grid service as `grid.spawn.run_serve_command` starts it for a run (`--run-config` of
`--clients` EVs, this run's episodes, a random secret in a 0600 file), on a free loopback port, and
worker processes of this module (`--role fleet`), each holding many EV clients as asyncio tasks on
grpc.aio. A client is what a real EV is on the wire, without its policy or physics
(`client.envs.remote_grid.RemoteGridLink`'s messages and channel options): Join with its own
credential (grid.membership.ev_token of the secret), one bidirectional Session stream whose first
submission carries its id and token, per episode the Episode RPC, per slot one submission of a
power within eq. (8)'s limits at one of its stations and one broadcast read, and at the end the
leaving submission. The workers run the episodes the parent names on their stdin ("run A B") and
answer on stdout once every client has, so the parent can read the grid's memory and CPU between
phases; each writes its clients' send/receive stamps (time.perf_counter_ns, CLOCK_MONOTONIC, so
stamps of different processes compare) to a file when told to quit.

Part 1, load (`--clients`, default 1,000, in `--workers` processes): one unmeasured episode, then
`--episodes` measured ones.
* `slot_p50_ms`, `slot_p99_ms`: per slot, from the first client's submission being sent to the last
  client receiving the slot's broadcast (the slot as the fleet sees it, fan-out included;
  `slot_p99_ms_without_slot0` leaves out each episode's first slot, which also waits for every
  client's Episode RPC); `client_p50_ms`, `client_p99_ms`: each client's own submit-to-broadcast
  time, as the real link sees it.
* `lost`: submissions the grid accepted that its solved slot does not count (the client is named
  idle) plus broadcasts a client never received; `short_slots`: broadcasts counting fewer EVs than
  the fleet's.
* `rss_growth_mb`: the grid's VmRSS (/proc/PID/status) at the end minus after the first episode.
* CPU seconds of the grid, of each worker, of this process, and the machine's busy CPU over the
  part (/proc/stat), so that what others ran meanwhile shows (`others_cpu_s`).

Part 2, hostile mix: a grid of `--fleet` EVs (default 30, same clients) runs one unmeasured episode,
then `--hostile-rounds` rounds of `--hostile-episodes` episodes alone followed by as many with
`--hostile` clients (default 50, in `--hostile-workers` processes, `--role hostile`) sending requests
back to back (or at `--hostile-rate` per client and second): oversized Submits (twice
grid.service.MAX_REQUEST_BYTES), undecodable bytes on Submit and as a Session's first message, Joins
and Submits naming the fleet's EVs with wrong or other EVs' credentials, Session and Subscribe
streams for the fleet's EVs with another EV's credential and for never-joined EVs with their own,
and the Episode RPC (negative episodes, refused; any other below 10**6: the RPC is public and answers
an episode of the run, refuses one beyond). `hostile_slowdown` = 1 - (fleet slots/s with hostiles / fleet slots/s
alone), over all rounds of each (`hostile_slowdown_by_round`: each round's own); `hostile_statuses`
counts each kind's statuses, and `hostile_all_refused` says whether every request got a status of
its kind (HOSTILE_KINDS). The hostile processes share this machine's cores with the grid, which an attacker's do not:
`--hostile-nice 19` gives them only the CPU the grid and the fleet leave. `--profile-grid PATH` runs
each grid under cProfile.

    .venv/bin/python -m bench.grid_load [--clients 1000] [--workers 4] [--episodes 20]
        [--fleet 30] [--hostile 50] [--hostile-episodes 10] [--hostile-rounds 12] [--hostile-rate 0]
        [--hostile-addresses own] [--hostile-nice 0] [--parts load,hostile] [--profile-grid PATH]

Progress goes to stderr; the last line printed is one JSON object. Every process started is stopped
on exit, error, Ctrl-C or SIGTERM (common.processes.stop_tree).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import queue
import random
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from bench.distributed import pct, process_cpu_s, tail, wait_serving
from common.grpc_tuning import client_env
from common.processes import stop_tree
from common.stats import mean_ci
from common.tcp_forward import start_forwarder

ROOT = Path(__file__).resolve().parents[1]
SLOTS = 24
GRID_METHOD = "/fedv2g.grid.v1.Grid/"
CALL_TIMEOUT_S = 30.0  # a single unary call of a client (Join, Episode, a hostile request)
# Each hostile kind and the status the grid must answer it with ("OK": answered, by design).
# Each kind's refusal; a join (Join, or a Session or Subscribe stream opened) may also meet the grid's
# join rate limit first (grid.rate_limit: per connection, before the credential), RESOURCE_EXHAUSTED.
JOIN_LIMITED = "RESOURCE_EXHAUSTED"
HOSTILE_KINDS: dict[str, tuple[str, ...]] = {
    "oversized": ("RESOURCE_EXHAUSTED",),
    "malformed_submit": ("INVALID_ARGUMENT",),
    "malformed_session": ("INVALID_ARGUMENT",),
    "join_wrong_token": ("UNAUTHENTICATED", JOIN_LIMITED),
    "submit_other_ev": ("UNAUTHENTICATED",),
    "submit_not_joined": ("NOT_FOUND",),
    "session_other_ev": ("UNAUTHENTICATED", JOIN_LIMITED),
    "stream_other_ev": ("UNAUTHENTICATED", JOIN_LIMITED),
    "stream_not_joined": ("NOT_FOUND", JOIN_LIMITED),
    "episode_negative": ("INVALID_ARGUMENT",),
    "episode_spam": ("INVALID_ARGUMENT", "OK"),  # refused beyond the run's episodes, answered within
}


def say(msg: str) -> None:
    print(f"[bench.grid_load] {msg}", file=sys.stderr, flush=True)


def rss_mb(pid: int) -> float:
    """A process's resident memory now, MB (VmRSS of /proc/PID/status)."""
    fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines() if ":" in line)
    return int(fields["VmRSS"].split()[0]) / 1024


def machine_busy_s() -> float:
    """CPU seconds all cores of this machine have been busy since boot (/proc/stat: all but idle and iowait)."""
    ticks = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    return (sum(ticks) - ticks[3] - ticks[4]) / os.sysconf("SC_CLK_TCK")


# ----------------------------------------------------------------------------- worker side
def emit(line: str) -> None:
    """A line of the worker protocol to the parent (stdout is the protocol; logs go to stderr)."""
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


async def next_command() -> str:
    """The parent's next command; "quit" when its end of the pipe closed."""
    line = await asyncio.get_running_loop().run_in_executor(None, sys.stdin.readline)
    return line.strip() or "quit"


class FleetClient:
    """One EV on the wire: Join, one Session stream, a submission and a broadcast per slot, leaving."""

    def __init__(self, target: str, ev_id: str, token: str, episodes: int, power_mw: tuple[float, float],
                 read_timeout_s: float, seed: int) -> None:
        self.target, self.ev_id, self.token = target, ev_id, token
        self.power_mw, self.read_timeout_s = power_mw, read_timeout_s
        self.rng = random.Random(seed)
        self.send = np.zeros((episodes, SLOTS), np.int64)
        self.recv = np.zeros((episodes, SLOTS), np.int64)
        self.idle = np.zeros((episodes, SLOTS), bool)  # the broadcast names this EV idle
        self.counted = np.zeros((episodes, SLOTS), np.int32)  # EVs the broadcast counts
        self.feasible = np.zeros((episodes, SLOTS), bool)
        self.error = ""
        self.call: Any = None

    async def join(self) -> None:
        import grpc

        from client.envs.remote_grid import CHANNEL_OPTIONS
        from common.proto import grid_pb2 as pb
        from common.proto import grid_pb2_grpc as pb_grpc

        self.channel = grpc.aio.insecure_channel(self.target, options=CHANNEL_OPTIONS)
        self.stub = pb_grpc.GridStub(self.channel)
        reply = await self.stub.Join(pb.JoinRequest(ev_id=self.ev_id, token=self.token), timeout=CALL_TIMEOUT_S,
                                     wait_for_ready=True)
        self.bus_ids = list(reply.bus_ids)

    async def run(self, first: int, end: int) -> None:
        """Episodes first..end-1; a refused or broken stream ends this client (its slots stay unreceived)."""
        import grpc

        from common.proto import grid_pb2 as pb

        if self.error:
            return
        lo, hi = self.power_mw
        try:
            for e in range(first, end):
                await self.stub.Episode(pb.EpisodeRequest(episode=e), timeout=CALL_TIMEOUT_S)
                for s in range(SLOTS):
                    action = pb.SlotAction(slot=s, bus_id=self.rng.choice(self.bus_ids),
                                           power_mw=self.rng.uniform(lo, hi))
                    if self.call is None:
                        self.call = self.stub.Session()
                        msg = pb.Submission(ev_id=self.ev_id, token=self.token, episode=e, actions=[action])
                    else:
                        msg = pb.Submission(episode=e, actions=[action])
                    self.send[e, s] = time.perf_counter_ns()
                    await self.call.write(msg)
                    async with asyncio.timeout(self.read_timeout_s):
                        reply = await self.call.read()
                    self.recv[e, s] = time.perf_counter_ns()
                    if reply is grpc.aio.EOF:
                        raise RuntimeError("the grid closed the session")
                    if (reply.episode, reply.slot) != (e, s):
                        raise RuntimeError(f"expected the broadcast of {e}/{s}, got {reply.episode}/{reply.slot}")
                    self.idle[e, s] = bool(reply.idle) and self.ev_id in reply.idle
                    self.counted[e, s] = len(reply.counted)
                    self.feasible[e, s] = reply.feasible
        except (grpc.RpcError, RuntimeError, TimeoutError, asyncio.InvalidStateError) as exc:
            code = exc.code().name if isinstance(exc, grpc.RpcError) and hasattr(exc, "code") else ""
            self.error = f"{self.ev_id}: {type(exc).__name__} {code} {exc}"[:300]

    async def close(self) -> None:
        """Leave as the real link does (a leaving submission, then the stream's end), and close the channel."""
        import grpc

        from common.proto import grid_pb2 as pb

        if self.call is not None:
            with contextlib.suppress(TimeoutError, grpc.RpcError, asyncio.InvalidStateError):
                async with asyncio.timeout(5.0):
                    await self.call.write(pb.Submission(leaving=True))
                    await self.call.done_writing()
                    while await self.call.read() is not grpc.aio.EOF:
                        pass
            self.call.cancel()
        await self.channel.close()


async def fleet_worker(args: argparse.Namespace) -> None:
    """`--role fleet`: the clients of `--tokens` (a JSON {ev_id: token}); see the module docstring."""
    tokens: dict[str, str] = json.loads(Path(args.tokens).read_text())
    power = (args.power_min, args.power_max)
    clients = [FleetClient(args.target, ev, tok, args.total_episodes, power, args.read_timeout,
                           args.seed * 100_003 + i) for i, (ev, tok) in enumerate(tokens.items())]
    joining = asyncio.Semaphore(64)  # at most this many Joins in flight per worker

    async def join(c: FleetClient) -> None:
        async with joining:
            await c.join()

    await asyncio.gather(*(join(c) for c in clients))
    emit("joined")
    while (command := await next_command()) != "quit":
        _, first, end = command.split()
        await asyncio.gather(*(c.run(int(first), int(end)) for c in clients))
        emit(f"done {first} {end}")
    await asyncio.gather(*(c.close() for c in clients))
    np.savez(args.out, ids=np.array(list(tokens)), send=np.stack([c.send for c in clients]),
             recv=np.stack([c.recv for c in clients]), idle=np.stack([c.idle for c in clients]),
             counted=np.stack([c.counted for c in clients]), feasible=np.stack([c.feasible for c in clients]),
             errors=np.array([c.error for c in clients if c.error] or [""]))
    emit("bye")


async def forward_from(source_ip: str, target: str) -> str:
    """A TCP forwarder on this machine whose connections reach `target` from `source_ip` (an address of
    127.0.0.0/8): the grid sees a caller of that address. gRPC cannot choose a channel's source address;
    the grid counts refusals per caller address (its tarpit), so a bench of 50 attackers on 50 machines
    needs 50 addresses. Returns the forwarder's address."""
    server = await start_forwarder(target, source_ip=source_ip)
    return f"127.0.0.1:{server.sockets[0].getsockname()[1]}"


class HostileClient:
    """One hostile caller on a channel of its own, cycling through HOSTILE_KINDS and counting the
    statuses; with `source_ip`, its connection comes from that address (forward_from)."""

    def __init__(self, target: str, index: int, own: tuple[str, str], fleet_ids: list[str], rate: float,
                 source_ip: str | None = None) -> None:
        self.target, self.index, self.rate, self.source_ip = target, index, rate, source_ip
        self.own_id, self.own_token = own
        self.fleet_ids = fleet_ids
        self.rng = random.Random(index)
        self.statuses: dict[str, dict[str, int]] = {k: {} for k in HOSTILE_KINDS}
        self.first_done = asyncio.Event()
        self.busy = False  # a request in flight

    async def open(self) -> None:
        import grpc

        from common.proto import grid_pb2 as pb
        from common.proto import grid_pb2_grpc as pb_grpc
        from grid.service import MAX_REQUEST_BYTES

        # The channel itself would refuse to send what the grid must refuse to read. A connection of its
        # own, as each of 50 attackers has (gRPC would give one process's channels one connection).
        target = self.target if self.source_ip is None else await forward_from(self.source_ip, self.target)
        self.channel = grpc.aio.insecure_channel(target, options=[("grpc.max_send_message_length", 16 << 20),
                                                                  ("grpc.use_local_subchannel_pool", 1)])
        self.stub = pb_grpc.GridStub(self.channel)
        self.raw_submit = self.channel.unary_unary(GRID_METHOD + "Submit")  # bytes in, bytes out
        self.raw_session = self.channel.stream_stream(GRID_METHOD + "Session")
        n = 2 * MAX_REQUEST_BYTES // 15 + 1  # a SlotAction of these values is about 15 bytes
        self.big = pb.Submission(ev_id=self.fleet_ids[0], token="x" * 64, episode=0,
                                 actions=[pb.SlotAction(slot=0, bus_id=2, power_mw=0.01)] * n)
        assert self.big.ByteSize() > MAX_REQUEST_BYTES

    async def request(self, kind: str) -> None:
        """One hostile request of `kind`, to its status."""
        from common.proto import grid_pb2 as pb

        victim = self.rng.choice(self.fleet_ids)
        action = [pb.SlotAction(slot=0, bus_id=2, power_mw=0.001)]
        junk = bytes([0x0A, 0xFF, 0xFF, 0xFF, 0xFF, 0x0F]) + secrets.token_bytes(8)  # a length past the end
        t = CALL_TIMEOUT_S
        if kind == "oversized":
            await self.stub.Submit(self.big, timeout=t)
        elif kind == "malformed_submit":
            await self.raw_submit(junk, timeout=t)
        elif kind == "malformed_session":
            await self._stream_first(self.raw_session(timeout=t), junk)
        elif kind == "join_wrong_token":
            await self.stub.Join(pb.JoinRequest(ev_id=victim, token=secrets.token_hex(32)), timeout=t)
        elif kind == "submit_other_ev":
            await self.stub.Submit(pb.Submission(ev_id=victim, token=self.own_token, episode=0, actions=action),
                                   timeout=t)
        elif kind == "submit_not_joined":
            await self.stub.Submit(pb.Submission(ev_id=self.own_id, token=self.own_token, episode=0,
                                                 actions=action), timeout=t)
        elif kind == "session_other_ev":
            await self._stream_first(self.stub.Session(timeout=t),
                                     pb.Submission(ev_id=victim, token=self.own_token, episode=0, actions=action))
        elif kind == "stream_other_ev":
            await self._stream_first(self.stub.Subscribe(pb.SubscribeRequest(ev_id=victim, token=self.own_token),
                                                         timeout=t))
        elif kind == "stream_not_joined":
            await self._stream_first(self.stub.Subscribe(
                pb.SubscribeRequest(ev_id=self.own_id, token=self.own_token), timeout=t))
        elif kind == "episode_negative":
            await self.stub.Episode(pb.EpisodeRequest(episode=-self.rng.randint(1, 10**9)), timeout=t)
        else:
            await self.stub.Episode(pb.EpisodeRequest(episode=self.rng.randrange(10**6)), timeout=t)

    @staticmethod
    async def _stream_first(call: Any, first: Any = None) -> None:
        """Write `first` (a stream-stream call), read the first answer, and end the call."""
        try:
            if first is not None:
                await call.write(first)
            await call.read()
        finally:
            call.cancel()

    async def hammer(self, running: asyncio.Event, stop: asyncio.Event) -> None:
        import grpc

        kinds = list(HOSTILE_KINDS)
        i = self.index
        while True:
            self.busy = False
            await running.wait()  # "pause" clears it; "quit" sets stop, then it
            if stop.is_set():
                return
            self.busy = True
            kind = kinds[i % len(kinds)]
            i += 1
            t0 = time.monotonic()
            try:
                await self.request(kind)
                status = "OK"
            except grpc.RpcError as exc:
                status = exc.code().name if hasattr(exc, "code") else type(exc).__name__
            except asyncio.InvalidStateError:  # written after the grid ended the stream: its status is gone
                status = "STREAM_ENDED"
            counts = self.statuses[kind]
            counts[status] = counts.get(status, 0) + 1
            self.first_done.set()
            if self.rate > 0:
                await asyncio.sleep(max(0.0, 1.0 / self.rate - (time.monotonic() - t0)))


async def hostile_worker(args: argparse.Namespace) -> None:
    """`--role hostile`: clients of `--tokens` ({"own": [[id, token], ...], "fleet": [ids]}); commands
    "go" (hammer), "pause", and "quit" (then one line "counts {kind: {status: n}}")."""
    os.nice(args.hostile_nice)
    spec = json.loads(Path(args.tokens).read_text())
    clients = [HostileClient(args.target, args.seed * 1000 + i, (own[0], own[1]), spec["fleet"], args.hostile_rate,
                             source)
               for i, (own, source) in enumerate(zip(spec["own"], spec["sources"], strict=True))]
    for c in clients:
        await c.open()
    running, stop = asyncio.Event(), asyncio.Event()
    tasks = [asyncio.get_running_loop().create_task(c.hammer(running, stop)) for c in clients]
    emit("opened")
    while (command := await next_command()) != "quit":
        if command == "go":
            running.set()
            await asyncio.gather(*(c.first_done.wait() for c in clients))
            emit("going")
        elif command == "pause":
            running.clear()
            while any(c.busy for c in clients):  # the requests in flight end before the fleet runs alone
                await asyncio.sleep(0.01)
            emit("paused")
    stop.set()
    running.set()
    await asyncio.gather(*tasks)
    totals: dict[str, dict[str, int]] = {k: {} for k in HOSTILE_KINDS}
    for c in clients:
        for kind, counts in c.statuses.items():
            for status, n in counts.items():
                totals[kind][status] = totals[kind].get(status, 0) + n
    for c in clients:
        await c.channel.close()
    emit("counts " + json.dumps(totals))


# ----------------------------------------------------------------------------- parent side
class Worker:
    """A worker process of this module, spoken to by lines on its stdin and stdout."""

    def __init__(self, name: str, cmd: list[str], env: dict[str, str], log: IO[str]) -> None:
        self.name = name
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=log, text=True, start_new_session=True)
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()


class Stage:
    """One grid service process and the workers around it; `stop()` ends every one of them."""

    def __init__(self, name: str, tmp: Path) -> None:
        self.name, self.tmp = name, tmp
        self.workers: list[Worker] = []
        self.procs: list[subprocess.Popen[Any]] = []
        self.logs: list[IO[str]] = []
        self.env = {**client_env(os.environ), "PYTHONUNBUFFERED": "1", "PYTHONPATH": os.pathsep.join(
            [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}

    def log(self, name: str) -> IO[str]:
        self.logs.append(open(self.tmp / f"{self.name}-{name}.log", "w"))  # noqa: SIM115 - closed by stop()
        return self.logs[-1]

    def start_grid(self, num_evs: int, episodes: int, args: argparse.Namespace) -> tuple[str, bytes]:
        """The grid of a run of `num_evs` EVs and `episodes` episodes; (target, secret)."""
        from common.run_spec import RunSpec
        from fedv2g.loopback_launcher import free_ports
        from grid.spawn import run_serve_command

        secret = secrets.token_hex(32).encode()
        secret_file = self.tmp / f"{self.name}.secret"
        secret_file.write_bytes(secret)
        secret_file.chmod(0o600)
        target = f"127.0.0.1:{free_ports(1)[0]}"
        run = RunSpec(num_evs=num_evs, seed=args.seed, slot_deadline_s=args.deadline, first_slot_deadline_s=600,
                              grid_address=target, num_server_rounds=1, episodes_per_round=episodes)
        self.grid_log = self.tmp / f"{self.name}-grid.log"
        cmd = run_serve_command(run, secret_file=secret_file)
        if args.profile_grid:  # the grid stops cleanly on SIGTERM, so cProfile writes its file
            cmd = [cmd[0], "-m", "cProfile", "-o", f"{args.profile_grid}.{self.name}", *cmd[1:]]
        self.grid = subprocess.Popen(cmd, cwd=ROOT, env=self.env,
                                     stdout=self.log("grid"), stderr=subprocess.STDOUT, start_new_session=True)
        self.procs.append(self.grid)
        self.channel, self.stub = wait_serving(target, self.grid, self.grid_log)
        return target, secret

    def start_worker(self, name: str, role: str, target: str, tokens: dict[str, Any], extra: list[str]) -> Worker:
        path = self.tmp / f"{self.name}-{name}.tokens.json"
        path.touch(0o600)
        path.write_text(json.dumps(tokens))
        cmd = [sys.executable, "-m", "bench.grid_load", "--role", role, "--target", target, "--tokens", str(path),
               "--out", str(self.tmp / f"{self.name}-{name}.npz"), *extra]
        worker = Worker(name, cmd, self.env, self.log(name))
        self.workers.append(worker)
        self.procs.append(worker.proc)
        return worker

    def check_alive(self) -> None:
        if self.grid.poll() is not None:
            raise RuntimeError(f"grid service exited with {self.grid.returncode}:\n{tail(self.grid_log)}")
        for w in self.workers:
            if w.proc.poll() not in (None, 0):
                log = self.tmp / f"{self.name}-{w.name}.log"
                raise RuntimeError(f"worker {w.name} exited with {w.proc.returncode}:\n{tail(log)}")

    def expect(self, workers: list[Worker], prefix: str, timeout_s: float, progress: Any = None) -> list[str]:
        """Each worker's next protocol line, which must start with `prefix`; `progress` (a tqdm bar of
        slots) follows the grid's clock meanwhile."""
        from common.proto import grid_pb2 as pb

        got: dict[str, str] = {}
        deadline = time.monotonic() + timeout_s
        polled = 0.0
        while len(got) < len(workers):
            for w in workers:
                if w.name not in got:
                    with contextlib.suppress(queue.Empty):
                        got[w.name] = w.lines.get_nowait()
                        if not got[w.name].startswith(prefix):
                            raise RuntimeError(f"worker {w.name}: expected {prefix!r}, got {got[w.name][:200]!r}")
            self.check_alive()
            if time.monotonic() > deadline:
                missing = len(workers) - len(got)
                raise RuntimeError(f"{self.name}: no {prefix!r} from {missing} workers in {timeout_s} s")
            if progress is not None and time.monotonic() - polled > 0.5:
                h = self.stub.Health(pb.HealthRequest(), timeout=10)
                progress.n = max(progress.n, h.episode * SLOTS + h.slot)
                progress.refresh()
                polled = time.monotonic()
            time.sleep(0.02)
        return [got[w.name] for w in workers]

    def stop(self) -> None:
        stop_tree([p.pid for p in reversed(self.procs) if p.poll() is None], grace_s=5.0)
        for p in self.procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(5)
        for f in self.logs:
            f.close()
        self.logs.clear()


@contextlib.contextmanager
def stage(name: str, tmp: Path) -> Iterator[Stage]:
    s = Stage(name, tmp)
    try:
        yield s
    finally:
        s.stop()


def split(items: list[str], parts: int) -> list[list[str]]:
    return [chunk for chunk in (items[i::parts] for i in range(parts)) if chunk]


def fleet_workers(s: Stage, target: str, secret: bytes, n: int, workers: int, episodes: int,
                  args: argparse.Namespace) -> list[Worker]:
    """`n` EV clients ev-0..ev-(n-1) in `workers` processes, joined."""
    from common import task
    from common.run_spec import RunSpec
    from grid.membership import ev_token

    limits = task.world_grid_settings(RunSpec(num_evs=n, seed=args.seed).world_config())
    scale = args.power_scale
    extra = ["--total-episodes", str(episodes), "--seed", str(args.seed), "--read-timeout", str(args.deadline + 60),
             "--power-min", repr(scale * limits["ev_power_min_mw"]),
             "--power-max", repr(scale * limits["ev_power_max_mw"])]
    ids = [f"ev-{k}" for k in range(n)]
    out = [s.start_worker(f"fleet{i}", "fleet", target, {ev: ev_token(secret, ev) for ev in chunk}, extra)
           for i, chunk in enumerate(split(ids, workers))]
    t0 = time.monotonic()
    s.expect(out, "joined", args.timeout)
    say(f"{s.name}: {n} clients in {len(out)} workers joined in {time.monotonic() - t0:.1f} s")
    return out


def run_phase(s: Stage, workers: list[Worker], first: int, end: int, args: argparse.Namespace,
              show: bool = True) -> None:
    from tqdm import tqdm

    for w in workers:
        w.send(f"run {first} {end}")
    with tqdm(total=end * SLOTS, initial=first * SLOTS, desc=f"{s.name} episodes {first}-{end - 1}", unit="slot",
              file=sys.stderr, disable=not show, mininterval=2.0) as bar:
        s.expect(workers, "done", args.timeout, progress=bar)


def collect(s: Stage, workers: list[Worker]) -> dict[str, np.ndarray]:
    """Quit the fleet workers and merge their stamps (client axis first)."""
    for w in workers:
        w.send("quit")
    s.expect(workers, "bye", 120)
    parts = [np.load(s.tmp / f"{s.name}-{w.name}.npz") for w in workers]
    out = {k: np.concatenate([p[k] for p in parts]) for k in ("ids", "send", "recv", "idle", "counted", "feasible")}
    out["errors"] = np.array([e for p in parts for e in p["errors"] if e])
    return out


def slot_figures(d: dict[str, np.ndarray], first: int, end: int, n: int) -> dict[str, Any]:
    """Slot and client round trips, losses and the fleet's slot rate over episodes first..end-1."""
    send, recv = d["send"][:, first:end].astype(np.float64), d["recv"][:, first:end].astype(np.float64)
    got = recv > 0
    lost = int((~got).sum() + (d["idle"][:, first:end] & got).sum())
    ok = got.all(axis=0)  # slots every client received
    slot_ms = ((recv.max(axis=0) - send.min(axis=0)) / 1e6)[ok]
    inner_ms = ((recv.max(axis=0) - send.min(axis=0)) / 1e6)[:, 1:][ok[:, 1:]]  # slot 0 waits for Episode RPCs
    client_ms = ((recv - send) / 1e6)[got]
    span_s = (recv[got].max() - send[got].min()) / 1e9 if got.any() else float("nan")
    return {
        "slot_p50_ms": pct(list(slot_ms), 50) if slot_ms.size else None,
        "slot_p99_ms": pct(list(slot_ms), 99) if slot_ms.size else None,
        "slot_max_ms": float(slot_ms.max()) if slot_ms.size else None,
        "slot_p99_ms_without_slot0": pct(list(inner_ms), 99) if inner_ms.size else None,
        "client_p50_ms": pct(list(client_ms), 50) if client_ms.size else None,
        "client_p99_ms": pct(list(client_ms), 99) if client_ms.size else None,
        "lost": lost,
        "short_slots": int(((d["counted"][:, first:end] < n) & got).any(axis=0).sum()),
        "feasible_slots": float(d["feasible"][:, first:end][:, ok].all(axis=0).mean()) if ok.any() else None,
        "slots": int(ok.sum()), "span_s": span_s, "slots_per_s": (end - first) * SLOTS / span_s,
    }


def cpu_of(procs: dict[str, subprocess.Popen[Any]]) -> dict[str, float]:
    return {name: process_cpu_s(p.pid) for name, p in procs.items()}


def load_part(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    """Part 1: `--clients` EVs, one unmeasured episode and `--episodes` measured ones."""
    n, total = args.clients, 1 + args.episodes
    t_part, busy0, self0 = time.monotonic(), machine_busy_s(), time.process_time()
    with stage("load", tmp) as s:
        target, secret = s.start_grid(n, total, args)
        say(f"load: grid on {target} (pid {s.grid.pid}), {n} EVs, {total} episodes")
        workers = fleet_workers(s, target, secret, n, args.workers, total, args)
        run_phase(s, workers, 0, 1, args)
        rss_first, cpu0 = rss_mb(s.grid.pid), cpu_of({"grid": s.grid, **{w.name: w.proc for w in workers}})
        busy1, t1 = machine_busy_s(), time.monotonic()
        run_phase(s, workers, 1, total, args)
        rss_end, cpu1 = rss_mb(s.grid.pid), cpu_of({"grid": s.grid, **{w.name: w.proc for w in workers}})
        busy2, t2 = machine_busy_s(), time.monotonic()
        data = collect(s, workers)
    figures = slot_figures(data, 1, total, n)
    cpu = {k: cpu1[k] - cpu0[k] for k in cpu0}
    ours = sum(cpu.values())
    say(f"load: slot p50 {figures['slot_p50_ms']:.1f} ms, p99 {figures['slot_p99_ms']:.1f} ms, lost {figures['lost']}, "
        f"RSS {rss_first:.1f} -> {rss_end:.1f} MB, grid CPU {cpu['grid']:.1f} s over {t2 - t1:.1f} s")
    return {
        "clients": n, "workers": len(workers), "episodes": args.episodes, **figures,
        "errors": [str(e) for e in data["errors"][:5]],
        "rss_after_first_episode_mb": round(rss_first, 1), "rss_end_mb": round(rss_end, 1),
        "rss_growth_mb": round(rss_end - rss_first, 1),
        "measured_wall_s": t2 - t1, "grid_cpu_s": cpu["grid"],
        "grid_cpu_ms_per_slot": cpu["grid"] * 1e3 / (args.episodes * SLOTS),
        "workers_cpu_s": [cpu[w.name] for w in workers],
        "machine_busy_cpu_s": busy2 - busy1, "others_cpu_s": (busy2 - busy1) - ours,
        "first_episode_s": t1 - t_part, "parent_cpu_s": time.process_time() - self0,
        "machine_busy_cpu_s_first_episode": busy1 - busy0,
    }


def count_hostile(lines: list[str]) -> dict[str, dict[str, int]]:
    totals: dict[str, dict[str, int]] = {k: {} for k in HOSTILE_KINDS}
    for line in lines:
        for kind, counts in json.loads(line.split(" ", 1)[1]).items():
            for status, n in counts.items():
                totals[kind][status] = totals[kind].get(status, 0) + n
    return totals


def hostile_part(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    """Part 2: `--fleet` EVs alone and beside `--hostile` clients, in alternating rounds."""
    from grid.membership import ev_token

    n, k, rounds = args.fleet, args.hostile_episodes, args.hostile_rounds
    total = 1 + 2 * k * rounds
    with stage("hostile", tmp) as s:
        target, secret = s.start_grid(n, total, args)
        say(f"hostile: grid on {target} (pid {s.grid.pid}), {n} EVs, {total} episodes")
        fleet = fleet_workers(s, target, secret, n, args.fleet_workers, total, args)
        own = [[f"intruder-{h}", ev_token(secret, f"intruder-{h}")] for h in range(args.hostile)]
        fleet_ids = [f"ev-{i}" for i in range(n)]
        # Each hostile client's address: its own (127.0.0.2, ...: 50 attackers on 50 machines), or the
        # machine's (--hostile-addresses one: 50 attackers on one machine, one count in the grid's tarpit).
        sources = [f"127.0.{(h + 2) // 256}.{(h + 2) % 256}" if args.hostile_addresses == "own" else None
                   for h in range(args.hostile)]
        hostiles = [s.start_worker(f"hostile{i}", "hostile", target, {"own": own[i::args.hostile_workers],
                                                                      "sources": sources[i::args.hostile_workers],
                                                                      "fleet": fleet_ids},
                                   ["--seed", str(i), "--hostile-rate", str(args.hostile_rate),
                                    "--hostile-nice", str(args.hostile_nice)])
                    for i in range(min(args.hostile_workers, args.hostile))]
        s.expect(hostiles, "opened", 120)
        run_phase(s, fleet, 0, 1, args, show=False)
        phases: list[tuple[bool, int, int]] = []
        rss0 = rss_mb(s.grid.pid)
        procs = {"grid": s.grid, **{w.name: w.proc for w in fleet + hostiles}}
        cpu = {True: dict.fromkeys(procs, 0.0), False: dict.fromkeys(procs, 0.0)}
        wall = {True: 0.0, False: 0.0}
        for r in range(rounds):
            for with_hostiles in (False, True):
                first = 1 + (2 * r + with_hostiles) * k
                if with_hostiles:
                    for h in hostiles:
                        h.send("go")
                    s.expect(hostiles, "going", 120)
                c0, t0 = cpu_of(procs), time.monotonic()
                run_phase(s, fleet, first, first + k, args, show=False)
                c1, t1 = cpu_of(procs), time.monotonic()
                if with_hostiles:
                    for h in hostiles:
                        h.send("pause")
                    s.expect(hostiles, "paused", 120)
                for name in procs:
                    cpu[with_hostiles][name] += c1[name] - c0[name]
                wall[with_hostiles] += t1 - t0
                phases.append((with_hostiles, first, first + k))
                say(f"hostile: round {r + 1}/{rounds}, {'with' if with_hostiles else 'without'} hostiles: "
                    f"episodes {first}-{first + k - 1} in {t1 - t0:.1f} s")
        rss1 = rss_mb(s.grid.pid)
        for h in hostiles:
            h.send("quit")
        statuses = count_hostile(s.expect(hostiles, "counts", 120))
        data = collect(s, fleet)
    alone = [slot_figures(data, a, b, n) for w, a, b in phases if not w]
    beside = [slot_figures(data, a, b, n) for w, a, b in phases if w]
    # the fleet's own clock: its phases' slots over their spans (first submission to last broadcast)
    rate_alone = sum(f["slots"] for f in alone) / sum(f["span_s"] for f in alone)
    rate_with = sum(f["slots"] for f in beside) / sum(f["span_s"] for f in beside)
    unexpected = {kind: {st: c for st, c in counts.items() if st not in HOSTILE_KINDS[kind]}
                  for kind, counts in statuses.items()}
    requests = sum(sum(c.values()) for c in statuses.values())
    hostile_cpu = sum(v for name, v in cpu[True].items() if name.startswith("hostile"))
    say(f"hostile: fleet {rate_alone:.2f} slots/s alone, {rate_with:.2f} with hostiles; {requests} hostile requests")
    by_round = [1 - b["slots_per_s"] / a["slots_per_s"] for a, b in zip(alone, beside, strict=True)]
    return {
        "fleet": n, "hostile": args.hostile, "hostile_episodes": k, "hostile_rounds": rounds,
        "hostile_rate_per_client": args.hostile_rate, "hostile_nice": args.hostile_nice,
        "hostile_addresses": args.hostile_addresses,
        "slot_rate_alone": rate_alone, "slot_rate_with_hostiles": rate_with,
        "hostile_slowdown": 1 - rate_with / rate_alone,
        # each round's own slowdown (a phase alone, then one beside the hostiles): how much the machine drifts
        "hostile_slowdown_by_round": by_round,
        # the rounds' mean and its 95 % interval (Student's t): how sure the figure is on this machine
        "hostile_slowdown_round_mean_ci95": list(mean_ci(by_round)) if len(by_round) > 1 else None,
        "fleet_slot_p50_ms_alone": float(np.median([f["slot_p50_ms"] for f in alone])),
        "fleet_slot_p50_ms_with_hostiles": float(np.median([f["slot_p50_ms"] for f in beside])),
        "fleet_slot_p99_ms_alone": max(f["slot_p99_ms"] for f in alone),
        "fleet_slot_p99_ms_with_hostiles": max(f["slot_p99_ms"] for f in beside),
        "fleet_lost": sum(f["lost"] for f in alone + beside),
        "hostile_requests": requests, "hostile_requests_per_s": requests / wall[True],
        "hostile_statuses": statuses, "hostile_expected": HOSTILE_KINDS,
        "hostile_all_refused": not any(unexpected.values()),
        "hostile_unexpected": {kind: c for kind, c in unexpected.items() if c},
        "grid_cpu_s_alone": cpu[False]["grid"], "grid_cpu_s_with_hostiles": cpu[True]["grid"],
        # both phases run the same fleet slots: the difference is what the hostile requests cost
        "grid_cpu_ms_per_hostile_request": (cpu[True]["grid"] - cpu[False]["grid"]) * 1e3 / max(requests, 1),
        "hostile_workers_cpu_s": hostile_cpu,
        "fleet_workers_cpu_s_alone": sum(v for name, v in cpu[False].items() if name.startswith("fleet")),
        "fleet_workers_cpu_s_with_hostiles": sum(v for name, v in cpu[True].items() if name.startswith("fleet")),
        "wall_s_alone": wall[False], "wall_s_with_hostiles": wall[True],
        "grid_rss_growth_mb_hostile": round(rss1 - rss0, 1),
        "fleet_errors": [str(e) for e in data["errors"][:5]],
    }


def grid_sources() -> str:
    """A digest of the grid's code as this run found it (the figures are of that code)."""
    import hashlib

    physics = [ROOT / "grid" / "physics" / name for name in ("power_change.py", "sweep.py")]
    files = [*sorted((ROOT / "grid").glob("*.py")), *physics]
    return hashlib.sha1(b"".join(f.read_bytes() for f in files)).hexdigest()[:12]


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="the grid service under N light EV clients and beside hostile clients")
    p.add_argument("--clients", type=int, default=1000, help="EV clients of the load part (default 1000)")
    p.add_argument("--workers", type=int, default=4, help="processes the load part's clients run in (default 4)")
    p.add_argument("--episodes", type=int, default=20, help="measured episodes of 24 slots, after one (default 20)")
    p.add_argument("--fleet", type=int, default=30, help="legitimate EVs of the hostile part (default 30)")
    p.add_argument("--fleet-workers", type=int, default=2, help="processes of the hostile part's fleet (default 2)")
    p.add_argument("--hostile", type=int, default=50, help="hostile clients (default 50)")
    p.add_argument("--hostile-workers", type=int, default=2, help="processes of the hostile clients (default 2)")
    p.add_argument("--hostile-episodes", type=int, default=10, help="fleet episodes per phase (default 10)")
    p.add_argument("--hostile-rounds", type=int, default=12,
                   help="rounds of a phase alone then one beside the hostiles, alternating so that the "
                   "machine's drift falls on both alike (default 12)")
    p.add_argument("--hostile-rate", type=float, default=0.0,
                   help="requests per second of each hostile client; 0: back to back (default)")
    p.add_argument("--hostile-addresses", choices=("own", "one"), default="own",
                   help="own: each hostile client connects from an address of its own (127.0.0.2, ...), as 50 "
                   "attackers on 50 machines; one: all from this machine's (default own)")
    p.add_argument("--hostile-nice", type=int, default=0,
                   help="niceness added to the hostile processes: an attacker's CPU is not the grid's machine's "
                   "(default 0)")
    p.add_argument("--parts", default="load,hostile", help="which parts to run: load, hostile or both")
    p.add_argument("--power-scale", type=float, default=0.2,
                   help="each submission's power is uniform over this fraction of eq. (8)'s range (default 0.2)")
    p.add_argument("--slot-deadline-s", "--deadline", dest="deadline", type=float, default=120.0,
                   help="the grid's slot deadline, s: long, so that a loaded machine never counts an EV idle")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--profile-grid", default="", metavar="PATH",
                   help="run each grid under cProfile, its stats to PATH.load and PATH.hostile (slows the grid)")
    p.add_argument("--timeout", type=float, default=1800.0, help="how long one phase may take, s")
    p.add_argument("--role", choices=("parent", "fleet", "hostile"), default="parent", help=argparse.SUPPRESS)
    for hidden in ("--target", "--tokens", "--out"):
        p.add_argument(hidden, default="", help=argparse.SUPPRESS)
    for hidden in ("--total-episodes", "--power-min", "--power-max", "--read-timeout"):
        p.add_argument(hidden, type=float, default=0.0, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    args.total_episodes = int(args.total_episodes)
    parts = set(args.parts.split(","))
    if not parts or parts - {"load", "hostile"}:
        p.error("--parts takes load, hostile or load,hostile")
    args.parts = parts
    if min(args.clients, args.workers, args.episodes, args.fleet, args.fleet_workers, args.hostile_workers,
           args.hostile_episodes, args.hostile_rounds) < 1 or args.hostile < 0:
        p.error("counts must be >= 1 (--hostile >= 0)")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    if args.role == "fleet":
        asyncio.run(fleet_worker(args))
        return 0
    if args.role == "hostile":
        asyncio.run(hostile_worker(args))
        return 0
    # Ctrl-C and SIGTERM run the finally blocks that stop every process; SIGINT's handler is set too,
    # since a shell's background job starts with SIGINT ignored.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    signal.signal(signal.SIGINT, signal.default_int_handler)
    load_before, t0 = os.getloadavg(), time.monotonic()
    out: dict[str, Any] = {"bench": "grid_load", "cores": os.cpu_count(), "grid_sources": grid_sources()}
    with tempfile.TemporaryDirectory(prefix="fedv2g-bench-load-") as tmp:
        if "load" in args.parts:
            out.update(load_part(args, Path(tmp)))
        if "hostile" in args.parts:
            out.update(hostile_part(args, Path(tmp)))
    out.update({"wall_s": time.monotonic() - t0, "loadavg_before": [round(x, 2) for x in load_before],
                "loadavg_after": [round(x, 2) for x in os.getloadavg()]})
    print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in out.items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
