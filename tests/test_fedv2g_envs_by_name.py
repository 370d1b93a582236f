"""The environments by name (fedv2g.envs): gymnasium's and PettingZoo's API checks, render(), a video of
one episode, and docs/environments.md's Stable-Baselines3 example as written."""

from __future__ import annotations

import re

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

import fedv2g.envs
from fedv2g.loopback_launcher import REPO


def test_ev_by_name_passes_gymnasium_check_and_carries_the_world_fields():
    env = gymnasium.make("fedv2g/EV-v0", preset="table-i", observe_grid=True)
    check_env(env.unwrapped, skip_render_check=True)
    assert env.observation_space.shape == (55,)  # observe_grid's two readings beyond the 53
    assert env.unwrapped.fleet.config.preset == "table-i"
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.0], dtype=np.float32))
    assert info["r_grid"] == 0.0  # alone on its grid: g_t is its own g_i,t


def test_the_fleet_factory_passes_pettingzoo_parallel_api_test():
    env = fedv2g.envs.parallel_env()
    parallel_api_test(env, num_cycles=30)
    assert len(env.possible_agents) == 30


def test_rgb_array_render_draws_each_slot():
    env = gymnasium.make("fedv2g/EV-v0", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert first.shape == (480, 640, 3) and first.dtype == np.uint8
    env.step(np.array([1.0], dtype=np.float32))
    after = env.render()
    assert after.shape == first.shape and not np.array_equal(after, first)
    with pytest.raises(ValueError, match="render_mode"):
        fedv2g.envs.make_ev(render_mode="ansi")


def test_record_video_writes_one_episode(tmp_path):
    pytest.importorskip("moviepy", reason="RecordVideo's writer is the video extra (in dev)")
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(gymnasium.make("fedv2g/EV-v0", render_mode="rgb_array"), str(tmp_path),
                      episode_trigger=lambda episode: episode == 0, disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        done = terminated or truncated
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 10_000, videos


def test_the_docs_stable_baselines3_example_runs(capsys):
    pytest.importorskip("stable_baselines3")
    text = (REPO / "docs" / "environments.md").read_text()
    block = re.search(r"## Stable-Baselines3.*?```python\n(.*?)```", text, re.S)
    assert block is not None
    exec(compile(block.group(1), "docs/environments.md", "exec"), {})  # noqa: S102 - the docs' own code
    assert re.search(r"one test day: reward -?\d+\.\d\d", capsys.readouterr().out)
