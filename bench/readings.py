"""Sensitivity of Table I (a) to each reading of the paper: the hand-written fleets and quick fedsac per world.

    python -m bench.readings [--worlds NAME ...] [--seeds 0] [--no-train] [--out docs/sensitivity]

Each world is the `alternative` preset with one reading switched to the paper's side, then the `paper`
preset, the default, with every reading on the paper's side, and `table-i`, which trains and tests on
independent days (common.ev_world.config.WORLD_PRESETS); `zscore-window` and `zscore-rolling` are `centre-window` and
`centre-rolling` with the z-score price scale (prices.normalisation), and `train-continuous` changes
only training, so its random and always-max rows equal `alternative`'s. For each world: the
random policy, always-charge-at-maximum, least laxity and the spread rule (REFERENCES; a world's file
written before a reference was added gains only the missing rows) and quick fedsac per seed,
evaluated on the world's 100 held-out weekdays with its own test protocol. One JSON file per world
and seed goes into --out (a world already there is not run again, so a stopped run resumes, and two
processes may share the work with disjoint --worlds); then the Markdown table of everything present
is rewritten (`table.md`, with the paper's Table I rows beside it). Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from client.envs.fleet_env import FleetEnv  # noqa: E402
from client.envs.grid_link import InProcessGridLink  # noqa: E402
from client.evaluation import evaluate, reference_reports  # noqa: E402
from common.ev_world.config import world_config  # noqa: E402
from fedv2g.tables import PAPER_TABLE_I  # noqa: E402

# (name, what it switches, world overrides on the alternative preset); "paper" is the paper preset.
WORLDS: list[tuple[str, str, dict[str, Any]]] = [
    ("alternative", "every reading on its alternative side", {}),
    ("onset-window", "anxiety onset t_x = t_d - d, d from [1,4] / [1,2] / [2,4] h",
     {"drivers": {"anxiety_onset": "window"}}),
    ("no-idle-band", "no pile minimum rate (min_rate = 0)", {"battery": {"min_rate": 0.0}}),
    ("anxiety-slot-start", "anxiety judged at t on SoC_t", {"reward": {"anxiety_judged": "slot-start"}}),
    ("centre-window", "xi = (price - window mean) / 100", {"prices": {"centre": "window-mean"}}),
    ("centre-rolling", "xi = (price - mean of the last 24 h) / 100", {"prices": {"centre": "rolling-24h"}}),
    ("test-chronological", "the first 100 weekdays are the test days", {"prices": {"test_days": "chronological"}}),
    ("test-continuous", "one uninterrupted 100-weekday test", {"test_protocol": "continuous"}),
    ("train-continuous", "training episodes carried from day to day (SoC and overnight session)",
     {"train_protocol": "continuous"}),
    # Sensitivity rows (not a side of the paper): centre-window and centre-rolling with the z-score scale.
    ("zscore-window", "xi = (price - window mean) / window std",
     {"prices": {"centre": "window-mean", "normalisation": "z-score"}}),
    ("zscore-rolling", "xi = (price - mean of the last 24 h) / std of the last 24 h",
     {"prices": {"centre": "rolling-24h", "normalisation": "z-score"}}),
    ("paper", "every reading on the paper's side, training and test one carried simulation (the default world)",
     {"preset": "paper"}),
    ("table-i", "the paper's readings, every training episode and test day afresh at 00:00", {"preset": "table-i"}),
]
# The paper's Table I (a) rows (values: fedv2g.tables.PAPER_TABLE_I), under the paper's names.
PAPER_NAMES = {"ddpg-marl": "DDPG-MARL", "td3-marl": "TD3-MARL", "sac-marl": "SAC-MARL", "fedsac": "FedSAC"}
COMPONENTS = ("sum", "power", "anxiety", "grid")
# The hand-written fleets of every world's rows (client.evaluation.REFERENCES' names).
REFERENCES = ("random", "always-max", "least-laxity", "spread")


def world_of(name: str) -> Any:
    overrides = next(o for n, _, o in WORLDS if n == name)
    preset = overrides.get("preset", "alternative")
    return world_config(preset, **{k: v for k, v in overrides.items() if k != "preset"})


def references(name: str, seed: int, which: tuple[str, ...] = REFERENCES) -> dict[str, Any]:
    """The hand-written fleets `which` in world `name` on its 100 test days (the seeded ones with `seed`)."""
    world = world_of(name)
    env = FleetEnv(world, InProcessGridLink(world.fleet.case))
    return {policy: r.as_dict() for policy, r in reference_reports(env, 100, seed, which).items()}


def run_world(name: str, seed: int, train: bool, out: Path) -> dict[str, Any]:
    world = world_of(name)
    rows: dict[str, Any] = references(name, seed)
    if train:
        from common.run_profiles import build_spec
        from fedv2g.engine import LocalEngine

        t0 = time.perf_counter()
        cfg = build_spec("quick", {"seed": seed, "world": world.model_dump(mode="json")})
        engine = LocalEngine(cfg, out / "runs" / f"{name}-seed{seed}", progress=False)
        engine.train()
        rows["fedsac (quick)"] = {**evaluate(engine.env, engine.agent, 100).as_dict(),
                                  "train_s": round(time.perf_counter() - t0, 1)}
    return {"world": name, "seed": seed, "rows": rows}


def table(results: list[dict[str, Any]]) -> str:
    lines = ["| world | what it switches | policy | sum | power | anxiety | grid | sigma_g (MW) |",
             "|---|---|---|---|---|---|---|---|"]
    what = {n: w for n, w, _ in WORLDS}
    for res in results:
        for policy, r in res["rows"].items():
            cells = " | ".join(f"{r[k]:.1f}" for k in COMPONENTS)
            lines.append(f"| {res['world']} | {what[res['world']]} | {policy} (seed {res['seed']}) | {cells} "
                         f"| {r['sigma_g_mw']:.4f} |")
    for algo, name in PAPER_NAMES.items():
        vals = (PAPER_TABLE_I[algo][k] for k in COMPONENTS)
        lines.append(f"| paper's Table I | | {name} (paper) | " + " | ".join(str(v) for v in vals) + " | |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.readings", description=__doc__.splitlines()[0])
    p.add_argument("--worlds", nargs="*", default=[n for n, _, _ in WORLDS], help="which worlds (default: all)")
    p.add_argument("--seeds", nargs="*", type=int, default=[0])
    p.add_argument("--no-train", action="store_true", help="only the hand-written fleets' rows (REFERENCES)")
    p.add_argument("--out", type=Path, default=Path("docs/sensitivity"))
    args = p.parse_args(argv)
    unknown = [w for w in args.worlds if w not in {n for n, _, _ in WORLDS}]
    if unknown:
        p.error(f"unknown worlds {unknown}; choose from {[n for n, _, _ in WORLDS]}")
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.worlds:
        for seed in args.seeds:
            path = args.out / f"{name}-seed{seed}.json"
            if path.exists() and (args.no_train or "fedsac (quick)" in json.loads(path.read_text())["rows"]):
                res = json.loads(path.read_text())
                missing = tuple(r for r in REFERENCES if r not in res["rows"])
                if missing:  # a world written before a reference was added: only the missing ones are run
                    rows = {**references(name, seed, missing), **res["rows"]}
                    res["rows"] = {**{r: rows[r] for r in REFERENCES}, **rows}
                    path.write_text(json.dumps(res, indent=1))
                    print(f"{name} seed {seed}: " + ", ".join(f"{k} {rows[k]['sum']:.1f}" for k in missing), flush=True)
                continue
            res = run_world(name, seed, not args.no_train, args.out)
            path.write_text(json.dumps(res, indent=1))
            print(f"{name} seed {seed}: " + ", ".join(f"{k} {v['sum']:.1f}" for k, v in res["rows"].items()),
                  flush=True)
    order = {n: i for i, (n, _, _) in enumerate(WORLDS)}
    results = sorted((json.loads(f.read_text()) for f in args.out.glob("*-seed*.json")),
                     key=lambda r: (order.get(r["world"], 99), r["seed"]))
    (args.out / "table.md").write_text(table(results) + "\n")
    print(json.dumps({"worlds": len(results), "table": str(args.out / "table.md")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
