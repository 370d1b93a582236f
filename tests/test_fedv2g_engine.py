"""The local engine: resume equals uninterrupted, determinism, checkpoints, and clear errors."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from client.agents.config import run_agent_config
from common.algorithms import ALGOS, algorithm
from common.ev_world.config import world_config
from common.run_profiles import build_spec
from common.run_spec import RunSpec, world_text
from fedv2g.engine import LocalEngine, agent_from_checkpoint, load_checkpoint
from fedv2g.results import read_eval

SMALL = {"learning_starts": 24, "gradient_steps": 2, "batch_size": 16}


def small_config(**kw) -> RunSpec:
    return RunSpec(**{"algo": "fedsac", "seed": 3, "num_server_rounds": 3, "episodes_per_round": 2, "num_evs": 4,
                      **SMALL, **kw})


def rows(path):
    with (path / "metrics.csv").open() as f:
        return [{k: v for k, v in r.items() if k != "seconds"} for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    LocalEngine(small_config(), out, progress=False).train()
    return out


def test_resume_ends_where_uninterrupted_ends(uninterrupted, tmp_path):
    out = tmp_path / "resumed"
    LocalEngine(small_config(num_server_rounds=2), out, progress=False).train()  # stopped after round 1
    engine = LocalEngine(small_config(), out, progress=False)
    assert engine.resume() == 2
    engine.train()
    assert rows(out) == rows(uninterrupted)
    a = load_checkpoint(out / "checkpoints" / "round-002.pt")["agent"]["nets"]
    b = load_checkpoint(uninterrupted / "checkpoints" / "round-002.pt")["agent"]["nets"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_same_seed_same_run_other_seed_other_run(uninterrupted, tmp_path):
    LocalEngine(small_config(), tmp_path / "again", progress=False).train()
    assert rows(tmp_path / "again") == rows(uninterrupted)
    LocalEngine(small_config(seed=4), tmp_path / "other", progress=False).train()
    assert rows(tmp_path / "other") != rows(uninterrupted)


def test_fedavg_leaves_every_ev_with_the_global_model(uninterrupted):
    agent, _ = agent_from_checkpoint(uninterrupted / "checkpoints" / "round-002.pt")
    for name, arr in agent.federated_arrays().items():
        assert np.array_equal(arr, np.repeat(arr[:1], len(arr), axis=0)), name
    # temperatures stay local: each EV's alpha followed its own entropy, so they differ
    nets = agent.state_dict()["nets"]
    log_alpha = [v for k, v in nets.items() if "log_alpha" in k]
    assert len(log_alpha) == 1 and log_alpha[0].shape[0] == len(arr)
    assert len(set(log_alpha[0].flatten().tolist())) == len(arr), log_alpha[0]


def test_sac_marl_is_not_averaged(tmp_path):
    LocalEngine(small_config(algo="sac-marl", num_server_rounds=1), tmp_path, progress=False).train()
    agent, _ = agent_from_checkpoint(tmp_path / "checkpoints" / "round-000.pt")
    actor = agent.federated_arrays()
    name = next(iter(actor))
    assert not np.array_equal(actor[name][0], actor[name][1])


def test_resume_refuses_another_configuration(uninterrupted):
    engine = LocalEngine(small_config(seed=9), uninterrupted, progress=False)
    with pytest.raises(ValueError, match=r"written by another run \(seed = 3 in the run, 9 now\); use a new --out"):
        engine.resume()


def test_the_local_engine_refuses_what_only_a_distributed_run_does_and_a_missing_gpu(tmp_path):
    for other in ({"strategy": "krum"}, {"dp_clipping_norm": 1.0}):
        with pytest.raises(ValueError, match="the local engine averages with FedAvg"):
            LocalEngine(small_config(**other), tmp_path / "x", progress=False)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="torch sees no CUDA GPU"):
            LocalEngine(small_config(device="cuda"), tmp_path / "x", progress=False)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"algo": "ppo"}, "algo"), ({"num_server_rounds": 0}, "num_server_rounds"),
     ({"episodes_per_round": -1}, "episodes_per_round"), ({"device": "tpu"}, "device"),
     ({"learning_starts": 0}, "learning_starts")],
)
def test_bad_config_names_the_field(kwargs, field):
    with pytest.raises(ValidationError, match=field):
        RunSpec(**kwargs)


def test_unknown_profile():
    with pytest.raises(ValueError, match="unknown profile 'huge'; choose one of quick, quick-discrete, paper"):
        build_spec("huge")


def test_checkpoint_of_another_network_shape_is_refused(uninterrupted, tmp_path):
    from client.agents import CheckpointMismatchError

    state = load_checkpoint(uninterrupted / "checkpoints" / "round-000.pt")
    # the run it records has a world of shorter price histories: another actor input layer than the agent saved
    state["run_spec"]["world"] = world_text(world_config("paper", prices={"history_hours": 24}))
    bad = tmp_path / "bad.pt"
    torch.save(state, bad)
    with pytest.raises(CheckpointMismatchError, match="actor"):
        agent_from_checkpoint(bad)


def test_cli_errors_are_clear(tmp_path):
    def fedv2g(*args):
        return subprocess.run([sys.executable, "-m", "fedv2g", *args], capture_output=True, text=True, timeout=120)

    out = fedv2g("train", "--algo", "a2c", "--out", str(tmp_path / "x"), "--no-progress")
    assert out.returncode == 2 and "unknown algorithm 'a2c'" in out.stderr
    out = fedv2g("train", "--profile", "huge", "--out", str(tmp_path / "x"))
    assert out.returncode == 2 and "invalid choice: 'huge'" in out.stderr and "'quick'" in out.stderr
    (tmp_path / "cfg.json").write_text(json.dumps({"num_server_rounds": -2}))
    out = fedv2g("train", "--config", str(tmp_path / "cfg.json"), "--out", str(tmp_path / "x"))
    assert out.returncode == 2 and "num-server-rounds" in out.stderr and "greater than or equal to 1" in out.stderr
    out = fedv2g("evaluate", "--checkpoint", str(tmp_path / "missing.pt"))
    assert out.returncode == 2 and "does not exist" in out.stderr


def test_the_agent_is_the_algorithms_and_no_setting_contradicts_it():
    for name in ALGOS:
        assert run_agent_config(small_config(algo=name)).algo == algorithm(name).agent
    # the agent's algorithm is no run setting: only the top-level algo decides it
    with pytest.raises(ValidationError, match="agent\n  Extra inputs are not permitted"):
        small_config(agent={"algo": "td3", "batch_size": 16})


def test_resume_takes_the_last_round_by_number(tmp_path):
    from common.files import numbered_files

    for name in ["round-999.pt", "round-1000.pt", "round-010.pt", "round-best.pt"]:
        (tmp_path / name).touch()
    found = numbered_files(tmp_path, "round-*.pt")
    assert [r for r, _ in found] == [10, 999, 1000] and found[-1][1].name == "round-1000.pt"


@pytest.mark.slow
def test_evaluate_against_sac_reports_the_decline_of_sigma_g(uninterrupted, tmp_path):
    sac = tmp_path / "sac"
    LocalEngine(small_config(algo="sac", num_server_rounds=1), sac, progress=False).train()

    def fedv2g(*args):
        return subprocess.run([sys.executable, "-m", "fedv2g", "evaluate", "--days", "3", "--no-baselines", *args],
                              capture_output=True, text=True, timeout=300)

    done = fedv2g("--checkpoint", str(uninterrupted / "checkpoints" / "round-002.pt"),
                  "--against", str(sac / "checkpoints" / "round-000.pt"), "--out", str(tmp_path / "eval"))
    assert done.returncode == 0, done.stderr
    doc = read_eval(tmp_path / "eval" / "eval.json").policies
    fed, ref = doc["fedsac"], doc["sac (--against)"]
    assert fed["sigma_g_decline"] == pytest.approx(1 - fed["sigma_g_mw"] / ref["sigma_g_mw"])
    assert ref["sigma_g_decline"] == 0.0
    assert "decline vs sac" in (tmp_path / "eval" / "table.md").read_text()
    # the same policies under the other test protocol: one simulation carried across the days
    done = fedv2g("--checkpoint", str(uninterrupted / "checkpoints" / "round-002.pt"),
                  "--against", str(sac / "checkpoints" / "round-000.pt"), "--out", str(tmp_path / "cont"),
                  "--test-protocol", "independent-days")
    assert done.returncode == 0, done.stderr
    cont = read_eval(tmp_path / "cont" / "eval.json").policies["fedsac"]
    assert cont["days"] == 3 and cont["sum"] != fed["sum"]
    # only a sac run is Table I (b)'s reference
    done = fedv2g("--checkpoint", str(sac / "checkpoints" / "round-000.pt"),
                  "--against", str(uninterrupted / "checkpoints" / "round-002.pt"))
    assert done.returncode == 2 and "Table I (b) compares against 'sac'" in done.stderr


def test_evaluate_never_replaces_results_it_did_not_make(uninterrupted, tmp_path):
    """A user's evaluation beside a finished run: its own folder named by checkpoint, days, protocol and test
    action; the run's eval.json and table.md untouched; the same evaluation again is refused unless --overwrite."""
    import shutil

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    shutil.copy(uninterrupted / "checkpoints" / "round-002.pt", run / "checkpoints" / "round-002.pt")
    own = {name: f"the run's own {name}\n" for name in ("eval.json", "table.md")}
    for name, text in own.items():
        (run / name).write_text(text)

    def evaluate(*args):
        return subprocess.run([sys.executable, "-m", "fedv2g", "evaluate", "--days", "2", "--no-baselines",
                               "--checkpoint", str(run / "checkpoints" / "round-002.pt"), *args],
                              capture_output=True, text=True, timeout=300)

    done = evaluate()
    assert done.returncode == 0, done.stderr
    folder = run / "evaluations" / "round-002-2d-continuous-mean"
    assert read_eval(folder / "eval.json").policies["fedsac"]["days"] == 2
    assert {name: (run / name).read_text() for name in own} == own
    first = (folder / "eval.json").read_bytes()
    again = evaluate()
    assert again.returncode == 2 and f"{folder / 'eval.json'} exists" in again.stderr and "--overwrite" in again.stderr
    assert (folder / "eval.json").read_bytes() == first
    refused = evaluate("--out", str(run))  # the run's folder named by hand: its results are kept too
    assert refused.returncode == 2 and "exists: its results are kept" in refused.stderr
    assert {name: (run / name).read_text() for name in own} == own
    replaced = evaluate("--out", str(run), "--overwrite")
    assert replaced.returncode == 0, replaced.stderr
    assert read_eval(run / "eval.json").policies["fedsac"]["days"] == 2


@pytest.mark.parametrize("algo", ["sac", "sac-marl", "ddpg-marl", "td3-marl", "fedsac"])
def test_every_algorithm_builds_on_every_profile(algo):
    # SAC's temperature in a profile is left out of DDPG's and TD3's agents; a field of no agent is an error
    for profile in ("quick", "paper"):
        agent = run_agent_config(build_spec(profile, {"algo": algo}))
        assert agent.batch_size == (128 if profile == "quick" else 512)
        assert hasattr(agent, "init_alpha") == (algo in ("sac", "sac-marl", "fedsac"))
    with pytest.raises(ValueError, match="bogus\n  Extra inputs are not permitted"):
        build_spec("quick", {"algo": algo, "bogus": 1})


def test_the_agents_shapes_come_from_the_worlds_spaces(tmp_path):
    """A shorter price history and another discharge bound reach the agent without any other change."""
    world = {"preset": "table-i", "prices": {"history_hours": 24}, "battery": {"a_min": -0.1}}
    cfg = build_spec("quick", {"algo": "fedsac", "world": world, "num_evs": 2})
    agent_cfg = run_agent_config(cfg)
    assert (agent_cfg.obs_dim, agent_cfg.act_dim, agent_cfg.action_low, agent_cfg.action_high) == (29, 1, -0.1, 1.0)
    engine = LocalEngine(cfg, tmp_path / "run", progress=False)
    assert engine.agent.nets["actor"].trunk.layers[0].weight.shape == (2, 29, 128)
    obs = engine.env.reset(seed=0)
    a = engine.agent.act(obs)
    assert obs.shape == (2, 29) and np.all((a >= -0.1) & (a <= 1.0))


def test_continuous_training_carries_each_ev_from_one_episode_into_the_next(tmp_path):
    """train_protocol 'continuous': episode e starts with the SoC episode e - 1 ended with, across rounds and
    through a resume (the fleet's state is in the checkpoint); 'independent-days' draws it afresh."""
    from client.envs.fleet_env import FleetEnv
    from client.envs.grid_link import InProcessGridLink
    from client.training import run_episode

    cfg = small_config(num_server_rounds=1, episodes_per_round=3)
    assert cfg.world_config().train_protocol == "continuous"
    engine = LocalEngine(cfg, tmp_path / "run", progress=False)
    ends = []
    for e in range(3):
        run_episode(engine.env, engine.agent, cfg.seed, e, grid_reward=True, learn=True, loop=engine.loop)
        ends.append(engine.env.carry_state().soc.copy())
        nxt = FleetEnv(cfg.world_config(), InProcessGridLink())
        nxt.restore_carry(engine.env.carry_state())
        nxt.reset(seed=1, options={"carry": True})
        np.testing.assert_array_equal(nxt._soc, ends[-1])  # noqa: SLF001 - the state the next slot starts from
    fresh = small_config(world={"preset": "paper", "train_protocol": "independent-days"}, num_server_rounds=1,
                         episodes_per_round=2)
    other = LocalEngine(fresh, tmp_path / "fresh", progress=False)
    run_episode(other.env, other.agent, cfg.seed, 0, grid_reward=True, learn=True, loop=other.loop)
    soc_end = other.env.carry_state().soc.copy()
    other.env.reset(seed=5, options={"episode": 1})
    assert not np.array_equal(other.env._soc, soc_end)  # noqa: SLF001

    # resume: a run stopped after round 0 continues the simulation where the uninterrupted one does
    full, part = tmp_path / "full", tmp_path / "part"
    LocalEngine(small_config(num_server_rounds=2), full, progress=False).train()
    LocalEngine(small_config(num_server_rounds=1), part, progress=False).train()
    assert load_checkpoint(part / "checkpoints" / "round-000.pt")["fleet_carry"] is not None
    resumed = LocalEngine(small_config(num_server_rounds=2), part, progress=False)
    assert resumed.resume() == 1
    resumed.train()
    assert rows(part) == rows(full)


def test_tensorboard_has_every_reward_part_per_episode(uninterrupted):
    pytest.importorskip("tensorboard", reason="the tracking extra (in dev)")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    board = EventAccumulator(str(uninterrupted / "tensorboard"))
    board.Reload()
    tags = board.Tags()["scalars"]
    assert {f"reward/{k}" for k in ("sum", "power", "anxiety", "grid")} <= set(tags), tags
    assert [e.step for e in board.Scalars("reward/sum")] == list(range(6))  # 3 rounds x 2 episodes


def test_wandb_offline_records_the_run(tmp_path, monkeypatch):
    pytest.importorskip("wandb", reason="the wandb extra (in dev)")
    monkeypatch.setenv("WANDB_SILENT", "true")
    out = tmp_path / "wb"
    LocalEngine(small_config(num_server_rounds=1), out, progress=False, wandb="offline").train()
    runs = list((out / "wandb").glob("offline-run-*"))
    assert len(runs) == 1 and list(runs[0].glob("*.wandb")), sorted(p.name for p in (out / "wandb").iterdir())
    with pytest.raises(ValueError, match="choose off, offline or online"):
        LocalEngine(small_config(num_server_rounds=1), out, progress=False, wandb="cloud")


def test_a_checkpoint_of_the_earlier_layout_is_read_as_its_run(uninterrupted, tmp_path):
    """Format 1 held the local engine's earlier config ("train_config": rounds, loop and agent sections, a
    whole world with the fleet); it is read as the same run, evaluated and resumed as before."""
    state = load_checkpoint(uninterrupted / "checkpoints" / "round-002.pt")
    spec = RunSpec.from_flower(state["run_spec"])
    world = spec.world_config().model_dump(mode="json")
    world["fleet"]["n_evs"] = world["fleet"].pop("num_evs")  # the fleet size's key in that layout
    world["prices"]["data_dir"] = world["prices"].pop("dir")  # and the price folder's
    old = {"algo": spec.algo, "seed": spec.seed, "rounds": spec.num_server_rounds,
           "episodes_per_round": spec.episodes_per_round,
           "loop": {"gradient_steps_per_episode": spec.gradient_steps, "day_end": spec.day_end,
                    "reward_scale": spec.reward_scale, "n_step": spec.n_step, "learning_starts": spec.learning_starts},
           "agent": {"batch_size": spec.batch_size, "init_alpha": spec.init_alpha, "idle_band": spec.idle_band,
                     "gamma": spec.gamma},
           "world": world, "sync_targets": False, "episode_batching": False, "eval_days": spec.eval_days,
           "device": "cpu", "torch_threads": 0}
    earlier = {k: v for k, v in state.items() if k not in ("format", "run_spec")}
    path = tmp_path / "checkpoints" / "round-002.pt"
    path.parent.mkdir()
    torch.save({**earlier, "version": 1, "train_config": old}, path)
    agent, cfg = agent_from_checkpoint(path)
    assert cfg == spec
    mine, _ = agent_from_checkpoint(uninterrupted / "checkpoints" / "round-002.pt")
    assert all(np.array_equal(a, mine.federated_arrays()[k]) for k, a in agent.federated_arrays().items())
    assert LocalEngine(spec, tmp_path, progress=False).resume() == 3
    with pytest.raises(ValueError, match="seed = 3 in the run, 4 now"):
        LocalEngine(spec.model_copy(update={"seed": 4}), tmp_path, progress=False).resume()
