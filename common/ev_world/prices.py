"""The EV world's prices (§IV.A): the shipped ISO-NE file, a folder the user names, or the labelled
synthetic year (common.ev_world.price_synth), checked to cover the configured window.

Where each step lives: reading price files (common.ev_world.price_files), local days and DST
(common.ev_world.daily_prices), the weekday split (common.ev_world.day_split), normalisation and each
station's prices (common.ev_world.price_scale).
"""

from __future__ import annotations

import datetime as dt
import importlib.metadata
import json
import os
import urllib.parse
from pathlib import Path

from common.ev_world.config import PriceConfig
from common.ev_world.daily_prices import DailyPrices, load_price_files
from common.ev_world.day_split import after_days, margin_days
from common.ev_world.price_files import PriceFormatError, price_files_in
from common.ev_world.shipped_prices import LOADED_TREE, PACKAGED_FOLDER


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
        if (root / "common" / "ev_world" / "prices.py").is_file() and (root / "pyproject.toml").is_file():
            return root
    return LOADED_TREE


def packaged_price_dir() -> Path:
    """The folder of the price file shipped with the project (python -m common.ev_world.trim_prices made it).

    Looked up in the installed project's source tree first (Flower runs apps from copies that may
    lack data files), then beside this module, then in every installed fedv2g distribution.
    """
    candidates = [source_tree() / PACKAGED_FOLDER, LOADED_TREE / PACKAGED_FOLDER]
    candidates += [Path(str(d.locate_file(PACKAGED_FOLDER))) for d in importlib.metadata.distributions(name="fedv2g")]
    for folder in candidates:
        if folder.is_dir() and price_files_in(folder):
            return folder
    raise FileNotFoundError(f"the packaged ISO-NE price file is missing (looked in {[str(c) for c in candidates]}); "
                            "reinstall fedv2g or set price-dir")


def default_price_dirs() -> list[Path]:
    """Folders searched for price files when PriceConfig.dir is None, in order."""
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
        dirs = [cfg.dir] if cfg.dir is not None else default_price_dirs()
        for d in dirs:
            if d.is_dir() and price_files_in(d):
                prices = load_price_files(price_files_in(d), cfg.location, cfg.max_fill_gap_hours, str(d))
                check_coverage(prices, cfg, episode_days)
                return prices
        raise FileNotFoundError(f"no ISO-NE price files (*.csv) in {[str(d) for d in dirs]}")
    from common.ev_world.price_synth import synthetic_prices

    return synthetic_prices(
        dt.date.fromisoformat(cfg.first_day), dt.date.fromisoformat(cfg.last_day), cfg.synthetic_seed
    )


# ---------------------------------------------------------------- split and station prices -------------
