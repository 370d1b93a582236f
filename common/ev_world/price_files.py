"""Hourly price files: the EIA's hub CSV and ISO-NE's day-ahead report, read onto one UTC hour axis.

Two file formats are read:

* EIA hub CSV (``isone_lmp_rt_hr_hubs_<year>.csv``): three title lines, then a header
  ``UTC Timestamp (Interval Ending),...,<Hub> LMP,...``. Hours are keyed on the UTC column, which has no
  DST ambiguity.
* ISO-NE's own day-ahead hourly LMP report (``WW_DALMP_ISO_<YYYYMMDD>.csv``): rows tagged
  ``C`` (comment), ``H`` (header), ``D`` (data), ``T`` (trailer); columns Date, Hour Ending, Location ID,
  Location Name, Location Type, Locational Marginal Price, Energy, Congestion, Marginal Loss Component.
  Hour Ending 01..24; the spring-forward day has no 03, the fall-back day has 02 and 02X.

common.ev_world.daily_prices lays the hours onto local days.
"""

from __future__ import annotations

import csv
import datetime as dt
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np

TZ = ZoneInfo("America/New_York")
UTC = dt.UTC
EPOCH = dt.datetime(1970, 1, 1, tzinfo=UTC)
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
class HourPrice:
    utc_hour: int  # hours since 1970-01-01T00:00Z of the interval beginning
    price: float
    where: str  # "file:line"




def _utc_hour(t: dt.datetime) -> int:
    return int((t - EPOCH).total_seconds()) // 3600


def _parse_eia(path: Path, lines: list[str], location: str) -> list[HourPrice]:
    hub = EIA_HUB_NAMES.get(location, location)
    header_at = next((i for i, ln in enumerate(lines[:20]) if ln.startswith(EIA_TIME_COLUMN)), None)
    if header_at is None:
        raise PriceFormatError(f"{path}:1: EIA hub file without a '{EIA_TIME_COLUMN}' header line")
    cols = next(csv.reader([lines[header_at]]))
    col = f"{hub} LMP"
    if col not in cols:
        raise PriceFormatError(f"{path}:{header_at + 1}: no column {col!r} (location {location!r}); has {cols}")
    j = cols.index(col)
    out: list[HourPrice] = []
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
        out.append(HourPrice(_utc_hour(end) - 1, price, where))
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


def _parse_isone(path: Path, lines: list[str], location: str) -> list[HourPrice]:
    out: list[HourPrice] = []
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
        out.append(HourPrice(_isone_hour_to_utc(date, row[2], where), price, where))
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


def read_price_file(path: str | Path, location: str = "4000") -> list[HourPrice]:
    """Hourly prices of one file, either format, keyed on the UTC hour."""
    path = Path(path)
    lines = path.read_text(encoding="utf-8-sig").splitlines()
    fmt = detect_format(path, lines)
    hours = _parse_eia(path, lines, location) if fmt == "eia" else _parse_isone(path, lines, location)
    if not hours:
        raise PriceFormatError(f"{path}:1: no price rows for location {location!r}")
    return hours


def price_files_in(folder: str | Path) -> list[Path]:
    folder = Path(folder)
    return sorted(p for p in folder.iterdir() if p.suffix.lower() == ".csv" and p.is_file())
