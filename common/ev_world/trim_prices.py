"""Make the project's packaged price file from the EIA's ISO-NE hub files.

    python -m common.ev_world.trim_prices --src ../shared/data/isone [--out DIR]

The EIA publishes ISO-NE's hourly real-time hub LMPs as one CSV per year (public data, "Source: EIA
collected from ISONE"). The runs need only the Internal Hub's prices of the study window (Jul 2021 -
Jun 2022, paper §IV.A) with room around it: the 48 h price history and the stations' +-4 h offsets
before the first day, the offsets and the five-weekday trip after the last. This keeps those local
days, whole, and only the columns a reader needs, in the EIA's own format, so the one parser in
common.ev_world.prices reads the packaged file, the EIA's files and ISO-NE's day-ahead files alike.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import sys
from pathlib import Path

from common.ev_world.price_files import EIA_TIME_COLUMN, price_files_in
from common.ev_world.shipped_prices import LOADED_TREE, PACKAGED_FOLDER

FIRST_LOCAL_DAY = dt.date(2021, 6, 27)  # 2021-07-01 minus the 48 h history and the 4 h offset, with a spare day
LAST_LOCAL_DAY = dt.date(2022, 7, 10)  # 2022-06-30 plus a five-weekday trip and the 4 h offset, with spare days
KEPT_COLUMNS = (EIA_TIME_COLUMN, "Local Timestamp Eastern Time (Interval Beginning)", "Internal Hub LMP")
OUT_NAME = f"isone_internal_hub_rt_{FIRST_LOCAL_DAY}_{LAST_LOCAL_DAY}.csv"


def trim(src_files: list[Path], out_file: Path, first: dt.date = FIRST_LOCAL_DAY,
         last: dt.date = LAST_LOCAL_DAY) -> int:
    """Write the kept rows of `src_files` (EIA hub CSVs) to `out_file`; returns the number of hours."""
    rows: list[list[str]] = []
    for path in sorted(src_files):
        lines = path.read_text(encoding="utf-8-sig").splitlines()
        at = next((i for i, ln in enumerate(lines[:20]) if ln.startswith(EIA_TIME_COLUMN)), None)
        if at is None:
            raise ValueError(f"{path}:1: not an EIA hub file (no '{EIA_TIME_COLUMN}' header)")
        header = next(csv.reader([lines[at]]))
        missing = [c for c in (*KEPT_COLUMNS, "Local Date") if c not in header]
        if missing:
            raise ValueError(f"{path}:{at + 1}: missing columns {missing}")
        cols = [header.index(c) for c in KEPT_COLUMNS]
        day_col = header.index("Local Date")
        for row in csv.reader(lines[at + 1:]):
            if row and first <= dt.date.fromisoformat(row[day_col]) <= last:
                rows.append([row[j] for j in cols])
    rows.sort(key=lambda r: r[0])
    out_file.parent.mkdir(parents=True, exist_ok=True)
    with out_file.open("w", newline="") as f:
        f.write("ISONE Hourly Real-Time Locational Marginal Prices ($/megawatt) for Hubs: Internal Hub, "
                f"local days {first} to {last}\n")
        f.write("Hourly real-time locational marginal prices for ISO-NE\n")
        f.write("Source: EIA collected from ISONE (trimmed by python -m common.ev_world.trim_prices)\n")
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(KEPT_COLUMNS)
        writer.writerows(rows)
    return len(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m common.ev_world.trim_prices", description=__doc__.splitlines()[0])
    p.add_argument("--src", type=Path, required=True, help="folder of the EIA's isone_lmp_rt_hr_hubs_<year>.csv")
    p.add_argument("--out", type=Path, default=LOADED_TREE / PACKAGED_FOLDER,
                   help="output folder (default: the shipped one, %(default)s)")
    args = p.parse_args(argv)
    files = price_files_in(args.src)
    if not files:
        print(f"trim_prices: no CSV files in {args.src}", file=sys.stderr)
        return 2
    n = trim(files, args.out / OUT_NAME)
    print(f"{args.out / OUT_NAME}: {n} hours")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
