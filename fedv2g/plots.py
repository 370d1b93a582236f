"""Plots a user would rather look at than read: a run's training curves and the grid's power change
(`fedv2g train` / `evaluate`), and an experiment's figures over seeds (`fedv2g experiment figures`)."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fedv2g.results import EVAL_FILE, run_dir


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (files only: no screen needed)."""
    import matplotlib

    matplotlib.use("Agg")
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
    plt = pyplot()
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
    plt = pyplot()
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


# ---------------------------------------------------------------- an experiment's figures (paper Figs. 6-11)

ALGO_COLOURS = {"fedsac": "tab:red", "sac-marl": "tab:blue", "td3-marl": "tab:green", "ddpg-marl": "tab:purple",
                "sac": "tab:gray", "fedsac-per": "tab:orange"}


def _curves(out: Path, algo: str, key: str) -> tuple[Any, Any, list[int]]:
    """(episodes, (seeds, episodes) array of `key` per episode, round starts) of an algorithm's finished runs."""
    runs = sorted(p.parent for p in (Path(out) / "runs").glob(f"{algo}-seed*/{EVAL_FILE}"))
    series, rounds = [], []
    for run in runs:
        with (run / "metrics.csv").open() as f:
            rows = list(csv.DictReader(f))
        series.append([float(r[key]) for r in rows])
        rounds = [i for i in range(1, len(rows)) if rows[i]["round"] != rows[i - 1]["round"]]
    if not series:
        return None, None, []
    n = min(len(s) for s in series)
    return np.arange(n), np.array([s[:n] for s in series]), rounds


def _band(ax: Any, x: Any, ys: Any, colour: str, label: str, window: int) -> None:
    """Mean over seeds (smoothed) with a band of +- one standard deviation over seeds."""
    mean = smooth(ys.mean(axis=0), window)
    sd = smooth(ys.std(axis=0), window)
    xs = x[len(x) - len(mean):]
    ax.plot(xs, mean, color=colour, lw=1.5, label=f"{label} ({len(ys)} seeds)")
    ax.fill_between(xs, mean - sd, mean + sd, color=colour, alpha=0.2, lw=0)


FIGURE_FILES = "fig[0-9]*_*.*"  # the names write_figures gives its files: fig<N>_<what>.png / .pdf


def write_figures(out: Path, fig_dir: Path | None = None) -> list[Path]:
    """Fig. 6 (fedsac's reward components over training, rounds marked), Figs. 7-9 (fedsac's five-weekday
    trip, one EV of each driver kind: rate against the normalised price, and SoC), Fig. 10 (the fleet's
    hourly power change on the test days per algorithm), Fig. 11 (every algorithm's training curve);
    PNG and PDF, from an experiment's folder (fedv2g.experiment)."""
    plt = pyplot()
    fig_dir = Path(fig_dir or Path(out) / "figures")
    fig_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        for ext in ("png", "pdf"):
            fig.savefig(fig_dir / f"{name}.{ext}", dpi=130)
            written.append(fig_dir / f"{name}.{ext}")
        plt.close(fig)

    x, _, rounds = _curves(out, "fedsac", "sum")
    if x is not None:
        fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
        for ax, key in zip(axes.ravel(), ("power", "anxiety", "grid", "sum"), strict=True):
            x, ys, rounds = _curves(out, "fedsac", key)
            _band(ax, x, ys, ALGO_COLOURS["fedsac"], "fedsac", max(1, len(x) // 40))
            for r in rounds:
                ax.axvline(r, color="0.6", ls=":", lw=0.8)
            ax.set_title(f"{key} reward per episode (mean over EVs)")
        for ax in axes[1]:
            ax.set_xlabel("episode (dotted: FedAvg between rounds)")
        save(fig, "fig6_fedsac_reward_components")

    fig, ax = plt.subplots(figsize=(8, 4.5))
    drawn = False
    for algo, colour in ALGO_COLOURS.items():
        x, ys, rounds = _curves(out, algo, "sum")
        if x is not None:
            _band(ax, x, ys, colour, algo, max(1, len(x) // 40))
            drawn = True
    if drawn:
        ax.set_xlabel("episode")
        ax.set_ylabel("sum reward per episode (mean over EVs)")
        ax.set_title("Training curves (smoothed mean over seeds, band: one standard deviation)")
        ax.legend(fontsize=8)
        save(fig, "fig11_training_curves")
    else:
        plt.close(fig)

    trip_path = run_dir(out, "fedsac", 0) / "trip.json"
    if trip_path.exists():
        trip = json.loads(trip_path.read_text())
        for n, (kind, ev) in enumerate(trip["evs"].items(), start=7):
            fig, (top, bottom) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
            hours = np.arange(trip["slots"])
            rate = np.array(ev["a_applied"])
            top.bar(hours, rate, width=0.9, color=np.where(rate >= 0, "tab:red", "tab:green"))
            top.set_ylabel("rate a_t (SoC/h)")
            twin = top.twinx()
            twin.plot(hours, ev["price_norm"], color="k", lw=1.0)
            twin.set_ylabel("normalised price xi_t")
            top.set_title(f"fedsac, seed 0: the five-weekday trip from {trip['start']}, {kind} driver (EV {ev['ev']})")
            bottom.plot(hours, ev["soc"], color="tab:blue")
            bottom.fill_between(hours, 0, 1, where=~np.array(ev["plugged"], dtype=bool), color="0.9", step="mid",
                                label="driving")
            bottom.set_ylim(0, 1.02)
            bottom.set_ylabel("SoC")
            bottom.set_xlabel("hour from Monday 00:00")
            bottom.legend(loc="lower right", fontsize=8)
            save(fig, f"fig{n}_trip_{kind.replace(' ', '')}")

    traces = {}
    for algo in ALGO_COLOURS:
        path = run_dir(out, algo, 0) / "g_test.json"
        if path.exists():
            traces[algo] = np.array(json.loads(path.read_text()))
    if traces:
        fig, axes = plt.subplots(len(traces), 1, figsize=(10, 1.8 * len(traces) + 0.6), sharex=True, sharey=True,
                                 squeeze=False)
        for ax, (algo, g) in zip(axes[:, 0], traces.items(), strict=True):
            ax.bar(np.arange(len(g)), g, width=1.0, color=np.where(g >= 0, "tab:red", "tab:green"))
            ax.set_ylabel("g_t (MW)")
            ax.set_title(f"{algo}, seed 0: sigma_g = {g.std():.4f} MW", fontsize=9)
        axes[-1, 0].set_xlabel("hour of the test (100 held-out weekdays)")
        save(fig, "fig10_power_change")
    return written
