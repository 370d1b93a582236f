"""What the ServerApp keeps in its out-dir: a checkpoint and the metrics rows of every round.

round-NNN.json (the replies' metrics, the sha256 of the global model the round started from and of
the one it made) and global-round-NNN.npz (what a resumed run reads), each written whole under
another name and renamed, so that a kill leaves no half file; metrics.csv, one row per EV and
episode, which a resumed run rebuilds from the round files; run-config.json, the run config a
resumed run is checked against (common.saved_run_config.check_resume).
"""

from __future__ import annotations

import csv
import hashlib
import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from common.files import atomic_write, numbered_files, replacing
from common.run_spec import RUN_CONFIG_FILE, RunSpec
from common.saved_run_config import check_resume

METRICS_FILE = "metrics.csv"


def arrays_sha256(arrays: Mapping[str, np.ndarray] | None) -> str:
    """sha256 over named arrays in name order (name, dtype, shape, bytes); '' for none."""
    if not arrays:
        return ""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_round(out: Path, rnd: int, arrays: Mapping[str, np.ndarray] | None, rows: list[dict],
               started_from: str = "") -> Path:
    """Round `rnd`'s checkpoint: its round file, then its global model (the file a resumed run reads)."""
    out.mkdir(parents=True, exist_ok=True)
    record = {"round": rnd, "started-from-sha256": started_from, "global-sha256": arrays_sha256(arrays),
              "replies": rows}
    atomic_write(out / f"round-{rnd:03d}.json", json.dumps(record, indent=1))
    path = out / f"global-round-{rnd:03d}.npz"
    with replacing(path) as f:
        np.savez(f, **(arrays or {}))
    return path


def check_or_save_run_config(out: Path, cfg: RunSpec) -> None:
    """Record the run config in `out`; a resumed run must first not change the recorded run's identity."""
    if cfg.resume:
        check_resume(cfg, out)  # nothing recorded: nothing to check against
    out.mkdir(parents=True, exist_ok=True)
    (out / RUN_CONFIG_FILE).write_text(json.dumps(cfg.to_flower(), indent=1))


def last_round(out: Path) -> tuple[int, dict[str, np.ndarray] | None]:
    """The last round with a checkpoint in `out` and its global model; (-1, None) for none."""
    done = numbered_files(out, "global-round-*.npz")
    if not done:
        return -1, None
    rnd, path = done[-1]
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files} or None
    return rnd, arrays


def rebuild_metrics(path: Path, last: int) -> None:
    """metrics.csv of rounds 0..last from their round files (a run killed between a round's checkpoint
    and its metrics rows, or after a later round's rows, resumes with exactly the saved rounds' rows)."""
    path.unlink(missing_ok=True)
    for rnd, file in numbered_files(path.parent, "round-*.json"):
        if rnd <= last:
            append_metrics(path, rnd, json.loads(file.read_text())["replies"])


def append_metrics(path: Path, rnd: int, rows: list[dict]) -> None:
    """One metrics.csv row per EV and episode of round `rnd` (`rows`: the replies' RoundMetrics.row()); `idle`
    is the EV's slots the grid did not count in that episode (empty where its reply does not say)."""
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.writer(f)
        if new:
            writer.writerow(["round", "ev", "episode_in_round", "sum", "power", "anxiety", "grid", "idle"])
        for r in rows:
            idle = r.get("idle") or [""] * len(r["sum"])
            for j, s in enumerate(r["sum"]):
                writer.writerow([rnd, r["ev"], j, s, r["power"][j], r["anxiety"][j], r["grid"][j], idle[j]])
