"""Plots a user would rather look at than read: training curves and the grid's power change."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only: no screen needed
    import matplotlib.pyplot as plt

    return plt


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    if len(values) < window or window <= 1:
        return values
    kernel = np.ones(window) / window
    return np.convolve(values, kernel, mode="valid")


def plot_training(metrics_csv: Path, out_png: Path) -> Path:
    """Per-episode rewards (sum, power, anxiety, grid), smoothed, with round boundaries."""
    with Path(metrics_csv).open() as f:
        rows = list(csv.DictReader(f))
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    episodes = np.array([int(r["episode"]) for r in rows])
    window = max(1, len(rows) // 30)
    for ax, key in zip(axes.ravel(), ("sum", "power", "anxiety", "grid"), strict=True):
        y = np.array([float(r[key]) for r in rows])
        ax.plot(episodes, y, color="0.8", lw=0.8)
        ys = smooth(y, window)
        ax.plot(episodes[len(episodes) - len(ys):], ys, lw=1.5)
        for rnd_start in sorted({int(r["episode"]) for r in rows if r["episode"] and _first_of_round(rows, r)}):
            ax.axvline(rnd_start, color="0.6", ls=":", lw=0.8)
        ax.set_title(f"{key} reward (mean over EVs)")
    for ax in axes[1]:
        ax.set_xlabel("episode")
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return Path(out_png)


def _first_of_round(rows: list[dict[str, str]], row: dict[str, str]) -> bool:
    i = rows.index(row)
    return i > 0 and rows[i - 1]["round"] != row["round"]


def plot_power_change(g_mw: Sequence[float], out_png: Path, title: str) -> Path:
    """g_t of every evaluated slot as bars (the paper's Fig. 7), with sigma_g in the legend."""
    plt = _pyplot()
    g = np.asarray(g_mw, dtype=float)
    fig, ax = plt.subplots(figsize=(10, 3))
    ax.bar(np.arange(len(g)), g, width=1.0, color=np.where(g >= 0, "tab:red", "tab:green"))
    ax.set_xlabel("hour of the evaluation")
    ax.set_ylabel("g_t (MW)")
    ax.set_title(f"{title}  (sigma_g = {g.std():.4f} MW)" if len(g) else title)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return Path(out_png)
