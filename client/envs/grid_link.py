"""How an EV environment gets g_t and g_i,t (eq. (15)) for the powers it submits in a slot.

`GridLink` is the protocol; `InProcessGridLink` solves in this process with grid.physics.power_change.
A remote link (the gRPC grid service) implements the same four members: the env submits its EVs'
powers for (episode, slot) and receives g_t over all EVs of the world plus one g_i,t per submitted EV.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class GridReply:
    """What the grid answers for one slot."""

    g_mw: float  # g_t: substation power change with every EV of the world (MW)
    g_i_mw: NDArray[np.float64]  # (n,) g_i,t for each submitted EV alone (MW)
    v_min_pu: float = float("nan")  # lowest bus voltage with every EV (nan if not reported)
    v_max_pu: float = float("nan")
    feasible: bool = True  # every limit the network rates holds with every EV (voltages; branches where rated)
    # (n,) whether the grid counted each submitted EV's power; False: the slot closed before it arrived (a late
    # EV), and the grid took power 0 for it, as the environment then does. None: every EV counted.
    counted: NDArray[np.bool_] | None = None


@runtime_checkable
class GridLink(Protocol):
    """A grid the env can talk to; the station buses fix where EVs may plug in."""

    @property
    def station_bus_ids(self) -> NDArray[np.int64]:
        """MATPOWER ids of the charging-station buses."""
        ...

    def begin_episode(self, episode: int, n_slots: int) -> dt.date | None:
        """Announce an episode. A remote grid that chooses the world's price day returns it (every EV
        must see the same day); None lets the env draw the day from its own seed."""
        ...

    def exchange(self, episode: int, slot: int, ev_bus_ids: NDArray[np.int64],
                 ev_power_mw: NDArray[np.float64]) -> GridReply:
        """Submit the powers (+ = charging, MW) of the EVs at `ev_bus_ids` for one slot; get g_t, g_i,t."""
        ...

    def exchange_episode(self, episode: int, ev_bus_ids: NDArray[np.int64],
                         ev_power_mw: NDArray[np.float64]) -> list[GridReply]:
        """Every slot of an episode chosen in advance: (L, n) buses and powers -> one reply per slot."""
        ...


class InProcessGridLink:
    """The grid in this process: every EV of the world is the set submitted in one `exchange` call."""

    def __init__(self, case: str = "case74ds", solver: str = "sweep") -> None:
        from grid.physics.network import load_case
        from grid.physics.power_change import PowerChange

        self.network = load_case(case)
        self._pc = PowerChange(self.network, solver=solver)  # type: ignore[arg-type]
        self._station_bus_ids = np.asarray(self.network.station_bus_ids, dtype=np.int64)

    @property
    def station_bus_ids(self) -> NDArray[np.int64]:
        return self._station_bus_ids

    def begin_episode(self, episode: int, n_slots: int) -> dt.date | None:
        """Nothing to prepare in process (PowerChange caches the no-EV base case); the env picks the day."""
        return None

    def exchange(self, episode: int, slot: int, ev_bus_ids: NDArray[np.int64],
                 ev_power_mw: NDArray[np.float64]) -> GridReply:
        res = self._pc.evaluate(ev_bus_ids, ev_power_mw)
        return GridReply(float(res.g_mw), res.g_i_mw, float(res.v_min_pu), float(res.v_max_pu), bool(res.feasible))

    def exchange_episode(self, episode: int, ev_bus_ids: NDArray[np.int64],
                         ev_power_mw: NDArray[np.float64]) -> list[GridReply]:
        """Every slot of an episode at once: (L, n) buses and powers -> L replies, one batched solve."""
        res = self._pc.evaluate(ev_bus_ids, ev_power_mw)
        return [GridReply(float(res.g_mw[t]), res.g_i_mw[t], float(res.v_min_pu[t]), float(res.v_max_pu[t]),
                          bool(res.feasible[t])) for t in range(len(res.g_mw))]
