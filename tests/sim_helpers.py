"""`flwr run .` on Flower's Simulation Engine for tests: a `flower-superlink --simulation` on a free
port and a Flower home whose default connection runs `evs` SuperNodes, one CPU each."""

from __future__ import annotations

import shutil
import subprocess
import sys
from collections.abc import Callable, Mapping
from pathlib import Path

from service_helpers import free_port

from common.run_config_text import run_config_text
from fedv2g.loopback_launcher import REPO, ProcessGroup, flower_env, wait_for_port


def flwr_sim_run(tmp_path: Path, evs: int, run_config: Mapping[str, object], *, timeout_s: float = 900,
                 during: Callable[[], None] | None = None) -> subprocess.CompletedProcess:
    """`flwr run <repo> sim --run-config ... --stream` with `evs` simulated SuperNodes; `during()` runs
    while the run does. Returns flwr's completed process (stdout and stderr as text)."""
    port = free_port()
    home = tmp_path / "flwr-home"
    home.mkdir(parents=True, exist_ok=True)
    (home / "config.toml").write_text(
        f'[superlink]\ndefault = "sim"\n\n[superlink.sim]\naddress = "127.0.0.1:{port}"\ninsecure = true\n\n'
        f"[superlink.sim.options]\nnum-supernodes = {evs}\n\n"
        "[superlink.sim.options.backend.client-resources]\nnum-cpus = 1\n\n"
        f"[superlink.sim.options.backend.init-args]\nnum-cpus = {evs}\n"
    )
    env = flower_env(home)
    bin_dir = Path(sys.executable).parent
    group = ProcessGroup(tmp_path)
    link = group.start("superlink", [str(bin_dir / "flower-superlink"), "--simulation", "--insecure",
                                     "--disable-runtime-dependency-installation", "--port", str(port)],
                       env=env, cwd=tmp_path)
    try:
        wait_for_port(port, 60, link, "flower-superlink --simulation")
        flwr = shutil.which("flwr", path=env["PATH"])
        assert flwr is not None
        cmd = [flwr, "run", str(REPO), "sim", "--run-config", run_config_text(run_config), "--stream"]
        with subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as run:
            if during is not None:
                during()
            stdout, stderr = run.communicate(timeout=timeout_s)
        return subprocess.CompletedProcess(cmd, run.returncode, stdout, stderr)
    finally:
        group.stop()
