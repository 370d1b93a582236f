"""`fedv2g grid solve` as a user runs it: a real subprocess, JSON and table output, clear errors."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from service_helpers import grid_service

KEYS = {"case", "solver", "status", "p_sub_mw", "loss_mw", "v_min_pu", "v_max_pu", "solve_ms"}


def fedv2g(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fedv2g", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("solver", ["sweep", "ipopt"])
def test_json_base_case(solver):
    out = fedv2g("grid", "solve", "--case", "case74ds", "--solver", solver, "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc.keys() >= KEYS
    assert doc["status"] == "optimal" and doc["solver"] == solver
    assert abs(doc["p_sub_mw"] - 6.7621) < 1e-4 and abs(doc["loss_mw"] - 0.1451) < 1e-4
    assert abs(doc["v_min_pu"] - 0.9537) < 1e-4


def test_table_with_ev_power():
    out = fedv2g("grid", "solve", "--ev-power", "12=0.03", "--ev-power", "12=0.02")
    assert out.returncode == 0, out.stderr
    assert "EV power (MW)         0.050000" in out.stdout and "substation P (MW)" in out.stdout


def test_violation_exit_code_and_names():
    out = fedv2g("grid", "solve", "--ev-power", "40=8", "--solver", "ipopt", "--json")
    assert out.returncode == 1
    doc = json.loads(out.stdout)
    assert doc["status"] == "infeasible" and doc["p_sub_mw"] is None
    assert doc["violations"][0]["where"] == "bus 57" and doc["violations"][0]["kind"] == "v_min"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--case", "case7"], "unknown case 'case7'"),
        (["--ev-power", "99=0.1"], "bus 99 does not exist in case74ds"),
        (["--ev-power", "12=inf"], "powers must be finite"),
        (["--ev-power", "12"], "--ev-power expects BUS=MW"),
    ],
)
def test_bad_input(args, message):
    out = fedv2g("grid", "solve", *args)
    assert out.returncode == 2
    assert message in out.stderr


def test_serve_with_an_unknown_case_is_a_clear_error():
    out = fedv2g("grid", "serve", "--case", "case7", "--port", "0", "--price-source", "synthetic", "--insecure")
    assert out.returncode == 2, out.stderr
    assert "fedv2g grid serve: error: unknown case 'case7'" in out.stderr and "Traceback" not in out.stderr


def test_serve_on_a_taken_port_is_a_clear_error():
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        out = fedv2g("grid", "serve", "--port", str(port), "--price-source", "synthetic", "--insecure")
    assert out.returncode == 2, out.stderr
    assert f"cannot listen on 127.0.0.1:{port}" in out.stderr and "Traceback" not in out.stderr


def test_serve_command_and_its_parser_agree():
    """The command a launcher builds is read back into the same service config by the same module."""
    import argparse

    from common.ev_world.config import EVWorldConfig
    from grid.serve_options import add_serve_arguments, service_config
    from grid.service_config import GridServiceConfig
    from grid.spawn import serve_command

    config = GridServiceConfig(case="case33bw", solver="ipopt", num_evs=7, slots_per_episode=48, slot_deadline_s=2.5,
                               first_slot_deadline_s=40.0, seed=3)
    cmd = serve_command(config, port=50999, host="0.0.0.0", world="paper")
    assert cmd[1:5] == ["-m", "fedv2g", "grid", "serve"]
    parser = argparse.ArgumentParser()
    add_serve_arguments(parser)
    args = parser.parse_args(cmd[5:])
    assert (args.host, args.port, args.world) == ("0.0.0.0", 50999, "paper")
    assert service_config(args, EVWorldConfig()) == config
    # the parser's defaults are the service config's
    assert service_config(parser.parse_args([]), EVWorldConfig()) == GridServiceConfig()


def test_the_grid_of_a_run_reads_the_run_config_as_the_evs_do():
    """`run_serve_command` hands the grid the whole run config; the grid's settings are the run's
    assembly (common.task), its world the EVs' world, and a run option given beside it is refused."""
    import argparse

    from common import task
    from common.run_spec import RunSpec
    from grid.serve_options import add_serve_arguments, serve_settings
    from grid.service_config import GridServiceConfig
    from grid.spawn import run_serve_command

    run = RunSpec(num_evs=4, seed=7, slot_deadline_s=1.5, first_slot_deadline_s=30.0, world="alternative",
                  price_source="synthetic", grid_address="10.0.0.2:50777", out_dir="runs/a b")
    cmd = run_serve_command(run, host="0.0.0.0", solver="ipopt")
    parser = argparse.ArgumentParser()
    add_serve_arguments(parser)
    args = parser.parse_args(cmd[5:])
    assert (args.host, args.port, args.secret_file) == ("0.0.0.0", 50777, None)
    config, world = serve_settings(args)
    assert config == GridServiceConfig(solver="ipopt", **task.grid_settings(run))
    assert (config.num_evs, config.seed, config.slot_deadline_s) == (4, 7, 1.5)
    assert world == run.world_config() and world.preset == "alternative"
    # named as the run's fields are, in their order, whichever spelling was given
    with pytest.raises(ValueError, match="^--num-evs, --seed: the run config"):
        serve_settings(parser.parse_args([*cmd[5:], "--seed", "1", "--evs", "5"]))
    with pytest.raises(ValueError, match="^--world, --config, --wire: the run config"):
        serve_settings(parser.parse_args([*cmd[5:], "--wire", "batch", "--config", "w.json", "--world", "paper"]))
    # a run text that names some settings: the others are pyproject's, as for every process of that run
    from common.run_profiles import build_spec

    partial, _ = serve_settings(parser.parse_args(["--run-config", "num-evs=5 seed=2"]))
    assert partial == GridServiceConfig(**task.grid_settings(build_spec("simulation", {"num_evs": 5, "seed": 2})))
    assert partial.episodes_per_round == build_spec("simulation").episodes_per_round


def test_a_grid_that_finds_its_restart_marker_serves_as_a_resumed_runs_grid(tmp_path):
    """`--restart-marker`: the first start creates the file and serves the run as given (it opens at
    episode 0 only); a start that finds it (a container started again by its restart policy) serves as
    a resumed run's grid, which opens at a round's first episode, and says so in its log."""
    import argparse

    from grid.serve_options import add_serve_arguments, serve_settings

    marker = tmp_path / "grid-started"
    parser = argparse.ArgumentParser()
    add_serve_arguments(parser)
    argv = ["--run-config", "num-evs=2 num-server-rounds=2 episodes-per-round=2", "--restart-marker", str(marker)]
    assert serve_settings(parser.parse_args(argv))[0].resumed is False
    for start in ("first", "again"):
        (tmp_path / start).mkdir()
        with grid_service(tmp_path / start, *argv, secret=b"k" * 32):
            assert marker.exists()
        logs = "".join(p.read_text() for p in (tmp_path / start).glob("grid-*.log"))
        assert ("started again" in logs) == (start == "again"), logs
    config = serve_settings(parser.parse_args(argv))[0]
    assert config.resumed is True and config.episodes_per_round == 2


def test_grid_serve_needs_credentials_unless_told_otherwise(tmp_path):
    out = fedv2g("grid", "serve", "--port", "0", "--price-source", "synthetic")
    assert out.returncode == 2 and "give --secret-file" in out.stderr and "--insecure" in out.stderr, out.stderr
    secret = tmp_path / "grid.secret"
    secret.write_text("x" * 32)
    out = fedv2g("grid", "serve", "--port", "0", "--secret-file", str(secret), "--insecure")
    assert out.returncode == 2 and "contradict" in out.stderr, out.stderr


def test_grid_serve_refuses_bad_run_config_text():
    out = fedv2g("grid", "serve", "--run-config", "num-evs=0")
    assert out.returncode == 2 and "num-evs" in out.stderr and "Traceback" not in out.stderr, out.stderr
    out = fedv2g("grid", "serve", "--run-config", "num-evs=3 stray")
    assert out.returncode == 2 and "'stray' is not a key=value pair" in out.stderr, out.stderr
