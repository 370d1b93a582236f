"""`pip install` of the project into a fresh venv (started with the suite: tests/background.py), as a
user without root or Debian's set-up would:
no Ipopt, no Pyomo, no Ray. The environments by name, a short fedsac run of the local engine on the
sweep solver with its evaluation, and a clear error for the OPF it does not have."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from background import plain_env

pytestmark = pytest.mark.slow


def test_a_plain_pip_install_trains_and_evaluates_without_ipopt(tmp_path, background_job):
    home, install = background_job.procs["pip"]  # started with the suite (tests/background.py)
    py = home / "bin" / "python"
    env = plain_env(home)
    assert install.wait(timeout=1500) == 0, (background_job.base / "pip.log").read_text()[-3000:]
    for missing in ("pyomo", "ray"):  # the opf and simulation extras stay out of a plain install
        probe = subprocess.run([str(py), "-c", f"import {missing}"], env=env, capture_output=True, cwd=tmp_path)
        assert probe.returncode != 0, f"{missing} was installed by a plain pip install"

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(args, env=env, capture_output=True, text=True, timeout=900, cwd=tmp_path)

    made = run(str(py), "-c", "import gymnasium, fedv2g.envs; e = gymnasium.make('fedv2g/EV-v0'); "
               "print(e.reset(seed=0)[0].shape)")
    assert made.returncode == 0 and "(53,)" in made.stdout, made.stderr[-3000:]

    config = tmp_path / "tiny.json"
    config.write_text(json.dumps({"num_server_rounds": 1, "episodes_per_round": 8}))
    trained = run(str(home / "bin" / "fedv2g"), "train", "--algo", "fedsac", "--profile", "quick", "--config",
                  str(config), "--eval-days", "5", "--out", str(tmp_path / "run"), "--no-progress")
    assert trained.returncode == 0, trained.stdout[-3000:] + trained.stderr[-3000:]
    assert (tmp_path / "run" / "eval.json").exists(), sorted(p.name for p in (tmp_path / "run").iterdir())

    opf = run(str(home / "bin" / "fedv2g"), "grid", "solve", "--solver", "ipopt")
    assert opf.returncode == 2 and "pip install 'fedv2g[opf]'" in opf.stderr, opf.stderr[-2000:]
    assert sys.executable not in opf.stderr  # it ran the fresh venv's Python, not this one's
