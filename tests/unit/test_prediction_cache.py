"""The teammate prediction cache: what it returns is what a fresh computation returns."""

from __future__ import annotations

import dataclasses
from typing import Any

from hypothesis import given
from hypothesis import strategies as st

from d2caf.allocation import prediction_cache
from d2caf.allocation.base import Teammate, plans_estimator, teammate_predictions
from d2caf.allocation.prediction_cache import PredictionCache
from d2caf.plans import PerformanceModel, plan_task, predict_plan, predict_task
from d2caf.tasks import Task, TaskArea, TaskId, TaskState

TYPES = ("survey", "reacquire", "identify", "neutralize", "unknown-type")
MATES = (2, 3, 4)
BATTERY_WH = 1500.0

coordinate = st.floats(-2000.0, 2000.0, allow_nan=False)
event = st.one_of(
    st.tuples(st.just("move"), st.sampled_from(MATES), coordinate, coordinate),
    st.tuples(st.just("east"), st.sampled_from(MATES), coordinate),
    st.tuples(st.just("cruise"), st.sampled_from(MATES), st.sampled_from([None, 0.1, 1.2, 2.0])),
    st.tuples(st.just("model"), st.sampled_from(MATES), st.sampled_from([None, 0.8, 1.5, 2.5])),
    st.tuples(st.just("energy"), st.sampled_from(MATES), st.sampled_from([None, 0.5, 20.0, 90.0])),
    st.tuples(
        st.just("capabilities"),
        st.sampled_from(MATES),
        st.frozensets(st.sampled_from(TYPES), max_size=3),
    ),
    st.tuples(st.just("leave"), st.sampled_from(MATES)),
    st.tuples(st.just("add"), st.integers(0, 7), st.sampled_from(TYPES), coordinate, coordinate),
    st.tuples(st.just("redefine"), st.integers(0, 7), coordinate, coordinate),
    st.tuples(st.just("state"), st.integers(0, 7), st.sampled_from(list(TaskState))),
    st.tuples(st.just("pending"), st.integers(0, 7), st.booleans()),
    st.tuples(st.just("drop"), st.integers(0, 7)),
    st.tuples(st.just("nothing")),
)


def mate(vehicle_id: int) -> Teammate:
    return Teammate(
        vehicle_id=vehicle_id,
        east_m=0.0,
        north_m=0.0,
        capabilities=frozenset({"survey", "reacquire", "identify"}),
        energy_pct=80.0,
        current_task=None,
        progress_pct=0.0,
        last_heard_s=0.0,
        alive=True,
        speed_mps=1.5,
    )


def task(counter: int, task_type: str, east_m: float, north_m: float) -> Task:
    area = TaskArea(300.0, 200.0) if task_type == "survey" else None
    return Task(TaskId(1, counter), task_type, east_m, north_m, area, 3, 0.0, 150)


def apply(
    step: tuple[Any, ...],
    mates: dict[int, Teammate],
    away: dict[int, Teammate],
    tasks: dict[int, Task],
    models: dict[int, PerformanceModel],
) -> None:
    kind, *args = step
    if kind in ("move", "east", "cruise", "energy", "capabilities", "leave", "model"):
        apply_to_mate(kind, args, mates, away, models)
    elif kind == "add":
        tasks[args[0]] = task(*args)
    elif kind in ("redefine", "state", "pending", "drop") and args[0] in tasks:
        old = tasks[args[0]]
        if kind == "redefine":
            tasks[args[0]] = dataclasses.replace(old, east_m=args[1], north_m=args[2])
        elif kind == "state":
            tasks[args[0]] = dataclasses.replace(old, state=args[1])
        elif kind == "pending":
            tasks[args[0]] = dataclasses.replace(old, pending=args[1])
        else:
            del tasks[args[0]]


def apply_to_mate(
    kind: str,
    args: list[Any],
    mates: dict[int, Teammate],
    away: dict[int, Teammate],
    models: dict[int, PerformanceModel],
) -> None:
    vehicle_id = args[0]
    current = mates.pop(vehicle_id, None) or away.pop(vehicle_id, None) or mate(vehicle_id)
    if kind == "move":
        current = dataclasses.replace(current, east_m=args[1], north_m=args[2])
    elif kind == "east":
        current = dataclasses.replace(current, east_m=args[1])
    elif kind == "cruise":
        current = dataclasses.replace(current, speed_mps=args[1])
    elif kind == "energy":
        current = dataclasses.replace(current, energy_pct=args[1])
    elif kind == "capabilities":
        current = dataclasses.replace(current, capabilities=args[1])
    elif kind == "model":
        models.pop(vehicle_id, None)
        if args[1] is not None:
            models[vehicle_id] = PerformanceModel(cruise_speed_mps=args[1])
    (away if kind == "leave" else mates)[vehicle_id] = current


@given(st.lists(event, max_size=40), st.booleans())
def test_cached_predictions_equal_fresh_ones_after_any_sequence_of_changes(
    steps: list[tuple[Any, ...]], with_battery: bool
) -> None:
    cache = PredictionCache()
    mates = {vehicle_id: mate(vehicle_id) for vehicle_id in MATES}
    away: dict[int, Teammate] = {}
    tasks = {k: task(k, TYPES[k % 4], 100.0 * k, -50.0 * k) for k in range(4)}
    models: dict[int, PerformanceModel] = {}
    battery = BATTERY_WH if with_battery else None
    for step in [("nothing",), *steps]:
        apply(step, mates, away, tasks, models)
        listed = [mates[k] for k in sorted(mates)]
        given_models = models or None
        fresh = teammate_predictions(
            listed, tasks.values(), models=given_models, battery_wh=battery
        )
        cached = cache.teammate_predictions(
            listed, tasks.values(), models=given_models, battery_wh=battery
        )
        assert cached == fresh
        assert list(cached) == list(fresh)  # the same order too
        check_estimates(cache, listed, list(tasks.values()), models)


def check_estimates(
    cache: PredictionCache,
    mates: list[Teammate],
    tasks: list[Task],
    models: dict[int, PerformanceModel],
) -> None:
    """The cached estimator answers as plans_estimator, from the teammates' positions and from
    every task's (the legs of a chained plan)."""
    every_model = {m.vehicle_id: models.get(m.vehicle_id, PerformanceModel()) for m in mates}
    capabilities = {m.vehicle_id: m.capabilities for m in mates}
    cached = cache.estimator(every_model, capabilities=capabilities)
    fresh = plans_estimator(every_model, capabilities=capabilities)
    starts = [(m.east_m, m.north_m) for m in mates] + [(t.east_m, t.north_m) for t in tasks]
    for vehicle_id in [*capabilities, 99]:  # 99: a vehicle without a model
        for task_ in tasks:
            if task_.task_type == "unknown-type" or task_.pending:
                continue
            for east_m, north_m in starts:
                expected = fresh(vehicle_id, east_m, north_m, task_)
                assert cached(vehicle_id, east_m, north_m, task_) == expected


def test_nothing_is_computed_again_when_nothing_changed() -> None:
    cache = PredictionCache()
    mates = [mate(2), mate(3)]
    tasks = [task(k, "reacquire", 50.0 * k, 0.0) for k in range(5)]
    first = cache.teammate_predictions(mates, tasks)
    computed = cache.stats.misses
    assert computed == 10
    assert cache.teammate_predictions(mates, tasks) == first
    assert cache.stats.misses == computed
    # one teammate moves: its predictions, and only its, are made again
    moved = [dataclasses.replace(mates[0], east_m=400.0), mates[1]]
    again = cache.teammate_predictions(moved, tasks)
    assert cache.stats.misses == computed + 5
    assert again == teammate_predictions(moved, tasks)
    assert again[(2, tasks[0].id)] != first[(2, tasks[0].id)]


def test_a_teammate_no_longer_heard_of_is_forgotten() -> None:
    cache = PredictionCache()
    tasks = [task(0, "identify", 10.0, 10.0)]
    cache.teammate_predictions([mate(2), mate(3)], tasks)
    cache.teammate_predictions([mate(3)], tasks)
    assert cache.stats.teammates == 1
    assert cache.stats.predictions == 1


@given(
    st.sampled_from(TYPES[:4]),
    coordinate,
    coordinate,
    coordinate,
    coordinate,
    st.floats(0.2, 4.0),
    st.one_of(st.none(), st.floats(0.0, 5000.0)),
)
def test_a_task_costs_the_same_bit_for_bit_from_its_plan_worked_out_once(
    task_type: str,
    east_m: float,
    north_m: float,
    start_east_m: float,
    start_north_m: float,
    cruise_mps: float,
    energy_left_wh: float | None,
) -> None:
    one = task(0, task_type, east_m, north_m)
    model = PerformanceModel(cruise_speed_mps=cruise_mps)
    start = (start_east_m, start_north_m)
    for _ in range(2):  # the second time from the cached plan
        expected = predict_plan(start, plan_task(one), model, energy_left_wh=energy_left_wh)
        assert predict_task(one, start, model, energy_left_wh=energy_left_wh) == expected


def test_the_plan_handed_out_is_a_copy() -> None:
    one = task(0, "reacquire", 10.0, 20.0)
    plan = plan_task(one)
    plan.clear()
    assert len(plan_task(one)) == 6


def test_estimates_stay_right_when_the_tables_start_afresh(monkeypatch: Any) -> None:
    # a long mission numbers more task definitions than a table keeps: the numbers and the
    # tables start afresh together, and the answers stay those of a fresh estimator
    monkeypatch.setattr(prediction_cache, "ESTIMATES_PER_VEHICLE", 3)
    cache = PredictionCache()
    models = {2: PerformanceModel(cruise_speed_mps=1.2)}
    capabilities = {2: frozenset({"reacquire", "identify"})}
    fresh = plans_estimator(models, capabilities=capabilities)
    for round_ in range(4):
        estimate = cache.estimator(models, capabilities=capabilities)
        for k in range(6):
            # the same ids, moved every round: new definitions under the same id
            one = task(k, "reacquire", 30.0 * k + round_, 10.0 * round_)
            for start in ((0.0, 0.0), (one.east_m, one.north_m), (5.0, -7.0)):
                assert estimate(2, *start, one) == fresh(2, *start, one)
