"""The testbed's announcements: repeats by the loss measured, answers by need."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from hypothesis import given
from hypothesis import strategies as st

from d2caf.allocation.base import AllocatorMessage
from d2caf.allocation.cbba import BUNDLE_KEY
from d2caf.allocation.lalliance import LAllianceAllocator
from d2caf.allocation.problems import mcm_problem
from d2caf.allocation.solo import SoloScheduler
from d2caf.allocation.testbed import run_testbed
from d2caf.allocation.testbed_announce import (
    COMPLETION_REPEATS,
    MISS_TARGET,
    Announcer,
    LossMeter,
    completion_repeats,
)
from d2caf.mcm_tasks import MCM_TASKS
from d2caf.tasks import TaskId, TaskManager

PERIOD_S = 60.0


def status_on(task_id: TaskId | None, sender: int = 2) -> dict[str, object]:
    current = None if task_id is None else {"task_id": task_id.to_message(), "progress_pct": 0.0}
    return {"sender": sender, "current_task": current}


def done_by(vehicle: int) -> tuple[TaskManager, TaskId]:
    operator = TaskManager(MCM_TASKS, 0)
    created = operator.create("reacquire", 100.0, 0.0, now_s=0.0)
    tasks = TaskManager(MCM_TASKS, vehicle)
    tasks.merge_task(created.message, source=0, now_s=0.0)
    task_id = created.task.id
    tasks.claim(task_id, now_s=1.0, vehicle=vehicle, remaining_s=100.0)
    tasks.start(task_id, now_s=1.0, vehicle=vehicle)
    tasks.complete(task_id, now_s=100.0, vehicle=vehicle)
    return tasks, task_id


def test_the_loss_is_measured_from_the_status_heard_of_each_teammate() -> None:
    clean, lossy = LossMeter(PERIOD_S), LossMeter(PERIOD_S)
    for period in range(40):
        now = 10.0 + period * PERIOD_S
        clean.status(2, now)
        clean.status(3, now + 5.0)
        if period % 2 == 0:
            lossy.status(2, now)
    now = 10.0 + 39 * PERIOD_S + 5.0
    assert clean.loss(now) < 0.05  # the prior (50 % over 4 periods) fades as Status come in
    assert 0.45 <= lossy.loss(now) <= 0.55
    # nothing heard yet: the prior, as much repeating as at 50 % loss
    assert LossMeter(PERIOD_S).loss(0.0) == 0.5


@given(st.floats(min_value=0.01, max_value=0.99))
def test_a_completion_is_repeated_until_every_copy_is_lost_rarely(loss: float) -> None:
    repeats = completion_repeats(loss)
    assert 0 <= repeats <= COMPLETION_REPEATS
    if repeats < COMPLETION_REPEATS:
        assert loss ** (repeats + 1) <= MISS_TARGET * (1 + 1e-9)  # enough copies...
    if repeats > 0:
        assert loss**repeats > MISS_TARGET  # ...and not one more than needed


def test_completion_repeats_at_the_usual_loss_levels() -> None:
    assert completion_repeats(0.0) == 0
    assert completion_repeats(0.25) == 3  # 4 copies in all: 0.4 % all lost
    assert completion_repeats(0.5) == 7  # 8 copies: 0.4 %
    assert completion_repeats(1.0) == COMPLETION_REPEATS


def test_a_clean_link_repeats_a_completion_less_than_a_lossy_one() -> None:
    task = TaskId(0, 7)
    counts = []
    for heard_every in (1, 2):  # every Status of the teammate heard, or one in two
        announcer = Announcer(1, PERIOD_S)
        sent = 0
        for period in range(60):
            now = period * PERIOD_S
            if period % heard_every == 0:
                announcer.heard_status(None, status_on(None), source=2, now_s=now)
            if period >= 30:  # the task was completed at 30 periods
                sent += announcer.choose([task], None, now) == task
        counts.append(sent)
    assert counts[0] < counts[1] <= COMPLETION_REPEATS
    assert counts[0] <= 1


def test_a_teammate_seen_on_a_task_this_vehicle_completed_gets_the_completion() -> None:
    tasks, task_id = done_by(1)
    announcer = Announcer(1, PERIOD_S)
    announcer.heard_status(None, status_on(task_id), source=2, now_s=200.0, tasks=tasks)
    assert announcer.choose([], None, 260.0) == task_id
    assert announcer.choose([], None, 320.0) is None  # answered; nothing else to say
    # a task another vehicle completed is not this vehicle's to answer for
    others, other_id = done_by(3)
    announcer.heard_status(None, status_on(other_id), source=2, now_s=200.0, tasks=others)
    assert announcer.choose([], None, 380.0) is None


def test_a_teammate_seen_on_the_task_this_vehicle_runs_gets_the_claim() -> None:
    task = TaskId(0, 3)
    announcer = Announcer(1, PERIOD_S)
    announcer.choose([], task, 0.0)  # the claim, once
    assert announcer.choose([], task, 60.0) is None
    announcer.heard_status(task, status_on(task), source=2, now_s=100.0)
    assert announcer.choose([], task, 120.0) == task


class Chatty(SoloScheduler):
    """The solo scheduler, saying a 34-bit message of its own after every decision."""

    message_keys = frozenset({BUNDLE_KEY})

    def hear(self, source: int, key: str, message: Mapping[str, Any], now_s: float) -> None:
        del source, key, message, now_s

    def outgoing(self, now_s: float) -> list[AllocatorMessage]:
        return [AllocatorMessage(BUNDLE_KEY, {"bids": [], "at": now_s}, 34)]


def test_an_allocators_messages_wait_for_the_status_and_ride_in_its_frame() -> None:
    vehicles, tasks = mcm_problem(70_005, vehicles=3, tasks=6)
    plain = run_testbed(vehicles, tasks, lambda v: SoloScheduler(), seed=5)
    held = run_testbed(vehicles, tasks, lambda v: Chatty(), seed=5)
    at_once = run_testbed(
        vehicles, tasks, lambda v: Chatty(), seed=5, hold_allocator_messages=False
    )
    assert held.makespan_s == plain.makespan_s == at_once.makespan_s  # the same decisions
    # at most one allocator message per announcement (the newest held), against one a step
    assert (
        0 < held.messages_sent - plain.messages_sent < at_once.messages_sent - plain.messages_sent
    )
    assert held.frames_sent == plain.frames_sent  # each in the Status frame
    assert held.link_bytes_sent - plain.link_bytes_sent <= 5 * (
        held.messages_sent - plain.messages_sent
    )
    assert at_once.frames_sent > held.frames_sent  # at once: every decision's in a frame
    assert at_once.link_bytes_sent > held.link_bytes_sent


def test_lalliance_spends_fewer_bytes_on_a_clean_link_than_on_a_lossy_one() -> None:
    vehicles, tasks = mcm_problem(70_006, vehicles=4, tasks=10)
    use = []
    for loss in (0.0, 0.5):
        result = run_testbed(vehicles, tasks, lambda v: LAllianceAllocator(), loss=loss, seed=6)
        assert result.completed == result.total
        use.append(result.message_bytes_per_vehicle_per_min)
    assert use[0] < use[1]
