"""EV environments: one EV (gymnasium) and a fleet in lockstep (PettingZoo ParallelEnv face)."""

from client.envs.ev_env import EVEnv
from client.envs.fleet_env import FleetEnv
from client.envs.grid_link import GridLink, GridReply, InProcessGridLink
from client.envs.parallel_env import FleetParallelEnv
from common.ev_world.scenarios import OneDay, WeekdayTrip

__all__ = ["EVEnv", "FleetEnv", "FleetParallelEnv", "GridLink", "GridReply", "InProcessGridLink", "OneDay",
           "WeekdayTrip"]
