"""`RemoteGridLink`: the gRPC grid service as an environment's grid (one EV per process).

One bidirectional `Session` stream carries this EV's submissions and the grid's broadcasts, so a
slot costs one message each way. The environments are synchronous; the link drives gRPC's asyncio
API on a private event loop that it runs only while it waits (`loop.run_until_complete`). That
keeps a slot to this process's own thread: the synchronous gRPC API hands every streamed message
across threads (a request-iterator thread, a response thread), and with 30 EV processes taking
turns on 2 cores each hand-over is a wake-up that costs latency (bench/distributed; see
docs/performance.md). Where the calling thread already runs an event loop (an async host), the
private loop runs in a thread of its own instead, with the same behaviour.

The session is authenticated by its first submission (EV id and credential); later submissions on
the same stream carry neither, since the grid binds the stream to that EV (grid.service.Session).
"""

from __future__ import annotations

import asyncio
import datetime as dt
import threading
from collections.abc import Coroutine
from typing import Any, TypeVar

import grpc
import numpy as np
from numpy.typing import NDArray

from client.envs.grid_link import GridReply
from common.proto import grid_pb2 as pb
from common.proto import grid_pb2_grpc as pb_grpc

# No HTTP/2 BDP pings (one small message per slot needs no window sizing; each ping is a wake-up on
# both sides) and no retry layer (it buffers every message of a stream in case of a replay; a
# failed slot is reported, never replayed).
CHANNEL_OPTIONS: list[tuple[str, int]] = [("grpc.http2.bdp_probe", 0), ("grpc.enable_retries", 0)]

T = TypeVar("T")


class GridServiceError(RuntimeError):
    """The grid service refused a request or went away; the message carries its gRPC status."""


def _status(exc: grpc.RpcError) -> str:
    code = exc.code() if hasattr(exc, "code") else None
    details = exc.details() if hasattr(exc, "details") else str(exc)
    return f"{getattr(code, 'name', code)}: {details}"


class _PrivateLoop:
    """An event loop this link alone runs: in the caller's thread, or in its own when that has one."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self._thread: threading.Thread | None = None
        try:
            asyncio.get_running_loop()
        except RuntimeError:
            return
        self._thread = threading.Thread(target=self.loop.run_forever, name="grid-link", daemon=True)
        self._thread.start()

    def run(self, coro: Coroutine[Any, Any, T]) -> T:
        if self._thread is None:
            return self.loop.run_until_complete(coro)
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result()

    def close(self) -> None:
        if self._thread is not None:
            self.loop.call_soon_threadsafe(self.loop.stop)
            self._thread.join(timeout=5.0)
        self.loop.close()


class RemoteGridLink:
    """This EV's connection to the grid service at `target` ("host:port")."""

    def __init__(
        self,
        target: str,
        ev_id: str,
        bus_ids: list[int],
        token: str = "",
        *,
        root_certificates: bytes | None = None,
        client_cert: tuple[bytes, bytes] | None = None,
        timeout_s: float = 600.0,
    ) -> None:
        self.ev_id, self.token, self.timeout_s = ev_id, token, timeout_s
        self._loop = _PrivateLoop()
        self._call: Any = None
        self.last: pb.Broadcast | None = None
        self.episode_prices: np.ndarray | None = None
        try:
            self.join = self._loop.run(self._open(target, bus_ids, root_certificates, client_cert))
        except BaseException:
            self.close()
            raise
        self._station_bus_ids = np.asarray(self.join.station_bus_ids, dtype=np.int64)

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
        except grpc.RpcError as exc:
            raise GridServiceError(f"grid service refused EV {self.ev_id!r} joining: {_status(exc)}") from None

    @property
    def station_bus_ids(self) -> NDArray[np.int64]:
        return self._station_bus_ids

    def begin_episode(self, episode: int, n_slots: int) -> dt.date:
        """The price day the grid picked for this episode (the environment runs on it)."""
        if n_slots != self.join.slots_per_episode:
            raise GridServiceError(
                f"episode of {n_slots} slots, but the grid service runs {self.join.slots_per_episode} per episode"
            )
        info = self._loop.run(self._episode(episode))
        self.episode_prices = np.asarray(info.price, dtype=float)  # $/MWh of each slot, as the grid has them
        return dt.date.fromisoformat(info.first_date)

    async def _episode(self, episode: int) -> Any:
        try:
            return await self._stub.Episode(pb.EpisodeRequest(episode=episode), timeout=self.timeout_s)
        except grpc.RpcError as exc:
            raise GridServiceError(f"grid service has no episode {episode}: {_status(exc)}") from None

    def exchange(self, episode: int, slot: int, ev_bus_ids: NDArray[np.int64],
                 ev_power_mw: NDArray[np.float64]) -> GridReply:
        """Submit this EV's power for the slot and wait for the slot's broadcast."""
        if len(ev_bus_ids) != 1:
            raise GridServiceError(f"a remote grid link carries one EV, got {len(ev_bus_ids)}")
        action = pb.SlotAction(slot=slot, bus_id=int(ev_bus_ids[0]), power_mw=float(ev_power_mw[0]))
        return self._loop.run(self._send(episode, [action]))[0]

    def exchange_episode(self, episode: int, ev_bus_ids: NDArray[np.int64],
                         ev_power_mw: NDArray[np.float64]) -> list[GridReply]:
        """Episode batching: every slot's power in one submission; the grid solves them in one batch."""
        bus, power = np.asarray(ev_bus_ids).reshape(-1), np.asarray(ev_power_mw, dtype=float).reshape(-1)
        if len(bus) != len(power):
            raise GridServiceError(f"{len(bus)} buses for {len(power)} slots")
        actions = [pb.SlotAction(slot=t, bus_id=int(b), power_mw=float(p))
                   for t, (b, p) in enumerate(zip(bus, power, strict=True))]
        return self._loop.run(self._send(episode, actions))

    async def _send(self, episode: int, actions: list[Any]) -> list[GridReply]:
        """Submit actions on the session stream and read one broadcast per action's slot, in order."""
        if self._call is None:
            self._call = self._stub.Session()
            submission = pb.Submission(ev_id=self.ev_id, token=self.token, episode=episode, actions=actions)
        else:
            submission = pb.Submission(episode=episode, actions=actions)  # the stream is this EV's already
        replies = []
        try:
            await self._call.write(submission)
            for action in actions:
                reply = await self._call.read()
                if reply is grpc.aio.EOF:
                    self._call = None
                    raise GridServiceError("the grid service closed this EV's session")
                if (reply.episode, reply.slot) != (episode, action.slot):
                    raise GridServiceError(
                        f"expected the broadcast of {episode}/{action.slot}, got {reply.episode}/{reply.slot}")
                self.last = reply
                replies.append(GridReply(reply.g_mw, np.array([reply.g_i_mw]), reply.v_min_pu, reply.v_max_pu))
        except grpc.RpcError as exc:
            self._call = None
            raise GridServiceError(
                f"grid service refused slot {actions[0].slot} of episode {episode}: {_status(exc)}") from None
        except grpc.aio.UsageError:
            # write() on a stream the server already ended: its status says why.
            call, self._call = self._call, None
            code, details = await call.code(), await call.details()
            raise GridServiceError(f"grid service refused slot {actions[0].slot} of episode {episode}: "
                                   f"{getattr(code, 'name', code)}: {details}") from None
        return replies

    async def _close(self) -> None:
        if self._call is not None:
            self._call.cancel()
            self._call = None
        if getattr(self, "_channel", None) is not None:
            await self._channel.close()
            self._channel = None

    def close(self) -> None:
        if self._loop.loop.is_closed():
            return
        try:
            self._loop.run(self._close())
        finally:
            self._loop.close()

    def __enter__(self) -> RemoteGridLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
