"""The grid service against a hostile client, as a real process: what an attacker's requests cost it.

Each test reproduces a way a client could hurt the grid or the other EVs, and checks that it no
longer does: oversized requests, a second stream of one EV, an unbounded cache, a flood of joins,
refused requests back to back (the tarpit).
"""

from __future__ import annotations

import threading
import time

import grpc
import numpy as np
import pytest
from service_helpers import SECRET, grid_service, wait_until

from client.envs.remote_grid import RemoteGridLink
from common.proto import grid_pb2 as pb
from common.proto import grid_pb2_grpc as pb_grpc
from grid.admission import (
    JOIN_BURST_PER_EV_OF_FLEET,
    JOIN_BURST_SPARE,
    JOINS_PER_S_PER_EV_OF_FLEET,
    MAX_REFUSAL_WAIT_S,
    REFUSAL_BURST_PER_EV_OF_FLEET,
    REFUSAL_BURST_SPARE,
    REFUSALS_PER_S,
    caller_address,
)
from grid.membership import JOIN_BURST_PER_EV, JOINS_PER_S_PER_EV, ev_token
from grid.rate_limit import TokenBuckets
from grid.service import MAX_REQUEST_BYTES


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


@pytest.mark.slow  # 100 transfers of 4 MB: 10-30 s
def test_an_oversized_request_is_refused_before_it_is_read(service):
    """30 Submits of 4 MB for an unknown EV without a credential: each is refused by size, none is decoded,
    and the grid's memory stays where it was (100 grew it by gigabytes when they were read and decoded)."""
    target, proc = service
    channel = grpc.insecure_channel(target, options=[("grpc.max_send_message_length", 8 << 20)])
    stub = pb_grpc.GridStub(channel)
    submit = channel.unary_unary("/fedv2g.grid.v1.Grid/Submit")  # bytes as they are: encoded once, here
    actions = [pb.SlotAction(slot=0, bus_id=2, power_mw=0.01)] * 320_000
    big = pb.Submission(ev_id="ev-nobody", token="x", episode=0, actions=actions).SerializeToString()
    assert len(big) > 4_000_000 > MAX_REQUEST_BYTES
    stub.Health(pb.HealthRequest(), timeout=5)
    before = rss_mb(proc.pid)
    for _ in range(30):
        with pytest.raises(grpc.RpcError) as err:
            submit(big, timeout=10)
        assert err.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED, err.value.details()
    assert rss_mb(proc.pid) - before < 50
    assert stub.Health(pb.HealthRequest(), timeout=5).status == "serving"
    channel.close()


def test_a_second_stream_of_an_ev_keeps_its_broadcasts_when_the_first_ends(service):
    """The first stream's clean-up must not take the newer stream's listener with it (the EV would
    wait forever for broadcasts that go nowhere)."""
    target, _ = service
    channel = grpc.insecure_channel(target)
    s = pb_grpc.GridStub(channel)
    tokens = {ev: ev_token(SECRET, ev) for ev in ("ev-0", "ev-1")}
    buses = {ev: s.Join(pb.JoinRequest(ev_id=ev, token=tok), timeout=5).bus_ids[0] for ev, tok in tokens.items()}

    def health() -> pb.HealthReply:
        return s.Health(pb.HealthRequest(), timeout=5)

    first = s.Subscribe(pb.SubscribeRequest(ev_id="ev-0", token=tokens["ev-0"]), timeout=60)
    wait_until(lambda: health().streams == 1, timeout_s=10, what="the first stream")
    second = s.Subscribe(pb.SubscribeRequest(ev_id="ev-0", token=tokens["ev-0"]), timeout=60)
    wait_until(lambda: health().streams == 2, timeout_s=10, what="the second stream")
    first.cancel()
    wait_until(lambda: health().streams == 1, timeout_s=10, what="the first stream's clean-up")
    assert health().connected == 1  # ev-0 still has a listener: the second stream
    for ev, tok in tokens.items():
        s.Submit(pb.Submission(ev_id=ev, token=tok, episode=0,
                               actions=[pb.SlotAction(slot=0, bus_id=buses[ev], power_mw=0.01)]),
                 timeout=5)
    broadcast = next(second)
    assert (broadcast.episode, broadcast.slot, list(broadcast.idle)) == (0, 0, [])
    second.cancel()
    channel.close()


def test_an_ev_holds_at_most_two_broadcast_streams(service):
    """Each open stream costs the grid a coroutine and a queue: one EV's credential opens no more than two."""
    target, _ = service
    channel = grpc.insecure_channel(target)
    s = pb_grpc.GridStub(channel)
    tok = ev_token(SECRET, "ev-0")
    s.Join(pb.JoinRequest(ev_id="ev-0", token=tok), timeout=5)
    request = pb.SubscribeRequest(ev_id="ev-0", token=tok)
    open_ = [s.Subscribe(request, timeout=60) for _ in range(2)]
    wait_until(lambda: s.Health(pb.HealthRequest(), timeout=5).streams == 2, timeout_s=10, what="two streams")
    with pytest.raises(grpc.RpcError) as err:
        next(s.Subscribe(request, timeout=10))
    assert err.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED and "already has 2" in err.value.details()
    open_[0].cancel()
    wait_until(lambda: s.Health(pb.HealthRequest(), timeout=5).streams == 1, timeout_s=10, what="one stream")
    third = s.Subscribe(request, timeout=60)  # a freed place can be taken again
    wait_until(lambda: s.Health(pb.HealthRequest(), timeout=5).streams == 2, timeout_s=10, what="two again")
    for stream in (open_[1], third):
        stream.cancel()
    channel.close()


def test_the_episode_rpc_keeps_a_bounded_cache(service):
    """Anyone may ask for any episode's days: the answers stay right, the memory does not grow with them."""
    from common.ev_world.config import PriceConfig
    from grid.price_schedule import CACHED_EPISODES, PriceSchedule

    target, proc = service
    s = pb_grpc.GridStub(grpc.insecure_channel(target))
    first = s.Episode(pb.EpisodeRequest(episode=3), timeout=5)
    for e in range(1000, 3000):
        s.Episode(pb.EpisodeRequest(episode=e), timeout=5)
    assert s.Episode(pb.EpisodeRequest(episode=3), timeout=5) == first
    schedule = PriceSchedule(PriceConfig(source="synthetic"), 0)
    days = [schedule.days(e) for e in range(5 * CACHED_EPISODES)]
    assert len(schedule._days) == CACHED_EPISODES
    assert [schedule.days(e) for e in range(5 * CACHED_EPISODES)] == days
    assert s.Health(pb.HealthRequest(), timeout=5).status == "serving" and proc.poll() is None



def connection(target: str) -> pb_grpc.GridStub:
    """A stub on a connection of its own (gRPC would otherwise share one among this process's channels)."""
    return pb_grpc.GridStub(grpc.insecure_channel(target, options=[("grpc.use_local_subchannel_pool", 1)]))


def statuses(call, n: int) -> tuple[list[tuple[grpc.StatusCode, str]], float]:
    """(status, details) of each of `n` calls `call(i)` (OK and "" for a success), and the seconds they took."""
    out, t0 = [], time.monotonic()
    for i in range(n):
        try:
            call(i)
            out.append((grpc.StatusCode.OK, ""))
        except grpc.RpcError as err:
            out.append((err.code(), err.details()))
    return out, time.monotonic() - t0


def test_a_flood_of_joins_on_one_connection_is_refused_and_the_fleet_still_joins(service):
    """200 Joins of made-up EVs with made-up credentials at once on one connection: past the
    connection's burst they are RESOURCE_EXHAUSTED, without a credential check; the EVs, on their own
    connections, join. 20 forged Joins of ev-1 (on connections of their own) do not use up ev-1's
    joins: the credential is checked before an EV's joins are counted, so ev-1 still joins and gets
    its credential's answer."""
    target, _ = service
    burst = JOIN_BURST_PER_EV_OF_FLEET * 2 + JOIN_BURST_SPARE  # the service fixture's grid: 2 EVs
    per_s = JOINS_PER_S_PER_EV_OF_FLEET * 2
    hostile = connection(target)
    t0 = time.monotonic()
    # at once (the tarpit would hold a caller that waits for each answer below the join rate)
    calls = [hostile.Join.future(pb.JoinRequest(ev_id=f"ev-x{i}", token="x"), timeout=30) for i in range(200)]
    got = [(c.code(), c.details()) for c in calls]
    took = time.monotonic() - t0
    codes = [code for code, _ in got]
    assert burst <= codes.count(grpc.StatusCode.UNAUTHENTICATED) <= burst + per_s * took + 1, (codes, took)
    exhausted = [details for code, details in got if code == grpc.StatusCode.RESOURCE_EXHAUSTED]
    assert len(exhausted) == 200 - codes.count(grpc.StatusCode.UNAUTHENTICATED)
    assert "too many joins on this connection (ipv4:127.0.0.1:" in exhausted[0]
    assert f"at most {burst} at once and {per_s:g} a second" in exhausted[0]
    for forger in (connection(target), connection(target)):
        got, _ = statuses(lambda i, f=forger: f.Join(pb.JoinRequest(ev_id="ev-1", token=f"forged-{i}"), timeout=5), 10)
        assert {code for code, _ in got} == {grpc.StatusCode.UNAUTHENTICATED}
    for ev in ("ev-0", "ev-1"):
        assert connection(target).Join(pb.JoinRequest(ev_id=ev, token=ev_token(SECRET, ev)), timeout=5).bus_ids


def test_an_ev_joining_in_a_loop_is_refused_past_its_burst_and_joins_again_later(service):
    """ev-0, with its own credential, joins in a loop (Joins, and session streams that open and close):
    each stream is a join too; past the EV's burst it is RESOURCE_EXHAUSTED with when to try again, and
    then it joins. ev-1 is not held back by ev-0's joins."""
    target, _ = service
    s = connection(target)
    tok = ev_token(SECRET, "ev-0")
    s.Join(pb.JoinRequest(ev_id="ev-0", token=tok), timeout=5)

    def join_or_stream(i: int) -> None:
        if i % 2:
            s.Join(pb.JoinRequest(ev_id="ev-0", token=tok), timeout=5)
        else:  # a session stream that says at once it is leaving: it opens, counts, and ends cleanly
            assert list(s.Session(iter([pb.Submission(ev_id="ev-0", token=tok, leaving=True)]), timeout=5)) == []

    got, took = statuses(join_or_stream, 20)  # 21 joins on this connection: within its own limit
    codes = [code for code, _ in got]
    assert codes[:JOIN_BURST_PER_EV - 1] == [grpc.StatusCode.OK] * (JOIN_BURST_PER_EV - 1)
    assert codes.count(grpc.StatusCode.OK) <= JOIN_BURST_PER_EV - 1 + JOINS_PER_S_PER_EV * took + 1, (codes, took)
    details = next(d for code, d in got if code == grpc.StatusCode.RESOURCE_EXHAUSTED)
    limit = f"at most {JOIN_BURST_PER_EV} at once and {JOINS_PER_S_PER_EV:g} a second"
    assert f"EV 'ev-0' joins too often: {limit}" in details, details
    wait = float(details.rsplit("try again in ", 1)[1].split()[0])
    assert 0 < wait <= 1 / JOINS_PER_S_PER_EV
    assert connection(target).Join(pb.JoinRequest(ev_id="ev-1", token=ev_token(SECRET, "ev-1")), timeout=5).bus_ids
    time.sleep(wait + 0.1)
    assert connection(target).Join(pb.JoinRequest(ev_id="ev-0", token=tok), timeout=5).bus_ids


def test_a_fleet_of_30_joins_at_once_and_an_ev_rejoins_after_reconnecting(tmp_path):
    """30 EV links in threads of this process (so on one shared connection: 60 joins at once, a Join
    and a session stream each) run slot 0 together; then one EV reconnects 5 times, back to back, and
    runs its next slot each time. None is refused."""
    n = 30
    with grid_service(tmp_path, "--num-evs", str(n), "--slots", "24", "--slot-deadline-s", "30",
                      "--first-slot-deadline-s", "60", secret=SECRET) as (target, _):
        failures: list[BaseException] = []

        def ev(k: int) -> None:
            try:
                with RemoteGridLink(target, f"ev-{k}", None, ev_token(SECRET, f"ev-{k}"), timeout_s=60) as link:
                    link.exchange(0, 0, np.array([link.bus_ids[0]]), np.array([0.01]))
            except BaseException as exc:  # noqa: BLE001 - reported below
                failures.append(exc)

        threads = [threading.Thread(target=ev, args=(k,)) for k in range(n)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(120)
        assert not failures and not any(t.is_alive() for t in threads), failures[:3]
        for t in range(1, 6):  # a reconnecting EV; the others left: each slot closes on its submission
            with RemoteGridLink(target, "ev-0", None, ev_token(SECRET, "ev-0"), timeout_s=60) as link:
                link.exchange(0, t, np.array([link.bus_ids[0]]), np.array([0.01]))


def test_an_address_past_its_refusals_is_answered_slowly_whatever_its_connection(service):
    """The tarpit: refused calls (here Episode -1, INVALID_ARGUMENT) from one address, one after
    another: the address's burst is answered at once, each refusal past it after about
    1 / REFUSALS_PER_S, also on a new connection (reconnecting does not reset the count); calls that
    are not refused are answered at once. 40 refusals at once each wait at most MAX_REFUSAL_WAIT_S.
    Health counts the refusals and the tarpitted ones."""
    target, _ = service
    burst = REFUSAL_BURST_PER_EV_OF_FLEET * 2 + REFUSAL_BURST_SPARE  # the service fixture's grid: 2 EVs
    first = connection(target)
    before = first.Health(pb.HealthRequest(), timeout=5)

    def refused(stub: pb_grpc.GridStub) -> float:
        t0 = time.monotonic()
        with pytest.raises(grpc.RpcError) as err:
            stub.Episode(pb.EpisodeRequest(episode=-1), timeout=30)
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT, err.value.details()
        return time.monotonic() - t0

    start = time.monotonic()
    fast = [refused(first) for _ in range(burst)]
    assert max(fast) < 0.4, fast
    paced, ended = [], []
    for stub in [first] * 3 + [connection(target) for _ in range(3)]:
        paced.append(refused(stub))
        ended.append(time.monotonic() - start)
    assert all(t < 1.5 / REFUSALS_PER_S + 0.3 for t in paced), paced
    # the k-th refusal past the burst comes no sooner than k / REFUSALS_PER_S after the burst began (its
    # bucket refills while the burst is answered, so on a loaded machine the first wait is shorter)
    assert all(at > 0.7 * k / REFUSALS_PER_S for k, at in enumerate(ended, 1)), (paced, ended)
    answered = time.monotonic()
    assert connection(target).Episode(pb.EpisodeRequest(episode=0), timeout=5).n_days >= 1  # not refused
    assert time.monotonic() - answered < 0.4
    t0 = time.monotonic()
    crowd = connection(target)
    calls = [crowd.Episode.future(pb.EpisodeRequest(episode=-1), timeout=30) for _ in range(40)]
    assert {c.code() for c in calls} == {grpc.StatusCode.INVALID_ARGUMENT}
    assert time.monotonic() - t0 < MAX_REFUSAL_WAIT_S + 2.0
    after = first.Health(pb.HealthRequest(), timeout=5)
    assert after.refused - before.refused == burst + 6 + 40
    assert after.tarpitted - before.tarpitted == 6 + 40


def test_a_callers_address_leaves_out_its_port():
    assert caller_address("ipv4:10.0.0.5:41234") == "ipv4:10.0.0.5"
    assert caller_address("ipv6:[::1]:41234") == "ipv6:[::1]"
    assert caller_address("unix:/run/grid.sock") == "unix:/run/grid.sock"


def test_the_public_episode_rpc_answers_the_runs_episodes_and_refuses_the_others(tmp_path):
    """Anyone may ask the Episode RPC (no credential); a grid given the run config answers its episodes
    only, so asking for others is a refusal, counted by the tarpit like any other."""
    run = "num-evs=2 num-server-rounds=2 episodes-per-round=2"
    with grid_service(tmp_path, "--run-config", run, secret=SECRET) as (target, _):
        stub = connection(target)
        assert stub.Episode(pb.EpisodeRequest(episode=3), timeout=5).n_days == 1
        for episode, text in [(4, "episode 4 is beyond the run's episodes 0..3"), (10**6, "beyond the run's"),
                              (-1, "episode must be >= 0, got -1")]:
            with pytest.raises(grpc.RpcError) as err:
                stub.Episode(pb.EpisodeRequest(episode=episode), timeout=5)
            assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT and text in err.value.details()
        assert stub.Health(pb.HealthRequest(), timeout=5).refused == 3


def test_the_tarpit_holds_a_caller_to_its_rate_and_its_wait_to_the_cap():
    """TokenBuckets.owe on its own clock: a bucket's tokens are answered at once, then each request
    that waits for the one before is held to per_s; requests at once queue up to max_wait_s, no more;
    a pause pays the debt back."""
    now = [0.0]
    tarpit = TokenBuckets(3, 2.0, max_wait_s=5.0, clock=lambda: now[0])
    assert [tarpit.owe("c") for _ in range(3)] == [0.0, 0.0, 0.0]
    for _ in range(10):  # one after another, each after the wait it was given
        wait = tarpit.owe("c")
        assert wait == pytest.approx(0.5)
        now[0] += wait
    assert [tarpit.owe("c") for _ in range(12)] == pytest.approx([0.5 * k for k in range(1, 11)] + [5.0, 5.0])
    now[0] += 5.0 + 1.5  # the debt paid back, and 3 tokens refilled
    assert [tarpit.owe("c") for _ in range(4)] == pytest.approx([0.0, 0.0, 0.0, 0.5])


def test_the_join_limit_keeps_a_bounded_map_and_refills():
    """A caller that cycles through keys (ids, ports) makes the limit keep max_keys buckets, no more;
    a bucket refills at its rate (the clock is the limit's own argument: no sleeping)."""
    now = [0.0]
    limit = TokenBuckets(3, 2.0, max_keys=100, clock=lambda: now[0])
    for i in range(100_000):
        assert limit.take(f"ipv4:10.0.0.1:{i}")
    assert len(limit) == 100
    assert [limit.take("ev-0") for _ in range(4)] == [True, True, True, False]
    assert limit.wait_s("ev-0") == pytest.approx(0.5)
    now[0] += 0.5
    assert limit.take("ev-0") and not limit.take("ev-0")
    now[0] += 100.0  # a long pause refills to the burst, not beyond
    assert [limit.take("ev-0") for _ in range(4)] == [True, True, True, False]
