"""The grid's restart marker: a file where the grid records each episode it opens, so that a grid
started again knows where the fleet was (grid.serve_options reads it; GridServiceConfig.episode_record names it)."""

from __future__ import annotations

from pathlib import Path

from common.files import atomic_write


def record_episode(path: Path, episode: int) -> None:
    """Write `episode` into `path` whole (common.files.atomic_write): a kill leaves the old record or the new."""
    atomic_write(path, f"{episode}\n")


def recorded_episode(path: Path) -> int | None:
    """The episode a restart marker records; None for a marker that records none (a grid that died
    before it opened an episode) or holds something else."""
    text = path.read_text().strip() if path.exists() else ""
    return int(text) if text.isdigit() else None
