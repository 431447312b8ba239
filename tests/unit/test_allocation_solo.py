"""The solo scheduler, the shared helpers (prepare, teammates_from) and the trace."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import pytest

from d2caf.adapter import Prediction, TaskPhase, TaskProgress
from d2caf.allocation.base import (
    AllocationView,
    Decision,
    DecisionKind,
    Teammate,
    prepare,
    teammate_predictions,
    teammates_from,
)
from d2caf.allocation.solo import SoloScheduler, solo_allocator
from d2caf.allocation.trace import MotivationRecord, MotivationTrace
from d2caf.collaborators import CollaboratorManager
from d2caf.errors import ConfigError, UsageError
from d2caf.mcm_tasks import MCM_TASKS
from d2caf.tasks import Task, TaskId, TaskManager, TaskState

CAN = frozenset({"reacquire", "identify"})


def manager_with(vehicle: int, *points: tuple[float, float, int]) -> TaskManager:
    operator = TaskManager(MCM_TASKS, 0)
    tasks = TaskManager(MCM_TASKS, vehicle)
    for east, north, priority in points:
        created = operator.create("identify", east, north, now_s=0.0, priority=priority)
        tasks.merge_task(created.message, source=0, now_s=0.0)
    return tasks


def teammate(vehicle_id: int, *, alive: bool, on: TaskId | None = None) -> Teammate:
    return Teammate(vehicle_id, 0.0, 0.0, CAN, 80.0, on, 0.0, 0.0, alive)


def solo_view(
    tasks: list[Task], durations: list[float], mates: Sequence[Teammate] = (), **kw: object
) -> AllocationView:
    return AllocationView(
        now_s=10.0,
        vehicle_id=1,
        tasks=tasks,
        own_predictions={t.id: Prediction(True, d) for t, d in zip(tasks, durations, strict=True)},
        own_progress=kw.get("progress", TaskProgress()),  # type: ignore[arg-type]
        teammates=list(mates),
        teammate_predictions={},
        announcement_period_s=60.0,
        capabilities=CAN,
    )


def test_solo_takes_priority_then_the_shortest() -> None:
    tasks = list(manager_with(1, (0, 0, 0), (10, 0, 0), (20, 0, 3), (30, 0, 3)).tasks)
    decisions = SoloScheduler().decide(solo_view(tasks, [50.0, 10.0, 900.0, 800.0]))
    assert [d.kind for d in decisions] == [DecisionKind.START]
    assert decisions[0].task_id == tasks[3].id  # priority 3, the shorter of the two
    low = SoloScheduler().decide(solo_view(tasks[:2], [50.0, 10.0]))
    assert low[0].task_id == tasks[1].id


def test_solo_leaves_live_teammates_tasks_and_takes_dead_ones_last() -> None:
    manager = manager_with(1, (0, 0, 0), (10, 0, 0), (20, 0, 0))
    ids = manager.tasks.ids()
    for task_id, holder in ((ids[0], 2), (ids[1], 3)):
        manager.merge_update(
            {
                "task_id": task_id.to_message(),
                "state": "active",
                "vehicle": holder,
                "progress_pct": 0.0,
                "remaining_s": None,
                "epoch": 0,
            },
            source=holder,
            now_s=1.0,
        )
    tasks = list(manager.tasks)
    mates = [teammate(2, alive=True, on=ids[0]), teammate(3, alive=False)]
    scheduler = SoloScheduler()
    first = scheduler.decide(solo_view(tasks, [1.0, 2.0, 500.0], mates))
    assert first[0].task_id == ids[2]  # open first, even if longer
    # only the dead teammate's task is left: taken over; the live one's never
    second = scheduler.decide(solo_view(tasks[:2], [1.0, 2.0], mates))
    assert second[0].task_id == ids[1]
    assert scheduler.decide(solo_view(tasks[:1], [1.0], mates)) == []


def test_solo_keeps_its_task_and_yields_a_lost_claim() -> None:
    manager = manager_with(1, (0, 0, 0))
    (task_id,) = manager.tasks.ids()
    manager.claim(task_id, now_s=0.0)
    mine = manager.start(task_id, now_s=0.0).task
    running = TaskProgress(task_id, TaskPhase.RUNNING, started_s=0.0)
    keep = SoloScheduler().decide(solo_view([mine], [5.0], progress=running))
    assert keep[0].kind is DecisionKind.KEEP
    # vehicle 2 took it over in the next epoch: vehicle 1 has lost it
    manager.merge_update(
        {
            "task_id": task_id.to_message(),
            "state": "claimed",
            "vehicle": 2,
            "progress_pct": 0.0,
            "remaining_s": None,
            "epoch": 1,
        },
        source=2,
        now_s=5.0,
    )
    lost = SoloScheduler().decide(solo_view([manager.tasks[task_id]], [5.0], progress=running))
    assert lost[0].kind is DecisionKind.YIELD
    assert "vehicle 2" in lost[0].reason


def test_prepare_takes_over_in_the_next_epoch_and_the_holder_learns_it() -> None:
    holder = manager_with(2, (0, 0, 0))
    taker = manager_with(1, (0, 0, 0))
    (task_id,) = holder.tasks.ids()
    for transition in (holder.claim(task_id, now_s=0.0), holder.start(task_id, now_s=1.0)):
        taker.merge_update(transition.message, source=2, now_s=2.0)
    start = Decision(DecisionKind.START, task_id, "takeover")
    transitions = prepare(start, taker, vehicle_id=1, now_s=10.0)
    assert [t.message["state"] for t in transitions] == ["abandoned", "reopened"]
    transitions.append(taker.claim(task_id, now_s=10.0, vehicle=1))
    for transition in transitions:
        holder.merge_update(transition.message, source=1, now_s=11.0)
    # a late progress report of the old attempt does not undo it
    late = {
        "task_id": task_id.to_message(),
        "state": "active",
        "vehicle": 2,
        "progress_pct": 40.0,
        "remaining_s": None,
        "epoch": 0,
    }
    taker.merge_update(late, source=2, now_s=12.0)
    for manager in (holder, taker):
        task = manager.tasks[task_id]
        assert (task.state, task.vehicle, task.epoch) == (TaskState.CLAIMED, 1, 1)
    # yield: abandon only what this vehicle still holds
    assert prepare(Decision(DecisionKind.YIELD, task_id, "x"), holder, vehicle_id=2, now_s=12) == []
    assert prepare(Decision(DecisionKind.KEEP, task_id, "x"), taker, vehicle_id=1, now_s=12) == []
    mine = prepare(Decision(DecisionKind.GIVE_UP, task_id, "x"), taker, vehicle_id=1, now_s=12)
    assert [t.message["state"] for t in mine] == ["abandoned"]
    with pytest.raises(UsageError):
        prepare(Decision(DecisionKind.START, TaskId(9, 9), "x"), taker, vehicle_id=1, now_s=12)


def test_teammates_from_collaborators_and_their_predictions() -> None:
    collaborators = CollaboratorManager(1, stale_after_s=100.0, lost_after_s=300.0)
    collaborators.heard(
        2,
        "d2caf.Status",
        {
            "sender": 2,
            "east_m": 100.0,
            "north_m": 0.0,
            "speed_mps": 2.0,
            "energy_pct": 70,
            "current_task": {"task_id": {"creator": 0, "sequence": 4}, "progress_pct": 20.0},
            "capability_bits": MCM_TASKS.capability_bits(["identify"]),
        },
        50.0,
    )
    collaborators.heard(3, "d2caf.TaskUpdate", {"task_id": {"creator": 0, "sequence": 1}}, 60.0)
    mates = teammates_from(collaborators.collaborators(), MCM_TASKS, 200.0, alive_within_s=120.0)
    assert [m.vehicle_id for m in mates] == [2]  # 3 has no position yet
    (mate,) = mates
    assert mate.current_task == TaskId(0, 4) and mate.progress_pct == 20.0
    assert mate.capabilities == frozenset({"identify"})
    assert mate.status_s == 50.0 and not mate.alive  # 150 s > 120 s
    tasks = list(manager_with(1, (300, 0, 0)).tasks)
    predictions = teammate_predictions(mates, tasks)
    prediction = predictions[(2, tasks[0].id)]
    assert prediction.feasible
    assert prediction.duration_s == pytest.approx(200.0 / 2.0 + 300.0)  # transit + identify hold


@pytest.mark.parametrize(
    "current_task",
    [
        {"task_id": {"creator": "x", "sequence": 4}},
        {"task_id": {"creator": 0}},
        {"task_id": {"creator": 0, "sequence": float("inf")}},
        {"progress_pct": 5.0},
    ],
)
def test_a_status_with_a_malformed_current_task_leaves_the_teammate_without_one(
    current_task: dict[str, Any],
) -> None:
    # A malformed task id raises DecodeError in TaskId.from_message: it must not stop allocation.
    collaborators = CollaboratorManager(1, stale_after_s=100.0, lost_after_s=300.0)
    status = {"sender": 2, "east_m": 100.0, "north_m": 0.0, "current_task": current_task}
    collaborators.heard(2, "d2caf.Status", status, 50.0)
    (mate,) = teammates_from(collaborators.collaborators(), MCM_TASKS, 60.0, alive_within_s=120.0)
    assert mate.vehicle_id == 2 and mate.current_task is None


def test_trace_explains_one_task_and_stays_bounded() -> None:
    trace = MotivationTrace(max_records=3)
    task_id = TaskId(0, 7)
    for step in range(10):
        trace.record(
            MotivationRecord(
                float(step),
                task_id,
                0.1 * step,
                0.1,
                "fast",
                {"sensory_feedback": 1, "impatience_reset": 1},
                "best",
            )
        )
    trace.event(9.0, task_id, "start", "m=1.000 >= θ=1 (fast: best, delay 6 s)")
    trace.event(20.0, task_id, "yield", "lost the claim to vehicle 2")
    assert len(trace.records(task_id)) == 3
    text = trace.explain(task_id)
    assert "task 0/7" in text and "start" in text and "lost the claim to vehicle 2" in text
    assert "fast" in text and "sense" in text
    assert "t=      9.0s" in text and "t=      6.0s" not in text  # the old samples are gone
    assert trace.explain(TaskId(0, 8)) == "task 0/8: nothing recorded"
    # an unchanged steady state is not recorded again
    steady = MotivationTrace()
    for step in range(5):
        steady.record(MotivationRecord(float(step), task_id, 1.0, 0.0, "-", {}, ""))
    assert len(steady.records(task_id)) == 1


def test_solo_plugin_params() -> None:
    assert isinstance(solo_allocator({}), SoloScheduler)
    with pytest.raises(ConfigError, match=r"allocator\.speed: unknown parameter"):
        solo_allocator({"speed": 1})
    with pytest.raises(
        ConfigError, match=r"allocator\.trace_records: expected a whole number >= 1, got 0"
    ):
        solo_allocator({"trace_records": 0})
