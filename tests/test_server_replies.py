"""The ServerApp's check of each EV's round reply: a malformed one is left out, the round goes on."""

from __future__ import annotations

import logging
import subprocess
import sys

import numpy as np
import pytest
from flwr.app import ArrayRecord, Error, Message, RecordDict
from server_helpers import GLOBAL, content, reply_from, with_layout

from common.algorithms import ALGOS
from common.run_spec import RunSpec
from server.replies import read_reply, usable_replies
from server.strategy import NoUsableReplyError, count_empty


def test_a_good_reply_gives_its_metrics_and_arrays():
    metrics, arrays = read_reply(content(ev=2), num_evs=3, reference=GLOBAL)
    assert metrics.ev == 2 and metrics.row()["mean-sum"] == -1.0
    assert arrays is not None and np.array_equal(arrays["q1.b"], np.full((1, 4), 2.0, np.float32))


@pytest.mark.parametrize(("reply", "message"), [
    (lambda: content(ev=3), "ev 3 outside the run's EVs 0..2"),
    (lambda: content(sum=[-1.0]), "sum has 1 values for 2 episodes"),
    (lambda: content(grid=[float("nan"), 0.0]), "grid holds a non-finite value"),
    (lambda: content(arrays={"actor.w": GLOBAL["actor.w"]}), "missing ['q1.b']"),
    (lambda: content(arrays={**GLOBAL, "actor.w": np.zeros((1, 3, 3), np.float32)}),
     "array 'actor.w' has shape (1, 3, 3), the global model's is (1, 3, 2)"),
    (lambda: content(arrays={**GLOBAL, "q1.b": np.full((1, 4), np.inf, np.float32)}), "'q1.b' holds non-finite"),
    (lambda: content(arrays={**GLOBAL, "q1.b": np.full((1, 4), 3e38, np.float32)}), "beyond any trained weight"),
    (lambda: with_layout('{"dtype": "<f4", "arrays": [["actor.w", [Infinity]]]}'), "OverflowError"),
    (lambda: with_layout("[" * 100_000 + "]" * 100_000), "characters long"),
    (lambda: with_layout("[" * 20_000 + "]" * 20_000), "RecursionError"),
    (lambda: with_layout('{"dtype": "<f4", "arrays": [["actor.w", [-6]], ["q1.b", [-1]]]}'), "negative dimension"),
    (lambda: RecordDict({"arrays": ArrayRecord({})}), "no 'metrics' record"),
    (lambda: RecordDict({"metrics": content().metric_records["metrics"]}), "no 'arrays' and 'arrays-layout'"),
])
def test_a_malformed_reply_is_refused_naming_what_is_wrong(reply, message):
    with pytest.raises(ValueError, match=None) as err:
        read_reply(reply(), num_evs=3, reference=GLOBAL)
    assert message in str(err.value)


def test_metrics_without_an_ev_field_is_refused():
    bad = content()
    del bad.metric_records["metrics"]["ev"]
    with pytest.raises(ValueError, match="ev"):
        read_reply(bad, num_evs=3, reference=GLOBAL)


def test_the_round_averages_the_good_replies_in_ev_order_and_logs_the_rest(caplog, run_identity):
    sent = Message(content=RecordDict(), dst_node_id=7, message_type="train")

    def reply(c: RecordDict) -> Message:
        return Message(content=c, reply_to=sent)

    failed = Message(Error(code=0, reason="ClientApp raised"), reply_to=sent)
    replies = [reply(content(ev=2)), reply(content(ev=0, sum=[1.0])), failed, reply(content(ev=1)),
               reply(content(ev=2))]
    with caplog.at_level(logging.WARNING, logger="fedv2g.server"):
        good = usable_replies(5, replies, 3, GLOBAL)
    assert [r.metrics.ev for r in good] == [1, 2]
    text = caplog.text
    assert "round 5" in text and "sum has 1 values for 2 episodes" in text and "a second reply for EV 2" in text
    assert "replied with an error: ClientApp raised" in text


def test_a_node_is_bound_to_the_ev_of_its_first_reply(caplog, run_identity):
    """A node cannot switch to another EV's index in a later round, nor take an index another node holds."""
    def of(node: int, ev: int) -> Message:
        return reply_from(node, content(ev=ev))

    bound: dict[int, int] = {}
    first = usable_replies(0, [of(10, 0), of(11, 1)], 3, GLOBAL, bound=bound)
    assert [r.metrics.ev for r in first] == [0, 1] and bound == {10: 0, 11: 1}
    with caplog.at_level(logging.WARNING, logger="fedv2g.server"):
        later = usable_replies(1, [of(10, 2), of(11, 1), of(12, 0)], 3, GLOBAL, bound=bound)
    assert [r.metrics.ev for r in later] == [1]
    assert "node 10: reply for EV 2 left out: the node is EV 0's" in caplog.text
    assert "node 12: reply for EV 0 left out: that EV is node 10's" in caplog.text
    assert bound == {10: 0, 11: 1}


def test_no_reply_ends_the_round_whatever_it_raises(caplog, run_identity, monkeypatch):
    """A reply whose reading raises anything, not only ValueError, is left out with its reason; the
    round goes on with the others."""
    import server.replies as replies_module

    sent = Message(content=RecordDict(), dst_node_id=7, message_type="train")
    replies = [Message(content=content(ev=k), reply_to=sent) for k in range(3)]
    real = replies_module.read_reply

    def flaky(c, **kw):
        if int(c.metric_records["metrics"]["ev"]) == 1:
            raise MemoryError("a reply too large to read")
        return real(c, **kw)

    monkeypatch.setattr(replies_module, "read_reply", flaky)
    with caplog.at_level(logging.WARNING, logger="fedv2g.server"):
        good = usable_replies(3, replies, 3, GLOBAL)
    assert [r.metrics.ev for r in good] == [0, 2]
    assert "reply left out: MemoryError: a reply too large to read" in caplog.text


def test_round_zero_keeps_the_layout_most_evs_share_and_refuses_non_finite_values(caplog, run_identity):
    """Round 0 of a federated run has no global model on the server: replies are checked against each other."""
    sent = Message(content=RecordDict(), dst_node_id=7, message_type="train")
    other = {"actor.w": np.zeros((1, 3, 3), np.float32), "q1.b": np.zeros((1, 4), np.float32)}
    poisoned = {k: np.full_like(v, np.inf) for k, v in GLOBAL.items()}
    replies = [Message(content=c, reply_to=sent) for c in
               (content(ev=0, arrays=other), content(ev=1), content(ev=2), content(ev=3, arrays=poisoned))]
    with caplog.at_level(logging.WARNING, logger="fedv2g.server"):
        good = usable_replies(0, replies, 4, None, federated=True)
    assert [r.metrics.ev for r in good] == [1, 2]
    assert all(r.arrays is not None and r.arrays["actor.w"].shape == (1, 3, 2) for r in good)
    assert "EV 0: reply left out: its arrays' names or shapes differ" in caplog.text
    assert "EV 3: array 'actor.w' holds non-finite values" in caplog.text


def test_the_server_app_loads_no_client_module():
    """The ServerApp's process holds the shared floor and Flower, never the EV's training stack."""
    probe = ("import sys, server.server_app; print(sorted(m for m in sys.modules "
             "if m == 'client' or m.startswith('client.')), 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.split() == ["[]", "False"]


def test_without_federation_no_arrays_are_read():
    metrics, arrays = read_reply(RecordDict({"metrics": content(ev=1).metric_records["metrics"]}), num_evs=2,
                                 reference=None)
    assert metrics.ev == 1 and arrays is None


def test_the_run_spec_takes_every_algorithm_of_the_one_registry():
    for name in ALGOS:
        assert RunSpec.from_flower({"algo": name}).algo == name
    with pytest.raises(ValueError, match="algo"):
        RunSpec.from_flower({"algo": "ppo"})


def test_a_round_without_a_usable_reply_ends_the_run_naming_the_first_clientapp_error(run_identity):
    cfg = RunSpec(max_empty_rounds=2)
    sent = Message(content=RecordDict(), dst_node_id=7, message_type="train")
    failed = [Message(Error(code=0, reason=f"ValueError: EV {k} failed"), reply_to=sent) for k in range(2)]
    with pytest.raises(NoUsableReplyError, match=r"round 0: .*2 of 3 EVs replied with an error; .*EV 0 failed"):
        count_empty(0, 0, False, failed, 3, cfg)  # round 0: at once
    assert count_empty(3, 0, False, failed, 3, cfg) == 1  # a later round: one empty round is let go
    assert count_empty(4, 1, True, [], 3, cfg) == 0  # a usable reply starts the count again
    with pytest.raises(NoUsableReplyError, match=r"rounds 4 to 5: .*none of the 3 EVs replied within"):
        count_empty(5, 1, False, [], 3, cfg)
