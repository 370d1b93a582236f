"""What a submission may be (a part of grid.clock.GridClock): finite power within eq. (8)'s bounds, at one
of the EV's stations, a slot of the episode, an episode of the run, on the grid's wire, and, for a grid
that has opened no episode yet, an episode where the run can start (0, a round's first when resumed, or
the round a restarted grid's marker recorded). Each rule broken is a `ClockError` with its own status.
"""

from __future__ import annotations

import math

from grid.clock_state import ClockState, EVMember
from grid.errors import ClockError


class SubmissionRules(ClockState):
    """The checks of a submission and of the first episode a grid opens."""

    def _check_action(self, ev: EVMember, episode: int, slot: int, bus: int, power: float) -> None:
        cfg = self.config
        if not math.isfinite(power):
            raise ClockError("INVALID_ARGUMENT", f"EV {ev.ev_id!r} slot {slot}: power_mw is {power}; must be finite")
        if not cfg.ev_power_min_mw - 1e-12 <= power <= cfg.ev_power_max_mw + 1e-12:
            raise ClockError(
                "INVALID_ARGUMENT",
                f"EV {ev.ev_id!r} slot {slot}: power_mw {power} outside "
                f"[{cfg.ev_power_min_mw:.6g}, {cfg.ev_power_max_mw:.6g}] MW (eq. (8))",
            )
        if bus not in ev.bus_ids:
            raise ClockError(
                "PERMISSION_DENIED",
                f"EV {ev.ev_id!r} slot {slot}: bus {bus} is not one of its stations {list(ev.bus_ids)}",
            )
        if not 0 <= slot < cfg.slots_per_episode:
            raise ClockError(
                "OUT_OF_RANGE", f"slot {slot} outside the episode's slots 0..{cfg.slots_per_episode - 1}"
            )


    def _check_first_episode(self, episode: int) -> None:
        """One EV must not move the world's clock where the run never goes (2**62: every other EV's
        episode would then be over): a run that is not resumed starts at 0, a resumed one at a round's
        first episode."""
        cfg = self.config
        # A restarted grid: the fleet replays the round it was in, or, if that round had just ended,
        # goes on with the next one; it cannot be anywhere else.
        if cfg.first_episode is not None and episode not in (cfg.first_episode,
                                                             cfg.first_episode + cfg.round_length):
            raise ClockError("FAILED_PRECONDITION", f"episode {episode}: this grid was started again and opens "
                             f"episode {cfg.first_episode} (the first of the round its restart marker recorded) or "
                             f"{cfg.first_episode + cfg.round_length} (the next round's) first")
        if cfg.first_episode is None and not cfg.resumed and episode != 0:
            raise ClockError("FAILED_PRECONDITION", f"episode {episode}: this run starts at episode 0")
        if episode % cfg.round_length:
            raise ClockError("FAILED_PRECONDITION", f"episode {episode}: a run resumes at a round's first episode "
                             f"(a multiple of {cfg.round_length})")

    def check_episode(self, episode: int, who: str = "") -> None:
        """An episode of the run: >= 0 and, for a grid given the run config, within the run's episodes
        (a submission's check, and the public Episode RPC's, so that asking costs nothing beyond them)."""
        if episode < 0:
            raise ClockError("INVALID_ARGUMENT", f"{who}episode must be >= 0, got {episode}")
        if self.config.run_episodes is not None and episode >= self.config.run_episodes:
            raise ClockError("INVALID_ARGUMENT", f"{who}episode {episode} is beyond the run's episodes "
                             f"0..{self.config.run_episodes - 1}")


    def _check_wire(self, ev_id: str, n_actions: int) -> None:
        """A submission of the grid's wire only: a per-slot submission in a batched episode would re-arm
        the batch's deadline as a slot's, and a batch in a per-slot episode would skip its barrier."""
        batch = self.config.wire == "batch"
        if batch and n_actions != self.config.slots_per_episode:
            raise ClockError("FAILED_PRECONDITION", f"EV {ev_id!r}: this grid's wire is 'batch': submit an episode's "
                             f"{self.config.slots_per_episode} slots in one submission, not {n_actions}")
        if not batch and n_actions > 1:
            raise ClockError("FAILED_PRECONDITION", f"EV {ev_id!r}: this grid's wire is 'slots': submit one slot at a "
                             f"time, not {n_actions} in one submission")

