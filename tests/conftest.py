"""Shared fixtures: networks are loaded once per session (they are immutable); long checks' work
starts in the background as soon as the suite's first test starts (tests/background.py); the suite runs in
two lanes (`lane`).

The lanes. pyproject's addopts run the suite in two pytest-xdist workers (`--dist loadgroup`):
- "main", one worker, in file order: every test that runs processes of its own against deadlines (launches,
  containers, the grid service's clock), and the checks of the background work, last. Two of these side by side
  would share the cores their deadlines were set for.
- "waiting", in the other worker first, in `WAITING`'s order: modules whose tests mostly wait, a core idle
  (keepalive timers and frozen connections, refusals paced at 1 a second; each uses under 0.3 of a core).
- the compute tests (`COMPUTE`: one process, no deadline), in no group: the waiting worker takes them one by
  one once its group is done, at a lower CPU priority (nice 10, in a session and autogroup of its own:
  background.lower_priority), so that they take the cores the main lane leaves idle and yield to it; the main
  worker takes what is left when it is done.
Without xdist (`-n 0`) the suite is one lane, in this order.
"""

from __future__ import annotations

import fnmatch
import os

import background
import pytest

WAITING = ("test_grid_hostile", "test_grid_network_faults", "test_grid_tls", "test_fedv2g_data_fetch")
# Modules of one process and no deadline or wall-clock bound: their timing does not matter, and they do not
# disturb a test whose timing does (they run at nice 10).
COMPUTE = ("test_client_*", "test_common_*", "test_fedv2g_*", "test_grid_equations", "test_grid_agreement",
           "test_grid_cases", "test_grid_bad_input", "test_grid_power_change", "test_server_replies",
           "test_structure", "test_bench_chaos", "test_resume_records")
# Process exits and keepalive timers; the checker of the main lane's reference launch (a session fixture: in
# another worker it would launch the run again).
NOT_COMPUTE = ("test_common_processes", "test_common_grpc_tuning", "test_fedv2g_run_check")
COMPUTE_NICE = 10


def _module(item: pytest.Item) -> str:
    return getattr(getattr(item, "module", None), "__name__", "")


def lane(module: str) -> str:
    """"waiting", "compute" or "main" (the module docstring)."""
    if module in WAITING:
        return "waiting"
    if module in background.JOBS or module in NOT_COMPUTE:
        return "main"
    return "compute" if any(fnmatch.fnmatch(module, pattern) for pattern in COMPUTE) else "main"


def pytest_collection_modifyitems(session, config, items):
    """The main lane first (its checks of background work last: they wait for it, and it uses the time the
    others leave idle), then the waiting modules, then the compute tests; the xdist groups of `lane`."""
    by_lane = {name: [i for i in items if lane(_module(i)) == name] for name in ("main", "waiting", "compute")}
    by_lane["main"].sort(key=lambda i: _module(i) in background.JOBS)  # stable: file order otherwise
    by_lane["waiting"].sort(key=lambda i: WAITING.index(_module(i)))
    items[:] = by_lane["main"] + by_lane["waiting"] + by_lane["compute"]
    for item in by_lane["main"] + by_lane["waiting"]:
        item.add_marker(pytest.mark.xdist_group(lane(_module(item))))


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """The background work starts with the first test of the main lane in this process (the xdist worker
    that runs that lane, or the one process without xdist): for each check module the session holds. A worker
    that has not run the main lane runs the compute tests at nice COMPUTE_NICE."""
    config = item.config
    name = lane(_module(item))
    if name == "compute" and hasattr(config, "workerinput") and background.KEY not in config.stash:
        if os.nice(0) < COMPUTE_NICE:  # not lowered yet
            background.lower_priority(COMPUTE_NICE)
        return
    if background.KEY in config.stash or name != "main":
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

    with grid_service(tmp_path, "--num-evs", "2", "--slots", "24", "--slot-deadline-s", "1",
                      "--first-slot-deadline-s", "3", secret=SECRET) as (target, proc):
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
