"""The grid's world clock: barrier, deadlines, idle EVs, and every refusal with its gRPC status."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from grid.clock import GridClock
from grid.errors import ClockError
from grid.membership import ev_token
from grid.service_config import GridServiceConfig

SECRET = b"0123456789abcdef-test-secret"


def make_world(net74, **overrides) -> GridClock:
    cfg = GridServiceConfig(**{"num_evs": 3, "slots_per_episode": 4, "slot_deadline_s": 0.2,
                               "first_slot_deadline_s": 0.5, **overrides})
    return GridClock(net74, cfg, SECRET)


def joined(world: GridClock, n: int, connected: bool = False) -> list[tuple[str, str]]:
    """Join EVs ev-0..ev-{n-1}; `connected`: each also has an open stream (a listener that drops broadcasts)."""
    evs = []
    for i in range(n):
        ev = f"ev-{i}"
        world.join(ev, [2 + 2 * i, 40], ev_token(SECRET, ev))
        if connected:
            world.listen(ev, lambda r: None)
        evs.append((ev, ev_token(SECRET, ev)))
    return evs


def run(coro):
    return asyncio.run(coro)


def test_slot_closes_when_all_submitted_and_broadcasts_g(net74):
    async def scenario():
        world = make_world(net74)
        evs = joined(world, 3)
        got: dict[str, list] = {e: [] for e, _ in evs}
        for e, _ in evs:
            world.listen(e, lambda r, e=e: got[e].extend(r))
        powers = [0.03, -0.005, 0.01]
        for (e, tok), p in zip(evs, powers, strict=True):
            assert world.slot == 0
            world.submit(e, tok, 0, [(0, world.evs[e].bus_ids[0], p)])
        assert world.slot == 1
        res = got["ev-0"][0]
        direct = world.power.evaluate(np.array([2, 4, 6]), np.array(powers))
        assert res.g_mw == pytest.approx(float(direct.g_mw), abs=1e-12)
        assert res.g_i_mw["ev-2"] == pytest.approx(float(direct.g_i_mw[2]), abs=1e-12)
        assert res.counted == ["ev-0", "ev-1", "ev-2"] and res.idle == []
        assert got["ev-1"][0] is res  # one solve, broadcast to everyone

    run(scenario())


def test_deadline_counts_missing_ev_idle_and_stops_waiting_for_it(net74):
    async def scenario():
        world = make_world(net74)
        evs = joined(world, 3, connected=True)
        results = []
        world.listen("ev-0", results.extend)
        for e, tok in evs[:2]:
            world.submit(e, tok, 0, [(0, world.evs[e].bus_ids[0], 0.02)])
        assert world.slot == 0  # waiting for ev-2
        t0 = asyncio.get_running_loop().time()
        while world.slot == 0:  # until the first-slot deadline (0.5 s) closes the slot
            assert asyncio.get_running_loop().time() - t0 < 10, "the first-slot deadline never closed the slot"
            await asyncio.sleep(0.01)
        assert world.slot == 1 and results[0].idle == ["ev-2"]
        assert asyncio.get_running_loop().time() - t0 >= 0.45
        # ev-2 is now absent: the next slot closes as soon as the two others are in, no deadline
        for e, tok in evs[:2]:
            world.submit(e, tok, 0, [(1, world.evs[e].bus_ids[0], 0.02)])
        assert world.slot == 2 and results[1].idle == ["ev-2"]
        # it comes back by submitting
        world.submit("ev-2", evs[2][1], 0, [(2, 6, 0.01)])
        for e, tok in evs[:2]:
            world.submit(e, tok, 0, [(2, world.evs[e].bus_ids[0], 0.0)])
        assert world.slot == 3 and results[2].idle == []

    run(scenario())


def test_disconnected_ev_is_not_waited_for(net74):
    async def scenario():
        world = make_world(net74)
        evs = joined(world, 3, connected=True)
        world.submit("ev-0", evs[0][1], 0, [(0, 2, 0.01)])
        world.submit("ev-1", evs[1][1], 0, [(0, 4, 0.01)])
        world.listen("ev-2", None)  # its stream closed: killed client
        assert world.slot == 1

    run(scenario())


def test_episode_batch_equals_slot_by_slot(net74):
    async def scenario(batched: bool):
        world = make_world(net74, wire="batch" if batched else "slots")
        evs = joined(world, 3, connected=True)
        out = []
        world.listen("ev-0", out.extend)
        rng = np.random.default_rng(5)
        plan = rng.uniform(-0.005, 0.03, (4, 3))
        if batched:
            for i, (e, tok) in enumerate(evs):
                world.submit(e, tok, 0, [(s, world.evs[e].bus_ids[s % 2], plan[s, i]) for s in range(4)])
        else:
            for s in range(4):
                for i, (e, tok) in enumerate(evs):
                    world.submit(e, tok, 0, [(s, world.evs[e].bus_ids[s % 2], plan[s, i])])
        return [(r.slot, r.g_mw, r.g_i_mw["ev-0"]) for r in out]

    a, b = run(scenario(False)), run(scenario(True))
    assert [x[0] for x in a] == [0, 1, 2, 3]
    assert np.allclose(np.array(a), np.array(b), rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    ("call", "code", "text"),
    [
        (lambda w, t: w.submit("ev-9", t, 0, [(0, 2, 0.0)]), "UNAUTHENTICATED", "EV 'ev-9': no such EV, or not its"),
        (lambda w, t: w.submit("ev-9", ev_token(SECRET, "ev-9"), 0, [(0, 2, 0.0)]), "NOT_FOUND", "unknown EV 'ev-9'"),
        (lambda w, t: w.submit("ev-0", ev_token(SECRET, "ev-1"), 0, [(0, 2, 0.0)]), "UNAUTHENTICATED",
         "EV 'ev-0': no such EV, or not its credential"),
        (lambda w, t: w.submit("ev-0", "\u00e9\ud800", 0, [(0, 2, 0.0)]), "UNAUTHENTICATED", "not its credential"),
        (lambda w, t: w.submit("ev-0", t, 0, [(0, 2, math.nan)]), "INVALID_ARGUMENT", "power_mw is nan"),
        (lambda w, t: w.submit("ev-0", t, 0, [(0, 2, 0.5)]), "INVALID_ARGUMENT", "outside [-0.00588, 0.0306122] MW"),
        (lambda w, t: w.submit("ev-0", t, 0, [(0, 4, 0.0)]), "PERMISSION_DENIED", "bus 4 is not one of its stations"),
        (lambda w, t: w.submit("ev-0", t, 0, [(1, 2, 0.0)]), "FAILED_PRECONDITION",
         "slot 1 of episode 0 is in the future"),
        (lambda w, t: w.submit("ev-0", t, -1, [(0, 2, 0.0)]), "INVALID_ARGUMENT", "episode must be >= 0, got -1"),
        (lambda w, t: w.submit("ev-0", t, 0, [(9, 2, 0.0)]), "OUT_OF_RANGE", "slot 9 outside"),
        (lambda w, t: w.join("ev-5", [3], ev_token(SECRET, "ev-5")), "INVALID_ARGUMENT", "bus 3 of case74ds has no"),
    ],
)
def test_refusals(net74, call, code, text):
    async def scenario():
        world = make_world(net74)
        joined(world, 3)
        with pytest.raises(ClockError) as err:
            call(world, ev_token(SECRET, "ev-0"))
        assert err.value.code == code and text in str(err.value)
        # the world is unharmed: a good submission still works
        world.submit("ev-0", ev_token(SECRET, "ev-0"), 0, [(0, 2, 0.01)])

    run(scenario())


def test_duplicate_and_stale(net74):
    async def scenario():
        world = make_world(net74)
        evs = joined(world, 3, connected=True)
        world.submit("ev-0", evs[0][1], 0, [(0, 2, 0.01)])
        with pytest.raises(ClockError, match="already submitted slot 0") as err:
            world.submit("ev-0", evs[0][1], 0, [(0, 2, 0.01)])
        assert err.value.code == "ALREADY_EXISTS"
        for e, tok in evs[1:]:
            world.submit(e, tok, 0, [(0, world.evs[e].bus_ids[0], 0.0)])
        # A slot that closed with the EV counted, submitted again: a duplicate, not a late EV.
        with pytest.raises(ClockError, match="already submitted slot 0 of episode 0: it closed with this EV's "
                           "power counted") as err:
            world.submit("ev-1", evs[1][1], 0, [(0, 4, 0.0)])
        assert err.value.code == "ALREADY_EXISTS"

    run(scenario())


def test_a_fresh_grid_starts_at_the_first_episode_named_then_keeps_the_clock(net74):
    """A resumed run's first episode is its round's first (here 6), not 0; after it, only 7 is next."""

    async def scenario():
        world = make_world(net74, resumed=True)
        evs = joined(world, 3, connected=True)
        for slot in range(world.config.slots_per_episode):
            for e, tok in evs:
                world.submit(e, tok, 6, [(slot, world.evs[e].bus_ids[0], 0.0)])
        assert (world.episode, world.slot) == (6, world.config.slots_per_episode)
        for episode, text, code in [(8, "episode 8 is in the future: the grid is at episode 6", "FAILED_PRECONDITION"),
                                    (5, "episode 5 is already over", "FAILED_PRECONDITION"),
                                    (6, "already submitted slot 0 of episode 6", "ALREADY_EXISTS")]:
            with pytest.raises(ClockError, match=text) as err:
                world.submit("ev-0", evs[0][1], episode, [(0, 2, 0.0)])
            assert err.value.code == code
        world.submit("ev-0", evs[0][1], 7, [(0, 2, 0.0)])
        assert world.episode == 7

    run(scenario())


def test_between_episodes_a_dropped_connection_is_absent_a_clean_leave_is_waited_for(net74):
    async def scenario():
        world = make_world(net74, num_evs=2)
        evs = joined(world, 2, connected=True)
        for slot in range(4):
            for e, tok in evs:
                world.submit(e, tok, 0, [(slot, world.evs[e].bus_ids[0], 0.01)])
        assert world.slot == 4  # episode 0 over
        world.leave("ev-0", evs[0][1])
        world.listen("ev-0", None)  # said it was leaving: the end of its round
        world.listen("ev-1", None)  # dropped without a word: vanished
        assert not world.evs["ev-0"].absent and world.evs["ev-1"].absent
        world.listen("ev-0", lambda r: None)
        world.submit("ev-1", evs[1][1], 1, [(0, 4, 0.01)])  # back: absent no more
        assert world.slot == 0 and not world.evs["ev-1"].absent  # and the slot waits for ev-0
        world.submit("ev-0", evs[0][1], 1, [(0, 2, 0.01)])
        assert world.slot == 1

    run(scenario())


def test_leaving_needs_a_known_ev_and_its_credential(net74):
    world = make_world(net74)
    joined(world, 1)
    with pytest.raises(ClockError, match="not its credential") as err:
        world.leave("ev-0", "wrong")
    assert err.value.code == "UNAUTHENTICATED"
    with pytest.raises(ClockError, match="not its credential"):
        world.leave("ev-9", "x")
    with pytest.raises(ClockError, match="unknown EV"):
        world.leave("ev-9", ev_token(SECRET, "ev-9"))


def test_one_ev_cannot_move_the_clock_where_the_run_never_goes(net74):
    """A fresh grid opens at the first episode named, but only where its run can start: 0 for a run that
    is not resumed, a round's first episode for a resumed one, and never beyond the run's episodes."""
    async def scenario():
        fresh = make_world(net74, run_episodes=6, episodes_per_round=2, resumed=False)
        (ev, tok), *_ = joined(fresh, 3)
        for episode, code, text in [(2**62, "INVALID_ARGUMENT", "beyond the run's episodes 0..5"),
                                    (6, "INVALID_ARGUMENT", "beyond the run's episodes"),
                                    (2, "FAILED_PRECONDITION", "this run starts at episode 0")]:
            with pytest.raises(ClockError, match=text) as err:
                fresh.submit(ev, tok, episode, [(0, 2, 0.0)])
            assert err.value.code == code
        assert fresh.episode == -1
        fresh.submit(ev, tok, 0, [(0, 2, 0.0)])
        assert fresh.episode == 0
        resumed = make_world(net74, run_episodes=6, episodes_per_round=2, resumed=True)
        (ev, tok), *_ = joined(resumed, 3)
        with pytest.raises(ClockError, match="resumes at a round's first episode"):
            resumed.submit(ev, tok, 3, [(0, 2, 0.0)])
        resumed.submit(ev, tok, 4, [(0, 2, 0.0)])
        assert resumed.episode == 4

    run(scenario())


def test_a_grid_of_no_run_opens_episode_0_first_so_no_ev_sets_the_clock(net74):
    """A grid started without a run config (`fedv2g grid serve --evs 30 --secret-file F`): the first EV
    to submit cannot fix the world's episode at 2**62 (every other EV's episode 0 would be over)."""
    async def scenario():
        world = make_world(net74)  # GridServiceConfig's defaults: no run, not resumed
        (ev, tok), (other, other_tok), _ = joined(world, 3)
        for episode in (2**62, 6, 1):
            with pytest.raises(ClockError, match="this run starts at episode 0") as err:
                world.submit(ev, tok, episode, [(0, 2, 0.0)])
            assert err.value.code == "FAILED_PRECONDITION"
        assert world.episode == -1
        world.submit(other, other_tok, 0, [(0, world.evs[other].bus_ids[0], 0.0)])  # the fleet's episode 0
        assert world.episode == 0

    run(scenario())


def test_a_restarted_grid_opens_the_round_its_marker_recorded(net74, tmp_path):
    """The grid records each episode it opens in its restart marker; one started again with that marker
    opens the first episode of the recorded round (where the EVs replay) or of the next round."""
    from grid.serve_options import restarted

    marker = tmp_path / "grid-started"

    async def first_life():
        world = make_world(net74, resumed=True, episodes_per_round=2, episode_record=str(marker))
        (ev, tok), *_ = joined(world, 3)
        world.submit(ev, tok, 4, [(0, 2, 0.0)])
        assert marker.read_text() == "4\n"
        for slot in range(world.config.slots_per_episode):  # episode 4 ends; 5 opens and is recorded
            for e, t in joined_tokens(world):
                if (slot, e) != (0, ev):
                    world.submit(e, t, 4, [(slot, world.evs[e].bus_ids[0], 0.0)])
        world.submit(ev, tok, 5, [(0, 2, 0.0)])
        assert marker.read_text() == "5\n"

    run(first_life())
    config = restarted(make_world(net74, episodes_per_round=2).config, marker)
    assert (config.first_episode, config.episode_record) == (4, str(marker))

    async def second_life(first: int, refused: int):
        world = GridClock(net74, config, SECRET)
        (ev, tok), *_ = joined(world, 3)
        with pytest.raises(ClockError, match="started again and opens episode 4 .* or 6") as err:
            world.submit(ev, tok, refused, [(0, 2, 0.0)])
        assert err.value.code == "FAILED_PRECONDITION"
        world.submit(ev, tok, first, [(0, 2, 0.0)])
        assert world.episode == first

    run(second_life(4, 2))  # the round of episode 5 replayed from its start
    run(second_life(6, 8))  # or, had it ended, the next round
    assert restarted(make_world(net74).config, tmp_path / "none").first_episode is None  # no record yet


def joined_tokens(world: GridClock) -> list[tuple[str, str]]:
    return [(e, ev_token(SECRET, e)) for e in world.evs]


def test_the_wire_is_the_grids_a_per_slot_ev_cannot_hold_a_batched_episode(net74):
    """A batched grid: ev-a submits episode 0 whole, ev-b then one slot. ev-b's slot is refused naming
    the wire, so the batch's deadline stands: the episode closes at it, ev-b and the absent ev-c idle in
    every slot. A per-slot grid refuses a batch the same way."""
    async def scenario():
        world = make_world(net74, wire="batch")
        (a, a_tok), (b, b_tok), _ = joined(world, 3, connected=True)
        out: list = []
        world.listen(a, out.extend)
        n = world.config.slots_per_episode
        world.submit(a, a_tok, 0, [(s, world.evs[a].bus_ids[0], 0.01) for s in range(n)])
        with pytest.raises(ClockError, match="this grid's wire is 'batch'") as err:
            world.submit(b, b_tok, 0, [(0, world.evs[b].bus_ids[0], 0.01)])
        assert err.value.code == "FAILED_PRECONDITION"
        await asyncio.sleep(world.config.first_slot_deadline_s + 0.3)
        assert [r.slot for r in out] == list(range(n)) and all(set(r.idle) == {"ev-1", "ev-2"} for r in out)
        slots = make_world(net74)
        (c, c_tok), *_ = joined(slots, 3)
        with pytest.raises(ClockError, match="this grid's wire is 'slots'") as err:
            slots.submit(c, c_tok, 0, [(s, slots.evs[c].bus_ids[0], 0.0) for s in range(n)])
        assert err.value.code == "FAILED_PRECONDITION" and slots.episode == -1

    run(scenario())



async def until(predicate, limit_s: float = 10.0) -> None:
    t0 = asyncio.get_running_loop().time()
    while not predicate():
        assert asyncio.get_running_loop().time() - t0 < limit_s, "the condition never came"
        await asyncio.sleep(0.01)


def test_a_late_ev_catches_up_per_slot_idle_where_it_missed_and_waited_for_again(net74):
    """ev-2 misses slot 0's deadline and slot 1; its late submission of slot 0 is no refusal: it is told
    of slots 0-1 (counted idle), and the open slot 2 waits for it again. An EV whose stream opened after
    those slots closed (a reconnect) is sent them when it submits; each once."""
    async def scenario():
        world = make_world(net74)
        evs = joined(world, 3)
        got: dict[str, list] = {e: [] for e, _ in evs}
        for e, _ in evs[:2]:
            world.listen(e, got[e].extend)
        bus = {e: world.evs[e].bus_ids[0] for e, _ in evs}
        for e, tok in evs[:2]:
            world.submit(e, tok, 0, [(0, bus[e], 0.01)])
        await until(lambda: world.slot == 1)  # the first slot's deadline
        for e, tok in evs[:2]:
            world.submit(e, tok, 0, [(1, bus[e], 0.01)])
        assert world.slot == 2  # ev-2 absent: not waited for
        world.listen("ev-2", got["ev-2"].extend)  # its stream opens now: slots 0 and 1 never reached it
        assert world.submit("ev-2", evs[2][1], 0, [(0, bus["ev-2"], 0.02)]) == 0
        assert [(r.slot, "ev-2" in r.counted_set) for r in got["ev-2"]] == [(0, False), (1, False)]
        assert got["ev-2"][0].g_i_mw["ev-2"] == pytest.approx(0.0, abs=1e-12) and got["ev-2"][0] is got["ev-0"][0]
        assert world.submit("ev-2", evs[2][1], 0, [(1, bus["ev-2"], 0.02)]) == 0  # its next slot: late too
        assert len(got["ev-2"]) == 2  # sent once
        for e, tok in evs[:2]:
            world.submit(e, tok, 0, [(2, bus[e], 0.01)])
        assert world.slot == 2  # waits for ev-2 again
        world.submit("ev-2", evs[2][1], 0, [(2, bus["ev-2"], 0.02)])
        assert world.slot == 3 and got["ev-2"][-1].counted == ["ev-0", "ev-1", "ev-2"]
        assert world._episode_idle == 2  # ev-2's slots 0 and 1

    run(scenario())


def test_late_submissions_are_bounded_and_a_repeat_is_refused(net74):
    """A loop of late submissions (a faulty or hostile EV) gets RESOURCE_EXHAUSTED past one per slot;
    an episode the grid no longer keeps is over."""
    async def scenario():
        world = make_world(net74)
        evs = joined(world, 3, connected=True)
        for e, tok in evs[:2]:
            world.submit(e, tok, 0, [(0, world.evs[e].bus_ids[0], 0.0)])
        await until(lambda: world.slot == 1)
        for _ in range(world.config.slots_per_episode):
            assert world.submit("ev-2", evs[2][1], 0, [(0, 6, 0.0)]) == 0
        with pytest.raises(ClockError, match="late submissions for episode 0") as err:
            world.submit("ev-2", evs[2][1], 0, [(0, 6, 0.0)])
        assert err.value.code == "RESOURCE_EXHAUSTED"

    run(scenario())


def test_an_ev_that_missed_a_whole_episode_catches_up_on_it_while_the_next_runs(net74):
    """ev-2 misses every slot of episode 0 (a ClientApp slower than the deadlines); the others open episode 1.
    Its late submissions of episode 0's slots count for that episode, so catching up on all of them and then
    on episode 1's closed slot leaves it inside the bound, and the open slot waits for it."""
    async def scenario():
        world = make_world(net74)
        evs = joined(world, 3, connected=True)
        slots = world.config.slots_per_episode
        for e, tok in evs[:2]:
            world.submit(e, tok, 0, [(0, world.evs[e].bus_ids[0], 0.0)])
        await until(lambda: world.slot == 1)
        for t in range(1, slots):
            for e, tok in evs[:2]:
                world.submit(e, tok, 0, [(t, world.evs[e].bus_ids[0], 0.0)])
        for e, tok in evs[:2]:
            world.submit(e, tok, 1, [(0, world.evs[e].bus_ids[0], 0.0)])
        await until(lambda: world.episode == 1 and world.slot == 1)
        for t in range(slots):  # ev-2 catches up on episode 0 while episode 1 runs
            assert world.submit("ev-2", evs[2][1], 0, [(t, 6, 0.0)]) == 0
        assert world.submit("ev-2", evs[2][1], 1, [(0, 6, 0.0)]) == 0  # and on episode 1's closed slot
        for e, tok in evs[:2]:
            world.submit(e, tok, 1, [(1, world.evs[e].bus_ids[0], 0.0)])
        assert world.slot == 1  # the open slot waits for it again
        world.submit("ev-2", evs[2][1], 1, [(1, 6, 0.0)])
        assert world.slot == 2

    run(scenario())


def test_an_ev_that_joins_after_the_first_slot_rides_along_idle(net74):
    """It is no member of the running episode: its submissions are dropped (no refusal), it hears every
    slot, counted idle, and takes part from the next episode."""
    async def scenario():
        world = make_world(net74)
        evs = joined(world, 2, connected=True)
        out: list = []
        world.listen("ev-0", out.extend)
        for e, tok in evs:
            world.submit(e, tok, 0, [(0, world.evs[e].bus_ids[0], 0.0)])
        await until(lambda: world.slot == 1)  # the third EV never joined: the first slot's deadline
        late = ev_token(SECRET, "ev-2")
        world.join("ev-2", [6, 40], late)
        heard: list = []
        world.listen("ev-2", heard.extend)
        assert world.submit("ev-2", late, 0, [(0, 6, 0.01)]) == 0
        assert [r.slot for r in heard] == [0]
        for slot in range(1, world.config.slots_per_episode):
            assert world.submit("ev-2", late, 0, [(slot, 6, 0.01)]) == 0
            for e, tok in evs:
                world.submit(e, tok, 0, [(slot, world.evs[e].bus_ids[0], 0.0)])
        assert [r.slot for r in heard] == list(range(world.config.slots_per_episode))
        assert not any("ev-2" in r.counted_set for r in heard)
        assert world._episode_idle == world.config.slots_per_episode  # its every slot
        world.submit("ev-2", late, 1, [(0, 6, 0.01)])
        assert "ev-2" in world.members

    run(scenario())


def test_a_late_batch_catches_up_and_the_next_episode_waits_for_it(net74):
    """Batched: ev-2's batch arrives after episode 0 closed at its deadline; it is told of the episode
    (idle throughout) and episode 1 waits for it."""
    async def scenario():
        world = make_world(net74, wire="batch")
        evs = joined(world, 3, connected=True)
        n = world.config.slots_per_episode
        heard: list = []
        world.listen("ev-2", heard.extend)

        def batch(e, tok, episode):
            return world.submit(e, tok, episode, [(s, world.evs[e].bus_ids[0], 0.01) for s in range(n)])

        for e, tok in evs[:2]:
            batch(e, tok, 0)
        await until(lambda: world.slot == n)
        assert len(heard) == n and all("ev-2" in r.idle for r in heard)
        assert batch("ev-2", evs[2][1], 0) == 0  # late: heard already, nothing sent again
        assert len(heard) == n
        for e, tok in evs[:2]:
            batch(e, tok, 1)
        assert (world.episode, world.slot) == (1, 0)  # waits for ev-2
        batch("ev-2", evs[2][1], 1)
        assert world.slot == n and all("ev-2" in r.counted_set for r in heard[n:])

    run(scenario())


def test_each_ev_that_joins_gives_a_starting_fleet_a_fresh_first_slot_deadline(net74):
    """The first slot waits while EVs keep joining (a fleet still starting), one full deadline after the
    last; an EV that joins again gives none."""
    async def scenario():
        world = make_world(net74, num_evs=4, first_slot_deadline_s=0.6)
        (a, a_tok), = joined(world, 1)
        world.submit(a, a_tok, 0, [(0, world.evs[a].bus_ids[0], 0.0)])
        t0 = asyncio.get_running_loop().time()
        for i in (1, 2):
            await asyncio.sleep(0.4)
            world.join(f"ev-{i}", [2 + 2 * i, 40], ev_token(SECRET, f"ev-{i}"))
            world.join(a, [2, 40], a_tok)  # a known EV joining again: no extension
        for i in (1, 2):
            world.submit(f"ev-{i}", ev_token(SECRET, f"ev-{i}"), 0, [(0, 2 + 2 * i, 0.0)])
        await until(lambda: world.slot == 1)
        took = asyncio.get_running_loop().time() - t0
        assert 1.3 <= took < 2.5, took  # 0.8 s of joins, then one full deadline

    run(scenario())


def test_only_a_rounds_first_episode_waits_for_the_fleet_to_join(net74):
    """A grid started again while the others had finished the round: the EV that replays it alone waits for
    the fleet once, at the round's first episode (where every ClientApp joins), not at each of its episodes."""
    async def scenario():
        world = make_world(net74, resumed=True, episodes_per_round=2, first_slot_deadline_s=0.5)
        (ev, tok), = joined(world, 1, connected=True)
        bus = world.evs[ev].bus_ids[0]
        for episode in (2, 3, 4):
            t0 = asyncio.get_running_loop().time()
            world.submit(ev, tok, episode, [(0, bus, 0.0)])
            await until(lambda: world.slot == 1)
            waited = asyncio.get_running_loop().time() - t0
            if episode % 2 == 0:  # a round's first episode: the first slot's deadline for EVs still joining
                assert waited >= 0.45, (episode, waited)
            else:  # inside the round: the EV alone is the fleet
                assert waited < 0.2, (episode, waited)
            for slot in range(1, world.config.slots_per_episode):
                world.submit(ev, tok, episode, [(slot, bus, 0.0)])
            assert world.slot == world.config.slots_per_episode

    run(scenario())


def test_an_ev_refused_mid_round_is_waited_for_at_the_next_rounds_first_episode(net74):
    """A refusal ends the EV's round (its ClientApp's round fails): the rest of the round goes on without
    it, and the next round's first episode waits for the fresh ClientApp that joins for it. A stream that
    just drops is a vanished EV, not waited for (test_grid_service)."""
    async def scenario(refused: bool) -> bool:
        world = make_world(net74, num_evs=2, episodes_per_round=2, first_slot_deadline_s=5.0)
        evs = joined(world, 2, connected=True)
        (e0, t0), (e1, t1) = evs
        bus = {e: world.evs[e].bus_ids[0] for e, _ in evs}
        for e, tok in evs:
            world.submit(e, tok, 0, [(0, bus[e], 0.0)])
        if refused:
            world.refused(e1)
        world.listen(e1, None)  # its session ended mid-episode
        for episode, first in ((0, 1), (1, 0)):
            for slot in range(first, world.config.slots_per_episode):
                world.submit(e0, t0, episode, [(slot, bus[e0], 0.0)])
                assert world.slot == slot + 1  # the round goes on without it, no deadline waited
        world.submit(e0, t0, 2, [(0, bus[e0], 0.0)])  # round 1's first episode
        waits = world.slot == 0
        if waits:
            world.join(e1, [bus[e1], 40], t1)
            world.listen(e1, lambda r: None)
            world.submit(e1, t1, 2, [(0, bus[e1], 0.0)])
            assert world.slot == 1
        return waits

    assert run(scenario(refused=True))
    assert not run(scenario(refused=False))


def test_a_slot_solves_the_same_bits_whichever_order_the_evs_joined_in(net74):
    """The EVs of a distributed run join in a different order each run; the solve takes them in the EVs' own
    order (its sums, and each EV's counterfactual scenario warm-started from the same one's of the slot
    before), so that the same submissions give the same g_t and g_i,t bit for bit."""
    ids = ["ev-0", "ev-1", "ev-2", "ev-10"]
    rng = np.random.default_rng(0)
    powers = rng.uniform(-0.005, 0.03, size=(4, len(ids)))  # four slots

    async def solve(order: list[str]):
        world = make_world(net74, num_evs=len(order))
        heard: list = []
        for e in order:
            world.join(e, [2 + 2 * (ids.index(e) % 2), 40], ev_token(SECRET, e))  # two EVs a bus
        world.listen(order[0], heard.extend)
        for slot in range(world.config.slots_per_episode):
            for e in order:
                world.submit(e, ev_token(SECRET, e), 0, [(slot, world.evs[e].bus_ids[0], powers[slot, ids.index(e)])])
        return [(r.g_mw, sorted(r.g_i_mw.items())) for r in heard]

    assert run(solve(ids)) == run(solve(ids[::-1]))
