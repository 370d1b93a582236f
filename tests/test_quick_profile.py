"""The README's main job: FedSAC on the quick profile beats both reference policies on held-out days.

This runs the README's command itself (`fedv2g train --algo fedsac --profile quick`, seed 0, real
ISO-NE prices), about 3 minutes on 2 cores, and reads the run's eval.json: the 100 held-out
weekdays, the trained policy's deterministic action beside a uniform random policy and an
always-charge-at-maximum policy on the same days. It fails when a change to the environment, the
agent or the quick profile leaves the trained fleet no better than either reference.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from conftest import ISONE_DIR, REPO, requires_isone


@requires_isone()
def test_quick_fedsac_beats_random_and_always_max(tmp_path: Path) -> None:
    out = tmp_path / "fedsac-quick"
    env = {**os.environ, "FEDV2G_PRICE_DIR": str(ISONE_DIR)}
    cmd = [sys.executable, "-m", "fedv2g.cli", "train", "--algo", "fedsac", "--profile", "quick", "--seed", "0",
           "--out", str(out), "--no-progress"]
    done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=1500)
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads((out / "eval.json").read_text())
    fed, rnd, top = (report[k]["sum"] for k in ("fedsac", "random", "always-max"))
    assert report["fedsac"]["price_source"] == "isone" and report["fedsac"]["days"] == 100
    assert fed > rnd, f"quick fedsac {fed:.1f} does not beat the random policy {rnd:.1f}"
    assert fed > top, f"quick fedsac {fed:.1f} does not beat always-charge-at-maximum {top:.1f}"
