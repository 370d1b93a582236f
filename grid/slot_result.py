"""What closing a slot gives: the grid's power change, each EV's part and who was counted (`SlotResult`),
and where it goes: each EV's broadcast stream (`Listener`, grid.service; encoded by grid.service_codec)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass


@dataclass
class SlotResult:
    episode: int
    slot: int
    g_mw: float
    g_i_mw: dict[str, float]
    counted: list[str]
    idle: list[str]
    v_min_pu: float
    v_max_pu: float
    feasible: bool

    def __post_init__(self) -> None:
        self.counted_set = frozenset(self.counted)  # an EV's "was I counted" in O(1)


Listener = Callable[[list[SlotResult]], None]
