"""Compute the synthetic price generator's calibration from the real ISO-NE files.

    python -m common.ev_world.calibrate_prices [--price-dir DIR] [--first 2021-07-01] [--last 2022-06-30]

Prints the numbers as a Python literal to paste into common/ev_world/price_synth.py (CALIBRATION) and, as its
last line, the same numbers as JSON. The model they calibrate (see price_synth):

    price[d, h] = level_d * shape[h] * (1 + hour_sd[h] * z[d, h])
    level_d     = month_mean[month(d)] * (weekend_factor if weekend) * exp(x_d - var_x / 2)
    x_d         = day_ar1 * x_{d-1} + day_sd * N(0, 1)          (day-to-day variation, AR(1) in logs)
    z           = AR(1) over consecutive hours with coefficient hour_ar1, unit variance
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
from pathlib import Path

import numpy as np

from common.ev_world.config import PriceConfig
from common.ev_world.daily_prices import DailyPrices
from common.ev_world.prices import load_prices


def calibrate(prices: DailyPrices, first: dt.date, last: dt.date) -> dict[str, object]:
    """Hour-of-day profile, spread and day-to-day variation of the days first..last (inclusive)."""
    i0, i1 = prices.day_index(first), prices.day_index(last) + 1
    p = prices.usd_per_mwh[i0:i1]
    dates = prices.dates[i0:i1]
    level = p.mean(axis=1)
    if (level <= 0).any():
        raise ValueError("a day with a non-positive mean price cannot be calibrated in logs")
    month = np.array([d.month for d in dates])
    weekend = np.array([d.weekday() >= 5 for d in dates])
    month_mean = np.array([level[(month == m) & ~weekend].mean() for m in range(1, 13)])
    weekend_factor = float((level[weekend] / month_mean[month[weekend] - 1]).mean())
    base = month_mean[month - 1] * np.where(weekend, weekend_factor, 1.0)
    x = np.log(level / base)
    x = x - x.mean()
    day_ar1 = float(np.corrcoef(x[:-1], x[1:])[0, 1])
    day_sd = float(np.std(x[1:] - day_ar1 * x[:-1]))
    rel = p / level[:, None]
    shape = rel.mean(axis=0)
    resid = rel / shape[None, :] - 1.0
    hour_sd = resid.std(axis=0)
    z = (resid / hour_sd[None, :]).reshape(-1)
    hour_ar1 = float(np.corrcoef(z[:-1], z[1:])[0, 1])
    return {
        "window": [first.isoformat(), last.isoformat()],
        "source": prices.report.source,
        "month_mean_usd_per_mwh": [round(float(v), 4) for v in month_mean],
        "weekend_factor": round(weekend_factor, 6),
        "day_ar1": round(day_ar1, 6),
        "day_sd": round(day_sd, 6),
        "shape": [round(float(v), 6) for v in shape],
        "hour_sd": [round(float(v), 6) for v in hour_sd],
        "hour_ar1": round(hour_ar1, 6),
        "mean_usd_per_mwh": round(float(p.mean()), 4),
        "sd_usd_per_mwh": round(float(p.std()), 4),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m common.ev_world.calibrate_prices", description=__doc__.split("\n")[0])
    ap.add_argument("--price-dir", "--data-dir", type=Path, default=None,
                    help="folder of ISO-NE price files (a run's price-dir); default: the search a run makes")
    ap.add_argument("--first", default="2021-07-01")
    ap.add_argument("--last", default="2022-06-30")
    args = ap.parse_args(argv)
    prices = load_prices(PriceConfig(source="isone", dir=args.price_dir))
    cal = calibrate(prices, dt.date.fromisoformat(args.first), dt.date.fromisoformat(args.last))
    print(prices.report.summary())
    print("CALIBRATION = " + json.dumps(cal, indent=4))
    print(json.dumps(cal))
    return 0


if __name__ == "__main__":
    sys.exit(main())
