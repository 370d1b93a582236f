"""N EVs stepping in lockstep on one network: the vectorised EV world (paper §II.B-II.E, §IV.A).

`FleetEnv` holds the physics and rewards for a set of EVs of one fleet, as numpy arrays over EVs.
All actions of a slot go to the grid in ONE call (one batched solve of N + 1 scenarios).
client.envs.parallel_env.FleetParallelEnv is its PettingZoo ParallelEnv face; client.envs.ev_env.EVEnv is the one-EV
gymnasium face of the same class.

Modelling choices (docs/modeling-choices.md gives each reading of the paper and its alternative):
* State (53 floats, float32): 48 normalised past prices xi_{t-47..t} of the station the EV is at (the
  destination station while driving), then (t_d - t)/24 clipped to [0, 2], (t_x - t)/24 clipped to
  [-1, 1], SoC_t, SoC^x_t (eq. (10) on [t_x, t_d), else 0), SoC^d = beta1 of the current or next session;
  with EVWorldConfig.observe_grid (beyond the paper) two more: g_{t-1} / (N P_max) and g_i,{t-1} / P_max.
  common.ev_world.spaces.ObservationLayout (FleetEnv.layout) gives the index of each.
* Action a_t in [-0.2, 1.0] SoC/h. NaN/inf raise ValueError; finite out-of-range values are clipped
  (BatteryConfig.out_of_range_action). While driving the applied rate is 0. The part of a rate that
  would leave SoC outside [0, 1] is cut (neither paid nor delivered). info has requested and applied.
* Anxiety (RewardConfig.anxiety_judged): 'slot-start' judges eqs. (12)-(13) at t on SoC_t, as the paper
  writes them (time anxiety while t_x <= t < t_d, range anxiety at t = t_d on the SoC the EV leaves
  with, in the reward of the slot it leaves in); 'slot-end' at tau = t + 1 on SoC_{t+1}. The power
  reward (11) uses the applied rate and the slot's normalised price xi_t; the grid reward (16) the
  grid's g_t and g_i,t for the slot.
* reset(options={"carry": True}) continues the EV's life from the previous episode (a continuous
  simulation: EVWorldConfig.train_protocol and test_protocol): its SoC and its overnight home session go
  on into the new episode; carry_state() / restore_carry() move that state through a checkpoint.
* Randomness: EV k of the fleet draws its sessions and initial SoC from Generator([seed, k]); the
  world (price day, station offsets and noise) from Generator([seed, WORLD]). So EV k is the same EV
  whether simulated in the fleet or alone (EVEnv(ev_index=k)), and one seed gives one episode.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from client.envs.grid_link import GridLink, GridReply
from common.ev_world import battery as em
from common.ev_world.config import EVWorldConfig
from common.ev_world.daily_prices import DailyPrices
from common.ev_world.day_split import split_weekdays
from common.ev_world.drivers import Carry, assign_buses, kind_of_ev, sample_sessions, slot_tables
from common.ev_world.price_scale import station_price_table
from common.ev_world.prices import load_prices
from common.ev_world.scenarios import SPLIT_EPISODE_DAYS, OneDay, Scenario, resolve, world_rng
from common.ev_world.spaces import OBS_DIM_GRID, observation_layout, world_spaces

RENDER_MODES: tuple[str, ...] = ("human", "rgb_array")


@dataclass(frozen=True)
class DayProblem:
    """Everything an episode holds in advance, for a planner that knows the future (the clairvoyant
    reference): arrays (L, n) per slot and EV, as step() reads them; anxiety as judged at slot start."""

    soc0: NDArray[np.float64]  # (n,) SoC at slot 0
    plugged: NDArray[np.bool_]  # parked (t_a <= t < t_d) in slot t
    price_norm: NDArray[np.float64]  # xi_t of eq. (11) at the EV's station
    bus: NDArray[np.int64]  # MATPOWER bus id of the (destination) station
    time_anxiety: NDArray[np.bool_]  # t_x <= t < t_d: eq. (12) judges SoC_t against soc_x
    soc_x: NDArray[np.float64]  # SoC^x_t (eq. (10)) where time_anxiety
    range_anxiety: NDArray[np.bool_]  # t = t_d of the session just ended: eq. (13) judges SoC_t
    soc_d: NDArray[np.float64]  # SoC^d of that session where range_anxiety


class FleetEnv:
    """EVs of one fleet in lockstep. reset(seed) -> obs (n, 53); step(actions (n,)) -> obs, rewards,
    terminated, truncated, infos (dict of (n,) arrays: every reward component, SoC, powers, g)."""

    def __init__(self, config: EVWorldConfig, grid: GridLink, scenario: Scenario | None = None,
                 ev_indices: list[int] | None = None, prices: DailyPrices | None = None,
                 episode_batching: bool = False, render_mode: str | None = None) -> None:
        """`grid`: where the slots' powers go (the local engine gives it client.envs.grid_link's
        InProcessGridLink, an EV's ClientApp its RemoteGridLink to the grid service). `render_mode`:
        None, 'rgb_array' (render() returns the last slot's picture) or 'human' (a window, redrawn
        after each slot); client.envs.render draws it."""
        if render_mode not in RENDER_MODES + (None,):
            raise ValueError(f"render_mode {render_mode!r}: choose one of {', '.join(RENDER_MODES)} or None")
        self.render_mode = render_mode
        self._last_info: dict[str, Any] | None = None
        self._window: Any = None
        self.config = cfg = config
        self.grid = grid
        self.scenario: Scenario = scenario or OneDay()
        self.prices = prices if prices is not None else load_prices(cfg.prices)
        self.price_source = "synthetic" if self.prices.report.synthetic else "isone"
        self.split = split_weekdays(self.prices, cfg.prices, episode_days=SPLIT_EPISODE_DAYS)
        n_fleet = cfg.fleet.num_evs
        self.ev_indices = np.arange(n_fleet) if ev_indices is None else np.asarray(ev_indices, dtype=np.int64)
        if self.ev_indices.size == 0 or self.ev_indices.min() < 0 or self.ev_indices.max() >= n_fleet:
            raise ValueError(f"ev_indices {self.ev_indices.tolist()} must lie in [0, fleet.num_evs = {n_fleet})")
        self.n = int(self.ev_indices.size)
        self.station_bus_ids = np.asarray(self.grid.station_bus_ids, dtype=np.int64)
        home, office = assign_buses(self.station_bus_ids, cfg.fleet)
        self.home, self.office = home[self.ev_indices], office[self.ev_indices]
        self.kind = kind_of_ev(n_fleet, cfg.drivers)[self.ev_indices]
        b = cfg.battery
        self.p_limits_mw = em.power_limits_mw(b.a_min, b.a_max, b.capacity_mwh, b.eta_c, b.eta_d)
        self.observation_space, self.action_space = world_spaces(cfg)
        self.layout = observation_layout(cfg)  # where each part of the observation lies
        self._episode = -1
        self._t = -1
        self.n_slots = 0
        # Episode batching: g_t is not in the state, so an episode's actions do not depend on the other
        # EVs; the grid is asked once, after the last slot, for every slot (settle_grid()).
        self.episode_batching = episode_batching
        if episode_batching and cfg.observe_grid:
            raise ValueError("observe_grid puts g_{t-1} in the state, so each action waits for the grid's answer to "
                             "the slot before: it cannot run with episode batching")
        self._restored_carry: Carry | None = None
        # observe_grid's scales: the whole fleet at full charge, and one EV at full charge (MW)
        self._grid_scale = (n_fleet * self.p_limits_mw[1], self.p_limits_mw[1])
        self._last_grid = np.zeros((self.n, OBS_DIM_GRID))

    # ------------------------------------------------------------------ episode setup
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> NDArray[np.float32]:
        """Start an episode; options may carry 'scenario' (OneDay / WeekdayTrip), 'date' (a weekday),
        'episode' (its number on the grid's clock; default: the previous one + 1) and 'carry' (True: the
        EVs' SoC and overnight home session go on from the episode that just ended)."""
        cfg = self.config
        options = options or {}
        scenario = options.get("scenario", self.scenario)
        if "date" in options:
            d = options["date"]
            split = "test" if d in self.split.test else "train"
            scenario = OneDay(split=split, date=d)
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        world = world_rng(seed)
        start, n_days = resolve(scenario, self.split, world)
        L = 24 * n_days
        # The episode's number on the grid's clock: given by a caller that resumes a run, else counted.
        self._episode = int(options["episode"]) if "episode" in options else self._episode + 1
        world_day = self.grid.begin_episode(self._episode, L)
        self.start_date = world_day if world_day is not None else start
        table, self.station_offsets = station_price_table(
            self.prices, self.start_date, L, self.station_bus_ids.size, cfg.prices, world)
        H = cfg.prices.history_hours
        # (n_stations, L, H): the state's price window of each station at each slot, as a view.
        self._windows = np.lib.stride_tricks.sliding_window_view(table, H, axis=1)
        carry = self.carry_state() if options.get("carry") else None
        self._restored_carry = None
        ev_rngs = [np.random.default_rng([seed, int(k)]) for k in self.ev_indices]
        kinds = [cfg.drivers.kinds[int(k)] for k in self.kind]
        sess, self._soc = sample_sessions(ev_rngs, kinds, cfg.drivers, n_days, carry)
        plugged, idx = slot_tables(sess, L)
        take = lambda a: np.take_along_axis(a, idx, axis=1).T.copy()  # noqa: E731  (L, n) per slot
        ta, td, tx, b1, b2 = (take(x) for x in (sess.t_a, sess.t_d, sess.t_x, sess.beta1, sess.beta2))
        station = np.where(take(sess.at_office), self.office[None, :], self.home[None, :])
        slots = np.arange(L)[:, None]
        self._plugged = plugged.T.copy()
        self._td, self._tx, self._b1 = td, tx, b1
        # Range anxiety judged at slot start falls at t = t_d, where the tables already hold the next
        # session: the session of the slot before (none before slot 0, and no departure is at 00:00).
        self._td_prev = np.vstack([np.full((1, self.n), -1), td[:-1]])
        self._b1_prev = np.vstack([np.zeros((1, self.n)), b1[:-1]])
        self._bus = self.station_bus_ids[station]  # (L, n) MATPOWER id of the (destination) station
        self._xi = table[station, slots + H - 1]  # (L, n) the slot's own normalised price
        # SoC^x (eq. (10)) of each slot's session at the slot's end tau = t + 1 (judged in eq. (12)).
        self._sx_end = em.expected_soc(slots + 1, ta, td, b1, b2)
        # The state at times 0..L, all but SoC_t known now; time L repeats slot L-1's session.
        col = np.minimum(np.arange(L + 1), L - 1)
        tt = np.arange(L + 1)[:, None]
        lay = self.layout
        obs = np.zeros((L + 1, self.n, lay.dim), dtype=np.float32)
        obs[:, :, lay.prices] = self._windows[station[col], col[:, None]]
        obs[:, :, lay.departure] = np.clip((td[col] - tt) / 24.0, 0.0, 2.0)
        obs[:, :, lay.onset] = np.clip((tx[col] - tt) / 24.0, -1.0, 1.0)
        sx = em.expected_soc(tt, ta[col], td[col], b1[col], b2[col])
        obs[:, :, lay.soc_x] = np.where((tt >= tx[col]) & (tt < td[col]), sx, 0.0)
        self._sx_start = obs[:L, :, lay.soc_x].astype(np.float64)  # SoC^x_t on [t_x, t_d), judged at slot start
        obs[:, :, lay.soc_d] = b1[col]
        self._obs = obs
        self._pending_power = np.zeros((L, self.n))
        self._pending_rate = np.zeros((L, self.n))
        self._soc_start = self._soc.copy()
        self._idle: NDArray[np.bool_] | None = None  # rewind(): slots stepped again at power 0
        self._settled: list[GridReply] | None = None  # rewind(): the grid's answers, given already
        self._replies: list[GridReply] | None = None  # settle_grid()'s, for a rewind
        self._last_grid = np.zeros((self.n, OBS_DIM_GRID))  # no broadcast yet in this episode
        self.sessions = sess
        self.n_slots = L
        self._t = 0
        nothing = np.zeros(self.n)  # what render() draws before the first slot: the fleet as it starts
        self._last_info = {"soc": self._soc.copy(), "plugged": self._plugged[0], "a_requested": nothing,
                           "a_applied": nothing, "g_mw": np.nan, "v_min_pu": np.nan, "v_max_pu": np.nan,
                           "slot": 0, "date": self.start_date}
        return self._observe(0)

    def carry_state(self) -> Carry:
        """What the next episode inherits in a continuous simulation (reset(options={"carry": True})): the
        overnight home session and SoC of the episode that just ended, or the state `restore_carry` set."""
        if not self.can_carry:
            raise RuntimeError("a carried episode continues one that has ended: step the previous episode to its "
                               "end first, or restore_carry() the state it ended in")
        if self._restored_carry is not None:
            return self._restored_carry
        return Carry.from_episode(self.sessions, self.n_slots, self._soc)

    @property
    def can_carry(self) -> bool:
        """Whether carry_state() has something to continue from."""
        return self._restored_carry is not None or (self.n_slots > 0 and self._t == self.n_slots)

    def restore_carry(self, carry: Carry) -> None:
        """Continue a simulation saved elsewhere (a checkpoint, an EV's round state): the next
        reset(options={"carry": True}) starts from `carry` (arrays over this environment's EVs)."""
        if carry.soc.shape != (self.n,):
            raise ValueError(f"carried state holds {carry.soc.shape[0]} EVs, this environment {self.n}")
        self._restored_carry = carry

    def _observe(self, t: int) -> NDArray[np.float32]:
        obs = self._obs[t].copy()
        obs[:, self.layout.soc] = self._soc
        if self.config.observe_grid:
            obs[:, self.layout.grid] = self._last_grid
        return obs

    # ------------------------------------------------------------------ one slot
    def step(self, actions: NDArray[np.floating] | list[float]) -> tuple[
            NDArray[np.float32], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        t = self._t
        if not 0 <= t < self.n_slots:
            raise RuntimeError("step() called before reset() or after the episode ended; call reset()")
        cfg = self.config
        b, w = cfg.battery, cfg.reward
        a_req = np.asarray(actions, dtype=np.float64).reshape(-1)
        if a_req.size != self.n:
            raise ValueError(f"actions has {a_req.size} values for {self.n} EVs")
        a_ok = em.apply_min_rate(em.validate_actions(a_req, b.a_min, b.a_max, b.out_of_range_action), b.min_rate)
        plugged = self._plugged[t]
        soc = self._soc
        a = np.where(plugged, em.cut_rate_to_soc_bounds(soc, a_ok * b.slot_hours), 0.0) / b.slot_hours
        p = em.ev_power_mw(a, b.capacity_mwh, b.eta_c, b.eta_d)
        em.check_power_limits(p, *self.p_limits_mw)
        if self.episode_batching:
            if self._idle is not None:  # a replayed episode (rewind): what the grid did not count was idle
                a, p = np.where(self._idle[t], 0.0, a), np.where(self._idle[t], 0.0, p)
            self._pending_power[t], self._pending_rate[t] = p, a
            reply = GridReply(float("nan"), np.full(self.n, np.nan))  # settled after the episode
            counted = np.ones(self.n, dtype=bool) if self._idle is None else ~self._idle[t]
        else:
            reply = self.grid.exchange(self._episode, t, self._bus[t], p)
            counted = np.ones(self.n, dtype=bool) if reply.counted is None else np.asarray(reply.counted, dtype=bool)
            # A late EV (its slot closed before its power reached the grid): the grid took power 0 for it,
            # and so does its battery, so that both sides' physics agree.
            a, p = np.where(counted, a, 0.0), np.where(counted, p, 0.0)
        use = b.driving_consumption_per_h * b.slot_hours
        driving_soc = np.maximum(soc - use, 0.0)
        shortfall = np.where(plugged, 0.0, np.maximum(use - soc, 0.0))  # trip energy the battery lacked
        soc_next = np.where(plugged, em.soc_transition(soc, a * b.slot_hours, plugged), driving_soc)
        tau = t + 1
        r_p = em.power_reward(self._xi[t], a, plugged)
        # Tables are per slot: for a driving slot they hold the next session, whose t_x and t_d lie
        # after the slot, so (12) and (13) give 0 there by construction.
        if w.anxiety_judged == "slot-start":
            r_ta = em.time_anxiety_reward(t, self._tx[t], self._td[t], self._sx_start[t], soc)
            r_ra = em.range_anxiety_reward(t, self._td_prev[t], self._b1_prev[t], soc)
        else:
            td = self._td[t]
            r_ta = em.time_anxiety_reward(tau, self._tx[t], td, self._sx_end[t], soc_next)
            r_ra = em.range_anxiety_reward(tau, td, self._b1[t], soc_next)
        r_a = em.anxiety_reward(r_ta, r_ra, w.kappa_ta, w.kappa_ra)
        r_g = np.zeros(self.n) if self.episode_batching else em.grid_reward(reply.g_mw, reply.g_i_mw, a)
        r = em.sum_reward(r_p, r_a, r_g, w.lambda_p, w.lambda_a, w.lambda_g)
        self._soc = soc_next
        if cfg.observe_grid:
            self._last_grid = np.stack([np.full(self.n, reply.g_mw / self._grid_scale[0]),
                                        np.asarray(reply.g_i_mw, dtype=np.float64) / self._grid_scale[1]], axis=1)
        self._t = tau
        done = tau >= self.n_slots
        infos: dict[str, Any] = {
            "r_power": r_p, "r_time_anxiety": r_ta, "r_range_anxiety": r_ra, "r_anxiety": r_a,
            "r_grid": r_g, "r_sum": r,
            "a_requested": a_req, "a_applied": a, "power_mw": p, "soc": soc_next, "plugged": plugged,
            "driving_shortfall": shortfall,
            "price_norm": self._xi[t], "g_mw": reply.g_mw, "g_i_mw": reply.g_i_mw,
            "v_min_pu": reply.v_min_pu, "v_max_pu": reply.v_max_pu, "grid_feasible": reply.feasible,
            "slot": t, "date": self.start_date, "grid_counted": counted,
            "price_source": self.price_source,
        }
        terminated = np.zeros(self.n, dtype=bool)
        truncated = np.full(self.n, done)
        self._last_info = infos
        if self.render_mode == "human":
            self.render()
        return self._observe(tau), r, terminated, truncated, infos

    def render(self) -> NDArray[np.uint8] | None:
        """The last slot's picture (client.envs.render): an (H, W, 3) array in 'rgb_array' mode; in
        'human' mode it is drawn in a window. Before the first step it shows the fleet as reset left it;
        None without a render mode."""
        if self.render_mode is None or self._last_info is None:
            return None
        from client.envs import render

        if self.render_mode == "rgb_array":
            return render.slot_rgb(self._last_info, self._xi)
        if self._window is None:
            self._window = render.HumanWindow()
        self._window.show(self._last_info, self._xi)
        return None

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None

    def settle_grid(self) -> dict[str, NDArray[np.float64]]:
        """Episode batching: every slot's g_t, g_i,t and grid reward (16), from one grid call.

        Returns (L,) `g_mw` and (L, n) `g_i_mw`, `r_grid` and `r_sum_grid` (= lambda_g * r_grid, the
        part of eq. (17) that step() left out), identical to what per-slot stepping gives.
        """
        if not self.episode_batching:
            raise RuntimeError("settle_grid() is for episode_batching environments")
        if self._t != self.n_slots:
            raise RuntimeError(f"settle_grid() after the episode's last slot; now at slot {self._t} of {self.n_slots}")
        if self._settled is not None:  # a replayed episode: the grid's answers are known already
            replies, self._settled = self._settled, None
        else:
            replies = self.grid.exchange_episode(self._episode, self._bus, self._pending_power)
        self._replies = replies
        g = np.array([r.g_mw for r in replies], dtype=np.float64)
        g_i = np.stack([np.asarray(r.g_i_mw, dtype=np.float64) for r in replies])
        r_g = em.grid_reward(g[:, None], g_i, self._pending_rate)
        counted = np.stack([np.ones(self.n, dtype=bool) if r.counted is None else np.asarray(r.counted, dtype=bool)
                            for r in replies])
        return {"g_mw": g, "g_i_mw": g_i, "r_grid": r_g, "r_sum_grid": self.config.reward.lambda_g * r_g,
                "counted": counted,
                "v_min_pu": np.array([r.v_min_pu for r in replies]),
                "v_max_pu": np.array([r.v_max_pu for r in replies])}

    def rewind(self, idle: NDArray[np.bool_]) -> NDArray[np.float32]:
        """Episode batching, after settle_grid: back to the episode's first slot, to be stepped again with
        the same actions, where `idle` (L, n) is True at power 0 (the slots the grid did not count: a late
        EV's), and settled again from the grid's answers already given. Returns the first observation."""
        if self._replies is None or self._t != self.n_slots:
            raise RuntimeError("rewind() after settle_grid(), at the episode's end")
        if idle.shape != (self.n_slots, self.n):
            raise ValueError(f"idle has shape {idle.shape}, the episode {(self.n_slots, self.n)}")
        self._idle, self._settled, self._replies = idle.astype(bool), self._replies, None
        self._soc, self._t = self._soc_start.copy(), 0
        return self._observe(0)

    def day_problem(self) -> DayProblem:
        """The episode just reset, as a planner with perfect foresight sees it (before any step)."""
        if self._t != 0:
            raise RuntimeError("day_problem() right after reset(), before the first step")
        if self.config.reward.anxiety_judged != "slot-start":
            raise ValueError("day_problem() describes anxiety judged at slot start (reward.anxiety_judged)")
        t = np.arange(self.n_slots)[:, None]
        return DayProblem(
            soc0=self._soc.copy(), plugged=self._plugged.copy(), price_norm=self._xi.copy(), bus=self._bus.copy(),
            time_anxiety=(t >= self._tx) & (t < self._td), soc_x=self._sx_start.copy(),
            range_anxiety=t == self._td_prev, soc_d=self._b1_prev.copy())

    @property
    def slot(self) -> int:
        return self._t
