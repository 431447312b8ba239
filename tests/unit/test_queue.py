"""Outgoing queues and the frame builder's choice, on an injected clock (plain floats)."""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field

import pytest
from hypothesis import given
from hypothesis import strategies as st

from d2caf.errors import ConfigError
from d2caf.link.queue import (
    BROADCAST,
    OutgoingQueues,
    Queued,
    QueuePolicy,
    Reason,
    Selection,
)

# -- policies -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "bad"),
    [
        ("priority", 0),
        ("priority", -1.0),
        ("priority", float("nan")),
        ("priority", "high"),
        ("ttl_s", 0.0),
        ("ttl_s", float("inf")),
        ("ttl_s", True),
        ("max_queued", 0),
        ("max_queued", 2.5),
        ("max_queued", True),
        ("ack", 1),
        ("resend_after_s", -5.0),
        ("keep", "latest"),
    ],
)
def test_a_bad_policy_names_its_field(name: str, bad: object) -> None:
    with pytest.raises(ConfigError, match=rf"^{name}: "):
        QueuePolicy(**{name: bad})  # type: ignore[arg-type]


def test_policy_from_config_names_the_key_path() -> None:
    policy = QueuePolicy.from_config({"priority": 3, "ack": True}, path="queues.d2caf.Task")
    assert policy == QueuePolicy(priority=3, ack=True)
    with pytest.raises(ConfigError, match=r"^queues\.d2caf\.Task\.ttl_s: "):
        QueuePolicy.from_config({"ttl_s": -1}, path="queues.d2caf.Task")
    with pytest.raises(ConfigError, match=r"^queues\.x\.tll_s: unknown field; known: priority"):
        QueuePolicy.from_config({"tll_s": 10}, path="queues.x")
    with pytest.raises(ConfigError, match=r"^queues\.x: must be a mapping"):
        QueuePolicy.from_config([1, 2], path="queues.x")  # type: ignore[arg-type]


def test_queues_refuse_what_is_not_a_policy() -> None:
    with pytest.raises(ConfigError, match=r"policies\['t\.A'\]"):
        OutgoingQueues({"t.A": {"priority": 2}})  # type: ignore[dict-item]
    with pytest.raises(ConfigError, match=r"^exact_limit"):
        OutgoingQueues({}, exact_limit=-1)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"size_bits": 0, "now_s": 0.0},
        {"size_bits": 8.0, "now_s": 0.0},
        {"size_bits": 8, "now_s": float("nan")},
        {"size_bits": 8, "now_s": 0.0, "destination": -1},
    ],
)
def test_push_refuses_bad_arguments(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        OutgoingQueues().push("t.A", {}, **kwargs)  # type: ignore[arg-type]


def test_broadcast_is_the_frame_layers_broadcast() -> None:
    from d2caf.link import frames

    # the queue keeps its own copy rather than import the frame layer (and crcmod)
    assert BROADCAST == frames.BROADCAST


def test_unknown_keys_get_the_default_policy() -> None:
    default = QueuePolicy(priority=0.5, ttl_s=10.0)
    q = OutgoingQueues({"t.A": QueuePolicy(priority=4.0)}, default)
    assert q.policy("t.A").priority == 4.0
    assert q.policy("t.Other") is default


# -- the choice -------------------------------------------------------------------------------------


def test_higher_score_wins_the_space() -> None:
    q = OutgoingQueues({"t.Low": QueuePolicy(priority=1.0), "t.High": QueuePolicy(priority=2.0)})
    low = q.push("t.Low", "low", size_bits=20, now_s=0.0)
    high = q.push("t.High", "high", size_bits=20, now_s=0.0)
    s = q.select(0.0, 30)
    assert s.ids == (high,)
    assert s.unsent == {low: Reason.NO_ROOM}
    assert s.scores == {low: 1.0, high: 2.0}
    assert s.exact


def test_two_small_beat_one_big_when_they_score_more() -> None:
    q = OutgoingQueues({"t.Big": QueuePolicy(priority=3.0), "t.Small": QueuePolicy(priority=2.0)})
    big = q.push("t.Big", None, size_bits=30, now_s=0.0)
    a = q.push("t.Small", None, size_bits=15, now_s=0.0)
    b = q.push("t.Small", None, size_bits=15, now_s=0.0)
    s = q.select(0.0, 30)
    assert s.ids == (a, b)  # 2 + 2 > 3; greedy by priority alone would send only the big one
    assert s.unsent == {big: Reason.NO_ROOM}
    assert s.used_bits == 30 and s.free_bits == 0 and s.total_score == 4.0


def test_a_starved_type_grows_until_it_wins() -> None:
    ttl_low_s = 100.0
    q = OutgoingQueues(
        {
            "t.High": QueuePolicy(priority=2.0, max_queued=1),
            "t.Low": QueuePolicy(priority=1.0, ttl_s=ttl_low_s, max_queued=1),
        }
    )
    won_at_s = None
    for step in range(30):
        now_s = 10.0 * step
        # both types always have a fresh message; the low one replaces its own (keep newest)
        q.push("t.High", step, size_bits=24, now_s=now_s)
        q.push("t.Low", step, size_bits=24, now_s=now_s)
        s = q.select(now_s, 32)
        assert len(s.chosen) == 1
        low_score = q.score("t.Low", now_s=now_s)
        assert low_score == pytest.approx(1.0 + now_s / ttl_low_s)
        if s.chosen[0].key == "t.Low":
            won_at_s = now_s
            break
        assert low_score <= q.score("t.High", now_s=now_s) == 2.0
        q.mark_sent(s, frame_counter=step, now_s=now_s)
    # it scores 2 (a tie, which the higher priority wins) at 100 s and more than 2 after that
    assert won_at_s == 110.0
    q.mark_sent(s, frame_counter=99, now_s=110.0)
    assert q.score("t.Low", now_s=110.0) == 1.0  # sent: its wait starts again


def test_a_quiet_type_banks_no_credit() -> None:
    q = OutgoingQueues({"t.A": QueuePolicy(priority=1.0, ttl_s=100.0)})
    q.push("t.A", 1, size_bits=8, now_s=0.0)
    q.mark_sent(q.select(0.0, 8), frame_counter=1, now_s=0.0)
    assert len(q) == 0
    q.push("t.A", 2, size_bits=8, now_s=500.0)  # nothing waited in between
    assert q.score("t.A", now_s=500.0) == 1.0
    assert q.score("t.A", now_s=550.0) == 1.5


def test_ties_go_to_higher_priority_then_to_older() -> None:
    q = OutgoingQueues(
        {"t.A": QueuePolicy(priority=1.0, ttl_s=50.0), "t.B": QueuePolicy(priority=2.0)}
    )
    old_a = q.push("t.A", None, size_bits=20, now_s=0.0)
    b = q.push("t.B", None, size_bits=20, now_s=50.0)
    s = q.select(50.0, 30)
    assert s.scores[old_a] == s.scores[b] == 2.0
    assert s.ids == (b,)  # same score, higher priority

    q = OutgoingQueues({"t.A": QueuePolicy()})
    first = q.push("t.A", None, size_bits=20, now_s=0.0)
    q.push("t.A", None, size_bits=20, now_s=5.0)
    assert q.select(5.0, 30).ids == (first,)  # same type, same score: the older goes


def test_the_frame_goes_to_the_destination_worth_most() -> None:
    q = OutgoingQueues({"t.A": QueuePolicy(priority=1.0), "t.B": QueuePolicy(priority=1.5)})
    to_3 = q.push("t.B", None, size_bits=20, now_s=0.0, destination=3)
    all_1 = q.push("t.A", None, size_bits=10, now_s=0.0)
    all_2 = q.push("t.A", None, size_bits=10, now_s=0.0)
    s = q.select(0.0, 24)
    assert s.destination == BROADCAST and s.ids == (all_1, all_2)  # 1 + 1 > 1.5
    assert s.unsent == {to_3: Reason.NOT_THIS_DESTINATION}
    s = q.select(0.0, 24, destination=3)
    assert s.destination == 3 and s.ids == (to_3,)
    assert s.unsent == {all_1: Reason.NOT_THIS_DESTINATION, all_2: Reason.NOT_THIS_DESTINATION}


def test_many_candidates_fall_back_to_greedy() -> None:
    q = OutgoingQueues(exact_limit=32)
    ids = [q.push(f"t.K{i}", i, size_bits=7 + i % 5, now_s=0.0) for i in range(40)]
    s = q.select(0.0, 100)
    assert not s.exact
    assert s.used_bits <= 100
    assert set(s.ids) | set(s.unsent) == set(ids)
    assert all(q_id in s.ids or s.unsent[q_id] is Reason.NO_ROOM for q_id in ids)
    # greedy by score per bit with equal scores takes the smallest first
    assert {item.size_bits for item in s.chosen} == {7, 8}


# -- reasons ---------------------------------------------------------------------------------------


def test_too_big_blackout_and_no_room() -> None:
    q = OutgoingQueues()
    big = q.push("t.A", None, size_bits=300, now_s=0.0)
    small = q.push("t.A", None, size_bits=100, now_s=0.0)
    other = q.push("t.A", None, size_bits=100, now_s=0.0)
    s = q.select(0.0, 256, blackout=True)
    assert s.chosen == () and s.blackout
    assert s.unsent == {big: Reason.BLACKOUT, small: Reason.BLACKOUT, other: Reason.BLACKOUT}
    s = q.select(0.0, 150)
    assert s.ids == (small,)
    assert s.unsent == {big: Reason.TOO_BIG, other: Reason.NO_ROOM}
    assert q.reasons() == {big: Reason.TOO_BIG, other: Reason.NO_ROOM}
    # too big depends on the frame, so it stays queued (and the older of equals goes)
    assert q.select(0.0, 400).ids == (big, small)


def test_expired_messages_are_reported_once_and_logged() -> None:
    q = OutgoingQueues({"t.A": QueuePolicy(ttl_s=10.0)})
    gone = q.push("t.A", None, size_bits=8, now_s=0.0)
    assert q.select(10.0, 8).ids == (gone,)  # alive up to and including its expiry time
    s = q.select(10.5, 8)
    assert s.chosen == () and s.unsent == {gone: Reason.EXPIRED}
    assert [d.id for d in s.dropped] == [gone] and s.dropped[0].at_s == 10.5
    assert len(q) == 0 and q.reasons() == {}
    assert q.select(11.0, 8).unsent == {}  # reported once
    assert [(d.id, d.reason) for d in q.dropped()] == [(gone, Reason.EXPIRED)]
    assert q.drop_counts() == {("t.A", Reason.EXPIRED): 1}


def test_explicit_expire_returns_the_ids() -> None:
    q = OutgoingQueues({"t.A": QueuePolicy(ttl_s=10.0), "t.B": QueuePolicy(ttl_s=30.0)})
    a = q.push("t.A", None, size_bits=8, now_s=0.0)
    b = q.push("t.B", None, size_bits=8, now_s=0.0)
    assert q.expire(20.0) == [a]
    assert q.expire(20.0) == []
    assert [item.id for item in q.pending()] == [b]
    assert q.select(20.0, 0).unsent == {a: Reason.EXPIRED, b: Reason.TOO_BIG}


def test_a_full_queue_keeps_the_newest_or_the_oldest() -> None:
    q = OutgoingQueues(
        {
            "t.Status": QueuePolicy(max_queued=2),
            "t.Command": QueuePolicy(max_queued=2, keep="oldest"),
        }
    )
    s1, s2, s3 = (q.push("t.Status", n, size_bits=8, now_s=float(n)) for n in range(3))
    c1, c2, c3 = (q.push("t.Command", n, size_bits=8, now_s=float(n)) for n in range(3))
    assert [item.id for item in q.pending()] == [s2, s3, c1, c2]
    assert c3 not in q
    s = q.select(3.0, 0)
    assert s.unsent[s1] is Reason.QUEUE_FULL and s.unsent[c3] is Reason.QUEUE_FULL
    assert [(d.id, d.reason) for d in s.dropped] == [
        (s1, Reason.QUEUE_FULL),
        (c3, Reason.QUEUE_FULL),
    ]


def test_the_dropped_log_is_bounded_and_the_counts_are_not() -> None:
    q = OutgoingQueues({"t.A": QueuePolicy(max_queued=1)}, dropped_log=3)
    ids = [q.push("t.A", n, size_bits=8, now_s=0.0) for n in range(6)]
    assert [d.id for d in q.dropped()] == ids[2:5]
    assert q.drop_counts() == {("t.A", Reason.QUEUE_FULL): 5}


# -- acks ------------------------------------------------------------------------------------------


def test_an_acked_message_is_resent_until_acknowledged() -> None:
    q = OutgoingQueues({"t.Task": QueuePolicy(ack=True, resend_after_s=60.0, ttl_s=600.0)})
    task = q.push("t.Task", "survey", size_bits=40, now_s=0.0)
    q.mark_sent(q.select(0.0, 256), frame_counter=1, now_s=0.0)
    assert len(q) == 1 and q.reasons() == {task: Reason.WAITING_ACK}
    assert q.select(59.9, 256).unsent == {task: Reason.WAITING_ACK}
    s = q.select(60.0, 256)
    assert s.ids == (task,) and s.chosen[0].times_sent == 1
    q.mark_sent(s, frame_counter=2, now_s=60.0)
    assert q.acknowledge(7, now_s=61.0) == []  # not a frame it rode in
    assert q.acknowledge(1, now_s=62.0) == [task]  # the first copy got through after all
    assert len(q) == 0 and q.acknowledge(2, now_s=63.0) == []
    assert q.dropped() == ()


def test_an_unacked_message_is_resent_until_its_ttl_then_dropped() -> None:
    q = OutgoingQueues({"t.Task": QueuePolicy(ack=True, resend_after_s=60.0, ttl_s=200.0)})
    task = q.push("t.Task", "survey", size_bits=40, now_s=0.0)
    sent_at = []
    for step in range(30):
        now_s = 10.0 * step
        s = q.select(now_s, 256)
        if s.chosen:
            sent_at.append(now_s)
            q.mark_sent(s, frame_counter=step, now_s=now_s)
    assert sent_at == [0.0, 60.0, 120.0, 180.0]
    (dropped,) = q.dropped()
    assert (dropped.id, dropped.reason, dropped.times_sent) == (task, Reason.EXPIRED, 4)
    assert q.acknowledge(18, now_s=300.0) == []  # too late: it expired at 200 s


def test_messages_without_ack_leave_when_sent() -> None:
    q = OutgoingQueues()
    q.push("t.A", None, size_bits=8, now_s=0.0)
    kept = q.push("t.A", None, size_bits=8, now_s=0.0)
    s = q.select(0.0, 8)
    q.mark_sent(s, frame_counter=1, now_s=0.0)
    q.mark_sent(s, frame_counter=1, now_s=0.0)  # twice is harmless
    assert [item.id for item in q.pending()] == [kept]
    assert q.acknowledge(1, now_s=1.0) == []


# -- properties ------------------------------------------------------------------------------------

POLICIES = {
    "t.Status": QueuePolicy(priority=1.0, ttl_s=100.0, max_queued=3),
    "t.Task": QueuePolicy(priority=2.0, ttl_s=50.0, max_queued=2, ack=True, resend_after_s=20.0),
    "t.Log": QueuePolicy(priority=0.5, ttl_s=300.0, max_queued=4, keep="oldest"),
}

push_op = st.tuples(
    st.just("push"),
    st.sampled_from(sorted(POLICIES)),
    st.integers(1, 80),
    st.sampled_from([BROADCAST, BROADCAST, 1, 2]),
)
tick_op = st.tuples(st.just("tick"), st.floats(0.0, 30.0, allow_nan=False))
blackouts = st.sampled_from([False, False, False, True])  # a blackout in one send of four
send_op = st.tuples(st.just("send"), st.integers(0, 160), blackouts, st.booleans())
ack_op = st.tuples(st.just("ack"), st.integers(0, 5))
scenarios = st.lists(
    st.one_of(push_op, push_op, push_op, tick_op, send_op, send_op, ack_op), min_size=4, max_size=40
)


@dataclass
class Trace:
    selections: list[Selection] = field(default_factory=list)
    pushed: list[int] = field(default_factory=list)
    sent_and_gone: set[int] = field(default_factory=set)
    acked: set[int] = field(default_factory=set)


def check_selection(s: Selection, before: Mapping[int, Queued], q: OutgoingQueues) -> None:
    """The invariants of one selection; ``before`` maps the ids queued just before it."""
    chosen = {item.id: item for item in s.chosen}
    assert len(chosen) == len(s.chosen)
    assert s.used_bits <= s.capacity_bits
    assert not (s.blackout and s.chosen)
    for item in s.chosen:
        assert s.now_s <= item.expires_s  # expired messages are never sent
        assert item.destination == s.destination
        assert item.id in before
    assert [item.id for item in s.chosen] == sorted(chosen)
    queued_not_chosen = set(before) - set(chosen)
    assert queued_not_chosen <= set(s.unsent)  # every unsent message has a reason
    assert not set(chosen) & set(s.unsent)
    by_id = {item.id: item for item in q.pending()}
    for message_id, reason in s.unsent.items():
        if reason in (Reason.EXPIRED, Reason.QUEUE_FULL):
            assert message_id not in by_id
            assert any(d.id == message_id and d.reason is reason for d in s.dropped)
            continue
        item = by_id[message_id]
        if reason is Reason.WAITING_ACK:
            assert item.ack and item.last_sent_s is not None
        elif reason is Reason.BLACKOUT:
            assert s.blackout
        elif reason is Reason.TOO_BIG:
            assert item.size_bits > s.capacity_bits
        elif reason is Reason.NOT_THIS_DESTINATION:
            assert item.destination != s.destination
        elif reason is Reason.NO_ROOM:
            assert item.size_bits > s.free_bits  # it did not fit beside the chosen ones
            assert item.destination == s.destination


def run(ops: list[tuple[object, ...]], exact_limit: int = 32) -> Trace:
    q = OutgoingQueues(POLICIES, exact_limit=exact_limit, dropped_log=10_000)
    trace = Trace()
    now_s = 0.0
    frames: list[int] = []
    for op in ops:
        match op:
            case ("push", str(key), int(size), int(destination)):
                trace.pushed.append(
                    q.push(key, None, size_bits=size, now_s=now_s, destination=destination)
                )
            case ("tick", float(dt)):
                now_s += dt
            case ("send", int(capacity), bool(blackout), bool(sent)):
                before = {item.id: item for item in q.pending() if now_s <= item.expires_s}
                s = q.select(now_s, capacity, blackout=blackout)
                check_selection(s, before, q)
                trace.selections.append(s)
                if sent:
                    frames.append(len(frames))
                    q.mark_sent(s, frame_counter=frames[-1], now_s=now_s)
                    trace.sent_and_gone |= {i.id for i in s.chosen if not i.ack}
            case ("ack", int(back)):
                if back < len(frames):
                    trace.acked |= set(q.acknowledge(frames[-1 - back], now_s=now_s))
    final = q.select(now_s, 0)
    trace.selections.append(final)
    # nothing is lost silently: every message is queued, sent, acknowledged or logged
    dropped = [d.id for d in q.dropped()]
    queued = {item.id for item in q.pending()}
    assert sorted(queued | trace.sent_and_gone | trace.acked | set(dropped)) == trace.pushed
    assert len(dropped) == len(set(dropped))
    assert not queued & (trace.sent_and_gone | trace.acked | set(dropped))
    # and each loss is reported in exactly one selection
    reported = [d.id for s in trace.selections for d in s.dropped]
    assert sorted(reported) == sorted(dropped)
    return trace


@given(scenarios, st.sampled_from([32, 1]))
def test_random_scenarios_keep_every_invariant(
    ops: list[tuple[object, ...]], exact_limit: int
) -> None:
    first = run(ops, exact_limit)  # exact_limit 1: the greedy fallback must keep them too
    again = run(ops, exact_limit)  # deterministic: the same events give the same frames and reasons
    assert [(s.ids, dict(s.unsent)) for s in first.selections] == [
        (s.ids, dict(s.unsent)) for s in again.selections
    ]


items = st.lists(
    st.tuples(st.integers(1, 64), st.sampled_from([0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 7.0])),
    max_size=10,
)


def brute_force(sizes: list[int], scores: list[float], capacity: int) -> float:
    best = 0.0
    for n in range(len(sizes) + 1):
        for subset in itertools.combinations(range(len(sizes)), n):
            if sum(sizes[i] for i in subset) <= capacity:
                best = max(best, sum(scores[i] for i in subset))
    return best


@given(items, st.lists(st.floats(0.0, 50.0), min_size=10, max_size=10), st.integers(0, 256))
def test_the_knapsack_is_optimal(
    spec: list[tuple[int, float]], pushed_s: list[float], capacity: int
) -> None:
    policies = {f"t.K{i}": QueuePolicy(priority=p, ttl_s=100.0) for i, (_, p) in enumerate(spec)}
    exact = OutgoingQueues(policies)
    greedy = OutgoingQueues(policies, exact_limit=0)
    for q in (exact, greedy):
        for i, (size, _) in enumerate(spec):
            q.push(f"t.K{i}", None, size_bits=size, now_s=pushed_s[i])
    s = exact.select(50.0, capacity)
    g = greedy.select(50.0, capacity)
    fitting = [i for i, (size, _) in enumerate(spec) if size <= capacity]
    sizes = [spec[i][0] for i in fitting]
    scores = [spec[i][1] * (1.0 + (50.0 - pushed_s[i]) / 100.0) for i in fitting]
    assert sorted(s.scores.values()) == pytest.approx(sorted(scores))
    optimum = brute_force(sizes, scores, capacity)
    assert s.exact
    assert s.total_score == pytest.approx(optimum, rel=1e-9, abs=1e-12)
    # the fallback is feasible, fills what fits, and is never worse than half the optimum
    assert g.used_bits <= capacity
    assert g.total_score >= optimum / 2 - 1e-9
    for message_id, reason in g.unsent.items():
        if reason is Reason.NO_ROOM:
            assert spec[message_id - 1][0] > g.free_bits
