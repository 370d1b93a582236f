"""The paper's budget on one device: time per episode of the paper profile of fedsac, and the projected total.

    python -m bench.paper_gpu [--device cuda] [--episodes 30]

Runs the first `--episodes` episodes of the `paper` profile (30 EVs, 24 gradient steps of batch 512 per
episode once each EV holds 512 transitions, i.e. from episode 22 on) with the local engine on `--device`,
times the warm-up episodes (environment and grid only) and the learning episodes apart, and projects the
paper's 6 rounds x 5000 episodes from the learning episodes' median. One short run is enough: about
two minutes on a GPU. With `--device cpu` it gives the CPU projection. Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> int:
    import torch

    from client.training import run_episode
    from common.run_profiles import build_spec
    from fedv2g.engine import LocalEngine

    p = argparse.ArgumentParser(prog="python -m bench.paper_gpu", description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--episodes", type=int, default=30, help="episodes to time (at least 24: 22 warm-up + 2)")
    args = p.parse_args(argv)
    cfg = build_spec("paper", {"device": args.device})
    warmup = -(-cfg.learning_starts // 24)
    if args.episodes < warmup + 2:
        p.error(f"--episodes must be at least {warmup + 2} (the warm-up is {warmup} episodes)")
    with tempfile.TemporaryDirectory() as tmp:
        engine = LocalEngine(cfg, Path(tmp), progress=False)
        times = []
        for episode in range(args.episodes):
            t0 = time.perf_counter()
            run_episode(engine.env, engine.agent, cfg.seed, episode, grid_reward=True, learn=True, loop=engine.loop)
            if args.device.startswith("cuda"):
                torch.cuda.synchronize()
            times.append(time.perf_counter() - t0)
    env_s = statistics.median(times[1:warmup])
    learn_s = statistics.median(times[warmup:])
    total_episodes = cfg.num_server_rounds * cfg.episodes_per_round
    out = {
        "device": args.device,
        "device_name": torch.cuda.get_device_name() if args.device.startswith("cuda") else "cpu",
        "torch": torch.__version__, "episodes_timed": args.episodes,
        "warmup_episode_s": round(env_s, 4), "learning_episode_s": round(learn_s, 4),
        "update_s": round((learn_s - env_s) / cfg.gradient_steps, 5),
        "round_s": round(learn_s * cfg.episodes_per_round, 1),
        "projected_total_h": round(learn_s * total_episodes / 3600.0, 2),
        "paper_budget": f"{cfg.num_server_rounds} rounds x {cfg.episodes_per_round} episodes x "
                        f"{cfg.gradient_steps} gradient steps, {cfg.num_evs} EVs, batch {cfg.batch_size}",
    }
    print(f"{args.device}: {learn_s:.3f} s per learning episode, {out['round_s'] / 60:.1f} min per round, "
          f"projected {out['projected_total_h']:.1f} h for the paper's budget")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
