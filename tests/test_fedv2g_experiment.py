"""`fedv2g experiment`: two algorithms x two seeds end to end, a stop in the middle and the resume, tables."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from repo_paths import REPO

from client.evaluation import REFERENCES, SAMPLED_TEST_SEED
from common.stats import mean_ci
from fedv2g.results import SCHEMA, read_eval, write_eval
from fedv2g.tables import SAMPLED, summarise

CMD = [sys.executable, "-m", "fedv2g", "experiment", "run", "--profile", "tiny", "--seeds", "0", "1",
       "--algos", "sac-marl", "fedsac", "--no-progress"]


@pytest.mark.slow
def test_experiment_runs_resumes_after_a_stop_and_never_redoes_a_finished_run(tmp_path: Path) -> None:
    out = tmp_path / "study"
    proc = subprocess.Popen([*CMD, "--out", str(out)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    first = out / "runs" / "sac-marl-seed0" / "eval.json"
    deadline = time.monotonic() + 300
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert first.exists(), proc.communicate()[1][-2000:]
    os.killpg(proc.pid, signal.SIGKILL)  # a stop in the middle: the next run has started, none after it ended
    proc.wait()
    assert not (out / "table.md").exists()
    stamp = first.stat().st_mtime_ns
    done = subprocess.run([*CMD, "--out", str(out)], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert first.stat().st_mtime_ns == stamp  # the finished run was not redone
    for algo in ("sac-marl", "fedsac"):
        for seed in (0, 1):
            run = out / "runs" / f"{algo}-seed{seed}"
            assert read_eval(run / "eval.json").policies[algo]["days"] == 3
            assert sorted(p.name for p in (run / "checkpoints").glob("*.pt")) == ["round-000.pt", "round-001.pt"]
    table = json.loads((out / "table.json").read_text())
    learned = {"sac-marl", "fedsac"}
    assert set(table["algorithms"]) == {*learned, *(a + SAMPLED for a in learned), *REFERENCES, "clairvoyant"}
    sampled = read_eval(out / "runs" / "fedsac-seed0" / "eval.json").policies["fedsac" + SAMPLED]
    assert sampled["test_seed"] == SAMPLED_TEST_SEED
    assert table["algorithms"]["fedsac" + SAMPLED]["test_action"] == "sample"
    assert "place" in table["algorithms"]["rule-based"] and "| rule-based |" in (out / "table.md").read_text()
    ref = table["algorithms"]["clairvoyant"]
    assert ref["place"]["mean"] == 1.0 and ref["upper_bound_place"]["mean"] >= 1.0
    assert table["algorithms"]["always-max"]["sum"]["mean"] <= ref["upper_bound_sum"]
    assert "place" in table["algorithms"]["fedsac"]
    assert table["algorithms"]["fedsac"]["seeds"] == [0, 1] and 0 <= table["fedsac_vs_sac_marl"]["p"] <= 1
    assert "Welch's t" in (out / "table.md").read_text()
    assert len(json.loads((out / "runs" / "fedsac-seed0" / "g_test.json").read_text())) == 3 * 24
    figs = subprocess.run([sys.executable, "-m", "fedv2g", "experiment", "figures", "--out", str(out)], cwd=REPO,
                          capture_output=True, text=True, timeout=300)
    assert figs.returncode == 0, figs.stderr[-2000:]
    for name in ("fig6_fedsac_reward_components", "fig7_trip_kind1", "fig8_trip_kind2", "fig10_power_change",
                 "fig11_training_curves"):
        for ext in ("png", "pdf"):
            assert (out / "figures" / f"{name}.{ext}").stat().st_size > 1000
    # a changed setting is refused, naming it
    settings = json.loads((out / "experiment.json").read_text())
    settings["spec"]["episodes-per-round"] = 7
    (out / "experiment.json").write_text(json.dumps(settings))
    done = subprocess.run([*CMD, "--out", str(out)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "spec.episodes-per-round = 7 in the experiment, 1 now" in done.stderr


def old_world(world) -> dict:
    """A world as the earlier layout held it, whose fleet named its size n_evs and its prices their folder
    data_dir."""
    data = world.model_dump(mode="json")
    data["fleet"]["n_evs"] = data["fleet"].pop("num_evs")
    data["prices"]["data_dir"] = data["prices"].pop("dir")
    return data


def test_an_experiment_file_of_the_earlier_layout_is_read_as_its_settings(tmp_path: Path) -> None:
    """experiment.json as the local engine's earlier config wrote it (rounds, loop, agent and the whole world
    under "train") holds the same runs as the profile's spec: accepted, then recorded in the spec's layout;
    a setting changed in it is refused, named as the spec names it."""
    from common.ev_world.config import world_config
    from fedv2g.experiment import EXPERIMENT_FILE, check_settings

    train = {"rounds": 2, "episodes_per_round": 1,
             "loop": {"gradient_steps_per_episode": 2, "day_end": "auto", "reward_scale": 1.0, "n_step": 1,
                      "learning_starts": 24},
             "agent": {"init_alpha": 0.02, "batch_size": 16, "idle_band": 0.05, "gamma": 0.9},
             "world": old_world(world_config(fleet={"num_evs": 4})), "sync_targets": False,
             "episode_batching": False, "eval_days": 3}
    quick = {"rounds": 3, "episodes_per_round": 40,
             "agent": {"init_alpha": 0.02, "batch_size": 128, "idle_band": 0.05, "gamma": 0.9},
             "loop": {"gradient_steps_per_episode": 12, "learning_starts": 128}}
    path = tmp_path / EXPERIMENT_FILE
    path.write_text(json.dumps({"profile": "tiny", "quick": quick, "train": train}))
    check_settings(tmp_path, "tiny")
    recorded = json.loads(path.read_text())
    assert set(recorded) == {"profile", "spec", "tuning"} and recorded["spec"]["num-evs"] == 4
    path.write_text(json.dumps({"profile": "tiny", "quick": quick, "train": {**train, "episodes_per_round": 7}}))
    with pytest.raises(ValueError, match="spec.episodes-per-round = 7 in the experiment, 1 now"):
        check_settings(tmp_path, "tiny")


def test_each_head_runs_with_its_tuning_and_a_changed_tuning_is_refused(tmp_path: Path) -> None:
    """A study runs the discrete head with HEAD_TUNING's settings over the profile's and the Gaussian as the profile
    sets it; experiment.json records the tuning, and a folder whose tuning differs is refused, naming it."""
    from common.run_profiles import HEAD_TUNING, build_spec
    from fedv2g.experiment import EXPERIMENT_FILE, check_settings, run_config

    discrete, gaussian = run_config("study", "fedsac-discrete", 1), run_config("study", "fedsac", 1)
    assert discrete == build_spec("study", {**HEAD_TUNING["discrete"], "algo": "fedsac-discrete", "seed": 1})
    assert (discrete.reward_scale, discrete.ev_phase, discrete.test_action) == (0.1, True, "sample")
    assert gaussian == build_spec("study", {"algo": "fedsac", "seed": 1}) and gaussian.reward_scale == 1.0
    assert build_spec("quick-discrete") == build_spec("quick", HEAD_TUNING["discrete"])  # the main job's
    check_settings(tmp_path, "tiny")
    settings = json.loads((tmp_path / EXPERIMENT_FILE).read_text())
    assert settings["tuning"]["discrete"] == {"reward-scale": 0.1, "ev-phase": True, "test-action": "sample"}
    settings["tuning"]["discrete"]["reward-scale"] = 1.0
    (tmp_path / EXPERIMENT_FILE).write_text(json.dumps(settings))
    with pytest.raises(ValueError, match="tuning.discrete.reward-scale = 1.0 in the experiment, 0.1 now"):
        check_settings(tmp_path, "tiny")


def test_summary_confidence_intervals_decline_and_welch() -> None:
    m, h = mean_ci([1.0, 2.0, 3.0])
    assert m == 2.0 and h == pytest.approx(4.302653 * 1.0 / math.sqrt(3), rel=1e-6)  # t(0.975, 2) * sd / sqrt(n)
    rows = [{"algo": a, "seed": s, "sum": v, "power": 0.0, "anxiety": 0.0, "grid": v, "sigma_g_mw": g}
            for a, s, v, g in [("sac", 0, -50.0, 0.5), ("sac", 1, -52.0, 0.4), ("fedsac", 0, -30.0, 0.1),
                               ("fedsac", 1, -32.0, 0.1), ("sac-marl", 0, -40.0, 0.2), ("sac-marl", 1, -41.0, 0.2)]]
    s = summarise(rows)
    assert s["algorithms"]["fedsac"]["sigma_g_decline_pct"]["mean"] == pytest.approx((80.0 + 75.0) / 2)
    assert s["algorithms"]["sac"]["sigma_g_decline_pct"]["mean"] == 0.0
    assert s["fedsac_vs_sac_marl"]["t"] > 0 and s["fedsac_vs_sac_marl"]["p"] < 0.05


def test_unknown_experiment_profile_or_algorithm_is_a_clear_error(tmp_path: Path) -> None:
    bad = subprocess.run([sys.executable, "-m", "fedv2g", "experiment", "run", "--profile", "huge", "--out",
                          str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "unknown experiment profile 'huge'" in bad.stderr
    bad = subprocess.run([sys.executable, "-m", "fedv2g", "experiment", "run", "--algos", "a2c", "--out",
                          str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "unknown algorithms ['a2c']" in bad.stderr


def test_iqm_and_the_stratified_bootstrap_interval():
    from common.stats import iqm, stratified_bootstrap

    assert iqm([1, 2, 3, 4, 5, 6, 7, 8]) == 4.5  # the mean of 3..6
    assert iqm([0, 1, 1, 1, 100]) < 2  # an outlier seed-day moves it little
    rng = np.random.default_rng(0)
    seeds = [rng.normal(m, 1.0, 100) for m in (0.0, 0.5, -0.5)]
    mean, lo, hi = stratified_bootstrap(seeds, np.mean, n_boot=500)
    assert lo < mean < hi and hi - lo < 2.0
    one_seed = stratified_bootstrap(seeds[:1], np.mean, n_boot=500)
    assert one_seed[2] - one_seed[1] < hi - lo  # resampling the seeds adds their spread
    with pytest.raises(ValueError, match="at least one value"):
        stratified_bootstrap([[1.0], []], np.mean)


def test_every_committed_evaluation_file_reads_in_the_one_layout(tmp_path: Path) -> None:
    """fedv2g.results.read_eval reads both layouts without a schema key that results/ holds (flat and by
    policy) and schema 1, which write_eval writes: a file written again reads back the same."""
    results = REPO / "results"
    files = sorted({*results.rglob("eval.json"), *results.rglob("references-seed*.json"),
                    *results.rglob("clairvoyant.json")})
    assert len(files) >= 50
    for path in files:
        found = read_eval(path)
        assert found.policies, path
        for name, report in found.policies.items():
            assert {"days", "first_day", "sum", "power", "anxiety", "grid", "sigma_g_mw"} <= set(report), (path, name)
            assert isinstance(report["sum"], float) and "algo" not in report and "seed" not in report
        if path.parent.parent.name == "runs" and path.name == "eval.json":  # an experiment run's
            algo, seed = path.parent.name.rsplit("-seed", 1)
            # its mean test, and its sampled test where the run was made with both (fedv2g.experiment)
            assert list(found.policies) in ([algo], [algo, algo + SAMPLED])
            assert (found.run["algo"], found.run["seed"]) == (algo, int(seed))
        if path.name == "clairvoyant.json":
            assert list(found.policies) == ["clairvoyant"] and "upper_bound_sum" in found.policies["clairvoyant"]
        again = write_eval(tmp_path / path.name, found.policies, found.run)
        assert json.loads(again.read_text())["schema"] == SCHEMA and read_eval(again) == found
    continuous = read_eval(results / "study-table-i" / "continuous" / "fedsac-seed0" / "eval.json")
    assert list(continuous.policies) == ["fedsac", "random", "always-max"] and continuous.run == {}
    (tmp_path / "future.json").write_text(json.dumps({"schema": SCHEMA + 1, "policies": {}}))
    with pytest.raises(ValueError, match=f"schema {SCHEMA + 1}"):
        read_eval(tmp_path / "future.json")


def test_table_and_figures_write_only_into_an_experiments_folder(tmp_path: Path) -> None:
    """A train run's table.md, or a user's figure, is not the experiment commands' to replace."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "table.md").write_text("the run's own table\n")

    def fedv2g(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "fedv2g", "experiment", *args], cwd=REPO, capture_output=True,
                              text=True, timeout=120)

    for action in ("table", "figures"):
        done = fedv2g(action, "--out", str(run))
        assert done.returncode == 2 and f"{run} is not an experiment's folder" in done.stderr, done.stderr
    assert (run / "table.md").read_text() == "the run's own table\n" and sorted(run.iterdir()) == [run / "table.md"]
    exp, figs = tmp_path / "exp", tmp_path / "figs"
    exp.mkdir()
    (exp / "experiment.json").write_text("{}")
    figs.mkdir()
    (figs / "fig10_power_change.png").write_bytes(b"a user's figure")
    done = fedv2g("figures", "--out", str(exp), "--figures", str(figs))
    assert done.returncode == 2 and "fig10_power_change.png exists: its figures are kept" in done.stderr
    assert (figs / "fig10_power_change.png").read_bytes() == b"a user's figure"
    # a deviation of other test days is kept; and one is made only in an experiment's folder
    (exp / "runs").mkdir()
    (exp / "runs" / "deviation-random-seed0.json").write_text('{"days": 5}')
    done = fedv2g("deviation", "--out", str(exp), "--algo", "random", "--days", "3")
    assert done.returncode == 2 and "holds the deviation over 5 test days, not 3: it is kept" in done.stderr
    assert (exp / "runs" / "deviation-random-seed0.json").read_text() == '{"days": 5}'
    done = fedv2g("deviation", "--out", str(run), "--algo", "random")
    assert done.returncode == 2 and f"{run} is not an experiment's folder" in done.stderr
