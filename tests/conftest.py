"""Shared fixtures: networks are loaded once per session (they are immutable); long checks' work
starts in the background as soon as the suite's first test starts (tests/background.py); the tests that
mostly wait run in a lane of their own beside the rest (`WAITING`)."""

from __future__ import annotations

import background
import pytest

# Modules whose tests mostly wait, a core idle: keepalive timers and frozen connections, refusals paced at
# 1 a second (each uses under 0.3 of a core). pyproject's addopts run the suite in two pytest-xdist workers,
# grouped (`--dist loadgroup`): these modules in one, in this order, and every other test in the other, in
# the order below. Without xdist (`-n 0`) the suite is one lane.
WAITING = ("test_grid_hostile", "test_grid_network_faults", "test_grid_tls", "test_fedv2g_data_fetch")


def _module(item: pytest.Item) -> str:
    return getattr(getattr(item, "module", None), "__name__", "")


def pytest_collection_modifyitems(session, config, items):
    """Checks with background work last: they wait for it, and it uses the time the others leave idle.
    The waiting modules form a group of their own (a worker of their own under --dist loadgroup)."""
    waiting = sorted((i for i in items if _module(i) in WAITING), key=lambda i: WAITING.index(_module(i)))
    items[:] = ([i for i in items if _module(i) not in background.JOBS and _module(i) not in WAITING] + waiting
                + [i for i in items if _module(i) in background.JOBS])
    for item in items:
        item.add_marker(pytest.mark.xdist_group("waiting" if _module(item) in WAITING else "main"))


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """The background work starts with the first test of the main group in this process (the xdist worker
    that runs that group, or the one process without xdist): for each check module the session holds."""
    config = item.config
    if background.KEY in config.stash or _module(item) in WAITING:
        return
    wanted = {_module(i) for i in item.session.items} & set(background.JOBS)
    config.stash[background.KEY] = {name: background.JOBS[name]() for name in sorted(wanted)}


def pytest_sessionfinish(session):
    for job in session.config.stash.get(background.KEY, {}).values():
        job.stop()


@pytest.fixture
def background_job(request) -> background.Job:
    """The background work of the requesting test's module (started when the suite was collected)."""
    return request.config.stash[background.KEY][request.module.__name__]


@pytest.fixture(scope="session")
def net74():
    from grid.physics.network import load_case

    return load_case("case74ds")


@pytest.fixture(scope="session")
def networks():
    from grid.physics.network import load_case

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


@pytest.fixture(scope="session")
def local_engine_rewards(tmp_path_factory):
    """The local engine's per-episode rewards of the distributed tests' small run (distributed_helpers),
    run once for every test that compares a distributed run with it."""
    from distributed_helpers import local_rewards

    return local_rewards(tmp_path_factory.mktemp("local-engine"))


@pytest.fixture(scope="session")
def reference_launch(tmp_path_factory):
    """The distributed tests' small run, launched once (distributed_helpers.ReferenceLaunch): the
    equivalence test's per-slot schedule and the fault schedule's short form's twin (test_distributed_chaos)."""
    from distributed_helpers import ReferenceLaunch

    launch = ReferenceLaunch(tmp_path_factory.mktemp("reference-launch") / "run")
    yield launch
    if launch.proc.poll() is None:
        launch.proc.kill()
        launch.proc.wait()


@pytest.fixture
def run_identity():
    """Flower builds Messages inside a run (the ServerApp's process knows its run id)."""
    from flwr.supercore.task_identity import TaskIdentity

    TaskIdentity.run_id, TaskIdentity.node_id, TaskIdentity.task_id = 1, 1, 1
    yield
    TaskIdentity.run_id = TaskIdentity.node_id = TaskIdentity.task_id = None
