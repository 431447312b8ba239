"""L-ALLIANCE factor by factor, with hand-built views (no simulator)."""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Sequence
from typing import Any

import pytest

from d2caf.adapter import Prediction, TaskPhase, TaskProgress
from d2caf.allocation.base import AllocationView, DecisionKind, Teammate
from d2caf.allocation.lalliance import LAllianceAllocator, LAllianceParams, lalliance_allocator
from d2caf.errors import ConfigError
from d2caf.mcm_tasks import MCM_TASKS
from d2caf.plugins import registry
from d2caf.tasks import Task, TaskManager

CAN = frozenset({"reacquire", "identify"})


def make_tasks(*points: tuple[float, float]) -> list[Task]:
    operator = TaskManager(MCM_TASKS, 0)
    return [operator.create("identify", e, n, now_s=0.0).task for e, n in points]


def mate(
    vehicle_id: int = 2,
    *,
    heard_s: float,
    on: Task | None = None,
    east_m: float = 5000.0,
    status_s: float | None = None,
) -> Teammate:
    """A teammate last heard at ``heard_s``; its last Status (``status_s``, default the same
    time) said it was on ``on``."""
    return Teammate(
        vehicle_id=vehicle_id,
        east_m=east_m,
        north_m=0.0,
        capabilities=CAN,
        energy_pct=90.0,
        current_task=None if on is None else on.id,
        progress_pct=0.0,
        last_heard_s=heard_s,
        alive=True,
        speed_mps=1.5,
        status_s=heard_s if status_s is None else status_s,
    )


def view(
    now_s: float,
    tasks: Sequence[Task],
    own: dict[int, float],
    teammates: Sequence[Teammate] = (),
    mate_s: dict[tuple[int, int], float] | None = None,
    *,
    period_s: float = 60.0,
    running: Task | None = None,
    started_s: float | None = None,
) -> AllocationView:
    progress = TaskProgress()
    if running is not None:
        progress = TaskProgress(running.id, TaskPhase.RUNNING, started_s=started_s)
    return AllocationView(
        now_s=now_s,
        vehicle_id=1,
        tasks=list(tasks),
        own_predictions={tasks[i].id: Prediction(True, d) for i, d in own.items()},
        own_progress=progress,
        teammates=list(teammates),
        teammate_predictions={
            (k, tasks[i].id): Prediction(True, d) for (k, i), d in (mate_s or {}).items()
        },
        announcement_period_s=period_s,
        capabilities=CAN,
    )


def parker(**kw: Any) -> LAllianceAllocator:
    # Parker's rule (no lookahead), no warm-up, so each factor is seen alone
    return LAllianceAllocator(LAllianceParams(lookahead=False, warmup_periods=0.0, **kw))


def last_rate(allocator: LAllianceAllocator, task: Task) -> tuple[float, str]:
    record = allocator.trace.records(task.id)[-1]
    return record.impatience_per_s, record.mode


def test_slow_impatience_while_a_teammate_is_heard_on_the_task_fast_otherwise() -> None:
    (task,) = make_tasks((100.0, 0.0))
    allocator = parker()
    # teammate 2 is on the task: rate theta / task_time_i(2, j) = 1 / (1000 * 1.25)
    working = mate(heard_s=0.0, on=task)
    allocator.decide(view(0.0, [task], {0: 400.0}, [working], {(2, 0): 1000.0}))
    rate, mode = last_rate(allocator, task)
    assert mode == "slow(k=2)"
    assert rate == pytest.approx(1.0 / 1250.0)
    # not heard on it for longer than tau = 5 P = 300 s: fast again
    silent = mate(heard_s=0.0, on=task)
    allocator.decide(view(301.0, [task], {0: 400.0}, [silent], {(2, 0): 1000.0}))
    assert last_rate(allocator, task)[1] == "fast"


def test_slow_impatience_ends_after_phi() -> None:
    (task,) = make_tasks((100.0, 0.0))
    allocator = parker()
    for now in (0.0, 600.0, 1200.0):
        allocator.decide(
            view(now, [task], {0: 400.0}, [mate(heard_s=now, on=task)], {(2, 0): 800.0})
        )
    # phi = 800 * 1.25 = 1000 s: at 1200 s on it, teammate 2 no longer slows the impatience
    assert last_rate(allocator, task)[1] == "fast"


def first_start(
    allocator: LAllianceAllocator, make: Callable[[float], AllocationView], until_s: int
) -> float | None:
    for step in range(until_s):
        decisions = allocator.decide(make(float(step)))
        if decisions and decisions[0].kind is DecisionKind.START:
            return float(step)
    return None


def test_threshold_crossing_time_is_theta_over_rate() -> None:
    (task,) = make_tasks((100.0, 0.0))
    theta = 2.0
    # slow: teammate 2 heard on it all along; phi = 2000 s * 1.25: m = theta at 2500 s
    slow = parker(theta=theta)
    started = first_start(
        slow,
        lambda now: view(now, [task], {0: 400.0}, [mate(heard_s=now, on=task)], {(2, 0): 2000.0}),
        4000,
    )
    assert started is not None and abs(started - 2500.0) <= 2.0
    # fast: nobody on it; a lone task it does best crosses after its fast delay
    fast = parker(theta=theta)
    started = first_start(
        fast,
        lambda now: view(now, [task], {0: 400.0}, [mate(heard_s=now)], {(2, 0): 2000.0}),
        4000,
    )
    fast_rate, mode = last_rate(fast, task)  # the sample that crossed
    assert mode == "fast"
    assert started is not None and abs(started - theta / fast_rate) <= 1.0
    p = fast.params
    lo, hi = p.min_delay_periods * 60.0, p.max_delay_periods * 60.0
    assert theta / fast_rate == pytest.approx(lo + ((lo + hi) / 2 - lo) * 0.5)


def test_impatience_reset_when_a_teammate_is_first_heard_starting_the_task() -> None:
    (task,) = make_tasks((100.0, 0.0))
    allocator = parker(max_delay_periods=100.0, min_delay_periods=50.0)
    allocator.decide(view(0.0, [task], {0: 400.0}, [mate(heard_s=0.0)], {(2, 0): 5000.0}))
    allocator.decide(view(100.0, [task], {0: 400.0}, [mate(heard_s=100.0)], {(2, 0): 5000.0}))
    assert allocator.motivation[task.id] > 0
    allocator.decide(
        view(101.0, [task], {0: 400.0}, [mate(heard_s=101.0, on=task)], {(2, 0): 5000.0})
    )
    assert allocator.motivation[task.id] == pytest.approx(0.0, abs=1e-9)
    kinds = [e.kind for e in allocator.trace.events(task.id)]
    assert "reset" in kinds
    assert "vehicle 2 heard starting it" in allocator.trace.explain(task.id)


def test_acquiescence_yields_after_psi_when_a_teammate_is_on_it() -> None:
    (task,) = make_tasks((100.0, 0.0))
    held = TaskManager(MCM_TASKS, 1)
    held.merge_task(MCM_TASKS.to_message(task), source=0, now_s=0.0)
    held.claim(task.id, now_s=0.0)
    mine = held.start(task.id, now_s=0.0).task
    allocator = parker()
    on_it = mate(heard_s=0.0, on=task)
    # psi = task_time_i(i, j) = 400 * 1.25 = 500 s
    keep = allocator.decide(view(0.0, [mine], {0: 400.0}, [on_it], running=mine, started_s=0.0))
    assert keep[0].kind is DecisionKind.KEEP
    early = allocator.decide(
        view(400.0, [mine], {0: 0.0}, [mate(heard_s=400.0, on=task)], running=mine, started_s=0.0)
    )
    assert early[0].kind is DecisionKind.KEEP
    late = allocator.decide(
        view(510.0, [mine], {0: 0.0}, [mate(heard_s=500.0, on=task)], running=mine, started_s=0.0)
    )
    assert late[0].kind is DecisionKind.YIELD
    assert "ψ=500 s" in late[0].reason


def test_acquiescence_gives_up_after_lambda_alone() -> None:
    (task,) = make_tasks((100.0, 0.0))
    held = TaskManager(MCM_TASKS, 1)
    held.merge_task(MCM_TASKS.to_message(task), source=0, now_s=0.0)
    held.claim(task.id, now_s=0.0)
    mine = held.start(task.id, now_s=0.0).task
    allocator = parker(lambda_factor=2.0)
    other = mate(heard_s=0.0)  # heard, idle: not on the task
    allocator.decide(view(0.0, [mine], {0: 400.0}, [other], running=mine, started_s=0.0))
    still = allocator.decide(
        view(990.0, [mine], {0: 0.0}, [mate(heard_s=990.0)], running=mine, started_s=0.0)
    )
    assert still[0].kind is DecisionKind.KEEP  # past psi, but nobody else on it
    gone = allocator.decide(
        view(1001.0, [mine], {0: 0.0}, [mate(heard_s=1000.0)], running=mine, started_s=0.0)
    )
    assert gone[0].kind is DecisionKind.GIVE_UP
    assert "λ=1000 s" in gone[0].reason


def test_learning_is_mean_plus_std_of_the_last_mu() -> None:
    (task,) = make_tasks((100.0, 0.0))
    allocator = parker(mu=3)
    for duration in (100.0, 900.0, 200.0, 300.0, 400.0):
        allocator.observe_outcome(2, "identify", duration)
    last = [200.0, 300.0, 400.0]
    expected = statistics.fmean(last) + statistics.pstdev(last)
    assert allocator.task_time(2, task, 50.0) == pytest.approx(expected)
    # with the predictions known, the ratios are learned and the task's geometry kept
    for duration in (110.0, 120.0):
        allocator.observe_outcome(3, "identify", duration, predicted_s=100.0)
    ratio = statistics.fmean([1.1, 1.2]) + statistics.pstdev([1.1, 1.2])
    assert allocator.task_time(3, task, 1000.0) == pytest.approx(1000.0 * ratio)
    # no history: the prediction with the margin
    assert allocator.task_time(4, task, 100.0) == pytest.approx(125.0)


def test_fast_rates_longest_first_when_best_shortest_first_otherwise() -> None:
    tasks = make_tasks((100.0, 0.0), (200.0, 0.0), (300.0, 0.0), (400.0, 0.0))
    allocator = parker(min_delay_periods=1.0, max_delay_periods=5.0)
    # vehicle 1 is best at tasks 0 and 1 (teammate far); teammate much better at 2 and 3
    own = {0: 300.0, 1: 600.0, 2: 900.0, 3: 1200.0}
    mates = {(2, 0): 5000.0, (2, 1): 5000.0, (2, 2): 100.0, (2, 3): 200.0}
    allocator.decide(view(0.0, tasks, own, [mate(heard_s=0.0)], mates))
    allocator.decide(view(1.0, tasks, own, [mate(heard_s=1.0)], mates))
    rates = [last_rate(allocator, t)[0] for t in tasks]
    assert rates[1] > rates[0]  # best: the longer first
    assert rates[0] >= rates[2] > rates[3]  # not best: slower, the shorter first
    assert rates[1] == pytest.approx(1.0 / 60.0)  # the longest best task: min_delay
    assert rates[3] == pytest.approx(1.0 / 300.0)  # the longest other task: max_delay


def test_windows_scale_with_the_announcement_period() -> None:
    (task,) = make_tasks((100.0, 0.0))
    modes = []
    for period in (60.0, 120.0):
        allocator = parker()
        allocator.decide(
            view(
                0.0,
                [task],
                {0: 400.0},
                [mate(heard_s=0.0, on=task)],
                {(2, 0): 10_000.0},
                period_s=period,
            )
        )
        # not heard at all since its Status on the task 330 s ago (still live: within 6 P)
        allocator.decide(
            view(
                330.0,
                [task],
                {0: 400.0},
                [mate(heard_s=0.0, on=task)],
                {(2, 0): 10_000.0},
                period_s=period,
            )
        )
        modes.append(last_rate(allocator, task)[1])
    # heard on it 330 s ago: beyond tau = 5 x 60 s, within 5 x 120 s
    assert modes == ["fast", "slow(k=2)"]


def test_anything_heard_of_a_teammate_since_its_status_on_a_task_is_hearing_it_on_it() -> None:
    (task,) = make_tasks((100.0, 0.0))
    allocator = parker()
    allocator.decide(
        view(0.0, [task], {0: 400.0}, [mate(heard_s=0.0, on=task)], {(2, 0): 10_000.0})
    )
    # its Status on the task is 400 s old (beyond tau), but it was heard since (a repeated
    # claim, a Status of it lost): nothing says it let go, so it is still on it
    allocator.decide(
        view(
            400.0,
            [task],
            {0: 400.0},
            [mate(heard_s=400.0, on=task, status_s=0.0)],
            {(2, 0): 10_000.0},
        )
    )
    assert last_rate(allocator, task)[1] == "slow(k=2)"


def test_a_task_let_go_after_the_teammates_status_is_not_one_it_is_on() -> None:
    (task,) = make_tasks((100.0, 0.0))
    theirs = TaskManager(MCM_TASKS, 2)
    theirs.merge_task(MCM_TASKS.to_message(task), source=0, now_s=0.0)
    theirs.claim(task.id, now_s=10.0)
    theirs.start(task.id, now_s=10.0)
    abandoned = theirs.abandon(task.id, now_s=70.0).task  # after its Status of 60 s
    allocator = parker()
    allocator.decide(
        view(75.0, [abandoned], {0: 400.0}, [mate(heard_s=72.0, on=task, status_s=60.0)])
    )
    assert last_rate(allocator, abandoned)[1] == "fast"


def test_alone_it_degenerates_to_solo_and_rejoins() -> None:
    near, far = make_tasks((100.0, 0.0), (900.0, 0.0))
    allocator = LAllianceAllocator()
    # nobody heard yet at the start: the first task at once, the one solo would take
    first = allocator.decide(view(0.0, [near, far], {0: 100.0, 1: 900.0}))
    assert [(d.kind, d.task_id) for d in first] == [(DecisionKind.START, near.id)]
    assert "solo" in first[0].reason and not allocator.solo_mode
    # still nobody heard: solo once the alone window (6 P) has passed
    solo = allocator.decide(view(361.0, [near, far], {0: 100.0, 1: 900.0}))
    assert solo[0].kind is DecisionKind.START and solo[0].task_id == near.id
    assert allocator.solo_mode
    assert "solo" in solo[0].reason
    # a teammate is heard: back to L-ALLIANCE (no immediate start: impatience must build)
    back = allocator.decide(
        view(370.0, [near, far], {0: 100.0, 1: 900.0}, [mate(heard_s=370.0)], {(2, 0): 50.0})
    )
    assert not allocator.solo_mode
    assert back == []
    assert "squad" in [e.kind for e in allocator.trace.events(near.id)]


def test_lost_claim_is_yielded() -> None:
    (task,) = make_tasks((100.0, 0.0))
    theirs = TaskManager(MCM_TASKS, 2)
    theirs.merge_task(MCM_TASKS.to_message(task), source=0, now_s=0.0)
    claimed = theirs.claim(task.id, now_s=0.0).task  # held by 2, but vehicle 1 runs it
    decisions = parker().decide(
        view(5.0, [claimed], {0: 100.0}, [mate(heard_s=5.0)], running=claimed, started_s=0.0)
    )
    assert decisions[0].kind is DecisionKind.YIELD
    assert "vehicle 2" in decisions[0].reason


def test_plugin_validates_params() -> None:
    factory = registry.load("allocators", "lalliance")
    built = factory({"theta": 2.0, "tau_periods": 3})
    assert isinstance(built, LAllianceAllocator)
    assert built.params.theta == 2.0
    with pytest.raises(ConfigError, match=r"allocator\.theta: expected a finite number > 0, got 0"):
        lalliance_allocator({"theta": 0})
    with pytest.raises(ConfigError, match=r"allocator\.bogus: unknown parameter"):
        lalliance_allocator({"bogus": 1})
    with pytest.raises(ConfigError, match=r"allocator\.mu: expected a whole number >= 1, got 2\.5"):
        lalliance_allocator({"mu": 2.5})
    with pytest.raises(ConfigError, match="max_delay_periods"):
        lalliance_allocator({"min_delay_periods": 4, "max_delay_periods": 3})
    assert math.isinf(LAllianceAllocator().task_time(2, make_tasks((0.0, 0.0))[0], None))


def test_planned_due_times_hold_until_the_squad_changes() -> None:
    from d2caf.allocation.lalliance_plan import PlannedDue
    from d2caf.tasks import TaskId

    j, k = TaskId(1, 0), TaskId(1, 1)
    due = PlannedDue()
    assert due.squad(frozenset({2, 3})) is None  # nothing planned yet: nothing dropped
    delays = {j: 10.0, k: 20.0}
    first = due.expected(100.0, {j: 300.0, k: 50.0}, delays, {j: False, k: True}, 90.0)
    assert first == {j: 300.0} and delays == {j: 90.0, k: 20.0}  # k is mine: not waited on
    # anchored: a later plan that says later does not move it (no waiting on each other)
    assert due.expected(200.0, {j: 500.0}, {j: 10.0}, {j: False}, 90.0) == {j: 200.0}
    assert due.squad(frozenset({2, 3})) is None
    reason = due.squad(frozenset({2}))  # vehicle 3 gone: planned afresh
    assert reason is not None and "gone: 3" in reason
    assert due.expected(200.0, {j: 500.0}, {j: 10.0}, {j: False}, 90.0) == {j: 500.0}
    reason = due.squad(frozenset({2, 3}))  # and back
    assert reason is not None and "back: 3" in reason and not due.due
    due.expected(200.0, {j: 500.0}, {j: 10.0}, {j: False}, 90.0)
    due.drop([j])
    assert not due.due
