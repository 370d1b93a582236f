"""Shared fixtures: networks are loaded once per session (they are immutable)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def net74():
    from grid.network import load_case

    return load_case("case74ds")


@pytest.fixture(scope="session")
def networks():
    from grid.network import load_case

    return {name: load_case(name) for name in ("case74ds", "case33bw", "case69")}


@pytest.fixture
def service(tmp_path):
    """`fedv2g grid serve` of 2 EVs with credentials (service_helpers.SECRET): (target, process)."""
    from service_helpers import SECRET, grid_service

    with grid_service(tmp_path, "--evs", "2", "--slots", "24", "--deadline", "1", "--first-deadline", "3",
                      secret=SECRET) as (target, proc):
        yield target, proc


@pytest.fixture(scope="module")
def one_torch_thread():
    """Small agent updates are fastest on one thread, and 2 OpenMP threads on 2 shared cores can stall."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
