"""Embedded synthetic hourly prices, calibrated to ISO-NE Internal Hub, 1 Jul 2021 - 30 Jun 2022.

For a fresh offline machine without the real files. Every DailyPrices made here is marked
synthetic=True and its report says SYNTHETIC; the environments put price_source in their info.

The numbers in CALIBRATION were computed from the real files by ``python -m common.ev_world.calibrate_prices``
(EIA hub CSVs isone_lmp_rt_hr_hubs_2021/2022.csv, wall-clock days after gap filling and DST handling)
and pasted here; tests/test_common_ev_world_prices.py recomputes them when the files are present. The model:

    price[d, h] = level_d * shape[h] * (1 + hour_sd[h] * z[d, h])
    level_d     = month_mean[month(d)] * (weekend_factor on Sat/Sun) * exp(x_d - var(x) / 2)
    x_d         = day_ar1 * x_{d-1} + day_sd * N(0, 1)   (stationary start)
    z           = unit-variance AR(1) over consecutive hours, coefficient hour_ar1
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

import numpy as np

from common.ev_world.daily_prices import DailyPrices, PriceReport

# Days of synthetic data made before first_day and after last_day (history, station offsets, trips).
MARGIN_DAYS = 10


@dataclass(frozen=True)
class SynthCalibration:
    """Statistics of the real prices that the generator reproduces (units $/MWh or dimensionless)."""

    window: tuple[str, str]
    month_mean_usd_per_mwh: tuple[float, ...]  # weekday mean of daily means, Jan..Dec
    weekend_factor: float  # Sat/Sun daily mean relative to the month's weekday mean
    day_ar1: float  # lag-1 autocorrelation of the log daily-level deviation
    day_sd: float  # innovation std of that AR(1)
    shape: tuple[float, ...]  # mean hour-of-day profile relative to the daily mean (24)
    hour_sd: tuple[float, ...]  # std of the relative hourly residual per hour of day (24)
    hour_ar1: float  # lag-1 autocorrelation of the standardised hourly residual
    mean_usd_per_mwh: float  # overall mean (for checks)
    sd_usd_per_mwh: float  # overall std (for checks)


CALIBRATION = SynthCalibration(
    window=("2021-07-01", "2022-06-30"),
    month_mean_usd_per_mwh=(
        150.6505, 107.9737, 68.6319, 60.89, 77.0979, 72.1708,
        36.8616, 52.2261, 48.4265, 57.9116, 59.5155, 61.3579,
    ),
    weekend_factor=0.907985,
    day_ar1=0.605176,
    day_sd=0.270841,
    shape=(
        0.915179, 0.891348, 0.861886, 0.856195, 0.868726, 0.915659, 1.022844, 1.096666,
        1.023637, 0.940567, 0.910557, 0.897805, 0.86631, 0.884645, 0.921818, 0.987116,
        1.125303, 1.335939, 1.322869, 1.251015, 1.17221, 1.053526, 0.965098, 0.913081,
    ),
    hour_sd=(
        0.259108, 0.276165, 0.28845, 0.275823, 0.253654, 0.3108, 0.320237, 0.318067,
        0.320827, 0.281895, 0.30218, 0.367049, 0.468046, 0.485598, 0.310948, 0.302079,
        0.321596, 0.347735, 0.271674, 0.227613, 0.228437, 0.236141, 0.234903, 0.245676,
    ),
    hour_ar1=0.701949,
    mean_usd_per_mwh=69.3689,
    sd_usd_per_mwh=48.3176,
)


def synthetic_prices(first_day: dt.date, last_day: dt.date, seed: int,
                     cal: SynthCalibration = CALIBRATION) -> DailyPrices:
    """A synthetic price year covering first_day - MARGIN_DAYS .. last_day + MARGIN_DAYS (labelled)."""
    start = first_day - dt.timedelta(days=MARGIN_DAYS)
    n_days = (last_day - first_day).days + 1 + 2 * MARGIN_DAYS
    rng = np.random.default_rng(seed)
    dates = [start + dt.timedelta(days=k) for k in range(n_days)]
    month_mean = np.asarray(cal.month_mean_usd_per_mwh)
    base = np.array([month_mean[d.month - 1] * (cal.weekend_factor if d.weekday() >= 5 else 1.0)
                     for d in dates])
    var_x = cal.day_sd**2 / (1.0 - cal.day_ar1**2)
    x = np.empty(n_days)
    x[0] = rng.normal(0.0, np.sqrt(var_x))
    eps = rng.normal(0.0, cal.day_sd, size=n_days)
    for k in range(1, n_days):
        x[k] = cal.day_ar1 * x[k - 1] + eps[k]
    level = base * np.exp(x - var_x / 2.0)
    n_hours = 24 * n_days
    z = np.empty(n_hours)
    z[0] = rng.normal()
    innov = rng.normal(0.0, np.sqrt(1.0 - cal.hour_ar1**2), size=n_hours)
    for k in range(1, n_hours):
        z[k] = cal.hour_ar1 * z[k - 1] + innov[k]
    rel = np.asarray(cal.shape)[None, :] * (1.0 + np.asarray(cal.hour_sd)[None, :] * z.reshape(n_days, 24))
    report = PriceReport(
        source=f"SYNTHETIC generator calibrated to ISO-NE {cal.window[0]}..{cal.window[1]} (seed {seed})",
        files=(), synthetic=True,
    )
    return DailyPrices(start, level[:, None] * rel, report)
