"""TensorBoard event files beside metrics.csv: the local engine's per episode, the ServerApp's per round.

`tensorboard --logdir OUT` shows them. TensorBoard is the `tracking` extra (in `dev`, so in the
README's set-up); without it a run writes its CSV files only and says so once. Weights & Biases, the
`wandb` extra, is the local engine's on request (`fedv2g train --wandb offline`). The events are written
with TensorBoard's own writer, not torch's SummaryWriter: the ServerApp must not import torch, since
in the Simulation Engine it runs in a thread of the process whose other threads import the ClientApp
(and torch) at the same moment, and a second thread importing torch midway fails ("partially
initialized module").
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

log = logging.getLogger("fedv2g.tracking")


class Board:
    """Scalars into one TensorBoard event file in `folder`."""

    def __init__(self, folder: Path) -> None:
        from tensorboard.compat.proto.event_pb2 import Event
        from tensorboard.compat.proto.summary_pb2 import Summary
        from tensorboard.summary.writer.event_file_writer import EventFileWriter

        self._event, self._summary = Event, Summary
        folder.mkdir(parents=True, exist_ok=True)
        self._writer = EventFileWriter(str(folder))

    def add_scalars(self, prefix: str, values: dict[str, float], step: int) -> None:
        """`prefix/name` = value for each entry, at `step`."""
        summary = self._summary(value=[self._summary.Value(tag=f"{prefix}/{name}", simple_value=float(v))
                                       for name, v in values.items()])
        self._writer.add_event(self._event(wall_time=time.time(), step=step, summary=summary))
        self._writer.flush()

    def close(self) -> None:
        self._writer.close()


class WandbRun:
    """A Weights & Biases run of the local engine (`fedv2g train --wandb offline|online`): the same
    scalars as the board. Offline runs stay in `folder`/wandb (`wandb sync` uploads them later)."""

    def __init__(self, folder: Path, mode: str, name: str, config: dict[str, Any]) -> None:
        try:
            import wandb
        except ImportError:
            raise ValueError("--wandb needs Weights & Biases: pip install 'fedv2g[wandb]'") from None
        folder.mkdir(parents=True, exist_ok=True)
        self._run = wandb.init(project="fedv2g", name=name, dir=str(folder), mode=mode, config=config)

    def add_scalars(self, prefix: str, values: dict[str, float], step: int) -> None:
        self._run.log({f"{prefix}/{name}": float(v) for name, v in values.items()}, step=step)

    def close(self) -> None:
        self._run.finish()


def tensorboard(folder: Path) -> Board | None:
    """A Board on `folder`, or None where TensorBoard is not installed."""
    try:
        return Board(folder)
    except ImportError:
        log.info("TensorBoard is not installed (pip install 'fedv2g[tracking]'): metrics go to CSV only")
        return None


def add_scalars(board: Any, prefix: str, values: dict[str, float], step: int) -> None:
    """add_scalars on each tracker given: a Board, a WandbRun, a list of them, or None."""
    for tracker in board if isinstance(board, list) else [board]:
        if tracker is not None:
            tracker.add_scalars(prefix, values, step)
