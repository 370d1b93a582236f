"""The grid service as a real process: bad requests get clear gRPC statuses, and it keeps serving."""

from __future__ import annotations

import asyncio
import threading

import grpc
import numpy as np
import pytest
from service_helpers import SECRET, wait_until

from client.envs.grid_link import GridReply
from client.envs.remote_grid import GridServiceError, RemoteGridLink
from common.proto import grid_pb2 as pb
from common.proto import grid_pb2_grpc as pb_grpc
from grid.membership import ev_token


def stub(target):
    return pb_grpc.GridStub(grpc.insecure_channel(target))


def join(s, ev, buses=(2, 40)):
    return s.Join(pb.JoinRequest(ev_id=ev, bus_ids=list(buses), token=ev_token(SECRET, ev)), timeout=5)


def code_of(call):
    with pytest.raises(grpc.RpcError) as err:
        call()
    return err.value.code(), err.value.details()


def test_bad_requests_get_clear_statuses(service):
    target, proc = service
    s = stub(target)
    join(s, "ev-a")
    tok = ev_token(SECRET, "ev-a")

    def submit(ev="ev-a", token=tok, episode=0, slot=0, bus=2, power=0.01):
        action = pb.SlotAction(slot=slot, bus_id=bus, power_mw=power)
        return lambda: s.Submit(pb.Submission(ev_id=ev, token=token, episode=episode, actions=[action]), timeout=5)

    cases = [
        # An unknown EV and a wrong credential look the same (ids cannot be enumerated); any text is a
        # wrong credential, non-ASCII included; an EV with its own credential that has not joined is told so.
        (submit(ev="ev-zz", token="x"), grpc.StatusCode.UNAUTHENTICATED, "no such EV, or not its credential"),
        (submit(token=ev_token(SECRET, "ev-b")), grpc.StatusCode.UNAUTHENTICATED, "no such EV, or not its credential"),
        (submit(token="jeton-é-ü-\u2603"), grpc.StatusCode.UNAUTHENTICATED, "no such EV, or not its credential"),
        (submit(ev="ev-zz", token=ev_token(SECRET, "ev-zz")), grpc.StatusCode.NOT_FOUND, "unknown EV 'ev-zz'"),
        (submit(power=float("nan")), grpc.StatusCode.INVALID_ARGUMENT, "power_mw is nan"),
        (submit(power=5.0), grpc.StatusCode.INVALID_ARGUMENT, "outside"),
        (submit(slot=5), grpc.StatusCode.FAILED_PRECONDITION, "in the future"),
        (submit(episode=7), grpc.StatusCode.FAILED_PRECONDITION, "episode 7 is in the future"),
        (lambda: s.Join(pb.JoinRequest(ev_id="ev-c", bus_ids=[3], token=ev_token(SECRET, "ev-c")), timeout=5),
         grpc.StatusCode.INVALID_ARGUMENT, "bus 3 of case74ds has no charging station"),
        (lambda: s.Join(pb.JoinRequest(ev_id="ev-c", bus_ids=[2], token="forged"), timeout=5),
         grpc.StatusCode.UNAUTHENTICATED, "credential"),
        (lambda: s.Join(pb.JoinRequest(ev_id="ev-c", bus_ids=[2], token="ünïcödé"), timeout=5),
         grpc.StatusCode.UNAUTHENTICATED, "credential"),
        (lambda: list(s.Subscribe(pb.SubscribeRequest(ev_id="ev-a", token="ça"), timeout=5)),
         grpc.StatusCode.UNAUTHENTICATED, "credential"),
        (lambda: grpc.insecure_channel(target).unary_unary("/fedv2g.grid.v1.Grid/Submit")(b"\xff\xff\xff\x0fjunk",
                                                                                          timeout=5),
         grpc.StatusCode.INVALID_ARGUMENT, "not a valid fedv2g.grid.v1.Submission"),
    ]
    for call, code, text in cases:
        got_code, details = code_of(call)
        assert got_code == code and text in details, (got_code, details)
        assert s.Health(pb.HealthRequest(), timeout=5).status == "serving"
    # a good submission, then the same again: a duplicate
    submit()()
    got_code, details = code_of(submit())
    assert got_code == grpc.StatusCode.ALREADY_EXISTS and "already submitted slot 0" in details
    assert proc.poll() is None


def run_evs_at_once(ev, calls) -> None:
    """ev(*args) for each args of `calls`, each in its own thread (the slot barrier needs them all at
    once); re-raises what any of them raised."""
    errors: list[BaseException] = []

    def guarded(*args):
        try:
            ev(*args)
        except BaseException as exc:  # noqa: BLE001 - surfaced below
            errors.append(exc)

    threads = [threading.Thread(target=guarded, args=a) for a in calls]
    for th in threads:
        th.start()
    for th in threads:
        th.join(60)
    assert not errors, errors


def test_two_evs_run_an_episode_over_streams(service):
    target, _ = service
    rng = np.random.default_rng(0)
    plan = {"ev-d": rng.uniform(0, 0.03, 24), "ev-e": rng.uniform(-0.005, 0.03, 24)}
    got: dict[str, list] = {}

    def ev(name, bus):
        link = RemoteGridLink(target, name, [bus], ev_token(SECRET, name), timeout_s=20)
        episode = 0
        link.begin_episode(episode, 24)
        got[name] = [link.exchange(episode, t, np.array([bus]), plan[name][t:t + 1]) for t in range(24)]
        link.close()

    run_evs_at_once(ev, [("ev-d", 10), ("ev-e", 20)])
    from grid.physics.network import load_case
    from grid.physics.power_change import PowerChange

    pc = PowerChange(load_case("case74ds"))
    for t in (0, 11, 23):
        direct = pc.evaluate(np.array([10, 20]), np.array([plan["ev-d"][t], plan["ev-e"][t]]))
        assert got["ev-d"][t].g_mw == pytest.approx(float(direct.g_mw), abs=1e-12)
        assert got["ev-e"][t].g_i_mw[0] == pytest.approx(float(direct.g_i_mw[1]), abs=1e-12)


def test_planned_episode_on_the_slot_barrier_beside_a_per_slot_ev(service):
    """episode_wire "slots": an episode chosen in advance goes to the grid slot by slot, each submission
    after the previous slot's broadcast, and shares the per-slot barrier with an EV acting slot by slot."""
    target, _ = service
    rng = np.random.default_rng(1)
    plan = {"ev-g": rng.uniform(0, 0.03, 24), "ev-h": rng.uniform(-0.005, 0.03, 24)}
    got: dict[str, list] = {}
    logs: dict[str, list] = {}

    def ev(name, bus, wire):
        with RemoteGridLink(target, name, [bus], ev_token(SECRET, name), timeout_s=20, episode_wire=wire) as link:
            link.slot_log = []
            link.begin_episode(0, 24)
            if wire == "slots":
                got[name] = link.exchange_episode(0, np.full(24, bus), plan[name])
            else:
                got[name] = [link.exchange(0, t, np.array([bus]), plan[name][t:t + 1]) for t in range(24)]
            logs[name] = link.slot_log

    run_evs_at_once(ev, [("ev-g", 10, "slots"), ("ev-h", 20, "batch")])
    sent, received = np.array([x[0] for x in logs["ev-g"]]), np.array([x[1] for x in logs["ev-g"]])
    assert len(sent) == 24 and np.all(sent[1:] >= received[:-1]), "a slot was sent before the previous broadcast"
    assert [x[2] for x in logs["ev-g"]] == [0] * 24  # both EVs counted in every slot
    from grid.physics.network import load_case
    from grid.physics.power_change import PowerChange

    pc = PowerChange(load_case("case74ds"))
    for t in range(24):
        direct = pc.evaluate(np.array([10, 20]), np.array([plan["ev-g"][t], plan["ev-h"][t]]))
        assert got["ev-g"][t].g_mw == got["ev-h"][t].g_mw == pytest.approx(float(direct.g_mw), abs=1e-12)
        assert got["ev-g"][t].g_i_mw[0] == pytest.approx(float(direct.g_i_mw[0]), abs=1e-12)


def test_episode_wire_must_be_batch_or_slots():
    with pytest.raises(ValueError, match="episode_wire"):
        RemoteGridLink("127.0.0.1:1", "ev-x", [2], episode_wire="bulk")  # type: ignore[arg-type]


def test_remote_link_reports_refusal(service):
    target, _ = service
    with pytest.raises(GridServiceError, match="UNAUTHENTICATED"):
        RemoteGridLink(target, "ev-f", [2], "forged-token", timeout_s=10)


def test_link_inside_an_event_loop_reports_a_refused_slot_and_goes_on(service):
    """A link built where an event loop already runs (a notebook, an async ClientApp) drives its own
    loop in a thread. A submission the grid refuses mid-session ends that stream with the grid's
    status as a GridServiceError; the link's next exchange opens a new session and is served."""
    target, _ = service

    async def ev() -> tuple[str, GridReply]:
        with RemoteGridLink(target, "ev-l", [2, 40], ev_token(SECRET, "ev-l"), timeout_s=20) as link:
            assert link._thread is not None
            link.begin_episode(0, 24)
            with pytest.raises(GridServiceError) as refused:
                link.exchange(0, 0, np.array([2]), np.array([5.0]))  # far above eq. (8)'s bound
            return str(refused.value), link.exchange(0, 0, np.array([2]), np.array([0.01]))

    message, reply = asyncio.run(ev())
    assert "INVALID_ARGUMENT" in message and "power_mw 5.0 outside" in message, message
    assert np.isfinite(reply.g_mw) and reply.g_i_mw.shape == (1,)  # the other EV never came: counted idle


def test_stale_slot_and_session_stream_refusals(service):
    """A slot that closed, and a session stream that tries to act for another EV or swaps its
    credential mid-stream: each gets its own status; the service keeps serving."""
    target, proc = service
    s = stub(target)
    for ev in ("ev-a", "ev-b"):
        join(s, ev, buses=(2, 40) if ev == "ev-a" else (4, 40))

    def sub(ev, slot, *, bus, ev_id=None, token=None, episode=0):
        return pb.Submission(ev_id=ev if ev_id is None else ev_id,
                             token=ev_token(SECRET, ev) if token is None else token, episode=episode,
                             actions=[pb.SlotAction(slot=slot, bus_id=bus, power_mw=0.01)])

    s.Submit(sub("ev-a", 0, bus=2), timeout=5)
    s.Submit(sub("ev-b", 0, bus=4), timeout=5)  # the last one: slot 0 closes
    got_code, details = code_of(lambda: s.Submit(sub("ev-a", 0, bus=2), timeout=5))
    assert got_code == grpc.StatusCode.ALREADY_EXISTS and "already submitted slot 0 of episode 0" in details, details

    for messages, text in [
        ([sub("ev-a", 1, bus=2), sub("ev-a", 2, bus=2, ev_id="ev-b", token="")],
         "a session of EV 'ev-a' cannot act for 'ev-b'"),
        ([sub("ev-b", 1, bus=4), sub("ev-b", 2, bus=4, ev_id="", token=ev_token(SECRET, "ev-a"))],
         "a session of EV 'ev-b' changed its credential mid-stream"),
    ]:
        got_code, details = code_of(lambda messages=messages: list(s.Session(iter(messages), timeout=10)))
        assert got_code == grpc.StatusCode.PERMISSION_DENIED and text in details, (got_code, details)
        assert s.Health(pb.HealthRequest(), timeout=5).status == "serving"
    assert proc.poll() is None


def _episode_zero_then_alone(target, vanish: str | None) -> tuple[float, list[str]]:
    """ev-f and ev-g run episode 0; ev-g's stream then closes cleanly (vanish None) or just drops
    ("drop": a killed client); then ev-f alone submits slot 0 of episode 1. Returns how long that
    slot took and whom the grid counted idle in it."""
    import time

    links: dict[str, RemoteGridLink] = {}

    def ev(name, bus):
        link = links[name] = RemoteGridLink(target, name, [bus], ev_token(SECRET, name), timeout_s=20)
        link.begin_episode(0, 24)
        for t in range(24):
            link.exchange(0, t, np.array([bus]), np.array([0.01]))

    run_evs_at_once(ev, [("ev-f", 10), ("ev-g", 20)])
    links["ev-f"].close()
    if vanish == "drop":
        async def drop() -> None:
            links["ev-g"]._call.cancel()
        links["ev-g"]._run(drop())
        links["ev-g"]._call = None
    links["ev-g"].close()
    wait_until(lambda: stub(target).Health(pb.HealthRequest(), timeout=2).connected == 0, "both streams end")
    again = RemoteGridLink(target, "ev-f", [10], ev_token(SECRET, "ev-f"), timeout_s=20)
    try:
        again.begin_episode(1, 24)
        t0 = time.monotonic()
        again.exchange(1, 0, np.array([10]), np.array([0.01]))
        return time.monotonic() - t0, list(again.last.idle)
    finally:
        again.close()


def test_an_ev_that_left_cleanly_is_waited_for_in_the_next_episode(service):
    target, _ = service
    took, idle = _episode_zero_then_alone(target, vanish=None)
    assert idle == ["ev-g"] and took >= 2.5  # waited the first slot's deadline (3 s) for it


def test_an_ev_whose_stream_dropped_between_episodes_is_not_waited_for(service):
    target, _ = service
    took, idle = _episode_zero_then_alone(target, vanish="drop")
    assert idle == ["ev-g"] and took < 1.0  # absent at once: no deadline spent on it


def test_a_leaving_submission_with_actions_is_refused(service):
    target, _ = service
    s = stub(target)
    join(s, "ev-h")
    action = pb.SlotAction(slot=0, bus_id=2, power_mw=0.01)
    code, details = code_of(lambda: s.Submit(pb.Submission(ev_id="ev-h", token=ev_token(SECRET, "ev-h"), leaving=True,
                                                           actions=[action]), timeout=5))
    assert code == grpc.StatusCode.INVALID_ARGUMENT and "a leaving submission carries no actions" in details
    code, _ = code_of(lambda: s.Submit(pb.Submission(ev_id="ev-h", token="wrong", leaving=True), timeout=5))
    assert code == grpc.StatusCode.UNAUTHENTICATED
    assert s.Submit(pb.Submission(ev_id="ev-h", token=ev_token(SECRET, "ev-h"), leaving=True), timeout=5).accepted == 0
    assert s.Health(pb.HealthRequest(), timeout=5).status == "serving"


def test_the_grid_assigns_an_evs_stations_and_the_ev_never_reads_the_case(service, monkeypatch):
    """An EV that names no station is given the fleet's (home, office) for its index; the EV's side of a
    run (link and environment) works without reading the MATPOWER case."""
    from client.envs.fleet_env import FleetEnv
    from client.rounds import check_same_stations
    from common.ev_world.config import world_config
    from common.ev_world.drivers import ev_station_buses
    from grid.physics import cases
    from grid.physics.network import load_case

    stations = load_case("case74ds").station_bus_ids
    world = world_config("table-i", fleet={"num_evs": 2})

    def no_case(*args, **kwargs):
        raise AssertionError("the EV read the MATPOWER case")

    monkeypatch.setattr(cases, "read_case", no_case)
    target, _ = service
    with RemoteGridLink(target, "ev-1", None, ev_token(SECRET, "ev-1"), timeout_s=20) as link:
        assert link.bus_ids == ev_station_buses(stations, world.fleet, 1)
        env = FleetEnv(world, grid=link, ev_indices=[1])
        check_same_stations(env, link.bus_ids)
        with pytest.raises(ValueError, match="the grid admitted it at"):
            check_same_stations(env, link.bus_ids[::-1])
    s = stub(target)
    code, details = code_of(lambda: s.Join(pb.JoinRequest(ev_id="ev-9", token=ev_token(SECRET, "ev-9")), timeout=5))
    assert code == grpc.StatusCode.INVALID_ARGUMENT and "cannot assign its stations" in details
