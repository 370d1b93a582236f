"""`fedv2g data fetch isone`: download ISO-NE's daily day-ahead hourly LMP reports (online users).

    fedv2g data fetch isone --start 2021-07-01 --end 2022-06-30 [--out DIR] [--base-url URL]

One file per operating day, <base-url>/WW_DALMP_ISO_<YYYYMMDD>.csv. ISO-NE's site answers the CSV only
within a session that has visited the report page (cookie + Referer), so the page named by --referer
is opened first. Requests are paced (--pace) and 403/429/5xx answers are retried with growing waits.
Each file is checked with the project's ISO-NE parser before it is written; by default only the C/H/T
rows and the D rows of --location-id (4000 = .H.INTERNAL_HUB) are kept (the full file is ~2.5 MB).
Existing valid files are skipped, so an interrupted run resumes; an existing file that is no valid report
(not one this command wrote: it writes a day only once it is checked) is kept and the day counted missing,
unless --overwrite. Exit code 1 when any day is missing.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import http.cookiejar
import json
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

from common.ev_world.price_files import PriceFormatError, read_price_file

DEFAULT_BASE_URL = "https://www.iso-ne.com/static-transform/csv/histRpts/da-lmp"
DEFAULT_REFERER = "https://www.iso-ne.com/isoexpress/web/reports/pricing/-/tree/lmps-da-hourly"
USER_AGENT = "fedv2g-data-fetch/0.1 (+https://github.com/; research use)"


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    data = subparsers.add_parser("data", help="price data: download")
    sub = data.add_subparsers(dest="data_command", required=True, metavar="ACTION")
    fetch = sub.add_parser("fetch", help="download price files")
    fetch.add_argument("market", choices=["isone"], help="which market's files")
    fetch.add_argument("--start", required=True, type=dt.date.fromisoformat, help="first day, YYYY-MM-DD")
    fetch.add_argument("--end", required=True, type=dt.date.fromisoformat, help="last day, YYYY-MM-DD")
    fetch.add_argument("--out", type=Path, default=Path.home() / ".cache" / "fedv2g" / "isone",
                       help="folder for the files (default ~/.cache/fedv2g/isone); runs read them with "
                       "FEDV2G_PRICE_DIR or price-dir set to it")
    fetch.add_argument("--base-url", default=DEFAULT_BASE_URL, help="URL folder of WW_DALMP_ISO_*.csv")
    fetch.add_argument("--referer", default=DEFAULT_REFERER,
                       help="page opened first for the session cookie and sent as Referer ('' = none)")
    fetch.add_argument("--location-id", default="4000", help="Location ID to keep, or 'all' for whole files")
    fetch.add_argument("--pace", type=float, default=10.0, help="seconds between requests (default 10)")
    fetch.add_argument("--retries", type=int, default=4, help="tries per day on 403/429/5xx/network errors")
    fetch.add_argument("--backoff", type=float, default=20.0, help="first retry wait in s (doubles)")
    fetch.add_argument("--timeout", type=float, default=120.0, help="seconds per request")
    fetch.add_argument("--overwrite", action="store_true",
                       help="replace an existing file of a day that is no valid report (kept otherwise)")
    fetch.set_defaults(func=run_fetch)


def _days(start: dt.date, end: dt.date) -> list[dt.date]:
    if end < start:
        raise ValueError(f"--end {end} is before --start {start}")
    return [start + dt.timedelta(days=k) for k in range((end - start).days + 1)]


def _valid(path: Path, location: str) -> bool:
    try:
        read_price_file(path, "4000" if location == "all" else location)
    except (PriceFormatError, OSError, UnicodeDecodeError):
        return False
    return True


def _keep(text: str, location: str) -> str:
    """The report's C/H/T rows and the D rows of one Location ID (all rows for 'all')."""
    if location == "all":
        return text
    lines = text.splitlines()
    rows = csv.reader(lines)
    keep = [ln for ln, row in zip(lines, rows, strict=True)
            if not row or row[0].strip() != "D" or (len(row) > 3 and row[3].strip() == location)]
    return "\n".join(keep) + "\n"


def run_fetch(args: argparse.Namespace) -> int:
    days = _days(args.start, args.end)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    jar = http.cookiejar.CookieJar()
    opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(jar))
    headers = {"User-Agent": USER_AGENT}
    if args.referer:
        headers["Referer"] = args.referer
        try:
            opener.open(urllib.request.Request(args.referer, headers=headers), timeout=args.timeout).read()
        except (urllib.error.URLError, OSError) as e:
            print(f"warning: could not open the report page {args.referer}: {e}", file=sys.stderr)
    fetched, skipped, missing, kept = [], [], [], []
    first_request = True
    for day in days:
        name = f"WW_DALMP_ISO_{day:%Y%m%d}.csv"
        dest = out / name
        if dest.exists() and _valid(dest, args.location_id):
            skipped.append(day)
            continue
        if dest.exists() and not args.overwrite:
            kept.append(day)
            missing.append(day)
            print(f"{day}: {dest} exists and is no ISO-NE day-ahead LMP report with location {args.location_id}: "
                  "kept (--overwrite replaces it)", file=sys.stderr)
            continue
        if not first_request:
            time.sleep(args.pace)
        first_request = False
        text = _get(opener, f"{args.base_url.rstrip('/')}/{name}", headers, args)
        if text is None:
            missing.append(day)
            print(f"{day}: not available", file=sys.stderr)
            continue
        with tempfile.NamedTemporaryFile("w", dir=out, suffix=".part", delete=False, encoding="utf-8") as f:
            f.write(_keep(text, args.location_id))
            tmp = Path(f.name)
        if not _valid(tmp, args.location_id):
            tmp.unlink()
            missing.append(day)
            print(f"{day}: the server's file is not an ISO-NE day-ahead LMP report with location "
                  f"{args.location_id}", file=sys.stderr)
            continue
        tmp.replace(dest)
        fetched.append(day)
    summary = {"out": str(out), "days": len(days), "fetched": len(fetched), "skipped_existing": len(skipped),
               "missing": [d.isoformat() for d in missing], "kept_invalid": [d.isoformat() for d in kept]}
    print(json.dumps(summary))
    return 1 if missing else 0


def _get(opener: urllib.request.OpenerDirector, url: str, headers: dict[str, str],
         args: argparse.Namespace) -> str | None:
    """Body of url, or None when the server says it has no such file (404) or keeps refusing."""
    wait = args.backoff
    for attempt in range(max(1, args.retries)):
        try:
            with opener.open(urllib.request.Request(url, headers=headers), timeout=args.timeout) as r:
                return r.read().decode("utf-8-sig")
        except urllib.error.HTTPError as e:
            if e.code == 404:
                return None
            if e.code not in (403, 429) and e.code < 500:
                print(f"{url}: HTTP {e.code}", file=sys.stderr)
                return None
            print(f"{url}: HTTP {e.code}, retry {attempt + 1} in {wait:.0f} s", file=sys.stderr)
        except (urllib.error.URLError, OSError) as e:
            print(f"{url}: {e}, retry {attempt + 1} in {wait:.0f} s", file=sys.stderr)
        time.sleep(wait)
        wait *= 2
    return None
