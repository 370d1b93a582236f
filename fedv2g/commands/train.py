"""`fedv2g train` and `fedv2g evaluate`: the local engine and the held-out evaluation."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from common.ev_world.config import world_fields
from common.run_options import add_spec_options, spec_names, spec_options
from common.run_profiles import PROFILES, build_spec
from common.run_spec import RunSpec
from common.saved_run_config import from_train_config


def register(subparsers: argparse._SubParsersAction) -> None:
    train = subparsers.add_parser(
        "train", help="train the EV fleet in one process (fast local engine)",
        description="Train the 30-EV fleet on the in-process grid: rounds of episodes, FedAvg for fedsac, "
        "a checkpoint per round, then the held-out evaluation.",
    )
    train.add_argument("--profile", default="quick", choices=tuple(PROFILES),
                       help="named settings (common.run_profiles.PROFILES): quick, a budget of about 3 min on 2 CPU "
                       "cores (the default); paper, the paper's 6 x 5000 episodes and agent (the run settings' "
                       "defaults); the options below override it")
    train.add_argument("--config", type=Path, default=None,
                       help="JSON file of run settings (common.run_spec.RunSpec fields) over the profile's")
    train.add_argument("--out", type=Path, default=Path("runs/fedsac-quick"), help="run folder")
    train.add_argument("--no-evaluate", action="store_true", help="skip the held-out evaluation at the end")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.add_argument("--wandb", choices=("off", "offline", "online"), default="off",
                       help="the run's scalars to Weights & Biases too (offline: kept in OUT/wandb for `wandb "
                       "sync`; the wandb extra); TensorBoard's event files are written either way")
    add_spec_options(train, spec_names("local"))
    train.set_defaults(func=run_train)

    ev = subparsers.add_parser(
        "evaluate", help="evaluate a checkpoint on the held-out weekdays (Table I)",
        description="Run a checkpoint's policy on held-out weekdays: rewards per component, sigma_g, voltages; "
        "with the hand-written fleets beside it (random, always-charge-at-maximum, rule-based, least laxity, spread).",
    )
    ev.add_argument("--checkpoint", type=Path, required=True,
                    help="a local run's checkpoints/round-NNN.pt, or a distributed run's server/global-round-NNN.npz")
    ev.add_argument("--eval-days", "--days", dest="days", type=int, default=RunSpec.model_fields["eval_days"].default,
                    help="held-out weekdays to evaluate on")
    ev.add_argument("--json", action="store_true", help="print one JSON object")
    ev.add_argument("--no-baselines", action="store_true", help="evaluate the checkpoint only")
    ev.add_argument("--out", type=Path, default=None,
                    help="folder for eval.json, table.md and power_change.png (default: the run's "
                    "evaluations/<checkpoint>-<days>d-<protocol>-<test action>, beside its own results)")
    ev.add_argument("--overwrite", action="store_true",
                    help="replace the results a folder already holds (refused otherwise)")
    ev.add_argument("--against", type=Path, default=None,
                    help="a `sac` run's checkpoint (no grid reward): Table I (b)'s decline of sigma_g against it")
    ev.add_argument("--test-protocol", choices=["continuous", "independent-days"], default=None,
                    help="test the policy under this protocol instead of its world's (docs/modeling-choices.md)")
    ev.add_argument("--test-action", choices=["mean", "sample"], default=None,
                    help="the trained policy's test action: its mean or a seeded draw (default: the run's test-action)")
    ev.add_argument("--device", default="cpu")
    ev.set_defaults(func=run_evaluate)


def _fail(command: str, exc: BaseException) -> int:
    print(f"fedv2g {command}: error: {exc}", file=sys.stderr)
    return 2


def run_train(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from fedv2g.engine import LocalEngine

    overrides: dict[str, Any] = {}
    try:
        if args.config is not None:
            overrides.update(from_train_config(json.loads(args.config.read_text())))  # earlier layout too
        flags = spec_options(args, spec_names("local"))
        if "world" in flags and isinstance(overrides.get("world"), dict):  # over the file's readings
            given = flags["world"]
            flags["world"] = {**overrides["world"], **world_fields(given)}
        config = build_spec(args.profile, {**overrides, **flags})
        if args.out.exists() and any(args.out.glob("checkpoints/*.pt")) and not config.resume:
            raise ValueError(f"{args.out} already holds a run; pass --resume to continue it or choose another --out")
        engine = LocalEngine(config, args.out, progress=not args.no_progress, wandb=args.wandb)
        if config.resume:
            start = engine.resume()
            print(f"resuming {args.out} at round {start} of {config.num_server_rounds}", file=sys.stderr)
    except (ValidationError, ValueError, OSError, json.JSONDecodeError) as exc:
        return _fail("train", exc)
    engine.train()
    from fedv2g.plots import plot_training

    plot_training(args.out / "metrics.csv", args.out / "training.png")
    last = engine.checkpoint_path(config.num_server_rounds - 1)
    print(f"trained {config.algo}: checkpoints in {last.parent}, metrics in {args.out / 'metrics.csv'}, "
          f"curves in {args.out / 'training.png'}")
    if args.no_evaluate:
        return 0
    # the run's own results, in the folder this command made (or resumed)
    return _evaluate(last, config.eval_days, args.out, as_json=False, baselines=True, device=config.device,
                     overwrite=True)


def run_evaluate(args: argparse.Namespace) -> int:
    return _evaluate(args.checkpoint, args.days, args.out, args.json, not args.no_baselines, args.device,
                     against=args.against, test_protocol=args.test_protocol, test_action=args.test_action,
                     overwrite=args.overwrite)


TABLE, FIGURE = "table.md", "power_change.png"  # beside fedv2g.results.EVAL_FILE


def evaluation_folder(checkpoint: Path, run_dir: Path, days: int, protocol: str, action: str) -> Path:
    """Where `fedv2g evaluate` writes without --out: a folder of the run's named by what the evaluation was,
    so that it never replaces the run's own eval.json (written by its training) or another evaluation's."""
    return run_dir / "evaluations" / f"{checkpoint.stem}-{days}d-{protocol}-{action}"


def _evaluate(checkpoint: Path, days: int, out: Path | None, as_json: bool, baselines: bool, device: str,
              against: Path | None = None, test_protocol: str | None = None, test_action: str | None = None,
              overwrite: bool = False) -> int:
    from client.agents import CheckpointMismatchError
    from client.envs.fleet_env import FleetEnv
    from client.envs.grid_link import InProcessGridLink
    from client.evaluation import (
        SAMPLED_TEST_SEED,
        evaluate_trained,
        markdown_table,
        reference_reports,
        sigma_g_decline,
    )
    from common.files import atomic_write
    from fedv2g.engine import agent_from_checkpoint
    from fedv2g.global_model import agent_from_global_round, is_global_round
    from fedv2g.plots import plot_power_change
    from fedv2g.results import EVAL_FILE, write_eval

    try:
        if is_global_round(checkpoint):  # a distributed run's global model (the ServerApp's)
            agent, cfg = agent_from_global_round(checkpoint, device)
        else:
            agent, cfg = agent_from_checkpoint(checkpoint, device)
        run_dir = checkpoint.parent.parent  # checkpoints/round-NNN.pt, server/global-round-NNN.npz
        world, algo, seed = cfg.world_config(), cfg.algo, cfg.seed
        mode = test_action or cfg.test_action
        if test_protocol is not None:
            world = world.model_copy(update={"test_protocol": test_protocol})
        out = out or evaluation_folder(checkpoint, run_dir, days, world.test_protocol, mode)
        held = [out / name for name in (EVAL_FILE, TABLE, FIGURE) if (out / name).exists()]
        if held and not overwrite:
            raise ValueError(f"{held[0]} exists: its results are kept; choose another --out, or pass --overwrite "
                             "to replace them")
        env = FleetEnv(world, InProcessGridLink(world.fleet.case))
        if list(env.ev_indices) != list(agent.agent_ids):
            raise CheckpointMismatchError(f"checkpoint {checkpoint} holds EVs {agent.agent_ids}, "
                                          f"the world has {env.ev_indices.tolist()}")
        trace: list[float] = []
        reports = {algo: evaluate_trained(env, agent, days, mode, trace=trace)}
        reference = None
        if against is not None:
            ref_agent, ref_cfg = agent_from_checkpoint(against, device)
            if ref_cfg.algo != "sac":
                raise ValueError(f"--against {against}: a {ref_cfg.algo!r} run; Table I (b) compares against 'sac' "
                                 "(SAC without the grid reward)")
            if ref_cfg.world_config().model_copy(update={"test_protocol": world.test_protocol}) != world:
                raise ValueError(f"--against {against} was trained in another world than {checkpoint}")
            reference = "sac (--against)"
            reports[reference] = evaluate_trained(env, ref_agent, days, mode)
    except (ValueError, OSError, CheckpointMismatchError) as exc:
        return _fail("evaluate", exc)
    if baselines:
        reports.update(reference_reports(env, days, seed))
    out.mkdir(parents=True, exist_ok=True)
    doc: dict[str, dict[str, object]] = {name: r.as_dict() for name, r in reports.items()}
    doc[algo]["test_action"] = mode  # the trained policy's: its mean, or its draws from SAMPLED_TEST_SEED
    if mode == "sample":
        doc[algo]["test_seed"] = SAMPLED_TEST_SEED
    if reference is not None:
        for name, r in reports.items():
            doc[name]["sigma_g_decline"] = sigma_g_decline(r.sigma_g_mw, reports[reference].sigma_g_mw)
    write_eval(out / EVAL_FILE, doc, {"algo": algo, "seed": seed})
    from common.algorithms import head

    drawn = f"its seeded draws (seed {SAMPLED_TEST_SEED})" if mode == "sample" else "its mean action"
    table = (markdown_table(reports, reference=reference)
             + f"\n{algo}: the {head(algo)} policy head, tested by {drawn}")
    atomic_write(out / TABLE, table + "\n")
    plot_power_change(trace, out / FIGURE, f"{algo}: g_t on {days} held-out weekdays")
    if as_json:
        print(json.dumps(doc))
    else:
        print(table)
        print(f"\nresults: {out / EVAL_FILE}, {out / TABLE}, {out / FIGURE}")
    return 0
