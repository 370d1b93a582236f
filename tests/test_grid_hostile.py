"""The grid service against a hostile client, as a real process: what an attacker's requests cost it.

Each test reproduces a way a client could hurt the grid or the other EVs, and checks that it no
longer does: oversized requests, a second stream of one EV, an unbounded cache.
"""

from __future__ import annotations

import grpc
import pytest
from service_helpers import SECRET, wait_until

from common.proto import grid_pb2 as pb
from common.proto import grid_pb2_grpc as pb_grpc
from grid.service import MAX_REQUEST_BYTES
from grid.world import ev_token


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def test_an_oversized_request_is_refused_before_it_is_read(service):
    """4 MB Submits for an unknown EV without a credential: each is refused by size, none is decoded,
    and the grid's memory stays where it was (it grew by gigabytes when they were read and decoded)."""
    target, proc = service
    channel = grpc.insecure_channel(target, options=[("grpc.max_send_message_length", 8 << 20)])
    stub = pb_grpc.GridStub(channel)
    actions = [pb.SlotAction(slot=0, bus_id=2, power_mw=0.01)] * 320_000
    big = pb.Submission(ev_id="ev-nobody", token="x", episode=0, actions=actions)
    assert big.ByteSize() > 4_000_000 > MAX_REQUEST_BYTES
    stub.Health(pb.HealthRequest(), timeout=5)
    before = rss_mb(proc.pid)
    for _ in range(30):
        with pytest.raises(grpc.RpcError) as err:
            stub.Submit(big, timeout=10)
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
    from common.ev_config import PriceConfig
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
