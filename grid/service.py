"""The grid service's gRPC servicer: each call of the Grid service (common/proto/grid.proto) translated
into a GridClock call, with joins and refusals paced by grid.admission.

Handlers are registered by hand rather than through the generated `add_GridServicer_to_server`
so that undecodable request bytes get INVALID_ARGUMENT with a message (grid.service_codec), instead of grpc's
generic INTERNAL "Exception deserializing request!". grid.bootstrap runs a server around it.
"""

from __future__ import annotations

import asyncio
import statistics
from collections.abc import AsyncIterator, Callable
from typing import Any

import grpc

from common.proto import grid_pb2 as pb
from grid.admission import Admission
from grid.clock import GridClock
from grid.errors import ClockError
from grid.price_schedule import PriceSchedule
from grid.service_codec import BroadcastEncoder, Undecodable, safe_deserializer, serialize
from grid.slot_result import SlotResult

SERVICE = "fedv2g.grid.v1.Grid"
# The largest request a real EV sends is one episode of its actions: 24 slots of (slot, bus, MW), about
# 0.5 KB, 16 KB for a month-long episode. gRPC refuses anything larger (RESOURCE_EXHAUSTED) before it is
# read into memory or decoded, so a caller cannot make the grid hold or parse megabytes.
MAX_REQUEST_BYTES = 64 * 1024
# An EV needs one broadcast stream, two while a reconnecting client's new stream takes over from its
# old one; each open stream holds a coroutine and a queue here, so an EV gets no more.
MAX_STREAMS_PER_EV = 2


def _check_leaving(request: Any) -> None:
    if request.actions:
        raise ClockError("INVALID_ARGUMENT", f"EV {request.ev_id!r}: a leaving submission carries no actions, "
                                             f"got {len(request.actions)}")


class GridServicer:
    """Translates gRPC calls into GridClock calls; one instance per server."""

    def __init__(self, world: GridClock, prices: PriceSchedule, *, cert_identity: bool = False):
        self.world = world
        self.prices = prices
        # mTLS: an EV's client certificate names it (common name = EV id), so that a certificate
        # signed by the fleet's CA cannot act for another EV, with or without tokens.
        self.cert_identity = cert_identity
        self.streams = 0  # broadcast streams open now (Health)
        self._streams_of: dict[str, int] = {}  # open streams per EV
        self.admission = Admission(world.config.num_evs)
        self.encoder = BroadcastEncoder(prices)

    async def _abort(self, context: grpc.aio.ServicerContext, exc: ClockError) -> None:
        await self.admission.refuse(context, getattr(grpc.StatusCode, exc.code), str(exc))

    async def _check_decoded(self, request: Any, context: grpc.aio.ServicerContext) -> None:
        if isinstance(request, Undecodable):
            await self.admission.refuse(context, grpc.StatusCode.INVALID_ARGUMENT, request.error)

    async def _check_certificate(self, ev_id: str, context: grpc.aio.ServicerContext) -> None:
        if not self.cert_identity:
            return
        names = [n.decode(errors="replace") for n in context.auth_context().get("x509_common_name", [])]
        if names != [ev_id]:
            await self.admission.refuse(context, grpc.StatusCode.PERMISSION_DENIED,
                                         f"the client certificate names {names or 'no EV'}, not EV {ev_id!r}")

    async def Join(self, request: Any, context: grpc.aio.ServicerContext) -> pb.JoinReply:  # noqa: N802
        await self._check_decoded(request, context)
        await self._check_certificate(request.ev_id, context)
        await self.admission.admit(context)
        try:
            buses = self.world.join(request.ev_id, list(request.bus_ids), request.token)
        except ClockError as exc:
            await self._abort(context, exc)
        cfg = self.world.config
        return pb.JoinReply(
            case_name=self.world.network.name, station_bus_ids=self.world.network.station_bus_ids.tolist(),
            num_evs=cfg.num_evs, slots_per_episode=cfg.slots_per_episode, slot_deadline_s=cfg.slot_deadline_s,
            first_slot_deadline_s=cfg.first_slot_deadline_s, seed=cfg.seed, bus_ids=list(buses),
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
        except ClockError as exc:
            await self._abort(context, exc)
        return pb.SubmitReply(episode=request.episode, accepted=accepted)

    async def _stream(
        self, ev_id: str, queue: asyncio.Queue[Any], context: grpc.aio.ServicerContext
    ) -> AsyncIterator[bytes]:
        def listener(results: list[SlotResult]) -> None:
            queue.put_nowait(self.encoder.broadcasts(ev_id, results))

        if self._streams_of.get(ev_id, 0) >= MAX_STREAMS_PER_EV:
            await self.admission.refuse(context, grpc.StatusCode.RESOURCE_EXHAUSTED,
                                         f"EV {ev_id!r} already has {MAX_STREAMS_PER_EV} broadcast streams open")
        self.world.listen(ev_id, listener)
        self.streams += 1
        self._streams_of[ev_id] = self._streams_of.get(ev_id, 0) + 1
        try:
            while (item := await queue.get()) is not None:  # None: the EV said it is leaving
                if isinstance(item, ClockError):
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
        await self.admission.admit(context)
        try:
            self.world.open_stream(request.ev_id, request.token)  # the credential first, then whether it joined
        except ClockError as exc:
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
                    if isinstance(request, Undecodable):
                        raise ClockError("INVALID_ARGUMENT", request.error)
                    # The stream is bound to the EV its first submission authenticated; a later
                    # one may leave id and credential out, but must not name another EV or key.
                    if request.ev_id not in ("", first.ev_id):
                        raise ClockError(
                            "PERMISSION_DENIED", f"a session of EV {first.ev_id!r} cannot act for {request.ev_id!r}"
                        )
                    if request.token not in ("", first.token):
                        raise ClockError("PERMISSION_DENIED",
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
            except ClockError as exc:
                self.world.refused(first.ev_id)
                queue.put_nowait(exc)

        await self.admission.admit(context)
        try:
            self.world.open_stream(first.ev_id, first.token)  # authenticate before listening
        except ClockError as exc:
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
        except ClockError as exc:
            await self._abort(context, exc)
        start, n_days = self.prices.days(request.episode)
        if 24 * n_days != self.world.config.slots_per_episode:
            slots = self.world.config.slots_per_episode
            await self.admission.refuse(context, grpc.StatusCode.FAILED_PRECONDITION,
                                         f"{n_days} price day(s) per episode do not fill {slots} slots")
        return pb.EpisodeInfo(episode=request.episode, first_date=start.isoformat(), n_days=n_days,
                              price=self.prices.slot_prices(request.episode).tolist())

    async def Health(self, request: Any, context: grpc.aio.ServicerContext) -> pb.HealthReply:  # noqa: N802
        await self._check_decoded(request, context)
        w = self.world
        p50 = statistics.median(w.solve_ms[-1000:]) if w.solve_ms else 0.0
        return pb.HealthReply(status="serving", episode=w.episode, slot=w.slot, joined=len(w.evs), solve_ms_p50=p50,
                              connected=w.connected, streams=self.streams, refused=self.admission.refused,
                              tarpitted=self.admission.tarpitted)


def generic_handler(servicer: GridServicer) -> grpc.GenericRpcHandler:
    """The Grid service's method handlers on `servicer`, with grid.service_codec's request decoding and serializing."""
    def rpc(kind: Callable[..., grpc.RpcMethodHandler], method: Callable[..., Any],
            request: Any) -> grpc.RpcMethodHandler:
        return kind(method, safe_deserializer(request), serialize)

    handlers = {
        "Join": rpc(grpc.unary_unary_rpc_method_handler, servicer.Join, pb.JoinRequest),
        "Submit": rpc(grpc.unary_unary_rpc_method_handler, servicer.Submit, pb.Submission),
        "Session": rpc(grpc.stream_stream_rpc_method_handler, servicer.Session, pb.Submission),
        "Subscribe": rpc(grpc.unary_stream_rpc_method_handler, servicer.Subscribe, pb.SubscribeRequest),
        "Episode": rpc(grpc.unary_unary_rpc_method_handler, servicer.Episode, pb.EpisodeRequest),
        "Health": rpc(grpc.unary_unary_rpc_method_handler, servicer.Health, pb.HealthRequest),
    }
    return grpc.method_handlers_generic_handler(SERVICE, handlers)
