"""CBBA: bundle construction, its messages, consensus among members, and runs on the testbed."""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import pytest
from hypothesis import given
from hypothesis import strategies as st

from d2caf.adapter import TaskProgress
from d2caf.allocation.base import (
    AllocationView,
    Allocator,
    AllocatorMessage,
    DecisionKind,
    Teammate,
    plans_estimator,
)
from d2caf.allocation.cbba import (
    BUNDLE_KEY,
    WINNERS_KEY,
    CbbaAllocator,
    cbba_allocator,
    message_bits,
    tick_from_wire,
    tick_of,
)
from d2caf.allocation.cbba_consensus import Bid
from d2caf.allocation.channel import collect, deliver, outgoing_messages
from d2caf.allocation.testbed import SimVehicle, run_testbed, small_instance
from d2caf.codec import load_codec_set
from d2caf.errors import ConfigError, DecodeError, UsageError
from d2caf.mcm_tasks import MCM_TASKS
from d2caf.plans import PerformanceModel
from d2caf.tasks import Task, TaskId, TaskManager

BOTH = frozenset({"reacquire", "identify"})
PERIOD_S = 60.0


def make_tasks(points: Sequence[tuple[float, float]]) -> list[Task]:
    operator = TaskManager(MCM_TASKS, 0)
    return [operator.create("reacquire", e, n, now_s=0.0).task for e, n in points]


def view_for(
    vehicle_id: int,
    position: tuple[float, float],
    tasks: Sequence[Task],
    now_s: float,
    speeds: dict[int, float],
) -> AllocationView:
    models = {v: PerformanceModel(cruise_speed_mps=s) for v, s in speeds.items()}
    estimate = plans_estimator(models, capabilities=dict.fromkeys(speeds, BOTH))
    own = {t.id: estimate(vehicle_id, position[0], position[1], t) for t in tasks}
    return AllocationView(
        now_s=now_s,
        vehicle_id=vehicle_id,
        tasks=list(tasks),
        own_predictions=own,
        own_progress=TaskProgress(),
        teammates=[],
        teammate_predictions={},
        announcement_period_s=PERIOD_S,
        capabilities=BOTH,
        own_position=position,
        estimate=estimate,
    )


def path_done_s(view: AllocationView, order: Sequence[TaskId]) -> list[float]:
    """When the own vehicle would be done with each task of ``order``, in turn."""
    assert view.estimate is not None and view.own_position is not None
    here, time_s, out = view.own_position, view.now_s, []
    for task_id in order:
        task = view.task(task_id)
        assert task is not None
        time_s += view.estimate(view.vehicle_id, here[0], here[1], task).duration_s
        here = (task.east_m, task.north_m)
        out.append(time_s)
    return out


# -- bundle construction --------------------------------------------------------------------------
def test_the_bundle_takes_the_earliest_done_task_first_and_inserts_on_the_path() -> None:
    # three tasks on a line east of the vehicle: 100, 900 and 500 m away
    tasks = make_tasks([(100.0, 0.0), (900.0, 0.0), (500.0, 0.0)])
    allocator = CbbaAllocator(warmup_periods=100)
    view = view_for(1, (0.0, 0.0), tasks, 1000.0, {1: 1.5})
    assert allocator.decide(view) == []  # still listening: it bids but starts nothing
    near, far, middle = (t.id for t in tasks)
    assert allocator.bundle == [near, middle, far]  # the order added: best marginal score first
    assert allocator.path == [near, middle, far]  # the order it would do them
    # each bid is when the vehicle would be done with the task, its path before it included
    done = dict(zip(allocator.path, path_done_s(view, allocator.path), strict=True))
    for task_id in allocator.bundle:
        assert allocator.beliefs[task_id] == Bid(1, tick_of(done[task_id]))
    # diminishing marginal gain: each task added scores no better than the one before
    ticks = [allocator.beliefs[t].done_tick for t in allocator.bundle]
    assert ticks == sorted(ticks)


def test_a_task_added_later_is_inserted_where_the_path_is_shortest() -> None:
    near, far, middle = make_tasks([(100.0, 0.0), (1000.0, 0.0), (500.0, 0.0)])
    allocator = CbbaAllocator(warmup_periods=100)
    allocator.decide(view_for(1, (0.0, 0.0), [near, far], 0.0, {1: 1.5}))
    assert allocator.path == [near.id, far.id]
    allocator.decide(view_for(1, (0.0, 0.0), [near, far, middle], 5.0, {1: 1.5}))
    assert allocator.bundle == [near.id, far.id, middle.id]
    assert allocator.path == [near.id, middle.id, far.id]


def test_the_bundle_stops_at_its_limit_and_skips_what_it_cannot_do() -> None:
    tasks = make_tasks([(100.0 * k, 0.0) for k in range(1, 6)])
    allocator = CbbaAllocator(warmup_periods=100, max_bundle=2)
    view = view_for(1, (0.0, 0.0), tasks, 0.0, {1: 1.5})
    allocator.decide(view)
    assert len(allocator.bundle) == 2
    alone = CbbaAllocator(warmup_periods=100)
    no_identify = AllocationView(**{**view.__dict__, "capabilities": frozenset({"identify"})})
    alone.decide(no_identify)
    assert alone.bundle == []


def test_outbid_on_a_task_it_releases_it_and_every_task_added_after_it() -> None:
    tasks = make_tasks([(100.0, 0.0), (500.0, 0.0), (900.0, 0.0)])
    allocator = CbbaAllocator(warmup_periods=100)
    allocator.decide(view_for(1, (0.0, 0.0), tasks, 0.0, {1: 1.5}))
    first, second, third = allocator.bundle
    # vehicle 2 says it is done with the second task far sooner
    bundle = {"bids": [{"task_id": second.to_message(), "done_tick": 1}]}
    allocator.hear(2, BUNDLE_KEY, bundle, 5.0)
    allocator.decide(view_for(1, (0.0, 0.0), tasks, 10.0, {1: 1.5, 2: 1.5}))
    assert allocator.beliefs[second] == Bid(2, 1)
    assert allocator.bundle[0] == first and second not in allocator.bundle
    # the third was released and bid again from the shorter path
    assert third in allocator.bundle
    [_, done_third] = path_done_s(view_for(1, (0.0, 0.0), tasks, 10.0, {1: 1.5}), [first, third])
    assert allocator.beliefs[third] == Bid(1, tick_of(done_third))


def test_a_silent_member_loses_its_bids() -> None:
    tasks = make_tasks([(100.0, 0.0)])
    allocator = CbbaAllocator(warmup_periods=100, alive_periods=2)
    bundle = {"bids": [{"task_id": tasks[0].id.to_message(), "done_tick": 1}]}
    allocator.hear(2, BUNDLE_KEY, bundle, 0.0)
    allocator.decide(view_for(1, (0.0, 0.0), tasks, 10.0, {1: 1.5}))
    assert allocator.beliefs[tasks[0].id].winner == 2 and allocator.bundle == []
    allocator.decide(view_for(1, (0.0, 0.0), tasks, 10.0 + 2 * PERIOD_S + 1, {1: 1.5}))
    assert allocator.bundle == [tasks[0].id]  # vehicle 2's bid expired: it is ours now


def test_it_starts_the_first_task_of_its_path_once_settled() -> None:
    tasks = make_tasks([(100.0, 0.0), (500.0, 0.0)])
    allocator = CbbaAllocator(warmup_periods=0, settle_periods=0.5)
    allocator.hear(2, BUNDLE_KEY, {"bids": []}, 0.0)  # a teammate is heard: wait to settle
    assert allocator.decide(view_for(1, (0.0, 0.0), tasks, 0.0, {1: 1.5})) == []
    [decision] = allocator.decide(view_for(1, (0.0, 0.0), tasks, 31.0, {1: 1.5}))
    assert decision.kind is DecisionKind.START and decision.task_id == tasks[0].id
    assert allocator.path == [tasks[1].id]


def _on_task(vehicle_id: int, task_id: TaskId, heard_s: float, *, alive: bool) -> Teammate:
    """A teammate whose last Status, heard at ``heard_s``, says it runs ``task_id``."""
    return Teammate(
        vehicle_id=vehicle_id,
        east_m=0.0,
        north_m=0.0,
        capabilities=BOTH,
        energy_pct=None,
        current_task=task_id,
        progress_pct=10.0,
        last_heard_s=heard_s,
        alive=alive,
        status_s=heard_s,
    )


def test_a_task_a_live_teammates_status_shows_running_is_dropped_and_not_bid_on() -> None:
    # the claim of vehicle 2 was lost (the task is open here); only its Status says it runs it
    near, far = make_tasks([(100.0, 0.0), (500.0, 0.0)])
    allocator = CbbaAllocator(warmup_periods=100)
    allocator.decide(view_for(1, (0.0, 0.0), [near, far], 0.0, {1: 1.5}))
    assert allocator.bundle == [near.id, far.id]
    view = view_for(1, (0.0, 0.0), [near, far], 30.0, {1: 1.5, 2: 1.5})
    on_near = AllocationView(
        **{**view.__dict__, "teammates": [_on_task(2, near.id, 25.0, alive=True)]}
    )
    for now_s in (30.0, 90.0):
        assert allocator.decide(AllocationView(**{**on_near.__dict__, "now_s": now_s})) == []
        assert allocator.bundle == [far.id] and allocator.path == [far.id]
        assert near.id not in allocator.beliefs
    # it starts what is left to it, never the teammate's task
    starter = CbbaAllocator(settle_periods=0.0)
    [decision] = starter.decide(on_near)
    assert decision.kind is DecisionKind.START and decision.task_id == far.id
    # a teammate gone silent no longer keeps the task from the auction
    gone = AllocationView(
        **{**view.__dict__, "now_s": 2000.0, "teammates": [_on_task(2, near.id, 25.0, alive=False)]}
    )
    late = CbbaAllocator(warmup_periods=100)
    late.decide(gone)
    assert near.id in late.bundle


# -- messages -------------------------------------------------------------------------------------
def test_ticks_survive_the_wrap_around_the_receivers_clock() -> None:
    for now_s in (0.0, 7_000.0, 16_384.0, 86_000.0):
        now = tick_of(now_s)
        for tick in (now - 500, now, now + 1, now + 1500):
            assert tick_from_wire(tick % 2048, now_s + 3.0) == tick


def test_message_sizes_match_the_codec_and_round_trip() -> None:
    codecs = load_codec_set("d2caf")
    task_ids = [TaskId(0, 5), TaskId(3, 1023), TaskId(63, 0)]
    for count in range(4):
        bundle = {
            "bids": [
                {"task_id": t.to_message(), "done_tick": 2047 - k}
                for k, t in enumerate(task_ids[:count])
            ]
        }
        codec = codecs.codecs[BUNDLE_KEY]
        assert codec.bit_size(bundle) == message_bits(BUNDLE_KEY, bundle)
        assert codec.decode(codec.encode(bundle)) == bundle
    for count in range(3):
        winners = {
            "winners": [
                {"bid": {"task_id": t.to_message(), "done_tick": 7}, "winner": 9, "age_s": 60.0}
                for t in task_ids[:count]
            ]
        }
        codec = codecs.codecs[WINNERS_KEY]
        assert codec.bit_size(winners) == message_bits(WINNERS_KEY, winners)
        assert codec.decode(codec.encode(winners)) == winners


def test_a_malformed_message_is_refused_whole() -> None:
    allocator = CbbaAllocator()
    with pytest.raises(DecodeError, match=re.escape("d2caf.CbbaBundle from 2: malformed")):
        allocator.hear(2, BUNDLE_KEY, {"bids": [{"done_tick": 3}]}, 0.0)
    with pytest.raises(DecodeError, match=re.escape("d2caf.CbbaWinners from 2")):
        allocator.hear(2, WINNERS_KEY, {"winners": [{"winner": 3}]}, 0.0)
    assert allocator._inbox == []


def test_the_bundle_is_sent_on_change_repeated_then_refreshed_at_a_bounded_rate() -> None:
    tasks = make_tasks([(100.0, 0.0)])
    allocator = CbbaAllocator(
        warmup_periods=100, min_send_periods=0.25, refresh_periods=5, repeat_periods=1
    )
    sent: list[float] = []
    for step in range(0, 12 * 60, 5):
        now = float(step)
        allocator.decide(view_for(1, (0.0, 0.0), tasks, now, {1: 1.5}))
        for message in collect(allocator, now):
            assert message.key == BUNDLE_KEY and message.bits == 34
            sent.append(now)
    # at once, again one period later, then every five periods
    assert sent == [0.0, 60.0, 360.0, 660.0]


def test_by_default_a_bundle_is_said_again_only_to_a_teammate_that_missed_it() -> None:
    tasks = make_tasks([(100.0, 0.0)])
    allocator = CbbaAllocator(warmup_periods=100, refresh_periods=5)
    task = tasks[0].id.to_message()
    sent: list[float] = []
    for step in range(0, 4 * 60, 5):
        now = float(step)
        if now == 150.0:  # vehicle 2 bids later (worse) for the task: it missed our bundle
            allocator.hear(2, BUNDLE_KEY, {"bids": [{"task_id": task, "done_tick": 500}]}, now)
        allocator.decide(view_for(1, (0.0, 0.0), tasks, now, {1: 1.5}))
        for message in collect(allocator, now):
            assert message.key == BUNDLE_KEY and message.bits == 34
            sent.append(now)
    # at once, not again a period later; at once again when vehicle 2's bundle shows it missed it
    assert sent == [0.0, 150.0]
    assert allocator.beliefs[tasks[0].id].winner == 1  # the own bid is the better one


def test_a_bundle_that_contradicts_a_better_bid_is_answered_with_a_relay() -> None:
    tasks = make_tasks([(100.0, 0.0)])
    allocator = CbbaAllocator(warmup_periods=100)
    task = tasks[0].id.to_message()
    allocator.hear(3, BUNDLE_KEY, {"bids": [{"task_id": task, "done_tick": 5}]}, 0.0)
    allocator.hear(2, BUNDLE_KEY, {"bids": [{"task_id": task, "done_tick": 50}]}, 1.0)
    allocator.decide(view_for(1, (0.0, 0.0), tasks, 2.0, {1: 1.5}))
    out = collect(allocator, 2.0)
    relays = [m for m in out if m.key == WINNERS_KEY]
    assert len(relays) == 1
    [entry] = relays[0].message["winners"]
    assert entry["winner"] == 3 and entry["bid"]["done_tick"] == 5
    # vehicle 2, hearing it, takes vehicle 3's bid (its news of 3 is newer than none)
    other = CbbaAllocator(warmup_periods=100)
    other.hear(1, WINNERS_KEY, relays[0].message, 3.0)
    other.decide(view_for(2, (900.0, 0.0), tasks, 4.0, {2: 1.5}))
    assert other.beliefs[tasks[0].id] == Bid(3, 5)


def test_the_channel_routes_by_key_and_refuses_undeclared_messages() -> None:
    allocator = CbbaAllocator()
    assert deliver([allocator], 2, "d2caf.Status", {}, 0.0) == 0
    assert deliver([allocator], 2, BUNDLE_KEY, {"bids": []}, 0.0) == 1

    class Rogue(CbbaAllocator):
        def outgoing(self, now_s: float) -> list[AllocatorMessage]:
            return [*super().outgoing(now_s), *_rogue()]

    with pytest.raises(UsageError, match=re.escape("sent 'd2caf.Nope', which it does not declare")):
        collect(Rogue(), 0.0)
    # in an instance the error is reported and nothing is sent: the instance goes on
    errors: list[str] = []
    assert outgoing_messages(Rogue(), 0.0, errors) == []
    assert len(errors) == 1 and "allocator 'cbba': outgoing:" in errors[0]


def _rogue() -> list[AllocatorMessage]:
    return [AllocatorMessage("d2caf.Nope", {})]


def test_the_plugin_checks_its_parameters() -> None:
    assert isinstance(cbba_allocator({"max_bundle": 2}), CbbaAllocator)
    with pytest.raises(ConfigError, match=re.escape("allocator.max_bundle")):
        cbba_allocator({"max_bundle": 4})


# -- consensus among members ---------------------------------------------------------------------
problems = st.tuples(
    st.lists(
        st.tuples(st.floats(0, 1500), st.floats(0, 1500), st.sampled_from([1.0, 1.5, 2.0])),
        min_size=2,
        max_size=4,
    ),
    st.lists(st.tuples(st.floats(0, 1500), st.floats(0, 1500)), min_size=1, max_size=8),
)


@given(problems)
def test_on_a_lossless_link_consensus_converges_to_a_conflict_free_assignment(
    problem: tuple[list[tuple[float, float, float]], list[tuple[float, float]]],
) -> None:
    fleet, points = problem
    tasks = make_tasks(points)
    speeds = {k + 1: speed for k, (_, _, speed) in enumerate(fleet)}
    members = {v: CbbaAllocator(warmup_periods=1e9) for v in speeds}  # bid, never start
    now, quiet_rounds = 0.0, 0
    for _ in range(60):
        before = {v: list(a.bundle) for v, a in members.items()}
        for v, allocator in members.items():
            east, north, _ = fleet[v - 1]
            allocator.decide(view_for(v, (east, north), tasks, now, speeds))
        sent = [(v, m) for v, a in members.items() for m in collect(a, now)]
        for source, message in sent:  # every member hears every other
            for v, allocator in members.items():
                if v != source:
                    allocator.hear(source, message.key, message.message, now + 1.0)
        changed = any(members[v].bundle != before[v] for v in members)
        quiet_rounds = (
            0 if changed or any(m.key == WINNERS_KEY for _, m in sent) else quiet_rounds + 1
        )
        if quiet_rounds >= 3:
            break
        now += PERIOD_S
    assert quiet_rounds >= 3, "no consensus within 60 rounds"
    owners: dict[TaskId, int] = {}
    for v, allocator in members.items():
        for task_id in allocator.bundle:
            assert task_id not in owners, f"{task_id} in the bundles of {owners[task_id]} and {v}"
            owners[task_id] = v
    # every member agrees on every winner, and with room in the bundles every task has one
    for v, allocator in members.items():
        for task in tasks:
            winner = allocator.beliefs.get(task.id, Bid(0)).winner
            assert winner == owners.get(task.id, 0), (v, task.id)
    if len(tasks) <= 3 * len(members):
        assert set(owners) == {t.id for t in tasks}


# -- the testbed ----------------------------------------------------------------------------------
class _Counting(CbbaAllocator):
    done = 0

    def observe_outcome(
        self,
        vehicle_id: int,
        task_type: str,
        duration_s: float,
        *,
        predicted_s: float | None = None,
    ) -> None:
        if vehicle_id == self._me:
            _Counting.done += 1


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_at_half_loss_every_task_is_done_exactly_once(seed: int) -> None:
    vehicles, tasks = small_instance(seed)
    _Counting.done = 0
    allocators: dict[int, Allocator] = {}

    def make(vehicle: SimVehicle) -> Allocator:
        allocators[vehicle.vehicle_id] = _Counting()
        return allocators[vehicle.vehicle_id]

    result = run_testbed(vehicles, tasks, make, loss=0.5, seed=seed)
    assert result.completed == result.total == len(tasks)
    assert _Counting.done == len(tasks)  # one completion per task: none done twice
    assert result.makespan_s is not None and math.isfinite(result.makespan_s)
    assert result.duplicate_fraction < 0.05


def test_in_a_blackout_the_squad_still_finishes_every_task() -> None:
    vehicles, tasks = small_instance(4)
    result = run_testbed(
        vehicles, tasks, lambda v: CbbaAllocator(), loss=0.25, seed=4, blackout=(300.0, 900.0)
    )
    assert result.completed == result.total


class _Recording(CbbaAllocator):
    sent_bytes = 0
    sent = 0

    def outgoing(self, now_s: float) -> list[AllocatorMessage]:
        out = super().outgoing(now_s)
        for message in out:
            assert message.bits is not None
            _Recording.sent += 1
            _Recording.sent_bytes += (message.bits + 7) // 8
        return out


def test_its_messages_are_counted_on_the_link() -> None:
    vehicles, tasks = small_instance(1)
    _Recording.sent = _Recording.sent_bytes = 0
    result = run_testbed(vehicles, tasks, lambda v: _Recording(), seed=1)
    assert _Recording.sent > 0
    assert result.messages_sent > _Recording.sent
    # every message's bytes are counted, CBBA's at their encoded size
    status_and_tasks = result.messages_sent - _Recording.sent
    assert result.bytes_sent >= _Recording.sent_bytes + 6 * status_and_tasks
    assert result.link_bytes_per_vehicle_per_min > 0
