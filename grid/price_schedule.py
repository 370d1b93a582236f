"""Which price day(s) each episode runs on: the grid's side of the world clock.

The grid picks an episode's day with the same rule the EV environments use (common.ev_world.scenarios),
from the run seed and the episode number, so that a distributed run and the local engine see
the same days. Prices broadcast are the wholesale hub price of the slot ($/MWh, before each
station's noise and offset, which the stations apply).
"""

from __future__ import annotations

import datetime as dt
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from common.ev_world.config import PriceConfig
from common.ev_world.day_split import split_weekdays
from common.ev_world.prices import load_prices
from common.ev_world.scenarios import SPLIT_EPISODE_DAYS, OneDay, Scenario, episode_seed, resolve, world_rng

CACHED_EPISODES = 64


@dataclass
class PriceSchedule:
    """Price days and slot prices of a run seeded `run_seed`."""

    config: PriceConfig
    run_seed: int
    scenario: Scenario = OneDay("train")

    def __post_init__(self) -> None:
        self.prices = load_prices(self.config)
        self.split = split_weekdays(self.prices, self.config, SPLIT_EPISODE_DAYS)
        self.source = "synthetic" if self.prices.report.synthetic else "isone"
        self._days: OrderedDict[int, tuple[dt.date, int]] = OrderedDict()

    def days(self, episode: int) -> tuple[dt.date, int]:
        """(first day, number of days) of the episode. The last CACHED_EPISODES answers are kept (every
        slot's broadcast asks for its episode's; anyone may ask the Episode RPC for any number)."""
        if episode in self._days:
            self._days.move_to_end(episode)
            return self._days[episode]
        found = resolve(self.scenario, self.split, world_rng(episode_seed(self.run_seed, episode)))
        self._days[episode] = found
        if len(self._days) > CACHED_EPISODES:
            self._days.popitem(last=False)
        return found

    def slot_prices(self, episode: int) -> np.ndarray:
        """$/MWh of each slot of the episode (24 per day, wall clock)."""
        start, n_days = self.days(episode)
        first = self.prices.day_index(start) * 24
        return self.prices.flat()[first : first + 24 * n_days].astype(float)

    def __call__(self, episode: int, slot: int) -> tuple[float, str]:
        start, _ = self.days(episode)
        day = start + dt.timedelta(days=slot // 24)
        return float(self.slot_prices(episode)[slot]), day.isoformat()
