"""The grid service: GridWorld behind an asyncio gRPC server (`fedv2g grid serve`).

Handlers are registered by hand rather than through the generated `add_GridServicer_to_server`
so that undecodable request bytes get INVALID_ARGUMENT with a message, instead of grpc's generic
INTERNAL "Exception deserializing request!".
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import os
import signal
import statistics
import struct
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import IO, Any

import grpc
from google.protobuf.message import DecodeError

from common import task
from common.ev_config import EVWorldConfig
from common.processes import Restarting
from common.proto import grid_pb2 as pb
from common.run_config import FlowerRunConfig
from grid.network import load_case
from grid.price_schedule import PriceSchedule
from grid.rate_limit import TokenBuckets
from grid.world import GridServiceConfig, GridWorld, SlotResult, WorldError, recorded_episode

log = logging.getLogger("fedv2g.grid")
SERVICE = "fedv2g.grid.v1.Grid"
_G_I_TAG = bytes([(pb.Broadcast.DESCRIPTOR.fields_by_name["g_i_mw"].number << 3) | 1])  # field 4, 64-bit
_DOUBLE = struct.Struct("<d")
# HTTP/2 BDP probing pings the peer after data frames to size the flow-control window: with one
# small message per EV per slot it only adds ping round trips (wake-ups on both sides).
CHANNEL_OPTIONS: list[tuple[str, int]] = [("grpc.http2.bdp_probe", 0)]
# Keepalive. The EVs ping every 15 s, with or without a call open (client.envs.remote_grid.KEEPALIVE_TIME_MS):
# gRPC's default policy takes pings more often than every 5 minutes without data for abuse and ends
# the connection after 2 (GOAWAY "too_many_pings": an EV that waits a minute for a slot is cut off),
# so the grid permits one every 10 s. gRPC core's key for that received-ping limit is
# "grpc.http2.min_ping_interval_without_data_ms" (its GRPC_ARG_HTTP2_MIN_RECV_PING_INTERVAL_...);
# a key it does not know is ignored without a word. The grid pings each connection every
# 20 s too (unanswered for 20 s: closed), so that an EV cut off without a FIN has its streams closed,
# its place among MAX_STREAMS_PER_EV freed and Health's counts right within 40 s, not when TCP gives up
# (the answer's wait is set twice over, as client.envs.remote_grid explains).
SERVER_KEEPALIVE_TIME_MS, SERVER_KEEPALIVE_TIMEOUT_MS = 20_000, 20_000
KEEPALIVE_OPTIONS: list[tuple[str, int]] = [
    ("grpc.http2.min_ping_interval_without_data_ms", 10_000), ("grpc.keepalive_permit_without_calls", 1),
    ("grpc.keepalive_time_ms", SERVER_KEEPALIVE_TIME_MS), ("grpc.keepalive_timeout_ms", SERVER_KEEPALIVE_TIMEOUT_MS),
    ("grpc.http2.ping_timeout_ms", SERVER_KEEPALIVE_TIMEOUT_MS), ("grpc.http2.max_pings_without_data", 0),
]
# The largest request a real EV sends is one episode of its actions: 24 slots of (slot, bus, MW), about
# 0.5 KB, 16 KB for a month-long episode. gRPC refuses anything larger (RESOURCE_EXHAUSTED) before it is
# read into memory or decoded, so a caller cannot make the grid hold or parse megabytes.
MAX_REQUEST_BYTES = 64 * 1024
# An EV needs one broadcast stream, two while a reconnecting client's new stream takes over from its
# old one; each open stream holds a coroutine and a queue here, so an EV gets no more.
MAX_STREAMS_PER_EV = 2
# Joins (Join, and each Session or Subscribe stream opened) per connection, before its credential is
# checked, so that a caller cycling EV ids or credentials on one connection gets only so far. The fleet
# may share one connection: gRPC gives a process's channels to one target one connection, so the EVs
# run as threads of one process (a test, the Simulation Engine's workers) join through it, two joins
# each. A connection may then take the whole fleet's joins twice over at once, and one fleet's a second.
JOIN_BURST_PER_EV_OF_FLEET, JOIN_BURST_SPARE, JOINS_PER_S_PER_EV_OF_FLEET = 4, 16, 2.0
# The tarpit. gRPC's Python layer costs the grid about 0.4-0.7 ms of CPU for every call it reads,
# refused or not (bench.grid_load), on the event loop that serves the fleet: callers sending refused
# requests back to back would take most of it. So refusals are counted per caller address (a caller
# that opens a new connection keeps its count), and past n_evs + 16 of them a refusal is sent only
# after a wait that holds the address to 1 refusal a second (at most 5 s each). A real EV is refused
# a few times in a run at most (a submission for a slot that closed, before its re-join to a
# restarted grid), a whole fleet behind one address once each without a wait; answers that are not
# refusals are never slowed, whoever shares the address.
REFUSAL_BURST_PER_EV_OF_FLEET, REFUSAL_BURST_SPARE, REFUSALS_PER_S, MAX_REFUSAL_WAIT_S = 1, 16, 1.0, 5.0


def caller_address(peer: str) -> str:
    """The address of a gRPC peer, without its port: "ipv4:10.0.0.5:41234" -> "ipv4:10.0.0.5",
    "ipv6:[::1]:41234" -> "ipv6:[::1]"; any other form (a unix socket) whole."""
    kind, _, rest = peer.partition(":")
    if kind in ("ipv4", "ipv6") and ":" in rest:
        return f"{kind}:{rest.rsplit(':', 1)[0]}"
    return peer


class _Undecodable:
    def __init__(self, error: str):
        self.error = error


def _safe(message_type: Any) -> Callable[[bytes], Any]:
    def deserialize(data: bytes) -> Any:
        try:
            return message_type.FromString(data)
        except (DecodeError, RuntimeError, ValueError) as exc:
            return _Undecodable(f"request is not a valid {message_type.DESCRIPTOR.full_name}: {exc}")

    return deserialize


def _check_leaving(request: Any) -> None:
    if request.actions:
        raise WorldError("INVALID_ARGUMENT", f"EV {request.ev_id!r}: a leaving submission carries no actions, "
                                             f"got {len(request.actions)}")


class GridServicer:
    """Translates gRPC calls into GridWorld calls; one instance per server."""

    def __init__(self, world: GridWorld, prices: PriceSchedule, *, cert_identity: bool = False):
        self.world = world
        self.prices = prices
        # mTLS: an EV's client certificate names it (common name = EV id), so that a certificate
        # signed by the fleet's CA cannot act for another EV, with or without tokens.
        self.cert_identity = cert_identity
        self._shared_for: list[SlotResult] | None = None
        self._shared_bytes: list[bytes] = []
        self.streams = 0  # broadcast streams open now (Health)
        self._streams_of: dict[str, int] = {}  # open streams per EV
        n = world.config.n_evs
        self.joins = TokenBuckets(JOIN_BURST_PER_EV_OF_FLEET * n + JOIN_BURST_SPARE, JOINS_PER_S_PER_EV_OF_FLEET * n)
        self.refusals = TokenBuckets(REFUSAL_BURST_PER_EV_OF_FLEET * n + REFUSAL_BURST_SPARE, REFUSALS_PER_S,
                                     max_wait_s=MAX_REFUSAL_WAIT_S)
        self.refused = 0  # refusals sent (Health)
        self.tarpitted = 0  # of them, sent after a wait

    async def _refuse(self, context: grpc.aio.ServicerContext, code: grpc.StatusCode, message: str) -> None:
        """End the call with `code`: every refusal of the service goes through here, and a caller
        address over its rate of refusals waits first (the tarpit, REFUSALS_PER_S)."""
        self.refused += 1
        wait_s = self.refusals.owe(caller_address(context.peer()))
        if wait_s > 0:
            self.tarpitted += 1
            await asyncio.sleep(wait_s)
        await context.abort(code, message)

    async def _abort(self, context: grpc.aio.ServicerContext, exc: WorldError) -> None:
        await self._refuse(context, getattr(grpc.StatusCode, exc.code), str(exc))

    async def _check_decoded(self, request: Any, context: grpc.aio.ServicerContext) -> None:
        if isinstance(request, _Undecodable):
            await self._refuse(context, grpc.StatusCode.INVALID_ARGUMENT, request.error)

    def _broadcasts(self, ev_id: str, results: list[SlotResult]) -> list[bytes]:
        """This EV's serialized broadcasts of `results`.

        Every EV of a slot gets the same broadcast but for its own g_i,t, so the shared part is
        encoded once per slot (`_shared`) and each EV's copy is those bytes plus its g_i_mw field:
        protobuf parsers accept fields in any order. This keeps the fan-out to one small bytes
        concatenation per EV instead of building and serializing a message with every EV's name.
        """
        return [shared + _G_I_TAG + _DOUBLE.pack(r.g_i_mw.get(ev_id, 0.0))
                for r, shared in zip(results, self._shared(results), strict=True)]

    def _shared(self, results: list[SlotResult]) -> list[bytes]:
        if results is not self._shared_for:  # the world hands every listener the same list
            out = []
            for r in results:
                price, date = self.prices(r.episode, r.slot)
                out.append(pb.Broadcast(
                    episode=r.episode, slot=r.slot, g_mw=r.g_mw, price=price, counted=r.counted, idle=r.idle,
                    v_min_pu=r.v_min_pu, v_max_pu=r.v_max_pu, feasible=r.feasible, price_date=date,
                ).SerializeToString())
            self._shared_for, self._shared_bytes = results, out
        return self._shared_bytes

    async def _check_certificate(self, ev_id: str, context: grpc.aio.ServicerContext) -> None:
        if not self.cert_identity:
            return
        names = [n.decode(errors="replace") for n in context.auth_context().get("x509_common_name", [])]
        if names != [ev_id]:
            await self._refuse(context, grpc.StatusCode.PERMISSION_DENIED,
                                f"the client certificate names {names or 'no EV'}, not EV {ev_id!r}")

    async def _admit(self, context: grpc.aio.ServicerContext) -> None:
        """Count a join on this connection: RESOURCE_EXHAUSTED over the join rate. Nothing of the
        request is used, so it answers the same for any EV id or credential (none can be probed)."""
        peer = context.peer()
        if not self.joins.take(peer):
            limit = self.joins
            await self._refuse(context, grpc.StatusCode.RESOURCE_EXHAUSTED,
                                f"too many joins on this connection ({peer}): at most {limit.burst:g} at once and "
                                f"{limit.per_s:g} a second; try again in {limit.wait_s(peer):.1f} s")

    async def Join(self, request: Any, context: grpc.aio.ServicerContext) -> pb.JoinReply:  # noqa: N802
        await self._check_decoded(request, context)
        await self._check_certificate(request.ev_id, context)
        await self._admit(context)
        try:
            buses = self.world.join(request.ev_id, list(request.bus_ids), request.token)
        except WorldError as exc:
            await self._abort(context, exc)
        cfg = self.world.config
        return pb.JoinReply(
            case_name=self.world.network.name, station_bus_ids=self.world.network.station_bus_ids.tolist(),
            n_evs=cfg.n_evs, slots_per_episode=cfg.slots_per_episode, slot_deadline_s=cfg.slot_deadline_s,
            first_slot_deadline_s=cfg.first_slot_deadline_s, world_seed=cfg.world_seed, bus_ids=list(buses),
        )

    def _submit(self, request: Any, ev_id: str) -> int:
        """Hand an authenticated EV's submission to the world (Submit checks the credential first, a
        session stream on its first submission)."""
        actions = [(a.slot, a.bus_id, a.power_mw) for a in request.actions]
        return self.world.submit(ev_id, "", request.episode, actions, authenticated=True)

    async def Submit(self, request: Any, context: grpc.aio.ServicerContext) -> pb.SubmitReply:  # noqa: N802
        await self._check_decoded(request, context)
        await self._check_certificate(request.ev_id, context)
        try:
            self.world.authenticate(request.ev_id, request.token)  # before any work on the actions
            if request.leaving:
                _check_leaving(request)
                self.world.leave(request.ev_id, request.token)
                return pb.SubmitReply(episode=request.episode, accepted=0)
            accepted = self._submit(request, request.ev_id)
        except WorldError as exc:
            await self._abort(context, exc)
        return pb.SubmitReply(episode=request.episode, accepted=accepted)

    async def _stream(
        self, ev_id: str, queue: asyncio.Queue[Any], context: grpc.aio.ServicerContext
    ) -> AsyncIterator[bytes]:
        def listener(results: list[SlotResult]) -> None:
            queue.put_nowait(self._broadcasts(ev_id, results))

        if self._streams_of.get(ev_id, 0) >= MAX_STREAMS_PER_EV:
            await self._refuse(context, grpc.StatusCode.RESOURCE_EXHAUSTED,
                                f"EV {ev_id!r} already has {MAX_STREAMS_PER_EV} broadcast streams open")
        self.world.listen(ev_id, listener)
        self.streams += 1
        self._streams_of[ev_id] = self._streams_of.get(ev_id, 0) + 1
        try:
            while (item := await queue.get()) is not None:  # None: the EV said it is leaving
                if isinstance(item, WorldError):
                    await self._abort(context, item)
                for message in item:
                    yield message
        finally:
            # The client went away: do not wait for it, unless a newer stream of the EV took over.
            self.world.unlisten(ev_id, listener)
            self.streams -= 1
            self._streams_of[ev_id] -= 1
            if not self._streams_of[ev_id]:
                del self._streams_of[ev_id]

    async def Subscribe(self, request: Any, context: grpc.aio.ServicerContext) -> AsyncIterator[pb.Broadcast]:  # noqa: N802
        await self._check_decoded(request, context)
        await self._check_certificate(request.ev_id, context)
        await self._admit(context)
        try:
            self.world.open_stream(request.ev_id, request.token)  # the credential first, then whether it joined
        except WorldError as exc:
            await self._abort(context, exc)
        async for message in self._stream(request.ev_id, asyncio.Queue(), context):
            yield message

    async def Session(  # noqa: N802
        self, request_iterator: AsyncIterator[Any], context: grpc.aio.ServicerContext
    ) -> AsyncIterator[pb.Broadcast]:
        first = await anext(aiter(request_iterator), None)
        if first is None:
            return
        await self._check_decoded(first, context)
        await self._check_certificate(first.ev_id, context)
        queue: asyncio.Queue[Any] = asyncio.Queue()

        async def read() -> None:
            request = first
            try:
                while True:
                    if isinstance(request, _Undecodable):
                        raise WorldError("INVALID_ARGUMENT", request.error)
                    # The stream is bound to the EV its first submission authenticated; a later
                    # one may leave id and credential out, but must not name another EV or key.
                    if request.ev_id not in ("", first.ev_id):
                        raise WorldError(
                            "PERMISSION_DENIED", f"a session of EV {first.ev_id!r} cannot act for {request.ev_id!r}"
                        )
                    if request.token not in ("", first.token):
                        raise WorldError("PERMISSION_DENIED",
                                         f"a session of EV {first.ev_id!r} changed its credential mid-stream")
                    if request.leaving:  # the EV's round is over: end the stream cleanly
                        _check_leaving(request)
                        self.world.leave(first.ev_id, "", authenticated=True)
                        queue.put_nowait(None)
                        return
                    self._submit(request, first.ev_id)
                    request = await anext(aiter(request_iterator), None)
                    if request is None:
                        return
            except WorldError as exc:
                queue.put_nowait(exc)

        await self._admit(context)
        try:
            self.world.open_stream(first.ev_id, first.token)  # authenticate before listening
        except WorldError as exc:
            await self._abort(context, exc)
        reader = asyncio.get_running_loop().create_task(read())
        try:
            async for message in self._stream(first.ev_id, queue, context):
                yield message
        finally:
            reader.cancel()

    async def Episode(self, request: Any, context: grpc.aio.ServicerContext) -> pb.EpisodeInfo:  # noqa: N802
        await self._check_decoded(request, context)
        try:
            self.world.check_episode(request.episode)
        except WorldError as exc:
            await self._abort(context, exc)
        start, n_days = self.prices.days(request.episode)
        if 24 * n_days != self.world.config.slots_per_episode:
            slots = self.world.config.slots_per_episode
            await self._refuse(context, grpc.StatusCode.FAILED_PRECONDITION,
                                f"{n_days} price day(s) per episode do not fill {slots} slots")
        return pb.EpisodeInfo(episode=request.episode, first_date=start.isoformat(), n_days=n_days,
                              price=self.prices.slot_prices(request.episode).tolist())

    async def Health(self, request: Any, context: grpc.aio.ServicerContext) -> pb.HealthReply:  # noqa: N802
        await self._check_decoded(request, context)
        w = self.world
        p50 = statistics.median(w.solve_ms[-1000:]) if w.solve_ms else 0.0
        return pb.HealthReply(status="serving", episode=w.episode, slot=w.slot, joined=len(w.evs), solve_ms_p50=p50,
                              connected=w.connected, streams=self.streams, refused=self.refused,
                              tarpitted=self.tarpitted)


def generic_handler(servicer: GridServicer) -> grpc.GenericRpcHandler:
    def ser(m: Any) -> bytes:
        return m if isinstance(m, bytes) else m.SerializeToString()  # broadcasts come pre-encoded

    handlers = {
        "Join": grpc.unary_unary_rpc_method_handler(servicer.Join, _safe(pb.JoinRequest), ser),
        "Submit": grpc.unary_unary_rpc_method_handler(servicer.Submit, _safe(pb.Submission), ser),
        "Session": grpc.stream_stream_rpc_method_handler(servicer.Session, _safe(pb.Submission), ser),
        "Subscribe": grpc.unary_stream_rpc_method_handler(servicer.Subscribe, _safe(pb.SubscribeRequest), ser),
        "Episode": grpc.unary_unary_rpc_method_handler(servicer.Episode, _safe(pb.EpisodeRequest), ser),
        "Health": grpc.unary_unary_rpc_method_handler(servicer.Health, _safe(pb.HealthRequest), ser),
    }
    return grpc.method_handlers_generic_handler(SERVICE, handlers)


# Options that the run config decides when one is given (`--run-config`): the one or the other.
RUN_OPTIONS = {"evs": "--evs", "seed": "--seed", "deadline": "--deadline", "first_deadline": "--first-deadline",
               "config": "--config", "world": "--world", "price_source": "--price-source",
               "price_dir": "--price-dir", "wire": "--wire"}


def add_serve_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `fedv2g grid serve`: what `serve_command` and `run_serve_command` write and
    `serve_settings` reads. Options of RUN_OPTIONS default to None so that a clash with --run-config
    shows; `serve_settings` puts in the service config's defaults."""
    d = GridServiceConfig.model_fields  # the defaults are the service config's
    parser.add_argument("--run-config", default=None, metavar="TEXT",
                        help="the run's config in `flwr run --run-config` syntax: the fleet size, seed, deadlines, "
                        "world and prices come from it, as every EV of the run takes them (common.task)")
    parser.add_argument("--case", default=d["case"].default)
    parser.add_argument("--solver", choices=("sweep", "ipopt"), default=d["solver"].default)
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (0.0.0.0 in a container)")
    parser.add_argument("--port", type=int, default=50151)
    parser.add_argument("--evs", type=int, default=None, help=f"EVs of each episode (default {d['n_evs'].default})")
    parser.add_argument("--slots", type=int, default=d["slots_per_episode"].default,
                        help="slots per episode (24: one day; 120: a 5-day trip)")
    parser.add_argument("--deadline", type=float, default=None,
                        help=f"seconds a slot waits for missing EVs (default {d['slot_deadline_s'].default:g})")
    parser.add_argument("--first-deadline", type=float, default=None,
                        help="seconds an episode's first slot waits (clients may still be starting; default "
                        f"{d['first_slot_deadline_s'].default:g})")
    parser.add_argument("--seed", type=int, default=None,
                        help=f"run seed: picks each episode's price day (default {d['world_seed'].default})")
    parser.add_argument("--wire", choices=("slots", "batch"), default=None,
                        help="how EVs submit an episode: slots, one slot at a time (on a Session stream or by "
                        "unary Submit), or batch, the whole episode in one Submit that the grid solves at once; "
                        "a submission of the other kind is refused (default slots; a run config's "
                        "episode-batching and episode-wire decide it)")
    parser.add_argument("--split", choices=("train", "test"), default="train", help="price days to draw from")
    parser.add_argument("--config", type=Path, default=None,
                        help="EV world config (JSON), as the EVs use: its prices, and its battery for the "
                        "power limits of eq. (8)")
    parser.add_argument("--world", default=None,
                        help="world preset of the EVs (table-i, paper, alternative): its test days decide the "
                        "training days the grid draws from (overrides --config's preset)")
    parser.add_argument("--price-source", choices=("auto", "isone", "synthetic"), default=None,
                        help="real ISO-NE files, the synthetic year, or auto (overrides --config)")
    parser.add_argument("--price-dir", type=Path, default=None, help="folder of ISO-NE price files")
    parser.add_argument("--secret-file", type=Path, default=None,
                        help="per-EV credentials: each EV's token is HMAC-SHA256(secret, ev_id) (needed unless "
                        "--insecure)")
    parser.add_argument("--insecure", action="store_true",
                        help="serve without credentials: anyone who reaches the port may act for any EV")
    parser.add_argument("--tls-cert", type=Path, default=None, help="server certificate (PEM) for TLS")
    parser.add_argument("--tls-key", type=Path, default=None, help="server private key (PEM)")
    parser.add_argument("--tls-client-ca", type=Path, default=None, help="CA of client certificates: mTLS")
    parser.add_argument("--restart-marker", type=Path, default=None, metavar="PATH",
                        help="a file the grid creates when it starts and where it records each episode it opens; "
                        "a grid that finds it was started again (a container's restart policy) and opens the "
                        "first episode of the recorded round (or of the next), where the EVs replay their round")
    parser.add_argument("--parent-pid", type=int, default=None, metavar="PID",
                        help="stop when process PID, the one that started this grid, is gone (a ServerApp "
                        "killed by `flwr stop` leaves no grid behind)")


def serve_settings(args: argparse.Namespace) -> tuple[GridServiceConfig, EVWorldConfig]:
    """The service config and the EVs' world of parsed `grid serve` options: from `--run-config` as the
    run's EVs build theirs (common.task), or from the separate options. ValueError for a clash or a bad value."""
    if args.run_config is not None:
        given = [flag for key, flag in RUN_OPTIONS.items() if getattr(args, key) is not None]
        if given:
            raise ValueError(f"{', '.join(given)}: the run config (--run-config) sets these; give one or the other")
        run = FlowerRunConfig.from_text(args.run_config)
        if args.restart_marker is not None and args.restart_marker.exists():
            run = run.model_copy(update={"resume": True})  # as kept_grid starts it again
        config = GridServiceConfig(case=args.case, solver=args.solver, slots_per_episode=args.slots,
                                   **task.grid_settings(run))
        return restarted(config, args.restart_marker), task.world_config(run)
    world_data = json.loads(args.config.read_text()) if args.config else {}
    if args.world:
        world_data["preset"] = args.world
    world = EVWorldConfig.model_validate(world_data)
    price_fields = {**({"source": args.price_source} if args.price_source else {}),
                    **({"data_dir": args.price_dir} if args.price_dir else {})}
    return restarted(service_config(args, world), args.restart_marker), world.with_prices(**price_fields)


def restarted(config: GridServiceConfig, marker: Path | None) -> GridServiceConfig:
    """`config` with its restart marker: the grid records there each episode it opens, and a grid that
    finds a recorded episode was started again and opens the first episode of that round, where the
    fleet replays (client.rounds). A marker that records none (the grid died before an episode)
    leaves a run-config grid resumable at any round's first episode, as a resumed run is."""
    if marker is None:
        return config
    update: dict[str, Any] = {"episode_record": str(marker)}
    episode = recorded_episode(marker)
    if episode is not None:
        update["first_episode"] = episode - episode % config.episodes_per_round
    return config.model_copy(update=update)


def service_config(args: argparse.Namespace, world: EVWorldConfig) -> GridServiceConfig:
    """The service config of parsed separate `grid serve` options and the EVs' world (its battery gives
    eq. (8)'s limits, its fleet the stations each EV is given at Join)."""
    d = GridServiceConfig.model_fields

    def given(value: Any, field: str) -> Any:
        return d[field].default if value is None else value

    return GridServiceConfig(
        case=args.case, solver=args.solver, n_evs=given(args.evs, "n_evs"), slots_per_episode=args.slots,
        slot_deadline_s=given(args.deadline, "slot_deadline_s"),
        first_slot_deadline_s=given(args.first_deadline, "first_slot_deadline_s"),
        world_seed=given(args.seed, "world_seed"), wire=given(args.wire, "wire"), **task.world_grid_settings(world),
    )


def run_serve_command(run: FlowerRunConfig, *, host: str | None = None, solver: str = "sweep",
                      secret_file: str | Path | None = None) -> list[str]:
    """The `fedv2g grid serve --run-config` command of a run: the grid of `run.grid_address` (listening
    on `host`, default the address's own), with the run's credentials file unless `secret_file` is given."""
    import sys

    address_host, port = run.grid_address.rsplit(":", 1)
    cmd = [sys.executable, "-m", "fedv2g", "grid", "serve", "--host", host or address_host, "--port", port,
           "--solver", solver, "--run-config", run.to_text()]
    secret = secret_file or run.grid_secret_file
    # A run without a grid secret (the Simulation Engine's spawned grid on this machine) says so.
    return cmd + (["--secret-file", str(secret)] if secret else ["--insecure"])


def kept_grid(run: FlowerRunConfig, log: IO[str], *, secret_file: str | Path | None = None,
              env: dict[str, str] | None = None) -> Restarting:
    """The run's grid service, started again whenever it dies during the run, as a resumed run's grid
    (it opens at a round's first episode, where the EVs replay their round: client.rounds). It stops
    by itself when this process ends without stopping it (a ServerApp that `flwr stop` kills)."""
    with_parent = ["--parent-pid", str(os.getpid())]
    return Restarting([*run_serve_command(run, secret_file=secret_file), *with_parent],
                      [*run_serve_command(run.model_copy(update={"resume": True}), secret_file=secret_file),
                       *with_parent], log, name="the grid service", env=env)


def serve_command(config: GridServiceConfig, *, port: int, host: str = "127.0.0.1",
                  secret_file: str | Path | None = None, price_source: str | None = None,
                  price_dir: str | Path | None = None, world: str | None = None) -> list[str]:
    """The `fedv2g grid serve` command line for `config` without a run (a grid of its own, as tests start)."""
    import sys

    cmd = [sys.executable, "-m", "fedv2g", "grid", "serve", "--host", host, "--port", str(port),
           "--case", config.case, "--solver", config.solver, "--evs", str(config.n_evs),
           "--slots", str(config.slots_per_episode), "--deadline", str(config.slot_deadline_s),
           "--first-deadline", str(config.first_slot_deadline_s), "--seed", str(config.world_seed),
           "--wire", config.wire]
    cmd += ["--secret-file", str(secret_file)] if secret_file else ["--insecure"]
    if price_source:
        cmd += ["--price-source", price_source]
    if price_dir:
        cmd += ["--price-dir", str(price_dir)]
    if world:
        cmd += ["--world", world]
    return cmd


def read_secret(path: str | Path | None) -> bytes | None:
    if path is None:
        return None
    secret = Path(path).read_bytes().strip()
    if len(secret) < 16:
        raise ValueError(f"secret file {path} holds {len(secret)} bytes; use at least 16 random bytes")
    return secret


async def serve(
    config: GridServiceConfig,
    *,
    host: str = "127.0.0.1",
    port: int = 50151,
    secret: bytes | None = None,
    prices: PriceSchedule,
    tls: tuple[bytes, bytes, bytes | None] | None = None,
    ready: asyncio.Event | None = None,
) -> None:
    """Run the grid service until cancelled (SIGINT/SIGTERM stop it cleanly)."""
    world = GridWorld(load_case(config.case), config, secret)
    server = grpc.aio.server(options=[("grpc.so_reuseport", 0), ("grpc.max_receive_message_length", MAX_REQUEST_BYTES),
                                      *CHANNEL_OPTIONS, *KEEPALIVE_OPTIONS])
    mtls = tls is not None and tls[2] is not None
    server.add_generic_rpc_handlers((generic_handler(GridServicer(world, prices, cert_identity=mtls)),))
    address = f"{host}:{port}"
    try:
        if tls is None:
            bound = server.add_insecure_port(address)
        else:
            key, cert, client_ca = tls
            creds = grpc.ssl_server_credentials([(key, cert)], root_certificates=client_ca,
                                                 require_client_auth=client_ca is not None)
            bound = server.add_secure_port(address, creds)
    except RuntimeError as exc:  # grpcio raises where older versions returned 0
        raise OSError(f"grid service cannot listen on {address} (in use, or not an address of this "
                      f"machine): {exc}") from None
    if bound == 0:
        raise OSError(f"grid service cannot listen on {address} (in use, or not an address of this machine)")
    await server.start()
    channel = "mTLS" if mtls else ("TLS" if tls is not None else "plaintext")
    log.info("grid service on %s (%s): %s, %d EVs per episode, %d slots, solver %s%s", address, channel, config.case,
             config.n_evs, config.slots_per_episode, config.solver, "" if secret else " (no credentials: open)")
    if ready is not None:
        ready.set()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):  # not the main thread
            loop.add_signal_handler(sig, stop.set)
    try:
        await stop.wait()
    finally:
        await server.stop(grace=1.0)
