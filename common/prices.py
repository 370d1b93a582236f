"""Hourly ISO-NE prices: file loaders, DST and gap handling, weekday split, per-station prices (§IV.A).

Two file formats are read:

* EIA hub CSV (``isone_lmp_rt_hr_hubs_<year>.csv``): three title lines, then a header
  ``UTC Timestamp (Interval Ending),...,<Hub> LMP,...``. Hours are keyed on the UTC column, which has no
  DST ambiguity.
* ISO-NE's own day-ahead hourly LMP report (``WW_DALMP_ISO_<YYYYMMDD>.csv``): rows tagged
  ``C`` (comment), ``H`` (header), ``D`` (data), ``T`` (trailer); columns Date, Hour Ending, Location ID,
  Location Name, Location Type, Locational Marginal Price, Energy, Congestion, Marginal Loss Component.
  Hour Ending 01..24; the spring-forward day has no 03, the fall-back day has 02 and 02X.

Everything is first placed on a continuous UTC hour axis. Missing hours are filled by linear
interpolation in time and listed in the report (runs longer than ``max_fill_gap_hours`` are an error).
Then the series is laid onto local wall-clock days of 24 slots (drivers live by the wall clock):
the 23-hour day's absent 02:00 slot is the mean of 01:00 and 03:00, the 25-hour day's two 01:00
hours are averaged; both are listed in the report. Nothing is shifted silently.

Normalisation (used in the state and in eq. (11)): xi = (price - centre) / scale. The centre is
PriceConfig.centre (price_centre; default: the mean of the 24 hours up to the price's hour). The scale is
PriceConfig.normalisation (price_scale): 'fixed-scale' (the default), price_scale_usd_per_mwh (100 $/MWh,
one constant so that train, test and synthetic prices share one scale); 'z-score', the standard deviation
over the span the centre is the mean of, floored at MIN_STD_USD_PER_MWH.
"""

from __future__ import annotations

import csv
import datetime as dt
import importlib.metadata
import json
import os
import urllib.parse
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
from numpy.typing import NDArray

from common.ev_config import PriceConfig

TZ = ZoneInfo("America/New_York")
UTC = dt.UTC
_EPOCH = dt.datetime(1970, 1, 1, tzinfo=UTC)
EIA_TIME_COLUMN = "UTC Timestamp (Interval Ending)"
ISONE_TITLE = "Day-Ahead Energy Market Hourly LMP Report"
ISONE_HEADER = (
    "Date", "Hour Ending", "Location ID", "Location Name", "Location Type",
    "Locational Marginal Price", "Energy Component", "Congestion Component", "Marginal Loss Component",
)
# ISO-NE location ids -> the hub names used by the EIA hub files.
EIA_HUB_NAMES = {"4000": "Internal Hub"}


class PriceFormatError(ValueError):
    """A price file that cannot be read; the message names the file and the line."""


@dataclass(frozen=True)
class _Hour:
    utc_hour: int  # hours since 1970-01-01T00:00Z of the interval beginning
    price: float
    where: str  # "file:line"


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


def _utc_hour(t: dt.datetime) -> int:
    return int((t - _EPOCH).total_seconds()) // 3600


def _parse_eia(path: Path, lines: list[str], location: str) -> list[_Hour]:
    hub = EIA_HUB_NAMES.get(location, location)
    header_at = next((i for i, ln in enumerate(lines[:20]) if ln.startswith(EIA_TIME_COLUMN)), None)
    if header_at is None:
        raise PriceFormatError(f"{path}:1: EIA hub file without a '{EIA_TIME_COLUMN}' header line")
    cols = next(csv.reader([lines[header_at]]))
    col = f"{hub} LMP"
    if col not in cols:
        raise PriceFormatError(f"{path}:{header_at + 1}: no column {col!r} (location {location!r}); has {cols}")
    j = cols.index(col)
    out: list[_Hour] = []
    for n, row in enumerate(csv.reader(lines[header_at + 1:]), start=header_at + 2):
        if not row:
            continue
        where = f"{path}:{n}"
        try:
            end = dt.datetime.strptime(row[0], "%Y-%m-%d %H:%M:%S").replace(tzinfo=UTC)
            price = float(row[j])
        except (ValueError, IndexError) as e:
            raise PriceFormatError(f"{where}: cannot read time/price from {row!r}: {e}") from None
        if not np.isfinite(price):
            raise PriceFormatError(f"{where}: price {row[j]!r} is not finite")
        out.append(_Hour(_utc_hour(end) - 1, price, where))
    return out


def _isone_hour_to_utc(date: dt.date, he: str, where: str) -> int:
    label = he.strip()
    repeated = label.upper().endswith("X")
    try:
        n = int(label[:-1] if repeated else label)
    except ValueError:
        raise PriceFormatError(f"{where}: Hour Ending {he!r} is not 01..24 or 02X") from None
    if not 1 <= n <= 24 or (repeated and n != 2):
        raise PriceFormatError(f"{where}: Hour Ending {he!r} is not 01..24 or 02X")
    begin = dt.datetime(date.year, date.month, date.day, n - 1, fold=1 if repeated else 0, tzinfo=TZ)
    utc = begin.astimezone(UTC)
    back = utc.astimezone(TZ)
    if back.replace(tzinfo=None) != begin.replace(tzinfo=None, fold=0) or (repeated and back.fold != 1):
        # Spring forward: 02:00-03:00 does not exist; 02X only exists on the fall-back day.
        raise PriceFormatError(f"{where}: Hour Ending {he!r} does not exist on {date} in America/New_York")
    return _utc_hour(utc)


def _parse_isone(path: Path, lines: list[str], location: str) -> list[_Hour]:
    out: list[_Hour] = []
    header_seen = False
    for n, row in enumerate(csv.reader(lines), start=1):
        if not row:
            continue
        tag = row[0].strip().upper()
        where = f"{path}:{n}"
        if tag in ("C", "T"):
            continue
        if tag == "H":
            if not header_seen:
                if tuple(c.strip() for c in row[1:10]) != ISONE_HEADER:
                    raise PriceFormatError(f"{where}: ISO-NE header {row[1:]!r} is not {list(ISONE_HEADER)}")
                header_seen = True
            continue
        if tag != "D":
            raise PriceFormatError(f"{where}: row tag {row[0]!r} is not C, H, D or T")
        if not header_seen:
            raise PriceFormatError(f"{where}: data row before the H header row")
        if len(row) < 7:
            raise PriceFormatError(f"{where}: {len(row)} fields, expected 10")
        if location not in (row[3].strip(), row[4].strip()):
            continue
        try:
            date = dt.datetime.strptime(row[1].strip(), "%m/%d/%Y").date()
            price = float(row[6])
        except ValueError as e:
            raise PriceFormatError(f"{where}: cannot read date/price from {row!r}: {e}") from None
        if not np.isfinite(price):
            raise PriceFormatError(f"{where}: price {row[6]!r} is not finite")
        out.append(_Hour(_isone_hour_to_utc(date, row[2], where), price, where))
    if not header_seen:
        raise PriceFormatError(f"{path}:1: ISO-NE report without an H header row")
    return out


def detect_format(path: Path, lines: Sequence[str]) -> str:
    """'eia' or 'isone'; PriceFormatError naming the file and line 1 otherwise."""
    head = [ln for ln in lines[:20] if ln.strip()]
    if not head:
        raise PriceFormatError(f"{path}:1: empty price file")
    first = head[0].lstrip("\ufeff")
    if any(ln.startswith(EIA_TIME_COLUMN) for ln in head):
        return "eia"
    if first.startswith(('"C"', "C,", '"H"', "H,")):
        return "isone"
    raise PriceFormatError(
        f"{path}:1: unknown price file format (first line {first[:80]!r}); expected an EIA hub CSV with a "
        f"'{EIA_TIME_COLUMN}' header or an ISO-NE '{ISONE_TITLE}' with C/H/D/T rows"
    )


def read_price_file(path: str | Path, location: str = "4000") -> list[_Hour]:
    """Hourly prices of one file, either format, keyed on the UTC hour."""
    path = Path(path)
    lines = path.read_text(encoding="utf-8-sig").splitlines()
    fmt = detect_format(path, lines)
    hours = _parse_eia(path, lines, location) if fmt == "eia" else _parse_isone(path, lines, location)
    if not hours:
        raise PriceFormatError(f"{path}:1: no price rows for location {location!r}")
    return hours


# ---------------------------------------------------------------- assembly ------------------------------


def _merge(hours: Iterable[_Hour]) -> dict[int, _Hour]:
    seen: dict[int, _Hour] = {}
    for h in hours:
        old = seen.get(h.utc_hour)
        if old is not None and old.price != h.price:
            raise PriceFormatError(f"{h.where}: hour already given as {old.price} at {old.where}, now {h.price}")
        seen.setdefault(h.utc_hour, h)
    return seen


def _fill_gaps(seen: dict[int, _Hour], max_gap: int) -> tuple[int, NDArray[np.float64], list[int]]:
    keys = np.array(sorted(seen), dtype=np.int64)
    vals = np.array([seen[k].price for k in keys.tolist()], dtype=np.float64)
    t0, t1 = int(keys[0]), int(keys[-1])
    axis = np.arange(t0, t1 + 1, dtype=np.int64)
    missing = np.setdiff1d(axis, keys)
    if missing.size:
        runs = np.split(missing, np.flatnonzero(np.diff(missing) != 1) + 1)
        longest = max(runs, key=len)
        if len(longest) > max_gap:
            start = (_EPOCH + dt.timedelta(hours=int(longest[0]))).astimezone(TZ)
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
        loc = (_EPOCH + dt.timedelta(hours=t0 + k)).astimezone(TZ)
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
    hours: list[_Hour] = []
    for p in sorted(Path(p) for p in paths):
        hours.extend(read_price_file(p, location))
    t0, series, missing = _fill_gaps(_merge(hours), max_fill_gap_hours)
    first, table, dst, dropped = _to_wall_clock(t0, series)
    filled = tuple((_EPOCH + dt.timedelta(hours=m)).astimezone(TZ).isoformat() for m in missing)
    report = PriceReport(
        source=source or str(Path(paths[0]).parent), files=tuple(str(p) for p in sorted(map(Path, paths))),
        synthetic=False, filled_hours_local=filled, dst_days=tuple(dst), dropped_partial_days=tuple(dropped),
        last_line=max(hours, key=lambda h: h.utc_hour).where,
    )
    return DailyPrices(first, table, report)


def price_files_in(folder: str | Path) -> list[Path]:
    folder = Path(folder)
    return sorted(p for p in folder.iterdir() if p.suffix.lower() == ".csv" and p.is_file())


def source_tree() -> Path:
    """The fedv2g source tree of this environment: the editable install's folder, else this file's.

    Flower runs a ServerApp or ClientApp from its own copy of the app (under $FLWR_HOME/apps), where
    this file's path points into the copy; the installed project's folder is the same in every
    process of one environment, so `<repo>/../shared` names one folder for the grid and every EV.
    """
    # Every fedv2g metadata on the path: an app copy's sys.path may list the source tree (with its
    # build's fedv2g.egg-info) before site-packages (with the editable install's dist-info).
    dists = list(importlib.metadata.distributions(name="fedv2g"))
    for dist in dists:
        try:
            info = json.loads(dist.read_text("direct_url.json") or "{}")
        except json.JSONDecodeError:
            continue
        url = urllib.parse.urlparse(str(info.get("url", "")))
        if info.get("dir_info", {}).get("editable") and url.scheme == "file":
            return Path(urllib.parse.unquote(url.path))
    for dist in dists:  # an egg-info sits in the tree it was built from
        root = Path(str(dist.locate_file("")))
        if (root / "common" / "prices.py").is_file() and (root / "pyproject.toml").is_file():
            return root
    return Path(__file__).resolve().parents[1]


PACKAGED_FOLDER = Path("common") / "data" / "isone"  # the trimmed EIA file shipped with the project


def packaged_price_dir() -> Path:
    """The folder of the price file shipped with the project (python -m common.trim_prices made it).

    Looked up in the installed project's source tree first (Flower runs apps from copies that may
    lack data files), then beside this module, then in every installed fedv2g distribution.
    """
    candidates = [source_tree() / PACKAGED_FOLDER, Path(__file__).resolve().parent / "data" / "isone"]
    candidates += [Path(str(d.locate_file(PACKAGED_FOLDER))) for d in importlib.metadata.distributions(name="fedv2g")]
    for folder in candidates:
        if folder.is_dir() and price_files_in(folder):
            return folder
    raise FileNotFoundError(f"the packaged ISO-NE price file is missing (looked in {[str(c) for c in candidates]}); "
                            "reinstall fedv2g or set prices.data_dir")


def default_price_dirs() -> list[Path]:
    """Folders searched for price files when PriceConfig.data_dir is None, in order."""
    out: list[Path] = []
    if os.environ.get("FEDV2G_PRICE_DIR"):
        out.append(Path(os.environ["FEDV2G_PRICE_DIR"]))
    out.append(packaged_price_dir())
    return out


def check_coverage(prices: DailyPrices, cfg: PriceConfig, episode_days: int) -> None:
    """PriceFormatError naming the last file and line read when the prices do not cover the window.

    The window needs `margin_days` of history before prices.first_day and room for the longest episode
    and the stations' offsets after prices.last_day (a truncated file ends early).
    """
    first, last = dt.date.fromisoformat(cfg.first_day), dt.date.fromisoformat(cfg.last_day)
    need_from = first - dt.timedelta(days=margin_days(cfg))
    need_to = last + dt.timedelta(days=after_days(cfg, episode_days) - 1)
    have_from, have_to = prices.first_date, prices.dates[-1]
    if have_from <= need_from and have_to >= need_to:
        return
    where = prices.report.last_line or (prices.report.files[-1] if prices.report.files else prices.report.source)
    raise PriceFormatError(
        f"{where}: prices cover {have_from} .. {have_to}, the window {first} .. {last} needs {need_from} .. "
        f"{need_to} (history and station offsets before it, a {episode_days}-day episode after it): "
        "a truncated or incomplete price file?")


def load_prices(cfg: PriceConfig, episode_days: int = 5) -> DailyPrices:
    """Prices for the environments as configured: real files (checked to cover the window), or the
    labelled synthetic year."""
    if cfg.source != "synthetic":
        dirs = [cfg.data_dir] if cfg.data_dir is not None else default_price_dirs()
        for d in dirs:
            if d.is_dir() and price_files_in(d):
                prices = load_price_files(price_files_in(d), cfg.location, cfg.max_fill_gap_hours, str(d))
                check_coverage(prices, cfg, episode_days)
                return prices
        raise FileNotFoundError(f"no ISO-NE price files (*.csv) in {[str(d) for d in dirs]}")
    from common.price_synth import synthetic_prices

    return synthetic_prices(
        dt.date.fromisoformat(cfg.first_day), dt.date.fromisoformat(cfg.last_day), cfg.synthetic_seed
    )


# ---------------------------------------------------------------- split and station prices -------------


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
