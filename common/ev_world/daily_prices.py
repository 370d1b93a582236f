"""Prices on local wall-clock days (§IV.A): hours merged, gaps filled, DST days laid onto 24 slots.

Everything is first placed on a continuous UTC hour axis (common.ev_world.price_files). Missing hours are
filled by linear interpolation in time and listed in the report (runs longer than ``max_fill_gap_hours``
are an error). Then the series is laid onto local wall-clock days of 24 slots (drivers live by the wall
clock): the 23-hour day's absent 02:00 slot is the mean of 01:00 and 03:00, the 25-hour day's two 01:00
hours are averaged; both are listed in the report. Nothing is shifted silently.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from common.ev_world.price_files import EPOCH, TZ, UTC, HourPrice, PriceFormatError, read_price_file


@dataclass(frozen=True)
class DSTDay:
    """A local day that is not 24 hours long and what was done with it."""

    date: dt.date
    hours: int
    action: str


@dataclass(frozen=True)
class PriceReport:
    """What the loader found and did: every filled hour and every DST day is listed."""

    source: str
    files: tuple[str, ...]
    synthetic: bool
    filled_hours_local: tuple[str, ...] = ()
    dst_days: tuple[DSTDay, ...] = ()
    dropped_partial_days: tuple[dt.date, ...] = ()
    last_line: str = ""  # "file:line" of the latest hour read (named when the prices end too early)

    def summary(self) -> str:
        kind = "SYNTHETIC prices" if self.synthetic else "real prices"
        return (
            f"{kind} from {self.source}: {len(self.files)} file(s), {len(self.filled_hours_local)} missing "
            f"hour(s) filled by linear interpolation, {len(self.dst_days)} DST day(s) "
            f"({', '.join(f'{d.date} {d.hours}h' for d in self.dst_days)}), "
            f"{len(self.dropped_partial_days)} partial edge day(s) dropped"
        )


@dataclass(frozen=True)
class DailyPrices:
    """Consecutive local calendar days of 24 wall-clock hourly prices in $/MWh."""

    first_date: dt.date
    usd_per_mwh: NDArray[np.float64]  # (n_days, 24)
    report: PriceReport = field(repr=False)

    @property
    def n_days(self) -> int:
        return int(self.usd_per_mwh.shape[0])

    @property
    def dates(self) -> list[dt.date]:
        return [self.first_date + dt.timedelta(days=k) for k in range(self.n_days)]

    def day_index(self, date: dt.date) -> int:
        k = (date - self.first_date).days
        if not 0 <= k < self.n_days:
            raise KeyError(f"{date} is outside the price data ({self.first_date} .. {self.dates[-1]})")
        return k

    def flat(self) -> NDArray[np.float64]:
        """The wall-clock hourly series, hour 0 = 00:00 of first_date."""
        return self.usd_per_mwh.reshape(-1)


# ---------------------------------------------------------------- parsing -------------------------------


# ---------------------------------------------------------------- assembly ------------------------------


def _merge(hours: Iterable[HourPrice]) -> dict[int, HourPrice]:
    seen: dict[int, HourPrice] = {}
    for h in hours:
        old = seen.get(h.utc_hour)
        if old is not None and old.price != h.price:
            raise PriceFormatError(f"{h.where}: hour already given as {old.price} at {old.where}, now {h.price}")
        seen.setdefault(h.utc_hour, h)
    return seen


def _fill_gaps(seen: dict[int, HourPrice], max_gap: int) -> tuple[int, NDArray[np.float64], list[int]]:
    keys = np.array(sorted(seen), dtype=np.int64)
    vals = np.array([seen[k].price for k in keys.tolist()], dtype=np.float64)
    t0, t1 = int(keys[0]), int(keys[-1])
    axis = np.arange(t0, t1 + 1, dtype=np.int64)
    missing = np.setdiff1d(axis, keys)
    if missing.size:
        runs = np.split(missing, np.flatnonzero(np.diff(missing) != 1) + 1)
        longest = max(runs, key=len)
        if len(longest) > max_gap:
            start = (EPOCH + dt.timedelta(hours=int(longest[0]))).astimezone(TZ)
            raise PriceFormatError(
                f"{len(longest)} consecutive missing hours from {start.isoformat()} "
                f"(max_fill_gap_hours = {max_gap}); prev value at {seen[int(longest[0]) - 1].where}"
            )
    return t0, np.interp(axis, keys, vals), missing.tolist()


def hours_in_local_day(d: dt.date) -> int:
    """23, 24 or 25: the length of a local America/New_York day."""
    a = dt.datetime(d.year, d.month, d.day, tzinfo=TZ)
    n = d + dt.timedelta(days=1)
    b = dt.datetime(n.year, n.month, n.day, tzinfo=TZ)
    return int((b.astimezone(UTC) - a.astimezone(UTC)).total_seconds()) // 3600


def _to_wall_clock(t0: int, series: NDArray[np.float64]) -> tuple[dt.date, NDArray[np.float64],
                                                                  list[DSTDay], list[dt.date]]:
    sums: dict[dt.date, NDArray[np.float64]] = {}
    counts: dict[dt.date, NDArray[np.int64]] = {}
    for k, v in enumerate(series.tolist()):
        loc = (EPOCH + dt.timedelta(hours=t0 + k)).astimezone(TZ)
        d = loc.date()
        if d not in sums:
            sums[d], counts[d] = np.zeros(24), np.zeros(24, dtype=np.int64)
        sums[d][loc.hour] += v
        counts[d][loc.hour] += 1
    dates = sorted(sums)
    dst: list[DSTDay] = []
    dropped: list[dt.date] = []
    kept: list[NDArray[np.float64]] = []
    for i, d in enumerate(dates):
        c, s = counts[d], sums[d]
        n_hours = int(c.sum())
        if n_hours != hours_in_local_day(d):
            if i in (0, len(dates) - 1):  # the files start or end inside this day
                dropped.append(d)
                continue
            raise PriceFormatError(f"local day {d} has {n_hours} hours, expected {hours_in_local_day(d)}")
        row = np.divide(s, np.maximum(c, 1))
        if n_hours == 25:
            h = int(np.flatnonzero(c == 2)[0])
            dst.append(DSTDay(d, 25, f"the two {h:02d}:00 hours averaged into one slot"))
        elif n_hours == 23:
            h = int(np.flatnonzero(c == 0)[0])
            row[h] = 0.5 * (row[h - 1] + row[h + 1])
            dst.append(DSTDay(d, 23, f"absent {h:02d}:00 slot = mean of {h - 1:02d}:00 and {h + 1:02d}:00"))
        kept.append(row)
    first = next(d for d in dates if d not in dropped)
    return first, np.vstack(kept), dst, dropped


def load_price_files(paths: Sequence[str | Path], location: str = "4000", max_fill_gap_hours: int = 12,
                     source: str | None = None) -> DailyPrices:
    """Read price files (either format, mixed), merge, fill gaps, lay onto wall-clock days."""
    if not paths:
        raise FileNotFoundError("no price files given")
    hours: list[HourPrice] = []
    for p in sorted(Path(p) for p in paths):
        hours.extend(read_price_file(p, location))
    t0, series, missing = _fill_gaps(_merge(hours), max_fill_gap_hours)
    first, table, dst, dropped = _to_wall_clock(t0, series)
    filled = tuple((EPOCH + dt.timedelta(hours=m)).astimezone(TZ).isoformat() for m in missing)
    report = PriceReport(
        source=source or str(Path(paths[0]).parent), files=tuple(str(p) for p in sorted(map(Path, paths))),
        synthetic=False, filled_hours_local=filled, dst_days=tuple(dst), dropped_partial_days=tuple(dropped),
        last_line=max(hours, key=lambda h: h.utc_hour).where,
    )
    return DailyPrices(first, table, report)
