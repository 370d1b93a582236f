"""The grid service's wire codec: requests decoded without raising, and each slot's broadcasts
encoded once for the whole fleet.

Bytes that do not decode become an `Undecodable`, which the servicer refuses with INVALID_ARGUMENT
and a message, where grpc would answer a generic INTERNAL "Exception deserializing request!".
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

from google.protobuf.message import DecodeError

from common.proto import grid_pb2 as pb
from grid.price_schedule import PriceSchedule
from grid.slot_result import SlotResult

_G_I_TAG = bytes([(pb.Broadcast.DESCRIPTOR.fields_by_name["g_i_mw"].number << 3) | 1])  # field 4, 64-bit
_DOUBLE = struct.Struct("<d")


class Undecodable:
    """A request whose bytes are not a valid message, and why."""

    def __init__(self, error: str):
        self.error = error


def safe_deserializer(message_type: Any) -> Callable[[bytes], Any]:
    """The request deserializer of `message_type`: an `Undecodable` for bytes that do not decode."""
    def deserialize(data: bytes) -> Any:
        try:
            return message_type.FromString(data)
        except (DecodeError, RuntimeError, ValueError) as exc:
            return Undecodable(f"request is not a valid {message_type.DESCRIPTOR.full_name}: {exc}")

    return deserialize


def serialize(message: Any) -> bytes:
    """An answer's bytes: broadcasts come pre-encoded (`BroadcastEncoder`), other replies are messages."""
    return message if isinstance(message, bytes) else message.SerializeToString()


class BroadcastEncoder:
    """Each EV's serialized broadcasts of a slot's results, with the slot's price from `prices`."""

    def __init__(self, prices: PriceSchedule):
        self.prices = prices
        self._shared_for: list[SlotResult] | None = None
        self._shared_bytes: list[bytes] = []

    def broadcasts(self, ev_id: str, results: list[SlotResult]) -> list[bytes]:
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
