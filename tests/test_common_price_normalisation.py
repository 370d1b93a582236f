"""PriceConfig.normalisation: the fixed 100 $/MWh scale and the z-score over the centre's own span."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest
from repo_paths import REPO

from common.ev_world.config import PriceConfig
from common.ev_world.daily_prices import DailyPrices, PriceReport, load_price_files
from common.ev_world.price_files import price_files_in
from common.ev_world.price_scale import MIN_STD_USD_PER_MWH, price_centre, price_scale, station_price_table
from common.ev_world.shipped_prices import PACKAGED_FOLDER

PACKAGED_DIR = REPO / PACKAGED_FOLDER  # the trimmed EIA file shipped with the project
CLEAN = {"station_noise_usd_per_mwh": 0.0, "station_offset_max_h": 0}  # the hub price at every station


@pytest.fixture(scope="module")
def real():
    return load_price_files(price_files_in(PACKAGED_DIR), source=str(PACKAGED_DIR))


def _own_prices(prices, cfg, start, n_slots=24):
    """xi of the episode's own slots (not its history) at station 0."""
    table, _ = station_price_table(prices, start, n_slots, 1, cfg, np.random.default_rng(0))
    return table[0, cfg.history_hours - 1:]


def _days(first: dt.date, last: dt.date) -> list[dt.date]:
    return [first + dt.timedelta(days=k) for k in range((last - first).days + 1)]


def test_window_zscore_gives_the_window_mean_0_and_std_1(real):
    cfg = PriceConfig(centre="window-mean", normalisation="z-score", **CLEAN)
    days = _days(dt.date.fromisoformat(cfg.first_day), dt.date.fromisoformat(cfg.last_day))
    xi = np.concatenate([_own_prices(real, cfg, d) for d in days])
    assert xi.size == 24 * 365
    assert abs(xi.mean()) < 1e-9 and xi.std() == pytest.approx(1.0, abs=1e-9)
    # the scale is one constant, the window's std, and 'none' divides by it too (without a centre)
    window = real.usd_per_mwh[real.day_index(days[0]):real.day_index(days[-1]) + 1]
    np.testing.assert_allclose(price_scale(real, cfg), window.std())
    raw = np.concatenate([_own_prices(real, cfg.model_copy(update={"centre": "none"}), d) for d in days])
    np.testing.assert_allclose(raw, window.reshape(-1) / window.std())


def test_rolling_zscore_is_the_last_24_hours_by_hand_and_causal(real):
    cfg = PriceConfig(centre="rolling-24h", normalisation="z-score", **CLEAN)
    flat = real.flat()
    day = dt.date(2022, 1, 12)
    xi = _own_prices(real, cfg, day)
    h0 = real.day_index(day) * 24
    for t in (0, 7, 18, 23):
        last24 = flat[h0 + t - 23:h0 + t + 1]
        assert xi[t] == pytest.approx((flat[h0 + t] - last24.mean()) / last24.std(), rel=1e-9)
    # the scale has price_centre's shape; fewer hours at the series' start (one hour: std 0, floored)
    scale = price_scale(real, cfg)
    assert scale.shape == price_centre(real, cfg).shape == flat.shape
    assert scale[0] == MIN_STD_USD_PER_MWH and scale[5] == pytest.approx(flat[:6].std())
    # causal: changing later prices leaves every earlier hour's xi alone
    later = real.usd_per_mwh.copy()
    later[real.day_index(day) + 1:] *= 3.0
    other = DailyPrices(real.first_date, later, real.report)
    np.testing.assert_array_equal(_own_prices(other, cfg, day), xi)
    # daily-mean: the price's own day
    daily = PriceConfig(centre="daily-mean", normalisation="z-score", **CLEAN)
    own = real.usd_per_mwh[real.day_index(day)]
    np.testing.assert_allclose(_own_prices(real, daily, day), (own - own.mean()) / own.std())


def test_station_noise_is_divided_by_the_same_hourly_scale(real):
    cfg = PriceConfig(centre="rolling-24h", normalisation="z-score", station_offset_max_h=0)
    day = dt.date(2022, 1, 12)
    table, _ = station_price_table(real, day, 24, 5, cfg, np.random.default_rng(3))
    h = real.day_index(day) * 24 - cfg.history_hours + 1 + np.arange(table.shape[1])
    scale = price_scale(real, cfg)[h]
    noise = table * scale - (real.flat() - price_centre(real, cfg))[h]
    assert np.abs(noise).max() <= 10.0 + 1e-9 and np.abs(noise).max() > 5.0


def test_flat_day_std_is_floored():
    n_days = 6
    usd = np.tile(30.0 + np.arange(24.0), (n_days, 1))  # a varying day ...
    usd[3] = 42.0  # ... a flat day ...
    usd[4] = 42.0 + 0.01 * np.arange(24.0)  # ... and a nearly flat one
    report = PriceReport(source="test", files=(), synthetic=True)
    prices = DailyPrices(dt.date(2021, 7, 1), usd, report)
    kw = {"first_day": "2021-07-01", "last_day": "2021-07-06", "history_hours": 24, **CLEAN}
    cfg = PriceConfig(centre="daily-mean", normalisation="z-score", **kw)
    scale = price_scale(prices, cfg).reshape(n_days, 24)
    np.testing.assert_array_equal(scale[3:5], MIN_STD_USD_PER_MWH)
    np.testing.assert_allclose(scale[0], np.arange(24.0).std())
    with np.errstate(all="raise"):
        xi = _own_prices(prices, cfg, dt.date(2021, 7, 4))
        np.testing.assert_array_equal(xi, 0.0)  # the flat day: (42 - 42) / 1
        xi = _own_prices(prices, cfg, dt.date(2021, 7, 5))
        np.testing.assert_allclose(xi, 0.01 * (np.arange(24.0) - 11.5))  # cents, not +-1.7 std
        # rolling: 24 flat hours have std 0 too
        rolling = cfg.model_copy(update={"centre": "rolling-24h"})
        assert price_scale(prices, rolling)[4 * 24 - 1] == MIN_STD_USD_PER_MWH
        assert np.all(np.isfinite(_own_prices(prices, rolling, dt.date(2021, 7, 5))))


@pytest.mark.parametrize("centre", ["none", "window-mean", "daily-mean", "rolling-24h"])
def test_fixed_scale_is_unchanged(real, centre):
    cfg = PriceConfig(centre=centre)
    assert cfg.normalisation == "fixed-scale"
    np.testing.assert_array_equal(price_scale(real, cfg), cfg.price_scale_usd_per_mwh)
    day = dt.date(2021, 9, 8)
    table, off = station_price_table(real, day, 24, 7, cfg, np.random.default_rng(11))
    # the arithmetic the table has always had: (price - centre + noise) / 100, bit for bit
    rng = np.random.default_rng(11)
    k, width = cfg.station_offset_max_h, cfg.history_hours + 23
    offsets = rng.integers(-k, k + 1, size=7)
    cols = real.day_index(day) * 24 - cfg.history_hours + 1 + offsets[:, None] + np.arange(width)[None, :]
    noise = rng.uniform(-10.0, 10.0, size=cols.shape)
    want = ((real.flat() - price_centre(real, cfg))[cols] + noise) / 100.0
    np.testing.assert_array_equal(off, offsets)
    assert table.tobytes() == want.tobytes()
