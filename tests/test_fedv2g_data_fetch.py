"""`fedv2g data fetch isone` against a local HTTP server that serves ISO-NE-format files (no internet)."""

from __future__ import annotations

import argparse
import functools
import json
import threading
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from common.ev_world.daily_prices import load_price_files
from fedv2g.commands import data as data_cmd

H24 = [f"{h:02d}" for h in range(1, 25)]
HEADER = ('"H","Date","Hour Ending","Location ID","Location Name","Location Type","Locational Marginal Price",'
          '"Energy Component","Congestion Component","Marginal Loss Component"\n')


def report(date: str, base: float) -> str:
    rows = ['"C","Day-Ahead Energy Market Hourly LMP Report"\n', HEADER]
    for k, he in enumerate(H24):
        rows.append(f'"D","{date}","{he}","321","UN.FRNKLNSQ13.810CC","NETWORK NODE",{base + k + 0.5},0,0,0\n')
        rows.append(f'"D","{date}","{he}","4000",".H.INTERNAL_HUB","HUB",{base + k},{base + k},0,0\n')
    rows.append('"T","Total"\n')
    return "".join(rows)


class IsoNeLike(SimpleHTTPRequestHandler):
    """Serves files only to a session that has opened /report (cookie), like iso-ne.com."""

    requests_seen: list[str] = []

    def do_GET(self) -> None:  # noqa: N802
        type(self).requests_seen.append(self.path)
        if self.path == "/report":
            self.send_response(200)
            self.send_header("Set-Cookie", "session=ok; Path=/")
            self.send_header("Content-Length", "2")
            self.end_headers()
            self.wfile.write(b"ok")
            return
        if "session=ok" not in (self.headers.get("Cookie") or ""):
            self.send_error(403)
            return
        super().do_GET()

    def log_message(self, *args: object) -> None:
        pass


@pytest.fixture
def server(tmp_path):
    root = tmp_path / "www" / "da-lmp"
    root.mkdir(parents=True)
    (root / "WW_DALMP_ISO_20210701.csv").write_text(report("07/01/2021", 30.0))
    (root / "WW_DALMP_ISO_20210702.csv").write_text(report("07/02/2021", 60.0))
    # 07/03 absent (404); 07/04 is not an LMP report at all
    (root / "WW_DALMP_ISO_20210704.csv").write_text("<html>maintenance</html>\n")
    IsoNeLike.requests_seen = []
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(IsoNeLike, directory=str(tmp_path / "www")))
    th = threading.Thread(target=httpd.serve_forever, daemon=True)
    th.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}"
    httpd.shutdown()
    httpd.server_close()


def fetch(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    data_cmd.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["data", "fetch", "isone", *argv])
    return args.func(args)


def test_fetch_downloads_validates_and_resumes(server, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["--start", "2021-07-01", "--end", "2021-07-04", "--out", str(out), "--base-url", f"{server}/da-lmp",
            "--referer", f"{server}/report", "--pace", "0", "--backoff", "0", "--retries", "1"]
    assert fetch(argv) == 1  # two days could not be had
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["fetched"] == 2 and summary["missing"] == ["2021-07-03", "2021-07-04"]
    assert sorted(p.name for p in out.iterdir()) == ["WW_DALMP_ISO_20210701.csv", "WW_DALMP_ISO_20210702.csv"]
    kept = (out / "WW_DALMP_ISO_20210701.csv").read_text()
    assert "NETWORK NODE" not in kept and kept.count('"D"') == 24  # only the hub rows are kept
    prices = load_price_files(sorted(out.iterdir()))
    np.testing.assert_array_equal(prices.usd_per_mwh, [30.0 + np.arange(24), 60.0 + np.arange(24)])
    # resume: existing valid files are not requested again
    IsoNeLike.requests_seen = []
    assert fetch(argv) == 1
    assert not any("20210701" in p or "20210702" in p for p in IsoNeLike.requests_seen)


def test_fetch_without_session_cookie_is_refused(server, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["--start", "2021-07-01", "--end", "2021-07-01", "--out", str(out), "--base-url", f"{server}/da-lmp",
            "--referer", "", "--pace", "0", "--backoff", "0", "--retries", "2"]
    assert fetch(argv) == 1
    assert IsoNeLike.requests_seen == ["/da-lmp/WW_DALMP_ISO_20210701.csv"] * 2  # 403 retried, then given up
    assert "HTTP 403" in capsys.readouterr().err


def test_fetch_all_locations_and_bad_range(server, tmp_path):
    out = tmp_path / "out"
    base = ["--out", str(out), "--base-url", f"{server}/da-lmp", "--referer", f"{server}/report", "--pace", "0"]
    assert fetch(["--start", "2021-07-02", "--end", "2021-07-02", "--location-id", "all", *base]) == 0
    assert "NETWORK NODE" in (out / "WW_DALMP_ISO_20210702.csv").read_text()
    with pytest.raises(ValueError, match="before --start"):
        fetch(["--start", "2021-07-02", "--end", "2021-07-01", *base])


def test_through_the_fedv2g_cli(server, tmp_path):
    from fedv2g import cli

    out = tmp_path / "cli"
    rc = cli.main(["data", "fetch", "isone", "--start", "2021-07-01", "--end", "2021-07-01", "--out", str(out),
                   "--base-url", f"{server}/da-lmp", "--referer", f"{server}/report", "--pace", "0"])
    assert rc == 0 and (out / "WW_DALMP_ISO_20210701.csv").is_file()


def test_a_file_it_did_not_write_is_kept(server, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    mine = out / "WW_DALMP_ISO_20210701.csv"
    mine.write_text("a user's notes, not a report\n")
    argv = ["--start", "2021-07-01", "--end", "2021-07-01", "--out", str(out), "--base-url", f"{server}/da-lmp",
            "--referer", f"{server}/report", "--pace", "0"]
    assert fetch(argv) == 1
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["kept_invalid"] == ["2021-07-01"] and summary["fetched"] == 0
    assert mine.read_text() == "a user's notes, not a report\n"
    assert fetch([*argv, "--overwrite"]) == 0
    np.testing.assert_array_equal(load_price_files([mine]).usd_per_mwh, [30.0 + np.arange(24)])
