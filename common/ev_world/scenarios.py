"""Episode scenarios: which price days an episode covers (paper §IV.A and §IV.C).

* `OneDay`: one weekday, 24 hourly slots from 00:00 to 24:00 (training: a random training weekday;
  testing: a given or random test weekday). The episode ends truncated at 24:00; the EV that is at
  home then keeps its session, its departure falls in the next episode's morning.
* `WeekdayTrip`: the five-weekday uninterrupted trip of §IV.C, Monday 00:00 to Saturday 00:00
  (120 slots) on consecutive real price days. Default week: the Monday whose week holds the most test
  weekdays (ties: the earliest), so the simulation runs mostly on held-out prices.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from typing import Literal

import numpy as np

from common.ev_world.day_split import DaySplit

# The train/test split leaves room after every usable weekday for the longest scenario (the 5-day
# trip), so that one split serves every scenario, in the environments and on the grid alike.
SPLIT_EPISODE_DAYS = 5
WORLD_STREAM = 0x5EED_0F_3A  # stream id of the world generator (price day, stations), apart from every EV index


def episode_seed(run_seed: int, episode: int) -> int:
    """The seed of episode `episode` of a run: the same in the local engine, every EV client and the grid."""
    return int(np.random.SeedSequence([run_seed, episode]).generate_state(1)[0])


def world_rng(seed: int) -> np.random.Generator:
    """The world's generator of an episode seeded `seed` (EV k draws from Generator([seed, k]))."""
    return np.random.default_rng([seed, WORLD_STREAM])


@dataclass(frozen=True)
class OneDay:
    """A one-day episode on a weekday of the train or test split (date None: drawn by the episode seed)."""

    split: Literal["train", "test"] = "train"
    date: dt.date | None = None
    n_days: int = 1


@dataclass(frozen=True)
class WeekdayTrip:
    """n_days consecutive weekdays from `start` (a Monday; None: the default test week)."""

    start: dt.date | None = None
    n_days: int = 5


Scenario = OneDay | WeekdayTrip


def default_trip_start(split: DaySplit, n_days: int = 5) -> dt.date:
    """The Monday whose n_days weekdays hold the most test days (earliest on ties)."""
    test = set(split.test)
    pool = set(split.train) | test
    mondays = sorted(d for d in pool if d.weekday() == 0)
    best, best_n = None, -1
    for m in mondays:
        week = [m + dt.timedelta(days=k) for k in range(n_days)]
        if not all(d in pool for d in week):
            continue
        n = sum(d in test for d in week)
        if n > best_n:
            best, best_n = m, n
    if best is None:
        raise ValueError(f"no Monday with {n_days} consecutive usable weekdays in the price data")
    return best


def resolve(scenario: Scenario, split: DaySplit, rng: np.random.Generator) -> tuple[dt.date, int]:
    """(first day, number of days) of the episode."""
    if isinstance(scenario, OneDay):
        days = split.train if scenario.split == "train" else split.test
        if scenario.date is not None:
            if scenario.date not in days:
                raise ValueError(f"date {scenario.date} is not a {scenario.split} weekday of the price split")
            return scenario.date, scenario.n_days
        return days[int(rng.integers(len(days)))], scenario.n_days
    start = scenario.start or default_trip_start(split, scenario.n_days)
    if start.weekday() != 0:
        raise ValueError(f"WeekdayTrip.start {start} is a {start:%A}, not a Monday")
    if scenario.n_days > 5:
        raise ValueError(f"WeekdayTrip.n_days = {scenario.n_days} exceeds the 5 weekdays of a week")
    return start, scenario.n_days
