"""The figures of bench.chaos's reports: a soak's resources per round, and the faulted runs' rounds in time.

    python -m bench.chaos_plots --soak results/bench/soak-seed0.json \
        --chaos results/bench/chaos-seed0.json ... --twin results/bench/chaos-fault-free-seed0.json \
        --out results/bench

`soak.png`: each long-lived process kind's RSS, open fds and threads at each round's end (bench.chaos
`resources`), the last half's least-squares line over RSS; `chaos.png`: the time each round's file appeared
in each faulted run, with its faults where they landed, beside the fault-free twin's.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fedv2g.plots import pyplot  # noqa: E402


def plot_soak(report: dict[str, Any], out_png: Path) -> Path:
    import numpy as np

    plt = pyplot()
    samples = report["resources"]
    kinds = sorted(set.intersection(*(set(s["processes"]) for s in samples)))
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    rounds = np.array([s["round"] for s in samples])
    half = len(samples) // 2
    for kind in kinds:
        for ax, name in zip(axes, ("rss_mb", "fds", "threads"), strict=True):
            ys = np.array([s["processes"][kind][name] for s in samples], dtype=float)
            (line,) = ax.plot(rounds, ys, label=kind, lw=1.2)
            if name == "rss_mb" and len(ys) - half > 1:
                fit = np.polyfit(rounds[half:], ys[half:], 1)
                ax.plot(rounds[half:], np.polyval(fit, rounds[half:]), color=line.get_color(), ls="--", lw=0.8)
    for ax, title in zip(axes, ("RSS (MB, summed over the kind's processes)", "open fds", "threads"), strict=True):
        ax.set_title(title)
        ax.set_xlabel("round")
        ax.set_yscale("log")
    axes[0].legend(fontsize=7, ncol=2)
    fig.suptitle(f"soak: {report['evs']} EVs, {report['rounds']} rounds of {report['episodes']} episodes, "
                 f"no faults (dashed: the last half's least-squares line)")
    fig.tight_layout()
    fig.savefig(out_png, dpi=130)
    plt.close(fig)
    return out_png


def plot_chaos(reports: list[dict[str, Any]], twin: dict[str, Any] | None, out_png: Path) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(10, 4.5))
    last = max(r["rounds"] for r in reports)
    timed = [s for s in (twin or {}).get("resources", []) if s["round"] < last and "t_s" in s]
    if timed:
        ax.plot([s["t_s"] for s in timed], [s["round"] for s in timed], "k--", lw=1,
                label=f"fault-free twin: {twin['wall_s']:.0f} s")
    markers = {"ev-kill": "x", "link-freeze-short": "v", "link-freeze-long": "^", "grid-kill-mid": "o",
               "grid-kill-between": "s", "grid-kill-late": "D", "grid-freeze": "*", "superlink-kill": "P",
               "serverapp-kill": "X"}
    seen: set[str] = set()
    for report in reports:
        samples = report["resources"]
        (line,) = ax.plot([s["t_s"] for s in samples], [s["round"] for s in samples], lw=1.5,
                          label=f"seed {report['seed']}{' (transparent)' if report['transparent'] else ''}: "
                          f"{report['wall_s']:.0f} s")
        for f in report["faults"]:
            landed = f.get("landed") or {}
            at = landed.get("at_s")
            if at is None:
                continue
            label = f["kind"] if f["kind"] not in seen else None
            seen.add(f["kind"])
            ax.plot([at], [f["round"] - 0.5], markers.get(f["kind"], "."), color=line.get_color(), ms=7,
                    mfc="none" if not landed.get("in_phase") else line.get_color(), label=label, ls="none")
    ax.set_xlabel("seconds since the launch")
    ax.set_ylabel("round file written")
    ax.set_title("faults together: each round's completion, faults where they landed (hollow: out of phase)")
    ax.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(out_png, dpi=130)
    plt.close(fig)
    return out_png


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.chaos_plots", description=__doc__.splitlines()[0])
    p.add_argument("--soak", type=Path, help="a soak's report")
    p.add_argument("--chaos", type=Path, nargs="*", default=[], help="faulted runs' reports")
    p.add_argument("--twin", type=Path, help="the fault-free twin's report (bench.chaos --fault-free)")
    p.add_argument("--out", type=Path, default=Path("results/bench"))
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    soak = json.loads(args.soak.read_text()) if args.soak else None
    if soak is not None:
        print(plot_soak(soak, args.out / "soak.png"))
    if args.chaos:
        twin = json.loads(args.twin.read_text()) if args.twin else None
        print(plot_chaos([json.loads(p.read_text()) for p in args.chaos], twin, args.out / "chaos.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
