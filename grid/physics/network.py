"""A radial distribution network in the arrays the power-flow and OPF code work on.

Internal order: buses are numbered in breadth-first order from the substation (index 0), so every
parent comes before its children, and the branch feeding bus j (j >= 1) is branch j - 1. All
per-unit quantities are on the case's baseMVA; the public API speaks MW and MATPOWER bus ids.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from grid.physics import cases

StationRule = Literal["paper-odd", "matpower-odd", "all"]


class NetworkError(ValueError):
    """A network that is not a radial tree with one slack bus, or a bad reference to it."""


@dataclass(frozen=True, eq=False)
class RadialNetwork:
    """A radial feeder: one substation (slack) bus, n - 1 in-service branches, no loops.

    Arrays indexed by bus are in internal (BFS) order; arrays indexed by branch have n - 1 rows,
    row k being the branch that feeds bus k + 1 from `parent[k + 1]`.
    """

    name: str
    base_mva: float
    bus_ids: np.ndarray  # (n,) MATPOWER ids in internal order
    parent: np.ndarray  # (n,) internal index of the parent bus; -1 for the substation
    pd_pu: np.ndarray  # (n,) active load
    qd_pu: np.ndarray  # (n,) reactive load
    gsh_pu: np.ndarray  # (n,) shunt conductance (bus Gs), MW drawn at v = 1
    bsh_pu: np.ndarray  # (n,) shunt susceptance: bus Bs plus half of each incident line's charging b
    v_min_pu: np.ndarray  # (n,) |V| bounds
    v_max_pu: np.ndarray
    v_slack_pu: float
    r_pu: np.ndarray  # (n-1,) series resistance of the branch feeding bus k + 1
    x_pu: np.ndarray
    b_pu: np.ndarray  # (n-1,) total line charging susceptance
    l_max_pu: np.ndarray  # (n-1,) squared current limit; inf where the case gives no rating
    branch_ends: np.ndarray  # (n-1, 2) MATPOWER (from, to) ids as the case lists them
    station_bus_ids: np.ndarray  # MATPOWER ids of buses with a charging station (aggregator)
    subtree: np.ndarray = field(repr=False)  # (n-1, n-1) T[a, b] = 1 if bus b+1 lies below branch a
    subtree_t: np.ndarray = field(repr=False)  # T transposed, contiguous for the backward sweep

    @property
    def n_bus(self) -> int:
        return len(self.bus_ids)

    def index_of(self, bus_ids: np.ndarray | list[int] | int) -> np.ndarray:
        """Internal indices of MATPOWER bus ids; a clear error for ids the case does not have."""
        ids = np.atleast_1d(np.asarray(bus_ids))
        if ids.dtype.kind == "f":
            if not np.all(np.isfinite(ids)) or np.any(ids != np.round(ids)):
                raise NetworkError(f"bus ids must be integers, got {ids.tolist()}")
            ids = ids.astype(np.int64)
        pos = np.searchsorted(self._sorted_ids, ids)
        pos = np.clip(pos, 0, len(self._sorted_ids) - 1)
        bad = self._sorted_ids[pos] != ids
        if np.any(bad):
            raise NetworkError(
                f"bus {int(ids[bad][0])} does not exist in {self.name} "
                f"(buses are {int(self._sorted_ids[0])}..{int(self._sorted_ids[-1])})"
            )
        return self._sorted_order[pos]

    def check_station_buses(self, bus_ids: np.ndarray) -> np.ndarray:
        """Internal indices of EV buses; each must be a charging-station bus."""
        idx = self.index_of(bus_ids)
        ok = np.isin(np.atleast_1d(np.asarray(bus_ids)), self.station_bus_ids)
        if not np.all(ok):
            bad = int(np.atleast_1d(np.asarray(bus_ids))[~ok][0])
            raise NetworkError(
                f"bus {bad} of {self.name} has no charging station; stations are on buses "
                f"{self.station_bus_ids.tolist()}"
            )
        return idx

    @property
    def _sorted_order(self) -> np.ndarray:
        return np.argsort(self.bus_ids, kind="stable")

    @property
    def _sorted_ids(self) -> np.ndarray:
        return self.bus_ids[self._sorted_order]


def station_buses(bus_ids_sorted: np.ndarray, slack_id: int, rule: StationRule) -> np.ndarray:
    """Buses with a charging station (paper §IV.A: "charging stations on odd buses").

    The paper numbers the substation bus 0 and the others 1..n-1, so its odd buses are MATPOWER
    ids 2, 4, ... ("paper-odd", the default, which also keeps stations off the substation bus).
    "matpower-odd" takes odd MATPOWER ids (1, 3, ...) minus the slack bus; "all" every load bus.
    """
    others = bus_ids_sorted[bus_ids_sorted != slack_id]
    if rule == "paper-odd":
        return others[(others - bus_ids_sorted.min()) % 2 == 1]
    if rule == "matpower-odd":
        return others[others % 2 == 1]
    if rule == "all":
        return others
    raise NetworkError(f"station rule {rule!r} is not one of paper-odd, matpower-odd, all")


def build_network(case: cases.MatpowerCase, station_rule: StationRule = "paper-odd") -> RadialNetwork:
    """Check that the case is a radial tree with one slack bus and lay it out for the solvers."""
    bus, branch, gen = case.bus, case.branch, case.gen
    ids = bus[:, cases.BUS_I].astype(np.int64)
    if len(np.unique(ids)) != len(ids):
        dup = ids[np.unique(ids, return_counts=True)[1] > 1]
        raise NetworkError(f"{case.name}: bus id {int(dup[0])} appears more than once")
    row_of = {int(b): i for i, b in enumerate(ids)}

    slack_rows = np.flatnonzero(bus[:, cases.BUS_TYPE] == cases.REF_BUS_TYPE)
    if len(slack_rows) != 1:
        listed = ids[slack_rows].tolist()
        raise NetworkError(f"{case.name}: a radial feeder needs exactly one slack bus (type 3), found {listed}")
    slack = int(slack_rows[0])

    for g in gen:
        if g[cases.GEN_STATUS] > 0 and int(g[cases.GEN_BUS]) != ids[slack]:
            raise NetworkError(
                f"{case.name}: in-service generator at bus {int(g[cases.GEN_BUS])}; only the substation "
                f"(slack bus {int(ids[slack])}) may supply power in this model"
            )

    live = branch[branch[:, cases.BR_STATUS] > 0]  # open branches (e.g. case33bw's tie lines) are out
    adjacency: list[list[tuple[int, int]]] = [[] for _ in ids]
    # Union-find names the branch that closes a loop, which BFS alone would only count.
    root_of = list(range(len(ids)))

    def find(a: int) -> int:
        while root_of[a] != a:
            root_of[a] = root_of[root_of[a]]
            a = root_of[a]
        return a

    for k, br in enumerate(live):
        f_id, t_id = int(br[cases.F_BUS]), int(br[cases.T_BUS])
        for end in (f_id, t_id):
            if end not in row_of:
                raise NetworkError(f"{case.name}: branch {f_id}-{t_id} ends at bus {end}, which does not exist")
        if br[cases.TAP] not in (0.0, 1.0) or br[cases.SHIFT] != 0.0:
            raise NetworkError(
                f"{case.name}: branch {f_id}-{t_id} is a transformer (ratio {br[cases.TAP]}, shift "
                f"{br[cases.SHIFT]}); the branch-flow model here has no off-nominal taps"
            )
        f, t = row_of[f_id], row_of[t_id]
        if find(f) == find(t):
            raise NetworkError(
                f"{case.name}: branch {f_id}-{t_id} closes a loop; the network is not radial "
                "(open a branch by setting its status to 0)"
            )
        root_of[find(f)] = find(t)
        adjacency[f].append((t, k))
        adjacency[t].append((f, k))

    order, parent_row, feeder = [slack], {slack: -1}, {}
    queue = deque([slack])
    while queue:
        u = queue.popleft()
        for w, k in adjacency[u]:
            if w not in parent_row:
                parent_row[w], feeder[w] = u, k
                order.append(w)
                queue.append(w)
    if len(order) != len(ids):
        lost = sorted(int(ids[r]) for r in set(range(len(ids))) - set(order))
        raise NetworkError(f"{case.name}: bus {lost[0]} is not connected to the substation (islanded: {lost})")

    pos = {row: i for i, row in enumerate(order)}
    n, base = len(order), case.base_mva
    parent = np.array([-1] + [pos[parent_row[row]] for row in order[1:]], dtype=np.int64)
    br_rows = live[[feeder[row] for row in order[1:]]]
    b_line = br_rows[:, cases.BR_B].copy()
    bsh = bus[order, cases.BS] / base
    np.add.at(bsh, np.arange(1, n), b_line / 2)  # pi model: half the charging at each end
    np.add.at(bsh, parent[1:], b_line / 2)
    rate = br_rows[:, cases.RATE_A] / base
    l_max = np.where(rate > 0, rate**2, np.inf)

    subtree = np.zeros((n - 1, n - 1))
    for j in range(n - 1, 0, -1):  # children after parents: walk up from each bus
        a = j
        while a > 0:
            subtree[a - 1, j - 1] = 1.0
            a = parent[a]

    bus_ids = ids[order]
    slack_v = float(bus[slack, cases.VM])
    for g in gen:
        if g[cases.GEN_STATUS] > 0 and int(g[cases.GEN_BUS]) == ids[slack]:
            slack_v = float(g[cases.GEN_VG])  # MATPOWER takes the slack voltage from its generator
    return RadialNetwork(
        name=case.name,
        base_mva=base,
        bus_ids=bus_ids,
        parent=parent,
        pd_pu=bus[order, cases.PD] / base,
        qd_pu=bus[order, cases.QD] / base,
        gsh_pu=bus[order, cases.GS] / base,
        bsh_pu=bsh,
        v_min_pu=bus[order, cases.VMIN],
        v_max_pu=bus[order, cases.VMAX],
        v_slack_pu=slack_v,
        r_pu=br_rows[:, cases.BR_R].copy(),
        x_pu=br_rows[:, cases.BR_X].copy(),
        b_pu=b_line,
        l_max_pu=l_max,
        branch_ends=br_rows[:, [cases.F_BUS, cases.T_BUS]].astype(np.int64),
        station_bus_ids=station_buses(np.sort(bus_ids), int(ids[slack]), station_rule),
        subtree=subtree,
        subtree_t=np.ascontiguousarray(subtree.T),
    )


def load_case(name: str = "case74ds", station_rule: StationRule = "paper-odd") -> RadialNetwork:
    """Load a MATPOWER case by name (or .m path) and check it is a usable radial feeder."""
    try:
        case = cases.read_case(name)
    except cases.CaseError as exc:
        raise NetworkError(str(exc)) from exc
    return build_network(case, station_rule)
