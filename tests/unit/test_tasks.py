"""Tasks: the state machine, the merge (a join-semilattice), the task dictionary and MCM."""

from __future__ import annotations

import dataclasses
import math
import random
import re
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from d2caf.errors import DecodeError, PluginError, UsageError
from d2caf.mcm_tasks import CONTACT, MCM_TASKS, MINE, MINE_LIKE
from d2caf.plugins import PluginRegistry
from d2caf.tasks import (
    TASK_KEY,
    TASK_TYPE_WIRE_NAMES,
    TASK_UPDATE_KEY,
    TRANSITIONS,
    Cause,
    Change,
    FailReason,
    Geometry,
    Spawn,
    Task,
    TaskArea,
    TaskDictionary,
    TaskId,
    TaskManager,
    TaskState,
    TaskTransition,
    TaskType,
    clock_s_from_time_of_day,
    epoch_order,
    time_of_day_s,
)
from d2caf_codecs.sets import d2caf_message_set

S = TaskState
Heard = tuple[str, dict[str, Any], int]  # (key, message, source)

CODECS = d2caf_message_set()


def manager(local_id: int = 1) -> TaskManager:
    return TaskManager(MCM_TASKS, local_id)


def reacquire(tasks: TaskManager, now_s: float = 0.0) -> TaskTransition:
    return tasks.create("reacquire", 120.0, -40.0, now_s=now_s, priority=5, parameter=17)


def update(
    task_id: TaskId,
    state: str,
    vehicle: int,
    epoch: int = 0,
    progress_pct: float = 0.0,
    remaining_s: float | None = None,
) -> dict[str, Any]:
    return {
        "task_id": task_id.to_message(),
        "state": state,
        "vehicle": vehicle,
        "progress_pct": progress_pct,
        "remaining_s": remaining_s,
        "epoch": epoch,
    }


def deliver(tasks: TaskManager, heard: Iterable[Heard], now_s: float = 10.0) -> list[Change]:
    changes = []
    for key, message, source in heard:
        change = tasks.merge(key, message, source=source, now_s=now_s)
        if change is not None:
            changes.append(change)
    return changes


def without_reason(tasks: TaskManager) -> list[Task]:
    # the fail reason is not on the wire: only the instance that failed a task knows it
    return [dataclasses.replace(task, reason=None) for task in tasks.tasks]


# -- ids, time ----------------------------------------------------------------------------------
def test_task_id_prints_parses_and_hashes() -> None:
    task_id = TaskId(3, 17)
    assert str(task_id) == "3/17"
    assert TaskId.parse("3/17") == task_id
    assert {task_id: 1}[TaskId(3, 17)] == 1
    assert TaskId.from_message(task_id.to_message()) == task_id
    assert sorted([TaskId(4, 0), TaskId(3, 18), TaskId(3, 2)]) == [
        TaskId(3, 2),
        TaskId(3, 18),
        TaskId(4, 0),
    ]


@pytest.mark.parametrize(
    ("make", "text"),
    [
        (lambda: TaskId(65536, 0), "creator 65536 is not in 0..65535"),
        (lambda: TaskId(0, 1024), "sequence 1024 is not in 0..1023"),
        (lambda: TaskId.parse("3-17"), "'3-17' is not a task id"),
    ],
)
def test_task_id_out_of_range(make: Callable[[], object], text: str) -> None:
    with pytest.raises(UsageError, match=re.escape(text)):
        make()


def test_time_of_day_steps_wraps_and_comes_back() -> None:
    assert time_of_day_s(86_398.0) == 0.0  # nearest 4 s step is midnight, not 86400
    assert time_of_day_s(86_397.9) == 86_396.0
    assert time_of_day_s(3 * 86_400 + 61.0) == 60.0
    assert time_of_day_s(1_000.0, utc_offset_s=3_600.0) == 4_600.0
    # nearest clock time to now with that time of day, across midnight both ways
    assert clock_s_from_time_of_day(86_396.0, now_s=86_400.0 + 10.0) == 86_396.0
    assert clock_s_from_time_of_day(8.0, now_s=86_390.0) == 86_408.0
    assert clock_s_from_time_of_day(4_600.0, now_s=1_100.0, utc_offset_s=3_600.0) == 1_000.0


@given(
    st.floats(0, 1e9, allow_nan=False),
    st.floats(-43_000, 43_000),
    st.floats(-86_400, 86_400),
)
def test_time_of_day_round_trip_within_half_a_step(
    clock_s: float, age_s: float, offset_s: float
) -> None:
    back = clock_s_from_time_of_day(
        time_of_day_s(clock_s, utc_offset_s=offset_s), now_s=clock_s + age_s, utc_offset_s=offset_s
    )
    assert abs(back - clock_s) <= 2.0 + 1e-6 * max(1.0, abs(clock_s))


def test_epoch_order_wraps() -> None:
    assert epoch_order(1, 0) == 1
    assert epoch_order(0, 15) == 1  # 15 -> 0 is one reopening
    assert epoch_order(15, 0) == -1
    assert epoch_order(7, 0) == 1
    assert epoch_order(9, 0) == -1  # nine ahead is seven behind
    assert epoch_order(8, 0) == 1 and epoch_order(0, 8) == -1  # antisymmetric even at 8
    assert epoch_order(5, 5) == 0


# -- the state machine --------------------------------------------------------------------------
def reach(tasks: TaskManager, task_id: TaskId, state: TaskState) -> None:
    """Bring a fresh open task to ``state`` by local transitions of vehicle ``tasks.local_id``."""
    paths: dict[TaskState, list[Callable[[], TaskTransition]]] = {
        S.OPEN: [],
        S.CLAIMED: [lambda: tasks.claim(task_id, now_s=1)],
        S.ACTIVE: [lambda: tasks.claim(task_id, now_s=1), lambda: tasks.start(task_id, now_s=2)],
        S.DONE: [
            lambda: tasks.claim(task_id, now_s=1),
            lambda: tasks.start(task_id, now_s=2),
            lambda: tasks.complete(task_id, now_s=3),
        ],
        S.FAILED: [
            lambda: tasks.claim(task_id, now_s=1),
            lambda: tasks.fail(task_id, reason=FailReason.SENSOR_FAULT, now_s=2),
        ],
        S.ABANDONED: [
            lambda: tasks.claim(task_id, now_s=1),
            lambda: tasks.abandon(task_id, now_s=2),
        ],
        S.CANCELLED: [lambda: tasks.cancel(task_id, now_s=1)],
    }
    for step in paths[state]:
        step()
    assert tasks.tasks[task_id].state is state


def do(tasks: TaskManager, cause: Cause, task_id: TaskId, now_s: float = 5.0) -> TaskTransition:
    actions: dict[Cause, Callable[[], TaskTransition]] = {
        Cause.CLAIM: lambda: tasks.claim(task_id, now_s=now_s, remaining_s=600),
        Cause.START: lambda: tasks.start(task_id, now_s=now_s),
        Cause.REPORT_PROGRESS: lambda: tasks.report_progress(task_id, 40, now_s=now_s),
        Cause.COMPLETE: lambda: tasks.complete(task_id, now_s=now_s),
        Cause.FAIL: lambda: tasks.fail(task_id, reason=FailReason.LOW_ENERGY, now_s=now_s),
        Cause.ABANDON: lambda: tasks.abandon(task_id, now_s=now_s),
        Cause.REOPEN: lambda: tasks.reopen(task_id, now_s=now_s),
        Cause.CANCEL: lambda: tasks.cancel(task_id, now_s=now_s),
    }
    return actions[cause]()


ALLOWED = [  # sorted: xdist workers must collect the same ids in the same order
    (cause, state) for cause, (sources, _) in TRANSITIONS.items() for state in sorted(sources)
]
REFUSED = [
    (cause, state)
    for cause, (sources, _) in TRANSITIONS.items()
    for state in S
    if state not in sources
]
WIRE_WORD = {Cause.REOPEN: "reopened"}


@pytest.mark.parametrize(("cause", "state"), ALLOWED, ids=[f"{c}-from-{s}" for c, s in ALLOWED])
def test_every_allowed_transition(cause: Cause, state: TaskState) -> None:
    tasks = manager(1)
    task_id = reacquire(tasks).task.id
    reach(tasks, task_id, state)
    before = tasks.tasks[task_id]
    result = do(tasks, cause, task_id)
    target = TRANSITIONS[cause][1]
    assert result.task.state is target
    assert result.task == tasks.tasks[task_id]
    assert result.key == TASK_UPDATE_KEY
    assert result.message["state"] == WIRE_WORD.get(cause, target.value)
    assert result.message["task_id"] == {"creator": 1, "sequence": 0}
    assert result.message["vehicle"] == 1
    assert result.task.epoch == (before.epoch + 1 if cause is Cause.REOPEN else before.epoch)
    assert result.change == Change(result.task, state, cause, None, before.vehicle)
    # what is sent is a valid d2caf.TaskUpdate
    assert CODECS["TaskUpdate"].decode(CODECS["TaskUpdate"].encode(result.message))


@pytest.mark.parametrize(("cause", "state"), REFUSED, ids=[f"{c}-from-{s}" for c, s in REFUSED])
def test_every_refused_transition_names_task_state_and_transition(
    cause: Cause, state: TaskState
) -> None:
    tasks = manager(1)
    task_id = reacquire(tasks).task.id
    reach(tasks, task_id, state)
    with pytest.raises(UsageError) as caught:
        do(tasks, cause, task_id)
    text = str(caught.value)
    assert f"task 1/0 is {state}" in text
    assert f"{cause} is refused" in text
    assert f"-> {TRANSITIONS[cause][1]}" in text
    assert tasks.tasks[task_id].state is state  # nothing changed


def test_refused_message_reads_well() -> None:
    tasks = manager(1)
    task_id = reacquire(tasks).task.id
    tasks.claim(task_id, now_s=1)
    with pytest.raises(UsageError) as caught:
        tasks.complete(task_id, now_s=2)
    assert str(caught.value) == (
        "task 1/0 is claimed by vehicle 1: complete is refused (complete goes active -> done)"
    )


def test_only_the_holder_works_a_task() -> None:
    tasks = manager(1)
    task_id = reacquire(tasks).task.id
    tasks.claim(task_id, now_s=1, vehicle=2)
    with pytest.raises(
        UsageError, match=re.escape("start by vehicle 1 is refused (only the vehicle that")
    ):
        tasks.start(task_id, now_s=2)
    assert tasks.start(task_id, now_s=2, vehicle=2).task.vehicle == 2
    # anyone may cancel (an operator), and the task says who did
    assert tasks.cancel(task_id, now_s=3, vehicle=9).task.vehicle == 9


def test_unknown_and_pending_tasks_are_refused() -> None:
    tasks = manager(1)
    with pytest.raises(UsageError, match="no task 2/5 in this TaskManager"):
        tasks.claim(TaskId(2, 5), now_s=0)
    tasks.merge_update(update(TaskId(2, 5), "claimed", 3), source=3, now_s=0)
    with pytest.raises(UsageError, match="known only from updates"):
        tasks.claim(TaskId(2, 5), now_s=0)


@pytest.mark.parametrize(
    ("kwargs", "text"),
    [
        ({"task_type": "sweep"}, "type 'sweep' is not in task dictionary 'mcm'"),
        ({"task_type": "survey"}, "survey is an area task: it needs an area"),
        ({"area": TaskArea(10, 10)}, "reacquire is a point task: it takes no area"),
        ({"priority": 8}, "priority 8 is not in 0..7"),
        ({"parameter": 1024}, "parameter 1024 is not in 0..1023"),
        ({"east_m": math.nan}, "position nan is not finite"),
    ],
)
def test_create_refuses_bad_definitions(kwargs: dict[str, Any], text: str) -> None:
    args: dict[str, Any] = {"task_type": "reacquire", "east_m": 0.0, "north_m": 0.0, "now_s": 0.0}
    args.update(kwargs)
    with pytest.raises(UsageError, match=re.escape(f"cannot create the task: {text}")):
        manager().create(**args)


def test_progress_only_moves_forward_within_an_attempt() -> None:
    tasks = manager(1)
    task_id = reacquire(tasks).task.id
    tasks.claim(task_id, now_s=1, remaining_s=900)
    assert tasks.start(task_id, now_s=2).task.remaining_s == 900  # the claim's estimate stands
    tasks.report_progress(task_id, 60, now_s=3, remaining_s=300)
    late = tasks.report_progress(task_id, 40, now_s=4)
    assert late.task.progress_pct == 60 and late.task.remaining_s == 300
    assert late.message["progress_pct"] == 60  # announced as the merged status
    with pytest.raises(UsageError, match=re.escape("progress 101 % is not in 0..100")):
        tasks.report_progress(task_id, 101, now_s=5)


def test_create_numbers_tasks_and_skips_ids_in_use() -> None:
    tasks = manager(4)
    tasks.merge_update(update(TaskId(4, 1), "claimed", 2), source=2, now_s=0)  # heard before
    ids = [reacquire(tasks).task.id for _ in range(3)]
    assert ids == [TaskId(4, 0), TaskId(4, 2), TaskId(4, 3)]


# -- creation and merge on another instance ------------------------------------------------------
def test_created_task_merged_elsewhere_is_the_same_task() -> None:
    here, there = manager(1), manager(2)
    created = here.create(
        "survey",
        500.0,
        250.0,
        now_s=1_001.0,
        area=TaskArea(400, 1_200, 30),
        priority=2,
        parameter=50,
    )
    assert created.key == TASK_KEY
    assert created.task.created_s == 1_000.0  # in the wire's 4 s steps, as everyone will hold it
    change = there.merge(TASK_KEY, created.message, source=1, now_s=1_030.0)
    assert change is not None and change.previous_state is None and change.cause is Cause.HEARD_TASK
    assert there.tasks[created.task.id] == created.task
    claimed = there.claim(created.task.id, now_s=1_040.0)
    here.merge(TASK_UPDATE_KEY, claimed.message, source=2, now_s=1_041.0)
    assert list(here.tasks) == list(there.tasks)
    # heard twice: nothing new
    assert there.merge(TASK_KEY, created.message, source=1, now_s=1_050.0) is None
    assert here.merge(TASK_UPDATE_KEY, claimed.message, source=2, now_s=1_050.0) is None


def test_a_claim_race_has_one_winner_everywhere() -> None:
    a, b = manager(5), manager(2)
    created = reacquire(a)
    deliver(b, [(TASK_KEY, created.message, 5)])
    claim_a = a.claim(created.task.id, now_s=1)
    claim_b = b.claim(created.task.id, now_s=1)
    (lost,) = deliver(a, [(TASK_UPDATE_KEY, claim_b.message, 2)])
    assert deliver(b, [(TASK_UPDATE_KEY, claim_a.message, 5)]) == []
    assert a.tasks[created.task.id] == b.tasks[created.task.id]
    assert a.tasks[created.task.id].vehicle == 2  # the lower id wins
    assert lost.previous_vehicle == 5 and lost.task.vehicle == 2  # 5 sees it lost


def test_cancel_and_done_are_not_undone_by_a_reopen_in_flight() -> None:
    for final in (Cause.CANCEL, Cause.COMPLETE):
        operator, worker = manager(1), manager(3)
        created = reacquire(operator)
        deliver(worker, [(TASK_KEY, created.message, 1)])
        task_id = created.task.id
        worker.claim(task_id, now_s=1)
        worker.start(task_id, now_s=2)
        final_update = (
            worker.complete(task_id, now_s=3)
            if final is Cause.COMPLETE
            else operator.cancel(task_id, now_s=3)
        )
        # meanwhile another vehicle's attempt failed and somebody reopened it
        late = [update(task_id, "failed", 7, 0), update(task_id, "reopened", 7, 1)]
        for tasks in (operator, worker):
            deliver(tasks, [(TASK_UPDATE_KEY, m, 7) for m in late])
            deliver(tasks, [(TASK_UPDATE_KEY, final_update.message, 0)])
            assert tasks.tasks[task_id].state is TRANSITIONS[final][1]
            assert tasks.tasks[task_id].epoch == 0


def test_reopen_wraps_the_epoch() -> None:
    tasks = manager(1)
    task_id = reacquire(tasks).task.id
    deliver(tasks, [(TASK_UPDATE_KEY, update(task_id, "abandoned", 2, epoch=15), 2)])
    reopened = tasks.reopen(task_id, now_s=20)
    assert reopened.task.epoch == 0 and reopened.message["epoch"] == 0
    assert reopened.task.state is S.OPEN and reopened.task.vehicle is None
    # a claim of epoch 15 heard late is older than the reopened task
    assert deliver(tasks, [(TASK_UPDATE_KEY, update(task_id, "active", 2, epoch=15), 2)]) == []
    assert tasks.tasks[task_id].state is S.OPEN


def test_updates_heard_before_their_task_show_when_it_arrives() -> None:
    creator, late = manager(1), manager(6)
    created = reacquire(creator)
    task_id = created.task.id
    claimed = update(task_id, "claimed", 3)
    active = update(task_id, "active", 3, progress_pct=20, remaining_s=300)
    first = late.merge_update(claimed, source=3, now_s=1)
    assert first is not None and first.task.pending and first.task.state is S.CLAIMED
    assert len(late.tasks) == 0 and late.pending_ids() == [task_id]
    deliver(late, [(TASK_UPDATE_KEY, active, 3)])
    change = late.merge_task(created.message, source=1, now_s=2)
    assert change is not None and change.previous_state is S.ACTIVE  # the placeholder's
    assert change.task.state is S.ACTIVE and change.task.vehicle == 3
    assert change.task.progress_pct == 20 and not change.task.pending
    assert late.pending_ids() == []
    assert late.tasks[task_id] == dataclasses.replace(
        created.task, state=S.ACTIVE, vehicle=3, progress_pct=20, remaining_s=300
    )


def test_malformed_updates_raise_decode_error() -> None:
    tasks = manager()
    good = update(TaskId(1, 0), "claimed", 3)
    cases: list[tuple[dict[str, Any], str]] = [
        ({"state": "lost"}, "state 'lost' is not one of"),
        ({"epoch": 16}, "epoch 16 is not in 0..15"),
        ({"progress_pct": 120.0}, "progress 120.0 % is not in 0..100"),
        ({"vehicle": 70000}, "vehicle 70000 is not in 0..65535"),
        ({"task_id": {"creator": 1}}, "task_id"),
    ]
    for changes, text in cases:
        with pytest.raises(DecodeError, match=re.escape(text)):
            tasks.merge_update({**good, **changes}, source=3, now_s=0)
    with pytest.raises(UsageError, match=re.escape("not d2caf.Status")):
        tasks.merge("d2caf.Status", good, source=3, now_s=0)


# -- restart ------------------------------------------------------------------------------------
def test_restore_takes_back_tasks_and_placeholders() -> None:
    tasks = manager(2)
    first = tasks.create("survey", 0.0, 0.0, now_s=0, area=TaskArea(100, 200, 10), parameter=25)
    tasks.claim(first.task.id, now_s=1)
    tasks.fail(first.task.id, reason=FailReason.TIMEOUT, now_s=2)
    second = reacquire(tasks, now_s=3)
    placeholder = tasks.merge_update(update(TaskId(9, 9), "active", 4, 3, 48), source=4, now_s=4)
    assert placeholder is not None
    recorded = [task.as_dict() for task in tasks.tasks] + [placeholder.task.as_dict()]
    again = manager(2)
    assert again.restore(reversed(recorded)) == 3
    assert list(again.tasks) == list(tasks.tasks)
    assert again.tasks[first.task.id].reason == FailReason.TIMEOUT
    assert again.pending_ids() == [TaskId(9, 9)]
    assert again.update_message(TaskId(9, 9)) == tasks.update_message(TaskId(9, 9))
    assert reacquire(again).task.id == TaskId(2, second.task.id.sequence + 1)
    with pytest.raises(DecodeError, match="task 1/0"):
        Task.from_dict({"id": "1/0", "state": "lost"})


# -- the merge is a join-semilattice: generated histories ----------------------------------------
MCM_ACTORS = (1, 2, 3, 4)
MAX_REOPENINGS = 6  # the updates of a task must span fewer than 8 epochs (module doc)

# what a vehicle may do next, from what it knows of a task (repeats weight the choice)
_MINE_CLAIMED: tuple[str, ...] = ("start",) * 4 + ("fail", "abandon")
_MINE_ACTIVE: tuple[str, ...] = ("progress",) * 3 + ("complete", "fail", "abandon")
_NEXT: dict[TaskState, tuple[str, ...]] = {
    S.OPEN: ("claim",) * 12 + ("cancel",),
    S.FAILED: ("reopen",) * 12 + ("cancel",),
    S.ABANDONED: ("reopen",) * 12 + ("cancel",),
}


def act(
    tasks: TaskManager, task_id: TaskId, base_epoch: int, choice: int, now_s: float
) -> TaskTransition | None:
    """A natural next step of vehicle ``tasks.local_id`` on a task, from its own (maybe stale)
    view: claim what looks open, work what it holds, reopen what looks failed, now and then cancel."""
    task = tasks.tasks[task_id]
    mine = task.vehicle == tasks.local_id
    if task.state is S.CLAIMED and mine:
        options = _MINE_CLAIMED
    elif task.state is S.ACTIVE and mine:
        options = _MINE_ACTIVE
    else:
        options = _NEXT.get(task.state, ())
    if not options:
        return None  # someone else holds it, or it is over
    op = options[choice % len(options)]
    if op == "claim":
        return tasks.claim(task_id, now_s=now_s, remaining_s=choice % 900 or None)
    if op == "start":
        return tasks.start(task_id, now_s=now_s)
    if op == "progress":
        return tasks.report_progress(
            task_id, choice % 101, now_s=now_s, remaining_s=choice % 7 * 60
        )
    if op == "complete":
        return tasks.complete(task_id, now_s=now_s)
    if op == "fail":
        return tasks.fail(task_id, reason=choice % 7, now_s=now_s)
    if op == "abandon":
        return tasks.abandon(task_id, now_s=now_s)
    if op == "reopen":
        if (task.epoch - base_epoch) % 16 >= MAX_REOPENINGS:
            return None
        return tasks.reopen(task_id, now_s=now_s)
    return tasks.cancel(task_id, now_s=now_s)


Step = tuple[int, bool, int, int]  # (vehicle index, hear?, task index, choice)
steps_strategy = st.lists(
    st.tuples(
        st.integers(0, len(MCM_ACTORS) - 1),
        st.booleans(),
        st.integers(0, 2),
        st.integers(0, 2**16),
    ),
    max_size=80,
)


def run_history(steps: Sequence[Step], base_epoch: int) -> tuple[list[TaskManager], list[Heard]]:
    """Vehicles working the same three tasks with partial, delayed knowledge of each other.

    Returns the vehicles and every message any of them sent (with the start-up ones).
    """
    actors = [manager(vehicle) for vehicle in MCM_ACTORS]
    pool: list[Heard] = []
    ids = []
    for index in range(3):
        created = actors[index].create("reacquire", 30.0 * index, 8.0, now_s=0.0, parameter=index)
        pool.append((created.key, created.message, actors[index].local_id))
        ids.append(created.task.id)
        if base_epoch:  # start the history near the wrap of the epoch counter
            pool.append((TASK_UPDATE_KEY, update(created.task.id, "reopened", 9, base_epoch), 9))
    for tasks in actors:
        deliver(tasks, pool, now_s=0.0)
    for now_s, (who, hear, task_index, choice) in enumerate(steps, start=1):
        tasks = actors[who]
        if hear:
            key, message, source = pool[choice % len(pool)]
            tasks.merge(key, message, source=source, now_s=now_s)
            continue
        result = act(tasks, ids[task_index], base_epoch, choice, float(now_s))
        if result is not None:
            pool.append((result.key, result.message, tasks.local_id))
    return actors, pool


def shuffled_with_duplicates(pool: Sequence[Heard], rnd: random.Random) -> list[Heard]:
    heard = list(pool) + [rnd.choice(pool) for _ in range(rnd.randint(0, len(pool)))]
    rnd.shuffle(heard)
    return heard


# The merge properties run several instances per example: 500 examples each keep them among the
# suite's CPU budget (the fuzz profile, `make fuzz`, runs them far longer).
MERGE_EXAMPLES = settings(max_examples=min(settings().max_examples, 500))


@MERGE_EXAMPLES
@given(steps_strategy, st.sampled_from([0, 15]), st.randoms(use_true_random=False))
def test_every_instance_that_heard_the_same_updates_holds_the_same_state(
    steps: list[Step], base_epoch: int, rnd: random.Random
) -> None:
    actors, pool = run_history(steps, base_epoch)
    observers = [manager(local_id) for local_id in (40, 41, 42)]
    for tasks in observers:
        deliver(tasks, shuffled_with_duplicates(pool, rnd))
    expected = list(observers[0].tasks)
    assert len(expected) == 3
    for task in expected:  # and it is the right state: finality first, then the newest epoch
        said = [
            m
            for key, m, _ in pool
            if key == TASK_UPDATE_KEY and TaskId.from_message(m["task_id"]) == task.id
        ]
        states = {m["state"] for m in said}
        if "cancelled" in states or "done" in states:
            assert task.state is (S.CANCELLED if "cancelled" in states else S.DONE)
        else:
            newest = max(((m["epoch"] - base_epoch) % 16 for m in said), default=0)
            assert task.epoch == (base_epoch + newest) % 16
    for tasks in observers[1:]:
        assert list(tasks.tasks) == expected
        assert tasks.pending_ids() == []
    # the vehicles too, once they have heard everything, in their own order
    plain = [dataclasses.replace(task, reason=None) for task in expected]
    for tasks in actors:
        deliver(tasks, shuffled_with_duplicates(pool, rnd))
        assert without_reason(tasks) == plain


@MERGE_EXAMPLES
@given(steps_strategy, st.randoms(use_true_random=False))
def test_merging_is_idempotent(steps: list[Step], rnd: random.Random) -> None:
    _, pool = run_history(steps, 0)
    tasks = manager(40)
    deliver(tasks, shuffled_with_duplicates(pool, rnd))
    state = list(tasks.tasks)
    assert deliver(tasks, shuffled_with_duplicates(pool, rnd), now_s=99.0) == []
    assert list(tasks.tasks) == state
    assert [t.updated_s for t in tasks.tasks] == [t.updated_s for t in state]


@st.composite
def updates(draw: st.DrawFn, base_epoch: int | None = None) -> dict[str, Any]:
    """Any TaskUpdate of task 1/0 whose epoch is within 7 of ``base_epoch``."""
    base = draw(st.integers(0, 15)) if base_epoch is None else base_epoch
    return update(
        TaskId(1, 0),
        draw(
            st.sampled_from(
                [
                    "open",
                    "claimed",
                    "active",
                    "done",
                    "failed",
                    "abandoned",
                    "cancelled",
                    "reopened",
                ]
            )
        ),
        draw(st.integers(0, 5)),
        (base + draw(st.integers(0, 7))) % 16,
        draw(st.sampled_from([0.0, 4.0, 48.0, 100.0]) | st.floats(0, 100)),
        draw(st.none() | st.sampled_from([0.0, 60.0]) | st.floats(0, 15_300)),
    )


def merged(messages: Iterable[dict[str, Any]], task_first: bool = True) -> list[Task]:
    creator = manager(1)
    created = reacquire(creator)
    tasks = manager(40)
    heard: list[Heard] = [(TASK_UPDATE_KEY, m, 2) for m in messages]
    task: Heard = (TASK_KEY, created.message, 1)
    deliver(tasks, [task, *heard] if task_first else [*heard, task])
    return list(tasks.tasks)


@given(st.integers(0, 15).flatmap(lambda base: st.tuples(updates(base), updates(base))))
def test_merging_two_updates_commutes(pair: tuple[dict[str, Any], dict[str, Any]]) -> None:
    a, b = pair
    assert merged([a, b]) == merged([b, a])


@MERGE_EXAMPLES
@given(
    st.integers(0, 15).flatmap(lambda base: st.lists(updates(base), max_size=12)),
    st.randoms(use_true_random=False),
)
def test_any_order_of_arbitrary_updates_gives_the_same_state(
    messages: list[dict[str, Any]], rnd: random.Random
) -> None:
    shuffled = list(messages)
    rnd.shuffle(shuffled)
    assert merged(messages) == merged(shuffled) == merged(shuffled + messages)


@MERGE_EXAMPLES
@given(st.integers(0, 15).flatmap(lambda base: st.lists(updates(base), max_size=8)))
def test_updates_that_arrive_before_their_task_are_not_lost(
    messages: list[dict[str, Any]],
) -> None:
    assert merged(messages, task_first=False) == merged(messages, task_first=True)


@given(st.tuples(st.integers(0, 7), st.integers(0, 7)))
def test_two_definitions_under_one_id_resolve_the_same_everywhere(
    priorities: tuple[int, int],
) -> None:
    message = reacquire(manager(1)).message
    a, b = ({**message, "priority": p} for p in priorities)
    one, two = manager(5), manager(6)
    deliver(one, [(TASK_KEY, a, 1), (TASK_KEY, b, 1)])
    deliver(two, [(TASK_KEY, b, 1), (TASK_KEY, a, 1), (TASK_KEY, b, 1)])
    assert list(one.tasks) == list(two.tasks)
    assert one.tasks[TaskId(1, 0)].priority == max(priorities)


# -- the task dictionary and the codec -----------------------------------------------------------
@st.composite
def definitions(draw: st.DrawFn) -> tuple[TaskTransition, float]:
    task_type = draw(st.sampled_from(MCM_TASKS.names))
    tasks = TaskManager(
        MCM_TASKS, draw(st.integers(0, 63)), utc_offset_s=draw(st.floats(-1e5, 1e5))
    )
    area = None
    if MCM_TASKS[task_type].geometry is Geometry.AREA:
        area = TaskArea(
            draw(st.floats(0, 4_092)), draw(st.floats(0, 4_092)), draw(st.floats(-720, 720))
        )
    parent = None
    if draw(st.booleans()):  # a child of a task tree: its parent travels too
        parent_type = draw(st.sampled_from(MCM_TASKS.names))
        parent_area = TaskArea(10, 10) if MCM_TASKS[parent_type].geometry is Geometry.AREA else None
        parent = tasks.create(parent_type, 0.0, 0.0, now_s=0.0, area=parent_area).task.id
    created = tasks.create(
        task_type,
        draw(st.floats(-32_768, 32_766)),
        draw(st.floats(-32_768, 32_766)),
        now_s=draw(st.floats(0, 1e9)),
        area=area,
        priority=draw(st.integers(0, 7)),
        parameter=draw(st.none() | st.integers(0, 1023)),
        parent=parent,
    )
    return created, tasks.utc_offset_s


@given(definitions(), st.floats(0, 40_000))
def test_dictionary_round_trip_through_the_codec(
    definition: tuple[TaskTransition, float], delay_s: float
) -> None:
    created, offset_s = definition
    task = created.task
    codec = CODECS["Task"]
    decoded = codec.decode(codec.encode(created.message))
    back = MCM_TASKS.from_message(decoded, now_s=task.created_s + delay_s, utc_offset_s=offset_s)
    assert (back.id, back.task_type, back.priority, back.parameter, back.parent) == (
        task.id,
        task.task_type,
        task.priority,
        task.parameter,
        task.parent,
    )
    assert back.composite is (task.task_type == "clearance")
    assert abs(back.east_m - task.east_m) <= 1.0 and abs(back.north_m - task.north_m) <= 1.0
    assert back.created_s == pytest.approx(task.created_s, abs=1e-6 * max(1.0, task.created_s))
    assert (back.area is None) == (task.area is None)
    if back.area is not None and task.area is not None:
        assert abs(back.area.width_m - task.area.width_m) <= 2.0
        assert abs(back.area.length_m - task.area.length_m) <= 2.0
        turn = (back.area.orientation_deg - task.area.orientation_deg) % 180
        assert min(turn, 180 - turn) <= 360 / 256 / 2 + 1e-9


def test_wire_names_are_the_spec_enum() -> None:
    codec = CODECS["Task"]
    message = reacquire(manager()).message
    for code, name in enumerate(TASK_TYPE_WIRE_NAMES):
        assert codec.decode(codec.encode({**message, "task_type": code}))["task_type"] == name
    assert codec.decode(codec.encode({**message, "task_type": 4}))["task_type"] == 4


def test_other_dictionaries_use_codes() -> None:
    patrol = TaskDictionary(
        "asw",
        [
            TaskType("patrol", code=5, capability_bit=4, geometry=Geometry.AREA),
            TaskType("track", code=0, capability_bit=5, geometry=Geometry.POINT),
        ],
    )
    tasks = TaskManager(patrol, 3)
    created = tasks.create("patrol", 0.0, 0.0, now_s=0, area=TaskArea(1_000, 1_000))
    assert created.message["task_type"] == 5
    decoded = CODECS["Task"].decode(CODECS["Task"].encode(created.message))
    assert patrol.from_message(decoded, now_s=0).task_type == "patrol"
    track = tasks.create("track", 0.0, 0.0, now_s=0)
    assert track.message["task_type"] == "survey"  # code 0's name in the d2caf enum
    assert patrol.from_message(track.message, now_s=0).task_type == "track"
    with pytest.raises(DecodeError, match="task type 'reacquire' is not in task dictionary 'asw'"):
        patrol.from_message(reacquire(manager()).message, now_s=0)


def test_from_message_refuses_what_the_dictionary_cannot_read() -> None:
    message = manager().create("survey", 0.0, 0.0, now_s=0, area=TaskArea(10, 10)).message
    with pytest.raises(
        DecodeError, match=re.escape("d2caf.Task 1/0: survey is an area task: it needs an area")
    ):
        MCM_TASKS.from_message({**message, "area": None}, now_s=0)
    with pytest.raises(DecodeError, match="task type 9 is not in task dictionary 'mcm'"):
        MCM_TASKS.from_message({**message, "task_type": 9}, now_s=0)
    with pytest.raises(DecodeError, match="no field 'east_m'"):
        MCM_TASKS.from_message({k: v for k, v in message.items() if k != "east_m"}, now_s=0)


@pytest.mark.parametrize(
    ("types", "text"),
    [
        (
            [TaskType("a", 0, 0, Geometry.POINT), TaskType("a", 1, 1, Geometry.POINT)],
            "defined twice",
        ),
        (
            [TaskType("a", 0, 0, Geometry.POINT), TaskType("b", 0, 1, Geometry.POINT)],
            "code 0 is already 'a'",
        ),
        ([TaskType("a", 16, 0, Geometry.POINT)], "code 16 is not in 0..15"),
        ([TaskType("a", 0, 8, Geometry.POINT)], "capability bit 8 is not in 0..7"),
        ([TaskType("a", 0, 0, Geometry.POINT, spawns=(Spawn("z"),))], "spawns unknown type 'z'"),
    ],
)
def test_a_malformed_dictionary_is_refused(types: list[TaskType], text: str) -> None:
    with pytest.raises(PluginError, match=f"task dictionary 'x', type '[ab]': {re.escape(text)}"):
        TaskDictionary("x", types)


def names(kinds: Iterable[TaskType]) -> list[str]:
    return [kind.name for kind in kinds]


def test_mcm_dictionary() -> None:
    assert [(t.name, t.code, t.capability_bit, t.geometry) for t in MCM_TASKS] == [
        ("survey", 0, 0, Geometry.AREA),
        ("reacquire", 1, 1, Geometry.POINT),
        ("identify", 2, 2, Geometry.POINT),
        ("neutralize", 3, 3, Geometry.POINT),
        ("clearance", 4, 4, Geometry.AREA),
    ]
    assert (MCM_TASKS["survey"].parameter, MCM_TASKS["survey"].parameter_unit) == (
        "lane spacing",
        "m",
    )
    assert MCM_TASKS["reacquire"].parameter == "contact id"
    assert MCM_TASKS.capability_bits(["survey", "neutralize"]) == 0b1001
    assert MCM_TASKS.can_do("identify", 0b0100) and not MCM_TASKS.can_do("identify", 0b1011)
    assert names(MCM_TASKS.follow_ups("survey", outcomes={CONTACT})) == ["reacquire"]
    assert names(MCM_TASKS.follow_ups("reacquire", outcomes={MINE_LIKE})) == ["identify"]
    assert names(MCM_TASKS.follow_ups("reacquire")) == []  # not mine-like: nothing to do
    assert names(MCM_TASKS.follow_ups("identify", outcomes={MINE})) == []  # nobody can neutralize
    assert names(
        MCM_TASKS.follow_ups("identify", outcomes={MINE}, squad_capability_bits=0b1110)
    ) == ["neutralize"]
    assert MCM_TASKS.follow_ups("neutralize", outcomes={MINE}) == []
    with pytest.raises(UsageError, match="has no type 'sweep'; known: survey, reacquire"):
        MCM_TASKS["sweep"]


def test_mcm_is_the_builtin_tasks_plugin() -> None:
    assert PluginRegistry(entry_points=False).load("tasks", "mcm") is MCM_TASKS


def test_task_list_filters() -> None:
    tasks = manager(1)
    ids = [reacquire(tasks).task.id for _ in range(4)]
    survey = tasks.create("survey", 0.0, 0.0, now_s=0, area=TaskArea(50, 50)).task.id
    tasks.claim(ids[0], now_s=1)
    tasks.claim(ids[1], now_s=1, vehicle=2)
    tasks.cancel(ids[2], now_s=1)
    assert len(tasks.tasks) == 5 and ids[0] in tasks.tasks
    assert [t.id for t in tasks.tasks] == [*ids, survey]
    assert [t.id for t in tasks.tasks.by_state(S.CLAIMED)] == ids[:2]
    assert [t.id for t in tasks.tasks.filter(vehicle=2)] == [ids[1]]
    assert [t.id for t in tasks.tasks.filter(task_type="survey")] == [survey]
    assert [t.id for t in tasks.tasks.filter(terminal=True)] == [ids[2]]
    assert [t.id for t in tasks.tasks.filter(states={S.OPEN}, task_type="reacquire")] == [ids[3]]
    assert tasks.tasks.counts()[S.CLAIMED] == 2 and tasks.tasks.counts()[S.DONE] == 0
    assert tasks.tasks.get(TaskId(9, 9)) is None


def test_the_package_face_names_every_room() -> None:
    import d2caf.tasks

    for name in d2caf.tasks.__all__:
        value = getattr(d2caf.tasks, name)
        module = getattr(value, "__module__", None)
        if isinstance(value, type):  # classes come from one room each, under d2caf.tasks
            assert module is not None and module.startswith("d2caf.tasks."), name
    rooms = {"states", "time_of_day", "model", "dictionary", "merge", "task_list", "manager"}
    assert rooms <= set(dir(d2caf.tasks))
    assert TaskManager.__module__ == "d2caf.tasks.manager"
