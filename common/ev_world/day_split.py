"""The weekday split (§IV.A): the configured window's weekdays with enough price data around them,
held out for testing (the first ones, or a seeded draw) or trained on."""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

import numpy as np

from common.ev_world.config import PriceConfig
from common.ev_world.daily_prices import DailyPrices


@dataclass(frozen=True)
class DaySplit:
    """Weekdays of the configured window, split into test (held out) and train."""

    train: tuple[dt.date, ...]
    test: tuple[dt.date, ...]
    excluded: tuple[dt.date, ...]  # weekdays without enough price data around them


def margin_days(cfg: PriceConfig) -> int:
    """Whole days of price data needed before a day: the history plus the largest station offset."""
    return -(-(cfg.history_hours + cfg.station_offset_max_h) // 24)


def after_days(cfg: PriceConfig, episode_days: int) -> int:
    """Whole days of price data needed from a day on: the episode plus the largest station offset."""
    return -(-cfg.station_offset_max_h // 24) + episode_days


def split_weekdays(prices: DailyPrices, cfg: PriceConfig, episode_days: int = 1) -> DaySplit:
    """n_test_days test weekdays among the window's usable weekdays (the first ones, or a seeded draw:
    PriceConfig.test_days); the rest train."""
    first, last = dt.date.fromisoformat(cfg.first_day), dt.date.fromisoformat(cfg.last_day)
    if last < first:
        raise ValueError(f"prices.last_day {last} is before prices.first_day {first}")
    weekdays = [first + dt.timedelta(days=k) for k in range((last - first).days + 1)]
    weekdays = [d for d in weekdays if d.weekday() < 5]
    before = margin_days(cfg)
    after = after_days(cfg, episode_days)
    lo = prices.first_date + dt.timedelta(days=before)
    hi = prices.first_date + dt.timedelta(days=prices.n_days - after)
    usable = [d for d in weekdays if lo <= d <= hi]
    excluded = tuple(d for d in weekdays if not lo <= d <= hi)
    if cfg.n_test_days >= len(usable):
        raise ValueError(f"prices.n_test_days = {cfg.n_test_days} leaves no training day among "
                         f"{len(usable)} usable weekdays")
    if cfg.test_days == "chronological":  # "the first part": the window's first usable weekdays
        test_idx = np.arange(cfg.n_test_days)
    else:
        test_idx = np.sort(np.random.default_rng(cfg.split_seed).choice(len(usable), size=cfg.n_test_days,
                                                                        replace=False))
    mask = np.zeros(len(usable), dtype=bool)
    mask[test_idx] = True
    return DaySplit(
        train=tuple(d for d, m in zip(usable, mask, strict=True) if not m),
        test=tuple(d for d, m in zip(usable, mask, strict=True) if m),
        excluded=excluded,
    )
