"""The training loop of Algorithm 1, shared by the local engine (N EVs) and an EV client (N = 1).

One episode: every EV observes, acts, and the fleet steps slot by slot (the grid answers each
slot); each transition goes to the EV's own replay buffer; after the episode, the gradient steps.
The learning reward follows the algorithm: `sac` learns without the grid reward (the paper's
ablation), every other algorithm with it; the metrics always report every component with the
paper's weights, so that algorithms compare on the same scale (Table I).

Everything random is seeded from (run seed, episode number, EV index), never from a counter that
depends on how the run was split into processes or rounds: a resumed run, or an EV client
process, draws exactly what the uninterrupted local run draws.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from client.agents import AnyAgentConfig, BatchedAgent, make_agent
from client.envs.episode import Choose, SlotStep, play_episode
from client.envs.fleet_env import FleetEnv
from client.evaluation import LeastLaxityPolicy
from common.ev_world.scenarios import episode_seed
from common.run_spec import RunSpec

_SPEC = RunSpec.model_fields
_WARMUP_STREAM = 0x0A11_0C8  # stream id of the warm-up actions, apart from the env's streams


def first_global_model(config: AnyAgentConfig, seed: int) -> dict[str, np.ndarray]:
    """Algorithm 2, line 1: the global model every EV starts from, EV 0's initial actor and critics
    (one agent's arrays, leading axis 1). Agent 0's weights depend on (seed, 0) alone, so the local
    engine and each EV's ClientApp compute the same arrays."""
    return make_agent(config, [0], seed).federated_arrays()


class LoopConfig(BaseModel):
    """How episodes turn into gradient steps: the run's loop settings (common.task.loop_settings; each
    field is the RunSpec field of its name, and its default is that field's)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    gradient_steps: int = Field(_SPEC["gradient_steps"].default, ge=0, le=10_000,
                                description=_SPEC["gradient_steps"].description)
    day_end: Literal["auto", "truncate", "terminate"] = Field(
        _SPEC["day_end"].default,
        description="how the learner treats an episode's end at midnight: 'truncate' bootstraps from the next "
        "state (the EV's life goes on), 'terminate' ends the return there (a one-day task, values bounded "
        "by one day of rewards); 'auto' follows the world's train_protocol: truncate where the next episode "
        "continues the simulation ('continuous'), terminate where it starts afresh ('independent-days')",
    )
    reward_scale: float = Field(
        _SPEC["reward_scale"].default, gt=0.0, le=1.0,
        description="factor on the reward the agents learn from (what goes into replay); the reported rewards "
        "keep eq. (17)'s scale. Eq. (17)'s weights give per-slot rewards of tens, which a critic fits only "
        "after thousands of Adam steps; a smaller scale brings the values into its reach sooner",
    )
    n_step: int = Field(
        _SPEC["n_step"].default, ge=1, le=24,
        description="transitions of n slots: the reward summed over the next n slots of the episode, discounted, "
        "and the state n slots on (fewer at the episode's end); 1 is Algorithm 1's one-step target. A larger n "
        "carries a penalty that lands hours after its cause (an empty battery's anxiety at departure) back "
        "to the action in fewer updates",
    )
    learning_starts: int = Field(
        _SPEC["learning_starts"].default, ge=1, le=1_000_000,
        description="transitions per EV before learning starts; until then actions are the warm-up's "
        "(uniform random: exploration, as SB3 and CleanRL do); at least the batch size",
    )
    warmup_policy: Literal["uniform", "least-laxity"] = Field(
        _SPEC["warmup_policy"].default,
        description="the warm-up's actions: uniform random, or a prior each EV computes from its own "
        "observation alone, least laxity (client.evaluation.LeastLaxityPolicy), whose transitions then fill "
        "the start of the EV's replay",
    )

    def ends_day(self, train_protocol: str) -> bool:
        """Whether the return ends at an episode's end (day_end, 'auto' resolved by the world's train_protocol)."""
        return self.day_end == "terminate" or (self.day_end == "auto" and train_protocol == "independent-days")


@dataclass
class EpisodeMetrics:
    """One episode of the fleet: each reward component summed over slots, averaged over EVs."""

    episode: int
    date: str
    sum: float
    power: float
    anxiety: float
    grid: float
    learn: float  # the reward the agents learned from (sum without grid for `sac`)
    g_mean_mw: float
    g_std_mw: float
    v_min_pu: float
    per_ev_sum: np.ndarray  # (N,)
    idle: int = 0  # EV-slots the grid did not count (a late EV's); a distributed EV reports them

    def row(self) -> dict[str, float | int | str]:
        """The local engine's metrics.csv row (an in-process grid counts every slot: no idle column)."""
        return {k: v for k, v in self.__dict__.items() if k not in ("per_ev_sum", "idle")}


def warmup_actions(run_seed: int, episode: int, ev_indices: np.ndarray, n_slots: int,
                   low: float, high: float) -> np.ndarray:
    """(n_slots, N) uniform random actions, EV k's drawn from its own (run, episode, k) stream."""
    seed = episode_seed(run_seed, episode)
    return np.stack([np.random.default_rng([seed, _WARMUP_STREAM, int(k)]).uniform(low, high, n_slots)
                     for k in ev_indices], axis=1)


class Transition(NamedTuple):
    """One slot's n-step transition for the replay buffers, arrays over the fleet's N EVs."""

    obs: np.ndarray  # (N, obs_dim)
    action: np.ndarray  # (N, act_dim)
    reward: np.ndarray  # (N,) the discounted reward of the m slots it spans
    next_obs: np.ndarray  # (N, obs_dim) the state m slots on
    done: np.ndarray  # (N,) the no-bootstrap weight d of the target r + gamma (1 - d) V(s')


def n_step_transitions(steps: list[SlotStep], rewards: list[np.ndarray], n: int,
                       gamma: float) -> list[Transition]:
    """The transition of each slot for an n-step target.

    The reward is sum_{k<m} gamma^k r_{t+k} over the m = min(n, L - t) slots left in the episode, the next
    obs the one m slots on. The agents' target r + gamma (1 - d) V(s') then needs gamma^m (1 - terminated)
    in front of V: d = 1 - gamma^(m - 1) (1 - terminated), which is `terminated` itself when m = 1.
    """
    L = len(steps)
    out = []
    for t in range(L):
        m = min(n, L - t)
        r = sum(gamma**k * rewards[t + k] for k in range(m))
        last = steps[t + m - 1]
        done = 1.0 - gamma ** (m - 1) * (1.0 - last.terminated)
        out.append(Transition(steps[t].obs, steps[t].action, r, last.next_obs, done))
    return out


def run_episode(
    env: FleetEnv,
    agent: BatchedAgent,
    run_seed: int,
    episode: int,
    *,
    grid_reward: bool,
    learn: bool,
    loop: LoopConfig,
    deterministic: bool = False,
    options: dict | None = None,
) -> EpisodeMetrics:
    """Run one episode (and, when `learn`, store its transitions and take its gradient steps)."""
    # A continuous training simulation (EVWorldConfig.train_protocol): each episode starts from the SoC and
    # the overnight home session the EV's previous episode ended with; the first one, and an EV that has
    # no earlier episode of this run (one that joins late), start afresh at 00:00.
    carry = learn and env.config.train_protocol == "continuous" and env.can_carry
    obs = env.reset(seed=episode_seed(run_seed, episode),
                    options={"episode": episode, "carry": carry, **(options or {})})
    # Who chooses the actions: before `learning_starts` transitions, the warm-up (uniform random actions, or the
    # least-laxity prior); then the policy.
    exploring = learn and len(agent.replay) < loop.learning_starts
    choose: Choose
    if exploring and loop.warmup_policy == "uniform":
        cfg = agent.config
        random_a = warmup_actions(run_seed, episode, env.ev_indices, env.n_slots, cfg.action_low, cfg.action_high)
        warmup = iter([agent.from_uniform(random_a[t][:, None]) for t in range(env.n_slots)])
        choose = lambda _obs: next(warmup)  # noqa: E731
    elif exploring:
        choose = LeastLaxityPolicy.for_env(env).act
    else:
        choose = lambda obs: agent.act(obs, deterministic=deterministic)  # noqa: E731
    played = play_episode(env, obs, choose, agent.request)
    steps, comps, g, v_min, counted = played.steps, played.comps, played.g_mw, played.v_min_pu, played.counted
    comps["r_grid"] = np.sum([s.reward_grid for s in steps], axis=0)
    comps["r_sum"] = np.sum([s.reward + s.reward_grid for s in steps], axis=0)
    comps["learn"] = comps["r_sum"] if grid_reward else comps["r_sum"] - comps["r_grid"]
    if learn:
        if loop.ends_day(env.config.train_protocol):
            steps[-1] = steps[-1]._replace(terminated=np.ones_like(steps[-1].terminated))
        rewards = [(s.reward + s.reward_grid if grid_reward else s.reward) * loop.reward_scale for s in steps]
        for t, tr in enumerate(n_step_transitions(steps, rewards, loop.n_step, agent.config.gamma)):
            # A slot the grid did not count (a late EV's) was idle whatever the policy chose: no
            # transition through it is learned from.
            if not counted[t : t + loop.n_step].all():
                continue
            # The action the policy chose: what the battery could not take (SoC bounds, driving) is
            # part of the environment's response to it, as a clipped action is in SB3.
            agent.replay.add(tr.obs, tr.action.astype(np.float32), tr.reward.astype(np.float32), tr.next_obs,
                             tr.done.astype(np.float32))
    if learn and len(agent.replay) >= max(loop.learning_starts, agent.config.batch_size):
        for _ in range(loop.gradient_steps):
            agent.update(agent.sample_batch())
    return EpisodeMetrics(
        episode=episode, date=str(env.start_date),
        sum=float(comps["r_sum"].mean()), power=float(comps["r_power"].mean()),
        anxiety=float(comps["r_anxiety"].mean()), grid=float(comps["r_grid"].mean()),
        learn=float(comps["learn"].mean()), g_mean_mw=float(g.mean()), g_std_mw=float(g.std()),
        v_min_pu=float(np.min(v_min)), per_ev_sum=comps["r_sum"].copy(), idle=int((~counted).sum()),
    )
