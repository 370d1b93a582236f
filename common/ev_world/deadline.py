"""An EV's deadline read from its own observation: how much charge it still needs, and by when.

The one reading every deadline charger shares: the hand-written references (client.evaluation's
RuleBasedPolicy, LeastLaxityPolicy, SpreadPolicy), the least-laxity warm-up prior (client.training) and
the learners' deadline guard (client.agents.base). Plain numpy over common.ev_world.spaces.ObservationLayout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.ev_world.spaces import OBS_DIM_EXTRA, ObservationLayout


@dataclass(frozen=True)
class NeedReading:
    """One slot's observations read for a deadline charger (`read_need`): the observations as float64,
    where their parts lie, the hours until each EV's anxiety onset t_x, SoC_t, SoC^d and the need_t."""

    obs: np.ndarray  # (N, H + 5 [+ 2]) float64
    at: ObservationLayout
    hours_to_onset: np.ndarray  # 24 * obs[:, H + 1], rounded to 1e-6 h
    soc: np.ndarray
    soc_d: np.ndarray
    need: np.ndarray  # SoC^d - a_max * max(hours until t_x - slot_hours, 0)

    @property
    def must_charge(self) -> np.ndarray:
        """(N,) bool: the EV cannot wait this slot (SoC_t < need_t), least laxity's test."""
        return self.soc < self.need


def read_need(obs: np.ndarray, a_max: float, slot_hours: float, history_hours: int | None) -> NeedReading:
    """The observation of each EV read for a deadline charger, and its need: the least SoC the EV may hold at
    the end of this slot and still reach its SoC^d by its anxiety onset t_x charging at a_max,

        need_t = SoC^d - a_max * max(hours until t_x - slot_hours, 0),   hours until t_x = 24 * obs[:, H + 1]

    with H past prices (`history_hours`; None: the observation's width less the 5 EV values). So need_t =
    SoC^d in the slot before t_x and from t_x on. The slot counted off matters: SoC_{t_x}, which eq. (12)
    first judges, is the SoC after slot t_x - 1, so a need of SoC^d - a_max * (hours until t_x) would start
    charging one slot too late."""
    obs = np.asarray(obs, dtype=np.float64)
    if obs.ndim != 2 or obs.shape[1] <= OBS_DIM_EXTRA:
        raise ValueError(f"observations must be (N, history + {OBS_DIM_EXTRA}), got {obs.shape}")
    at = ObservationLayout(obs.shape[1] - OBS_DIM_EXTRA if history_hours is None else history_hours)
    hours_to_onset = np.round(24.0 * obs[:, at.onset], 6)  # float32's round-off off whole hours
    hours_left = np.maximum(hours_to_onset - slot_hours, 0.0)  # to t_x after this slot
    soc, soc_d = obs[:, at.soc], obs[:, at.soc_d]
    return NeedReading(obs, at, hours_to_onset, soc, soc_d, soc_d - a_max * hours_left)
