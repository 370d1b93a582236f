"""Drivers: kinds, home and office stations, daily trips and parking sessions (paper §IV.A, Fig. 3).

Each weekday a driver leaves home in the morning, drives to the office, parks there, leaves in the
afternoon or evening and drives home. The EV is plugged in whenever it is parked (home or office) and
consumes driving_consumption_per_h of SoC per hour of driving. Times are integer slot hours counted
from 00:00 of an episode's first day; wall-clock draws are rounded to the nearest hour.

Parameters after NHTS 2017 (paper Fig. 3); they are config values (DriverKind), chosen here:
    all kinds   home departure ~ N(7.5 h, 1 h) clipped to [5, 10]
    kind 1      office departure ~ N(17 h, 1 h) clipped [15, 20], trips U[1, 4] h, beta1 U[0.85, 0.95]
    kind 2      leaves early: office departure ~ N(15 h, 1 h) clipped [12, 18], trips U[1, 2] h,
                beta1 U[0.85, 0.90]
    kind 3      works late: office departure ~ N(20 h, 1 h) clipped [18, 23], trips U[2, 4] h,
                beta1 U[0.90, 0.95]
Arrivals are departure + trip duration. Every stay lasts at least min_stay_h (later draws are pushed
back if needed). Per parking session: beta1 (= SoC^d), beta2 ~ N(9, 1) clipped [6, 12], and the
anxiety onset t_x in [t_a, t_d): by default t_x = max(t_a, t_d - d) with an anxiety window of d hours
from the kind's anxiety_hours_range ([1, 4], [1, 2], [2, 4]), or uniform over the session's integer
hours (DriverConfig.anxiety_onset = "stay").

A multi-episode simulation (the continuous test) carries the overnight home session from one
episode into the next (`Carry`): the new episode's session 0 is the old episode's last session.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common.ev_world.config import DriverConfig, DriverKind, FleetConfig

IntArray = NDArray[np.int64]


def kind_of_ev(num_evs: int, cfg: DriverConfig) -> IntArray:
    """Kind index of EV 0..n-1: the ratio's pattern repeated (3:1:1 -> 0,0,0,1,2,0,0,0,1,2,...)."""
    pattern = np.repeat(np.arange(len(cfg.kind_ratio)), cfg.kind_ratio)
    return pattern[np.arange(num_evs) % pattern.size].astype(np.int64)


def assign_buses(station_bus_ids: NDArray[np.integer], fleet: FleetConfig) -> tuple[IntArray, IntArray]:
    """(home, office) station index per EV of the whole fleet, fixed by fleet_seed; office != home.

    Home stations are distinct while there are enough stations (distinct_home_buses).
    """
    n_st, n = len(station_bus_ids), fleet.num_evs
    if n_st < 2:
        raise ValueError(f"need at least 2 charging-station buses for home and office, got {n_st}")
    rng = np.random.default_rng([fleet.fleet_seed, 0xB05])
    distinct = fleet.distinct_home_buses and n <= n_st
    home = rng.permutation(n_st)[:n] if distinct else rng.integers(0, n_st, size=n)
    office = (home + rng.integers(1, n_st, size=n)) % n_st
    return home.astype(np.int64), office.astype(np.int64)


def ev_station_buses(station_bus_ids: NDArray[np.integer], fleet: FleetConfig, k: int) -> list[int]:
    """EV k's (home, office) station buses as MATPOWER ids: where `assign_buses` puts it."""
    home, office = assign_buses(station_bus_ids, fleet)
    return [int(station_bus_ids[home[k]]), int(station_bus_ids[office[k]])]


@dataclass(frozen=True)
class Sessions:
    """Parking sessions of M EVs: S sessions each, alternating home, office, home, ... (arrays (M, S)).

    Session 0 is the home stay that began the evening before the episode.
    """

    t_a: IntArray  # arrival (first plugged slot)
    t_d: IntArray  # departure (first slot driving again)
    t_x: IntArray  # anxiety onset, t_a <= t_x < t_d
    beta1: NDArray[np.float64]  # SoC^d
    beta2: NDArray[np.float64]
    at_office: NDArray[np.bool_]


@dataclass(frozen=True)
class Carry:
    """The overnight home session an episode inherits, and the SoC it starts with (arrays (M,)).

    Times are slot hours of the new episode (the old episode's times minus its length): t_a < 0.
    """

    t_a: IntArray
    t_d: IntArray
    t_x: IntArray
    beta1: NDArray[np.float64]
    beta2: NDArray[np.float64]
    soc: NDArray[np.float64]

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays, for a checkpoint or an EV's round state (from_arrays reads them back)."""
        return {f: np.array(getattr(self, f)) for f in ("t_a", "t_d", "t_x", "beta1", "beta2", "soc")}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> Carry:
        ints = ("t_a", "t_d", "t_x")
        return cls(**{f: np.asarray(v, dtype=np.int64 if f in ints else np.float64) for f, v in arrays.items()})

    @classmethod
    def from_episode(cls, sessions: Sessions, n_slots: int, soc: NDArray[np.float64]) -> Carry:
        """The last session of an episode of `n_slots` slots (its home stay across the episode's end)."""
        return cls(sessions.t_a[:, -1] - n_slots, sessions.t_d[:, -1] - n_slots, sessions.t_x[:, -1] - n_slots,
                   sessions.beta1[:, -1].copy(), sessions.beta2[:, -1].copy(), np.asarray(soc, dtype=np.float64))


def _kind_params(kinds: list[DriverKind]) -> dict[str, NDArray[np.float64]]:
    """Per-EV parameter columns (M,) or (M, 2) from each EV's kind."""
    get = lambda f: np.array([getattr(k, f) for k in kinds], dtype=np.float64)  # noqa: E731
    return {f: get(f) for f in ("beta1_range", "trip_hours_range", "anxiety_hours_range", "home_departure_mean_h",
                                "home_departure_sd_h", "home_departure_clip_h", "office_departure_mean_h",
                                "office_departure_sd_h", "office_departure_clip_h")}


def sample_sessions(rngs: list[np.random.Generator], kinds: list[DriverKind], cfg: DriverConfig,
                    n_days: int, carry: Carry | None = None) -> tuple[Sessions, NDArray[np.float64]]:
    """Sessions (M, 2 * n_days + 1) and initial SoC (M,) of M EVs, EV m drawing only from rngs[m].

    Each EV makes exactly two draws (one normal block, one uniform block), so its episode depends on
    its own generator alone, whatever the other EVs are. With `carry`, session 0 and the initial SoC
    are the carried ones and the day's draws follow from the carried morning departure.
    """
    k = n_days + 2  # day -1 gives the first evening arrival, day n_days the last departure
    s = 2 * n_days + 1
    z = np.stack([r.standard_normal(2 * k + s) for r in rngs])
    u = np.stack([r.random(2 * k + 2 * s + 1) for r in rngs])
    P = _kind_params(kinds)
    days = 24.0 * np.arange(-1, n_days + 1)[None, :]

    def clipped(zs: NDArray[np.float64], mean: str, sd: str, clip: str) -> NDArray[np.float64]:
        v = P[mean][:, None] + P[sd][:, None] * zs
        return np.minimum(np.maximum(v, P[clip][:, :1]), P[clip][:, 1:])

    def between(us: NDArray[np.float64], rng_key: str) -> NDArray[np.float64]:
        lo, hi = P[rng_key][:, :1], P[rng_key][:, 1:]
        return lo + (hi - lo) * us

    home_dep = days + np.rint(clipped(z[:, :k], "home_departure_mean_h", "home_departure_sd_h",
                                      "home_departure_clip_h"))
    office_dep = days + np.rint(clipped(z[:, k:2 * k], "office_departure_mean_h", "office_departure_sd_h",
                                        "office_departure_clip_h"))
    trip1 = np.maximum(1.0, np.rint(between(u[:, :k], "trip_hours_range")))
    trip2 = np.maximum(1.0, np.rint(between(u[:, k:2 * k], "trip_hours_range")))
    stay = float(cfg.min_stay_h)
    h_dep, o_arr, o_dep, h_arr = (np.empty_like(home_dep) for _ in range(4))
    if carry is not None:  # the evening before is the carried session's arrival, its morning the departure
        home_dep[:, 1] = carry.t_d
    for j in range(k):  # sequential in days only: a late evening can push the next morning back
        h_dep[:, j] = home_dep[:, j] if j == 0 else np.maximum(home_dep[:, j], h_arr[:, j - 1] + stay)
        if carry is not None and j == 0:
            h_arr[:, 0] = carry.t_a
            continue
        o_arr[:, j] = h_dep[:, j] + trip1[:, j]
        o_dep[:, j] = np.maximum(office_dep[:, j], o_arr[:, j] + stay)
        h_arr[:, j] = o_dep[:, j] + trip2[:, j]
    # Sessions: home [h_arr[day -1], h_dep[day 0]), office day 0, home, office day 1, ..., home -> day n.
    m = len(rngs)
    t_a, t_d = np.empty((m, s)), np.empty((m, s))
    t_a[:, 0::2], t_d[:, 0::2] = h_arr[:, :-1], h_dep[:, 1:]
    t_a[:, 1::2], t_d[:, 1::2] = o_arr[:, 1:-1], o_dep[:, 1:-1]
    t_a, t_d = t_a.astype(np.int64), t_d.astype(np.int64)
    u_x = u[:, 2 * k:2 * k + s]
    if cfg.anxiety_onset == "window":  # the last d hours before departure, d from the kind's range
        d = np.maximum(1, np.rint(between(u_x, "anxiety_hours_range"))).astype(np.int64)
        t_x = np.maximum(t_a, t_d - d)
    else:  # uniform over the stay's integer hours
        t_x = t_a + np.floor(u_x * (t_d - t_a)).astype(np.int64)
    beta1 = between(u[:, 2 * k + s:2 * k + 2 * s], "beta1_range")
    lo, hi = cfg.beta2_clip
    beta2 = np.minimum(np.maximum(cfg.beta2_mean + cfg.beta2_sd * z[:, 2 * k:], lo), hi)
    if carry is not None:
        t_x[:, 0], beta1[:, 0], beta2[:, 0] = carry.t_x, carry.beta1, carry.beta2
    at_office = np.zeros((m, s), dtype=bool)
    at_office[:, 1::2] = True
    soc_lo, soc_hi = cfg.initial_soc_range
    soc0 = soc_lo + (soc_hi - soc_lo) * u[:, -1] if carry is None else carry.soc.copy()
    return Sessions(t_a, t_d, t_x, beta1, beta2, at_office), soc0


def slot_tables(sessions: Sessions, n_slots: int) -> tuple[NDArray[np.bool_], IntArray]:
    """(plugged (M, L), session index (M, L)) for slots 0..L-1.

    The session index is the session the EV is parked in, or, while driving, the one it drives to.
    """
    t = np.arange(n_slots)
    idx = (sessions.t_d[:, :, None] <= t[None, None, :]).sum(axis=1)
    t_a = np.take_along_axis(sessions.t_a, idx, axis=1)
    return t_a <= t[None, :], idx
