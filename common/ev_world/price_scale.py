"""Price normalisation (used in the state and in eq. (11)) and each station's prices.

xi = (price - centre) / scale. The centre is PriceConfig.centre (price_centre; default: the mean of the
24 hours up to the price's hour). The scale is PriceConfig.normalisation (price_scale): 'fixed-scale'
(the default), price_scale_usd_per_mwh (100 $/MWh, one constant so that train, test and synthetic prices
share one scale); 'z-score', the standard deviation over the span the centre is the mean of, floored at
MIN_STD_USD_PER_MWH.
"""

from __future__ import annotations

import datetime as dt

import numpy as np
from numpy.typing import NDArray

from common.ev_world.config import PriceConfig
from common.ev_world.daily_prices import DailyPrices

# The z-score's standard deviation is floored here ($/MWh): a flat span (a constant price, or a span of
# one hour at the series' start) has a std of 0 or nearly 0, and dividing by it would turn cent-sized
# wiggles or the station noise into huge xi. With the floor, xi on such a span is (price - centre) / 1.
MIN_STD_USD_PER_MWH = 1.0
ROLLING_HOURS = 24  # the span of the 'rolling-24h' centre and of its z-score


def _window_rows(prices: DailyPrices, cfg: PriceConfig) -> tuple[int, int]:
    """Rows i0:i1 of prices.usd_per_mwh that lie in the window first_day..last_day (both included)."""
    first, last = dt.date.fromisoformat(cfg.first_day), dt.date.fromisoformat(cfg.last_day)
    i0 = max(0, (first - prices.first_date).days)
    i1 = min(prices.n_days, (last - prices.first_date).days + 1)
    if i1 <= i0:
        raise ValueError(f"prices {prices.first_date} .. {prices.dates[-1]} hold no day of the window "
                         f"{first} .. {last}")
    return i0, i1


def price_centre(prices: DailyPrices, cfg: PriceConfig) -> NDArray[np.float64]:
    """The centre of each hour of prices.flat() in $/MWh (PriceConfig.centre), subtracted before scaling."""
    flat = prices.flat()
    if cfg.centre == "none":
        return np.zeros_like(flat)
    if cfg.centre == "window-mean":
        i0, i1 = _window_rows(prices, cfg)
        return np.full_like(flat, prices.usd_per_mwh[i0:i1].mean())
    if cfg.centre == "daily-mean":
        return np.repeat(prices.usd_per_mwh.mean(axis=1), 24)
    # rolling-24h: the mean of the 24 hours up to and including each hour (fewer at the series' start)
    c = np.concatenate([[0.0], np.cumsum(flat)])
    h = np.arange(1, flat.size + 1)
    lo = np.maximum(0, h - ROLLING_HOURS)
    return (c[h] - c[lo]) / (h - lo)


def _rolling_std(flat: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """Population std of the n values up to and including each index (fewer at the start); causal."""
    out = np.empty_like(flat)
    head = min(n - 1, flat.size)
    for h in range(head):
        out[h] = flat[:h + 1].std()
    if flat.size >= n:
        out[n - 1:] = np.lib.stride_tricks.sliding_window_view(flat, n).std(axis=1)
    return out


def price_scale(prices: DailyPrices, cfg: PriceConfig) -> NDArray[np.float64]:
    """The scale of each hour of prices.flat() in $/MWh (PriceConfig.normalisation): xi = (price - centre) / scale.

    Two readings of the paper's "normalized" price:

    * 'fixed-scale': price_scale_usd_per_mwh (100 $/MWh) at every hour. One constant for train, test and
      synthetic prices, robust to spikes (2,254 $/MWh in 2022). It also caps the power reward: in the
      table-i world (rolling-24h centre) no schedule earns more than +505 per EV over the 100 test days
      (the grid-free LP bound of fedv2g.clairvoyant with anxiety dropped), so Table I's power column
      (+396 .. +550) would sit at or past the best any schedule can do.
    * 'z-score': the population standard deviation over the same span the centre is the mean of, so that
      xi is a z-score of that span: 'window-mean' and 'none' -> the prices of the days first_day..last_day
      (one constant, 48.3 $/MWh for Jul 2021 - Jun 2022; with 'none' there is no centre, only this scale);
      'daily-mean' -> the price's own local day; 'rolling-24h' -> the 24 hours up to and including the
      price's hour (fewer at the series' start), causal exactly where the centre is. With the window's
      z-score Table I's power column is ordinary (the paper audit's reading): the bound is +1305 and the
      random and always-charge fleets earn +338 and +342.

    The z-score's std is floored at MIN_STD_USD_PER_MWH = 1 $/MWh (a flat day or a one-hour span has a
    std of ~0). The per-station noise (U[-x, x] $/MWh) is divided by the scale of the hour it is added to
    (station_price_table). Returns an array of the shape of price_centre's result.
    """
    flat = prices.flat()
    if cfg.normalisation == "fixed-scale":
        return np.full_like(flat, cfg.price_scale_usd_per_mwh)
    if cfg.centre in ("window-mean", "none"):
        i0, i1 = _window_rows(prices, cfg)
        std = np.full_like(flat, prices.usd_per_mwh[i0:i1].std())
    elif cfg.centre == "daily-mean":
        std = np.repeat(prices.usd_per_mwh.std(axis=1), 24)
    else:  # rolling-24h
        std = _rolling_std(flat, ROLLING_HOURS)
    return np.maximum(std, MIN_STD_USD_PER_MWH)


def station_price_table(prices: DailyPrices, start: dt.date, n_slots: int, n_stations: int,
                        cfg: PriceConfig, rng: np.random.Generator) -> tuple[NDArray[np.float64],
                                                                              NDArray[np.int64]]:
    """Normalised prices seen at each station over an episode, with its history.

    Column j is wall-clock hour (j - history_hours + 1) relative to 00:00 of `start`, so the state at
    slot t holds columns t .. t + history - 1 and the slot's own price xi_t is column t + history - 1.
    Station s sees base(h + offset_s) + U[-noise, noise], with integer offset_s in [-max, max] fixed for
    the episode and fresh noise per station and slot (paper §IV.A); base = price - centre (price_centre),
    and the sum, noise included, is divided by the scale of the hour h + offset_s (price_scale: 100 $/MWh
    with 'fixed-scale', that hour's std with 'z-score'). Returns (table, offsets).
    """
    flat = prices.flat() - price_centre(prices, cfg)
    h0 = prices.day_index(start) * 24 - cfg.history_hours + 1
    width = cfg.history_hours + n_slots - 1
    k = cfg.station_offset_max_h
    offsets = rng.integers(-k, k + 1, size=n_stations)
    cols = h0 + offsets[:, None] + np.arange(width)[None, :]
    if cols.min() < 0 or cols.max() >= flat.size:
        raise ValueError(f"price data too short for an episode of {n_slots} slots from {start} "
                         f"(needs hours {cols.min()}..{cols.max()} of {flat.size})")
    noise = rng.uniform(-cfg.station_noise_usd_per_mwh, cfg.station_noise_usd_per_mwh, size=cols.shape)
    if cfg.normalisation == "fixed-scale":  # one constant: a single division, bit for bit the fixed scale
        return (flat[cols] + noise) / cfg.price_scale_usd_per_mwh, offsets
    return (flat[cols] + noise) / price_scale(prices, cfg)[cols], offsets
