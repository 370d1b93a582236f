"""Price loaders: real ISO-NE files (weekdays, DST, missing hours), ISO-NE's own format, bad files."""

from __future__ import annotations

import dataclasses
import datetime as dt
import fnmatch
import os
import tomllib
from pathlib import Path

import numpy as np
import pytest
from repo_paths import REPO

from common.ev_world.calibrate_prices import calibrate
from common.ev_world.config import PriceConfig
from common.ev_world.daily_prices import load_price_files
from common.ev_world.day_split import split_weekdays
from common.ev_world.price_files import PriceFormatError, price_files_in
from common.ev_world.price_scale import station_price_table
from common.ev_world.price_synth import CALIBRATION
from common.ev_world.prices import load_prices
from common.ev_world.shipped_prices import PACKAGED_FOLDER

PACKAGED_DIR = REPO / PACKAGED_FOLDER  # the trimmed EIA file shipped with the project
EIA_DIR = Path(os.environ.get("FEDV2G_SHARED", REPO.parent / "shared")) / "data" / "isone"  # the EIA's own files

HEADER = ('"H","Date","Hour Ending","Location ID","Location Name","Location Type","Locational Marginal Price",'
          '"Energy Component","Congestion Component","Marginal Loss Component"\n'
          '"H","Date","HE","String","String","String","Number","Number","Number","Number"\n')


def write_isone(path: Path, days: list[tuple[str, list[str]]], price=lambda d, k: 20.0 + k) -> Path:
    """An ISO-NE day-ahead report: per day (MM/DD/YYYY, hour labels); hub prices price(day_no, k)."""
    out = ['"C","Day-Ahead Energy Market Hourly LMP Report"\n', '"C","Report for: test"\n', HEADER]
    for n, (date, labels) in enumerate(days):
        for k, he in enumerate(labels):
            p = price(n, k)
            out.append(f'"D","{date}","{he}","321","UN.DECOY13.8","NETWORK NODE",{p + 1000},0,0,0\n')
            out.append(f'"D","{date}","{he}","4000",".H.INTERNAL_HUB","HUB",{p},{p},0.00,0.00\n')
    out.append(f'"T","Total number of rows: {len(out)}"\n')
    path.write_text("".join(out))
    return path


H24 = [f"{h:02d}" for h in range(1, 25)]
SPRING = ["01", "02"] + [f"{h:02d}" for h in range(4, 25)]
FALL = ["01", "02", "02X"] + [f"{h:02d}" for h in range(3, 25)]


@pytest.fixture(scope="module")
def real():
    return load_price_files(price_files_in(PACKAGED_DIR), source=str(PACKAGED_DIR))


# ------------------------------------------------------------------ real EIA hub files


def test_real_weekdays_split_100_test_rest_train(real):
    cfg = PriceConfig(test_days="random")
    s = split_weekdays(real, cfg)
    assert len(s.train) + len(s.test) == 261 and len(s.test) == 100 and not s.excluded
    assert not set(s.train) & set(s.test)
    assert all(d.weekday() < 5 for d in s.train + s.test)
    assert min(s.train + s.test) == dt.date(2021, 7, 1) and max(s.train + s.test) == dt.date(2022, 6, 30)
    assert split_weekdays(real, cfg).test == s.test  # seeded
    assert split_weekdays(real, cfg.model_copy(update={"split_seed": 5})).test != s.test


def test_real_chronological_split_tests_the_first_100_weekdays(real):
    s = split_weekdays(real, PriceConfig())  # the default: test_days = "chronological"
    weekdays = sorted(s.train + s.test)
    assert s.test == tuple(weekdays[:100]) and s.train == tuple(weekdays[100:])
    assert s.test[0] == dt.date(2021, 7, 1) and s.test[-1] == dt.date(2021, 11, 17)


def test_real_dst_days_reported_and_resolved(real):
    rep = real.report
    assert [(d.date, d.hours) for d in rep.dst_days] == [(dt.date(2021, 11, 7), 25), (dt.date(2022, 3, 13), 23)]
    # 2021-11-07: 01:00 EDT 50.68 and 01:00 EST 50.63 share wall slot 1; 02:00 EST is 55.09.
    day = real.usd_per_mwh[real.day_index(dt.date(2021, 11, 7))]
    assert day[0] == 51.09 and day[1] == pytest.approx((50.68 + 50.63) / 2) and day[2] == 55.09


def test_real_missing_hours_filled_and_listed(real):
    filled = real.report.filled_hours_local
    assert len(filled) == 95
    window = [h for h in filled if "2021-07-01" <= h[:10] <= "2022-06-30"]
    assert len(window) == 90
    assert filled[0] == "2021-12-03T05:00:00-05:00"
    # 04:00 34.15 and 06:00 39.86 around the missing 05:00 hour of 2021-12-03
    assert real.usd_per_mwh[real.day_index(dt.date(2021, 12, 3)), 5] == pytest.approx((34.15 + 39.86) / 2)
    assert np.isfinite(real.usd_per_mwh).all() and real.usd_per_mwh.shape == (379, 24)
    assert real.first_date == dt.date(2021, 6, 27) and real.dates[-1] == dt.date(2022, 7, 10)


@pytest.mark.skipif(not EIA_DIR.is_dir(), reason=f"the EIA's own files are not at {EIA_DIR} (set FEDV2G_SHARED)")
def test_packaged_file_is_the_eia_files_trimmed(tmp_path):
    from common.ev_world.trim_prices import OUT_NAME, trim

    trim(price_files_in(EIA_DIR), tmp_path / OUT_NAME)
    assert (tmp_path / OUT_NAME).read_bytes() == (PACKAGED_DIR / OUT_NAME).read_bytes()
    full = load_price_files(price_files_in(EIA_DIR))
    packaged = load_price_files(price_files_in(PACKAGED_DIR))
    i = full.day_index(packaged.first_date)
    np.testing.assert_array_equal(full.usd_per_mwh[i:i + packaged.n_days], packaged.usd_per_mwh)


def test_the_shipped_prices_are_package_data():
    """pyproject's package data ships every file of the shipped folder (a wheel or an image without them
    would fall back to nothing)."""
    patterns = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["*"]
    package = next(p for p in PACKAGED_FOLDER.parents if (REPO / p / "__init__.py").is_file())
    files = sorted(PACKAGED_DIR.iterdir())
    assert files
    for f in files:
        assert any(fnmatch.fnmatch(f.relative_to(REPO / package).as_posix(), p) for p in patterns), f


def test_default_prices_are_the_packaged_file(monkeypatch):
    monkeypatch.delenv("FEDV2G_PRICE_DIR", raising=False)
    for source in ("auto", "isone"):
        prices = load_prices(PriceConfig(source=source))
        assert not prices.report.synthetic and Path(prices.report.source) == PACKAGED_DIR


def test_truncated_price_file_names_the_file_and_line(tmp_path):
    lines = next(PACKAGED_DIR.glob("*.csv")).read_text().splitlines(keepends=True)
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "prices.csv").write_text("".join(lines[:6000]))  # ends in March 2022
    with pytest.raises(PriceFormatError, match=r"prices\.csv:6000: prices cover 2021-06-27 \.\. 2022-03-"):
        load_prices(PriceConfig(dir=cut))
    (cut / "prices.csv").write_text("".join(lines[:6000]) + lines[6000][:9])  # cut inside a line
    with pytest.raises(PriceFormatError, match=r"prices\.csv:6001: cannot read time/price"):
        load_prices(PriceConfig(dir=cut))


def test_price_file_without_the_hub_column_names_it(tmp_path):
    text = next(PACKAGED_DIR.glob("*.csv")).read_text().replace("Internal Hub LMP", "Internal Hub Price")
    (tmp_path / "prices.csv").write_text(text)
    with pytest.raises(PriceFormatError, match=r"prices\.csv:4: no column 'Internal Hub LMP'"):
        load_prices(PriceConfig(dir=tmp_path))


def test_price_centres(real):
    from common.ev_world.price_scale import price_centre

    flat = real.flat()
    window = real.usd_per_mwh[real.day_index(dt.date(2021, 7, 1)):real.day_index(dt.date(2022, 6, 30)) + 1]
    np.testing.assert_allclose(price_centre(real, PriceConfig(centre="window-mean")), window.mean())
    np.testing.assert_array_equal(price_centre(real, PriceConfig(centre="none")), 0.0)
    daily = price_centre(real, PriceConfig(centre="daily-mean")).reshape(-1, 24)
    np.testing.assert_allclose(daily, np.repeat(real.usd_per_mwh.mean(axis=1, keepdims=True), 24, axis=1))
    rolling = price_centre(real, PriceConfig(centre="rolling-24h"))
    assert rolling[100] == pytest.approx(flat[77:101].mean()) and rolling[0] == flat[0]
    # the state's and eq. (11)'s xi is (price - centre) / scale at every station
    cfg = PriceConfig(centre="window-mean", station_noise_usd_per_mwh=0.0, station_offset_max_h=0)
    table, _ = station_price_table(real, dt.date(2021, 8, 2), 24, 3, cfg, np.random.default_rng(0))
    start = real.day_index(dt.date(2021, 8, 2)) * 24
    np.testing.assert_allclose(table[0, 47:], (flat[start:start + 24] - window.mean()) / 100.0)


def test_embedded_synthetic_calibration_matches_real_files(real):
    cal = calibrate(real, dt.date(2021, 7, 1), dt.date(2022, 6, 30))
    for f in dataclasses.fields(CALIBRATION):
        want = getattr(CALIBRATION, f.name)
        got = cal[f.name]
        assert (tuple(got) if isinstance(got, list) else got) == want, f.name


# ------------------------------------------------------------------ ISO-NE's own format


def test_isone_format_normal_day_keeps_hub_only(tmp_path):
    p = write_isone(tmp_path / "WW_DALMP_ISO_20210701.csv", [("07/01/2021", H24)])
    d = load_price_files([p])
    assert d.first_date == dt.date(2021, 7, 1) and d.n_days == 1
    np.testing.assert_array_equal(d.usd_per_mwh[0], 20.0 + np.arange(24))
    assert not d.report.dst_days and not d.report.filled_hours_local and not d.report.synthetic


def test_isone_format_dst_days(tmp_path):
    days = [("03/12/2022", H24), ("03/13/2022", SPRING), ("03/14/2022", H24)]
    a = write_isone(tmp_path / "spring.csv", days, price=lambda n, k: 100 * n + k)
    days = [("11/05/2022", H24), ("11/06/2022", FALL), ("11/07/2022", H24)]
    b = write_isone(tmp_path / "fall.csv", days, price=lambda n, k: 100 * n + k)
    spring = load_price_files([a])
    assert [(x.date, x.hours) for x in spring.report.dst_days] == [(dt.date(2022, 3, 13), 23)]
    row = spring.usd_per_mwh[1]  # labels 01 02 04 ... -> values 100, 101, 102 ...
    assert (row[0], row[1], row[3]) == (100, 101, 102) and row[2] == pytest.approx(101.5)
    fall = load_price_files([b])
    assert [(x.date, x.hours) for x in fall.report.dst_days] == [(dt.date(2022, 11, 6), 25)]
    row = fall.usd_per_mwh[1]  # 01 -> 100, 02 -> 101, 02X -> 102, 03 -> 103
    assert (row[0], row[2]) == (100, 103) and row[1] == pytest.approx(101.5)
    assert fall.usd_per_mwh.shape == (3, 24)


def test_isone_format_missing_hour_interpolated_and_reported(tmp_path):
    labels = [h for h in H24 if h != "13"]
    p = write_isone(tmp_path / "d.csv", [("07/01/2021", H24), ("07/02/2021", labels)],
                    price=lambda n, k: float(10 * k))
    d = load_price_files([p])
    assert d.report.filled_hours_local == ("2021-07-02T12:00:00-04:00",)
    # hour 12:00 (HE 13) sits between HE 12 (k=11 -> 110) and HE 14 (k=12 -> 120)
    assert d.usd_per_mwh[1, 12] == pytest.approx(115.0)


def test_isone_format_gap_too_long_is_an_error(tmp_path):
    labels = H24[:5] + H24[20:]
    p = write_isone(tmp_path / "d.csv", [("07/01/2021", H24), ("07/02/2021", labels)])
    with pytest.raises(PriceFormatError, match="15 consecutive missing hours"):
        load_price_files([p], max_fill_gap_hours=12)


def test_isone_format_nonexistent_hour_names_file_and_line(tmp_path):
    p = write_isone(tmp_path / "bad.csv", [("03/13/2022", H24)])  # HE 03 does not exist that day
    with pytest.raises(PriceFormatError, match=r"bad\.csv:10: Hour Ending '03' does not exist on 2022-03-13"):
        load_price_files([p])


def test_isone_format_bad_price_names_file_and_line(tmp_path):
    p = write_isone(tmp_path / "bad.csv", [("07/01/2021", H24)])
    lines = p.read_text().splitlines()
    lines[7] = lines[7].replace(",21.0,21.0,", ",abc,21.0,")  # line 8: the hub row of HE 02
    p.write_text("\n".join(lines))
    with pytest.raises(PriceFormatError, match=r"bad\.csv:8: cannot read date/price"):
        load_price_files([p])


def test_unknown_format_names_file_and_line(tmp_path):
    p = tmp_path / "prices.csv"
    p.write_text("timestamp;price\n2021-07-01 00:00;30\n")
    with pytest.raises(PriceFormatError, match=r"prices\.csv:1: unknown price file format"):
        load_price_files([p])


def test_eia_format_bad_row_names_file_and_line(tmp_path):
    p = tmp_path / "isone_lmp_rt_hr_hubs_2021.csv"
    p.write_text(
        "ISONE Hourly Real-Time Locational Marginal Prices ($/megawatt) for Hubs\nx\ny\n"
        "UTC Timestamp (Interval Ending),Local Timestamp Eastern Time (Interval Beginning),"
        "Local Timestamp Eastern Time (Interval Ending),Local Date,Hour Number,Internal Hub LMP,"
        "Internal Hub (Congestion),Internal Hub (Energy),Internal Hub (Loss)\n"
        "2021-07-01 05:00:00,2021-07-01 00:00:00,2021-07-01 01:00:00,2021-07-01,1,26.76,0.0,26.53,0.23\n"
        "2021-07-01 06:00:00,2021-07-01 01:00:00,2021-07-01 02:00:00,2021-07-01,2,NaN,0.0,26.53,0.23\n")
    with pytest.raises(PriceFormatError, match=r"isone_lmp_rt_hr_hubs_2021\.csv:6: price 'NaN' is not finite"):
        load_price_files([p])


# ------------------------------------------------------------------ station prices and sources


def test_station_prices_offset_and_noise(tmp_path):
    days = [(f"07/{d:02d}/2021", H24) for d in range(1, 8)]
    p = write_isone(tmp_path / "w.csv", days, price=lambda n, k: float(24 * n + k))  # price = hour index
    prices = load_price_files([p])
    cfg = PriceConfig(station_noise_usd_per_mwh=0.0, history_hours=48, centre="none")
    table, off = station_price_table(prices, dt.date(2021, 7, 4), 24, 6, cfg, np.random.default_rng(1))
    assert table.shape == (6, 48 + 24 - 1) and np.all(np.abs(off) <= 4)
    h0 = 3 * 24 - 47  # column 0 is hour -47 relative to 00:00 of 4 July
    np.testing.assert_allclose(table * 100, h0 + off[:, None] + np.arange(71)[None, :])
    noisy, off2 = station_price_table(prices, dt.date(2021, 7, 4), 24, 6, PriceConfig(centre="none"),
                                      np.random.default_rng(1))
    dev = noisy * 100 - (h0 + off2[:, None] + np.arange(71)[None, :])
    assert np.abs(dev).max() <= 10.0 and np.abs(dev).max() > 5.0


def test_synthetic_source_is_labelled_and_splits():
    s = load_prices(PriceConfig(source="synthetic"))
    assert s.report.synthetic and "SYNTHETIC" in s.report.summary()
    sp = split_weekdays(s, PriceConfig())
    assert len(sp.test) == 100 and len(sp.train) == 161
    m = s.usd_per_mwh[10:-10]
    assert 40 < m.mean() < 100 and m[:, 17:20].mean() > m[:, 2:5].mean()  # evening peak over night


def test_isone_source_without_files_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no ISO-NE price files"):
        load_prices(PriceConfig(source="isone", dir=tmp_path))
