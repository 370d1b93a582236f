"""common/grpc_tuning.py: the gRPC client setting EV processes get, and that the installed gRPC knows it."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from common.grpc_tuning import CLIENT_ENV, client_env, tune_this_process
from fedv2g.loopback_launcher import flower_env

# A server and one client channel in a fresh process: gRPC core starts with GRPC_EXPERIMENTS as given.
CONNECT = """
import grpc
from concurrent import futures
server = grpc.server(futures.ThreadPoolExecutor(1))
port = server.add_insecure_port("127.0.0.1:0")
server.start()
channel = grpc.insecure_channel(f"127.0.0.1:{port}")
grpc.channel_ready_future(channel).result(timeout=20)
channel.close()
server.stop(0)
print("connected")
"""


def _connect(experiments: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "GRPC_EXPERIMENTS": experiments, "GRPC_VERBOSITY": "ERROR"}
    return subprocess.run([sys.executable, "-c", CONNECT], env=env, capture_output=True, text=True, timeout=60)


def test_the_installed_grpc_knows_the_experiment_we_turn_off():
    res = _connect(CLIENT_ENV["GRPC_EXPERIMENTS"])
    assert res.returncode == 0 and "connected" in res.stdout, res.stderr
    assert "Unknown experiment" not in res.stderr, (
        f"this grpcio no longer has the experiment of common/grpc_tuning.py; remove it there:\n{res.stderr}")


def test_grpc_reports_an_experiment_it_does_not_know():
    # What the test above looks for is what gRPC prints: otherwise it could not fail.
    res = _connect("-no_such_experiment_of_fedv2g")
    assert res.returncode == 0 and "Unknown experiment: no_such_experiment_of_fedv2g" in res.stderr, res.stderr


def test_the_setting_reaches_launched_processes_and_the_users_own_value_wins(tmp_path, monkeypatch):
    monkeypatch.delenv("GRPC_EXPERIMENTS", raising=False)
    assert flower_env(tmp_path)["GRPC_EXPERIMENTS"] == CLIENT_ENV["GRPC_EXPERIMENTS"]
    monkeypatch.setenv("GRPC_EXPERIMENTS", "")
    assert flower_env(tmp_path)["GRPC_EXPERIMENTS"] == ""  # "" asks for gRPC's defaults
    assert client_env({"GRPC_EXPERIMENTS": "-something_else", "A": "1"}) == {"GRPC_EXPERIMENTS": "-something_else",
                                                                             "A": "1"}


@pytest.mark.parametrize("before", [{}, {"GRPC_EXPERIMENTS": "-mine"}])
def test_tune_this_process_only_fills_what_is_unset(before):
    env = dict(before)
    tune_this_process(env)
    assert env == {**CLIENT_ENV, **before}
