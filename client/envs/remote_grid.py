"""`RemoteGridLink`: the gRPC grid service as an environment's grid (one EV per process).

One bidirectional `Session` stream carries this EV's submissions and the grid's broadcasts, so a
slot costs one message each way. The link is synchronous, as the environments are, but speaks
gRPC through grpc.aio on a private event loop that it drives itself (`_run`): a slot is then one
write and one read in the calling thread. gRPC's synchronous bidi stream instead hands each
submission to a thread that consumes the request iterator, and each broadcast arrives through the
channel's spin thread, so a slot woke three threads; with 30 EV processes taking turns on 2 cores
every wake-up runs on a cold cache (bench.distributed's figures in the README).

An episode chosen in advance (FleetEnv(episode_batching=True): g_t is not in the state) reaches the
grid one of two ways, `episode_wire`: "batch", one submission of every slot that the grid solves as
one batch (one round trip per episode); or "slots", slot by slot on the grid's per-slot barrier,
each submission waiting for its slot's broadcast (the world clock still ticks per slot, with the
EV's policy and physics out of the slot's critical path).
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import logging
import threading
import time
from collections.abc import Awaitable
from typing import Any, Literal, TypeVar

import grpc
import numpy as np
from numpy.typing import NDArray

from client.envs.grid_link import GridReply
from common.grpc_tuning import tune_this_process
from common.proto import grid_pb2 as pb
from common.proto import grid_pb2_grpc as pb_grpc

# Keepalive pings: a network cut without a FIN (a host gone, a link down, a firewall that drops) leaves
# the connection open and silent, and TCP alone would notice only when a write's retransmissions give up
# (minutes). gRPC core pings the grid every KEEPALIVE_TIME_MS and closes the connection when a ping is not
# answered within KEEPALIVE_TIMEOUT_MS; the call in flight, or the next one, then fails UNAVAILABLE
# (GridUnavailableError), whether or not this EV was waiting on a read. gRPC core answers pings in its own
# threads, so a grid busy in a long solve still answers: only a grid that stopped running (SIGSTOP, a
# frozen VM) or an unreachable one does not, and 20 s tolerates a 10 s freeze twice over. The cost is
# one 17-byte frame each way every 15 s per EV: 2 pings a second at the grid for 30 EVs, against
# the BDP pings that would follow every broadcast. Pings go on without calls or data
# (max_pings_without_data 0: gRPC stops after 2 otherwise), between episodes too. gRPC core (1.86)
# waits for a ping's answer "grpc.http2.ping_timeout_ms" (1 minute by default), taking
# keepalive_timeout_ms only in some states, so both are set.
KEEPALIVE_TIME_MS = 15_000
KEEPALIVE_TIMEOUT_MS = 20_000
# No HTTP/2 BDP pings (one small message per slot needs no window sizing; each ping is a wake-up on
# both sides) and no retry layer (it buffers every message of a stream in case of a replay; a
# failed slot is reported, never replayed).
CHANNEL_OPTIONS: list[tuple[str, int]] = [
    ("grpc.http2.bdp_probe", 0), ("grpc.enable_retries", 0),
    ("grpc.keepalive_time_ms", KEEPALIVE_TIME_MS), ("grpc.keepalive_timeout_ms", KEEPALIVE_TIMEOUT_MS),
    ("grpc.http2.ping_timeout_ms", KEEPALIVE_TIMEOUT_MS), ("grpc.keepalive_permit_without_calls", 1),
    ("grpc.http2.max_pings_without_data", 0),
]


T = TypeVar("T")
log = logging.getLogger("fedv2g.client")
# Broadcasts a late EV may hold for slots it has not reached: the grid's kept episodes are a round's
# plus one (grid.catch_up), and a round of 31-day episodes is far beyond any run; more is a faulty grid.
MAX_EARLY_BROADCASTS = 4096
LEAVE_TIMEOUT_S = 2.0  # how long closing waits for the grid to take this EV's leaving


class GridServiceError(RuntimeError):
    """The grid service refused a request or went away; the message carries its gRPC status."""


class GridUnavailableError(GridServiceError):
    """The grid service went away or stopped answering (killed, frozen, unreachable), as opposed to a
    request it refused: the episode in flight is lost, and the run may try again once it is back."""


# The statuses the grid gives on purpose (grid.errors.ClockError, gRPC's own size limit): a refusal.
# Anything else, on any call (Join, Episode, the session stream: UNAVAILABLE, INTERNAL after a reset
# connection, CANCELLED, ...), means the service is not there to answer. ALREADY_EXISTS (a slot the grid
# closed with this EV's power counted) is one: a round replayed against a grid that did not die meets it,
# and trying again would only meet it again.
REFUSALS = frozenset({grpc.StatusCode.INVALID_ARGUMENT, grpc.StatusCode.FAILED_PRECONDITION,
                      grpc.StatusCode.PERMISSION_DENIED, grpc.StatusCode.UNAUTHENTICATED,
                      grpc.StatusCode.NOT_FOUND, grpc.StatusCode.RESOURCE_EXHAUSTED,
                      grpc.StatusCode.ALREADY_EXISTS})
# What a broadcast may take beyond the grid's own deadline for its slot: the solve and the network.
READ_MARGIN_S = 30.0


def _status(exc: grpc.RpcError) -> str:
    code = exc.code() if hasattr(exc, "code") else None
    details = exc.details() if hasattr(exc, "details") else str(exc)
    return f"{getattr(code, 'name', code)}: {details}"


def _failure(exc: grpc.RpcError, what: str) -> GridServiceError:
    """`what` failed: a refusal (GridServiceError) or the grid gone (GridUnavailableError), as its status says."""
    code = exc.code() if hasattr(exc, "code") else None
    if code in REFUSALS:
        return GridServiceError(f"grid service refused {what}: {_status(exc)}")
    return GridUnavailableError(f"grid service unavailable during {what}: {_status(exc)}")


class RemoteGridLink:
    """This EV's connection to the grid service at `target` ("host:port")."""

    def __init__(
        self,
        target: str,
        ev_id: str,
        bus_ids: list[int] | None = None,
        token: str = "",
        *,
        root_certificates: bytes | None = None,
        client_cert: tuple[bytes, bytes] | None = None,
        timeout_s: float = 600.0,
        episode_wire: Literal["batch", "slots"] = "batch",
        read_margin_s: float = READ_MARGIN_S,
    ) -> None:
        """`timeout_s`: how long joining and other single calls may take. A slot's broadcast is waited
        for as long as the grid's own deadline for that slot (its Join reply gives them) plus
        `read_margin_s`; past that the grid counts as unavailable (GridUnavailableError)."""
        if episode_wire not in ("batch", "slots"):
            raise ValueError(f"episode_wire must be 'batch' or 'slots', got {episode_wire!r}")
        self.episode_wire = episode_wire
        tune_this_process()  # before this process's first channel: gRPC core reads it when it starts
        self.ev_id, self.token, self.timeout_s, self.read_margin_s = ev_id, token, timeout_s, read_margin_s
        self._loop = asyncio.new_event_loop()
        # A caller already inside an event loop (a notebook, an async ClientApp) cannot have this
        # thread drive a second one: the link's loop then runs in a thread of its own (a hand-off
        # per call, but correct).
        self._thread: threading.Thread | None = None
        if _running_loop() is not None:
            self._thread = threading.Thread(target=self._loop.run_forever, name=f"grid-link-{ev_id}", daemon=True)
            self._thread.start()
        self._call: Any = None
        self._channel: Any = None
        self.last: pb.Broadcast | None = None
        # When a list: per slot (submission sent, broadcast received) in time.perf_counter_ns, and
        # how many EVs the grid counted idle (for benchmarks; None: not kept).
        self.slot_log: list[tuple[int, int, int]] | None = None
        self._early: dict[tuple[int, int], Any] = {}  # broadcasts of slots this EV has not reached yet
        self._late_since: tuple[int, int] | None = None
        self.episode_prices: np.ndarray | None = None
        try:
            self.join = self._run(self._open(target, list(bus_ids or []), root_certificates, client_cert))
        except BaseException:
            self.close()
            raise
        self._station_bus_ids = np.asarray(self.join.station_bus_ids, dtype=np.int64)
        # Where this EV charges: the stations it named, or those the grid assigned it (none named).
        self.bus_ids = [int(b) for b in self.join.bus_ids]

    def _run(self, coro: Awaitable[T]) -> T:
        if self._thread is None:
            return self._loop.run_until_complete(coro)
        return asyncio.run_coroutine_threadsafe(coro, self._loop).result()  # type: ignore[arg-type]

    async def _open(self, target: str, bus_ids: list[int], root_certificates: bytes | None,
                    client_cert: tuple[bytes, bytes] | None) -> Any:
        if root_certificates is None:
            self._channel = grpc.aio.insecure_channel(target, options=CHANNEL_OPTIONS)
        else:
            key, cert = client_cert if client_cert else (None, None)
            creds = grpc.ssl_channel_credentials(root_certificates, key, cert)
            self._channel = grpc.aio.secure_channel(target, creds, options=CHANNEL_OPTIONS)
        self._stub = pb_grpc.GridStub(self._channel)
        try:
            await asyncio.wait_for(self._channel.channel_ready(), self.timeout_s)
            return await self._stub.Join(pb.JoinRequest(ev_id=self.ev_id, bus_ids=bus_ids, token=self.token),
                                         timeout=self.timeout_s)
        except TimeoutError:
            raise GridServiceError(f"grid service at {target} did not answer within {self.timeout_s} s") from None
        except grpc.RpcError as exc:  # a refusal, or a grid that went away while this EV joined
            raise _failure(exc, f"EV {self.ev_id!r} joining") from None

    def read_deadline_s(self, slot: int) -> float:
        """How long slot `slot`'s broadcast may take: the grid's deadline for it (an episode's first slot
        waits for every EV) plus the margin; a grid that gives no deadlines gets `timeout_s`."""
        grid = self.join.first_slot_deadline_s if slot == 0 else self.join.slot_deadline_s
        return grid + self.read_margin_s if grid > 0 else self.timeout_s

    @property
    def station_bus_ids(self) -> NDArray[np.int64]:
        return self._station_bus_ids

    def begin_episode(self, episode: int, n_slots: int) -> dt.date:
        """The price day the grid picked for this episode (the environment runs on it)."""
        if n_slots != self.join.slots_per_episode:
            raise GridServiceError(
                f"episode of {n_slots} slots, but the grid service runs {self.join.slots_per_episode} per episode"
            )
        info = self._run(self._episode(episode))
        self.episode_prices = np.asarray(info.price, dtype=float)  # $/MWh of each slot, as the grid has them
        return dt.date.fromisoformat(info.first_date)

    async def _episode(self, episode: int) -> Any:
        try:
            return await self._stub.Episode(pb.EpisodeRequest(episode=episode), timeout=self.timeout_s)
        except grpc.RpcError as exc:  # "no such episode", or a grid killed between two episodes
            raise _failure(exc, f"the start of episode {episode}") from None

    def exchange(self, episode: int, slot: int, ev_bus_ids: NDArray[np.int64],
                 ev_power_mw: NDArray[np.float64]) -> GridReply:
        """Submit this EV's power for the slot and wait for the slot's broadcast."""
        if len(ev_bus_ids) != 1:
            raise GridServiceError(f"a remote grid link carries one EV, got {len(ev_bus_ids)}")
        action = pb.SlotAction(slot=slot, bus_id=int(ev_bus_ids[0]), power_mw=float(ev_power_mw[0]))
        return self._run(self._send(episode, [action]))[0]

    def exchange_episode(self, episode: int, ev_bus_ids: NDArray[np.int64],
                         ev_power_mw: NDArray[np.float64]) -> list[GridReply]:
        """An episode's powers, chosen in advance: in one submission that the grid solves as one batch
        (episode_wire "batch"), or one slot after another on the per-slot barrier ("slots")."""
        bus, power = np.asarray(ev_bus_ids).reshape(-1), np.asarray(ev_power_mw, dtype=float).reshape(-1)
        if len(bus) != len(power):
            raise GridServiceError(f"{len(bus)} buses for {len(power)} slots")
        actions = [pb.SlotAction(slot=t, bus_id=int(b), power_mw=float(p))
                   for t, (b, p) in enumerate(zip(bus, power, strict=True))]
        return self._run(self._send_episode(episode, actions))

    async def _send_episode(self, episode: int, actions: list[Any]) -> list[GridReply]:
        if self.episode_wire == "batch":
            return await self._send(episode, actions)
        return [reply for action in actions for reply in await self._send(episode, [action])]

    async def _send(self, episode: int, actions: list[Any]) -> list[GridReply]:
        """Submit actions on the session stream and read one broadcast per action's slot, in order. A
        slot whose broadcast came already (it closed while this EV was late) is not submitted: the grid
        counted the EV idle there, and the reply says so (`GridReply.counted`)."""
        sent = time.perf_counter_ns()
        if self._call is not None and all((episode, a.slot) in self._early for a in actions):
            return await self._replies(episode, actions, sent)
        try:
            if self._call is None:
                # A new session stream is authenticated by its first submission; later ones on the
                # same stream carry neither id nor credential, since the grid binds the stream to this EV.
                self._call = self._stub.Session()
                await self._call.write(pb.Submission(ev_id=self.ev_id, token=self.token, episode=episode,
                                                     actions=actions))
            else:
                await self._call.write(pb.Submission(episode=episode, actions=actions))
        except grpc.RpcError as exc:  # the stream already ended: its status says why
            self._call = None
            raise _failure(exc, f"episode {episode}") from None
        except asyncio.InvalidStateError:  # written after the grid closed the stream (status follows)
            pass
        return await self._replies(episode, actions, sent)

    async def _replies(self, episode: int, actions: list[Any], sent: int) -> list[GridReply]:
        replies = []
        for action in actions:
            reply = await self._broadcast(episode, action.slot)
            self.last = reply
            if self.slot_log is not None:
                self.slot_log.append((sent, time.perf_counter_ns(), len(reply.idle)))
            counted = self.ev_id in reply.counted
            self._note_late(episode, action.slot, counted)
            replies.append(GridReply(reply.g_mw, np.array([reply.g_i_mw]), reply.v_min_pu, reply.v_max_pu,
                                     reply.feasible, counted=np.array([counted])))
        return replies

    async def _broadcast(self, episode: int, slot: int) -> Any:
        """The broadcast of `slot` of `episode`: one that came early (a late EV's stream holds the slots
        that closed without it, and those the grid sent it on catching up), else the next ones read,
        those of later slots kept for their turn and copies of used ones dropped."""
        key = (episode, slot)
        if key in self._early:
            return self._early.pop(key)
        deadline = self.read_deadline_s(slot)
        while True:
            try:
                # A stream ended with an error status raises it; a grid that froze, or whose host went
                # away without closing the connection, answers nothing: the deadline bounds the wait.
                reply = await asyncio.wait_for(self._call.read(), deadline)
            except grpc.RpcError as exc:
                self._call = None
                raise _failure(exc, f"slot {slot} of episode {episode}") from None
            except TimeoutError:
                self._call.cancel()
                self._call = None
                raise GridUnavailableError(f"grid service unavailable: no broadcast of slot {slot} of "
                                           f"episode {episode} within {deadline:g} s") from None
            if reply is grpc.aio.EOF:
                self._call = None
                raise GridUnavailableError("grid service unavailable: it closed this EV's session")
            got = (reply.episode, reply.slot)
            if got == key:
                return reply
            if got > key:
                if len(self._early) >= MAX_EARLY_BROADCASTS:
                    raise GridServiceError(f"the grid sent {len(self._early)} broadcasts beyond slot {slot} of "
                                           f"episode {episode} that this EV has not reached")
                self._early[got] = reply

    def _note_late(self, episode: int, slot: int, counted: bool) -> None:
        """Log where this EV's power stopped reaching the grid in time, and where it counts again."""
        if not counted and self._late_since is None:
            self._late_since = (episode, slot)
            log.warning("EV %s: slot %d of episode %d closed before its power reached the grid: counted idle "
                        "(power 0) on both sides until it catches up", self.ev_id, slot, episode)
        elif counted and self._late_since is not None:
            log.warning("EV %s: caught up at slot %d of episode %d (idle since slot %d of episode %d)",
                        self.ev_id, slot, episode, *self._late_since[::-1])
            self._late_since = None

    def close(self) -> None:
        if self._loop.is_closed():
            return
        try:
            self._run(self._close())
        finally:
            if self._thread is not None:
                self._loop.call_soon_threadsafe(self._loop.stop)
                self._thread.join(timeout=5.0)
            self._loop.close()

    async def _close(self) -> None:
        if self._call is not None:
            # Say this EV leaves by choice (its round is over), so that the next episode waits for
            # its next session; a stream that just drops is a vanished EV (grid.membership.Membership.listen). A
            # grid that is gone, or a stream that already ended, has nothing to be told.
            with contextlib.suppress(TimeoutError, grpc.RpcError, asyncio.InvalidStateError):
                await asyncio.wait_for(self._leave(self._call), timeout=LEAVE_TIMEOUT_S)
            # End the stream before the channel: a stream left to the interpreter's exit can
            # hang gRPC's shutdown (seen: a finished client process that never exited).
            self._call.cancel()
            self._call = None
        if self._channel is not None:
            await self._channel.close()
        # gRPC's own tasks of the cancelled stream (its status callback) end with it; closing the
        # loop under them would leave "Task was destroyed but it is pending" on the EV's log.
        rest = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        for task in rest:
            task.cancel()
        await asyncio.gather(*rest, return_exceptions=True)

    @staticmethod
    async def _leave(call: Any) -> None:
        await call.write(pb.Submission(leaving=True))  # the stream is bound to this EV already
        await call.done_writing()
        while await call.read() is not grpc.aio.EOF:  # the grid ends the stream when it has it
            pass

    def __enter__(self) -> RemoteGridLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _running_loop() -> asyncio.AbstractEventLoop | None:
    try:
        return asyncio.get_running_loop()
    except RuntimeError:
        return None
