"""`RemoteGridLink`: the gRPC grid service as an environment's grid (one EV per process).

One bidirectional `Session` stream carries this EV's submissions and the grid's broadcasts, so a
slot costs one message each way. The link is synchronous, as the environments are.

An episode chosen in advance (FleetEnv(episode_batching=True): g_t is not in the state) reaches the
grid one of two ways, `episode_wire`: "batch", one submission of every slot that the grid solves as
one batch (one round trip per episode); or "slots", slot by slot on the grid's per-slot barrier,
each submission waiting for its slot's broadcast (the world clock still ticks per slot, with the
EV's policy and physics out of the slot's critical path).
"""

from __future__ import annotations

import datetime as dt
import queue
import time
from collections.abc import Iterator
from typing import Any, Literal

import grpc
import numpy as np
from numpy.typing import NDArray

from client.envs.grid_link import GridReply
from common.grpc_tuning import tune_this_process
from common.proto import grid_pb2 as pb
from common.proto import grid_pb2_grpc as pb_grpc

# No HTTP/2 BDP pings (one small message per slot needs no window sizing; each ping is a wake-up on
# both sides) and no retry layer (it buffers every message of a stream in case of a replay; a
# failed slot is reported, never replayed).
CHANNEL_OPTIONS: list[tuple[str, int]] = [("grpc.http2.bdp_probe", 0), ("grpc.enable_retries", 0)]


class GridServiceError(RuntimeError):
    """The grid service refused a request or went away; the message carries its gRPC status."""


def _status(exc: grpc.RpcError) -> str:
    code = exc.code() if hasattr(exc, "code") else None
    details = exc.details() if hasattr(exc, "details") else str(exc)
    return f"{getattr(code, 'name', code)}: {details}"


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
        episode_wire: Literal["batch", "slots"] = "batch",
    ) -> None:
        if episode_wire not in ("batch", "slots"):
            raise ValueError(f"episode_wire must be 'batch' or 'slots', got {episode_wire!r}")
        self.episode_wire = episode_wire
        tune_this_process()  # before this process's first channel: gRPC core reads it when it starts
        if root_certificates is None:
            self._channel = grpc.insecure_channel(target, options=CHANNEL_OPTIONS)
        else:
            key, cert = client_cert if client_cert else (None, None)
            creds = grpc.ssl_channel_credentials(root_certificates, key, cert)
            self._channel = grpc.secure_channel(target, creds, options=CHANNEL_OPTIONS)
        self._stub = pb_grpc.GridStub(self._channel)
        self.ev_id, self.token, self.timeout_s = ev_id, token, timeout_s
        try:
            grpc.channel_ready_future(self._channel).result(timeout=timeout_s)
            self.join = self._stub.Join(pb.JoinRequest(ev_id=ev_id, bus_ids=bus_ids, token=token), timeout=timeout_s)
        except grpc.FutureTimeoutError:
            raise GridServiceError(f"grid service at {target} did not answer within {timeout_s} s") from None
        except grpc.RpcError as exc:
            raise GridServiceError(f"grid service refused EV {ev_id!r} joining: {_status(exc)}") from None
        self._station_bus_ids = np.asarray(self.join.station_bus_ids, dtype=np.int64)
        self._outbox: queue.Queue[Any] = queue.Queue()
        self._responses: Iterator[Any] | None = None
        self.last: pb.Broadcast | None = None
        # When a list: per slot (submission sent, broadcast received) in time.perf_counter_ns, and
        # how many EVs the grid counted idle (for benchmarks; None: not kept).
        self.slot_log: list[tuple[int, int, int]] | None = None
        self.episode_prices: np.ndarray | None = None

    @property
    def station_bus_ids(self) -> NDArray[np.int64]:
        return self._station_bus_ids

    def _requests(self) -> Iterator[Any]:
        while True:
            item = self._outbox.get()
            if item is None:
                return
            yield item

    def begin_episode(self, episode: int, n_slots: int) -> dt.date:
        """The price day the grid picked for this episode (the environment runs on it)."""
        if n_slots != self.join.slots_per_episode:
            raise GridServiceError(
                f"episode of {n_slots} slots, but the grid service runs {self.join.slots_per_episode} per episode"
            )
        try:
            info = self._stub.Episode(pb.EpisodeRequest(episode=episode), timeout=self.timeout_s)
        except grpc.RpcError as exc:
            raise GridServiceError(f"grid service has no episode {episode}: {_status(exc)}") from None
        self.episode_prices = np.asarray(info.price, dtype=float)  # $/MWh of each slot, as the grid has them
        return dt.date.fromisoformat(info.first_date)

    def exchange(self, episode: int, slot: int, ev_bus_ids: NDArray[np.int64],
                 ev_power_mw: NDArray[np.float64]) -> GridReply:
        """Submit this EV's power for the slot and wait for the slot's broadcast."""
        if len(ev_bus_ids) != 1:
            raise GridServiceError(f"a remote grid link carries one EV, got {len(ev_bus_ids)}")
        action = pb.SlotAction(slot=slot, bus_id=int(ev_bus_ids[0]), power_mw=float(ev_power_mw[0]))
        return self._send(episode, [action])[0]

    def exchange_episode(self, episode: int, ev_bus_ids: NDArray[np.int64],
                         ev_power_mw: NDArray[np.float64]) -> list[GridReply]:
        """An episode's powers, chosen in advance: in one submission that the grid solves as one batch
        (episode_wire "batch"), or one slot after another on the per-slot barrier ("slots")."""
        bus, power = np.asarray(ev_bus_ids).reshape(-1), np.asarray(ev_power_mw, dtype=float).reshape(-1)
        if len(bus) != len(power):
            raise GridServiceError(f"{len(bus)} buses for {len(power)} slots")
        actions = [pb.SlotAction(slot=t, bus_id=int(b), power_mw=float(p))
                   for t, (b, p) in enumerate(zip(bus, power, strict=True))]
        if self.episode_wire == "batch":
            return self._send(episode, actions)
        return [reply for action in actions for reply in self._send(episode, [action])]

    def _send(self, episode: int, actions: list[Any]) -> list[GridReply]:
        """Submit actions on the session stream and read one broadcast per action's slot, in order."""
        sent = time.perf_counter_ns()
        if self._responses is None:
            # A new session stream is authenticated by its first submission; later ones on the same
            # stream carry neither id nor credential, since the grid binds the stream to this EV.
            self._outbox.put(pb.Submission(ev_id=self.ev_id, token=self.token, episode=episode, actions=actions))
            self._responses = self._stub.Session(self._requests())
        else:
            self._outbox.put(pb.Submission(episode=episode, actions=actions))
        replies = []
        for action in actions:
            try:
                reply = next(self._responses)
            except StopIteration:
                raise GridServiceError("the grid service closed this EV's session") from None
            except grpc.RpcError as exc:
                self._responses = None
                raise GridServiceError(
                    f"grid service refused slot {action.slot} of episode {episode}: {_status(exc)}") from None
            if (reply.episode, reply.slot) != (episode, action.slot):
                raise GridServiceError(
                    f"expected the broadcast of {episode}/{action.slot}, got {reply.episode}/{reply.slot}")
            self.last = reply
            if self.slot_log is not None:
                self.slot_log.append((sent, time.perf_counter_ns(), len(reply.idle)))
            replies.append(GridReply(reply.g_mw, np.array([reply.g_i_mw]), reply.v_min_pu, reply.v_max_pu))
        return replies

    def close(self) -> None:
        self._outbox.put(None)
        if self._responses is not None:
            # End the stream before the channel: a stream left to the interpreter's exit can
            # deadlock grpc's threads (seen: a finished client process that never exited).
            self._responses.cancel()  # type: ignore[attr-defined]
            self._responses = None
        self._channel.close()

    def __enter__(self) -> RemoteGridLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
