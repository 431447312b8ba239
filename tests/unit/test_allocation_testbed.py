"""Allocators in the multi-agent testbed: real TaskManagers and messages over a lossy link."""

from __future__ import annotations

import random
from collections.abc import Callable, Mapping, Sequence

import pytest

from d2caf.allocation.auction import AuctionAllocator, auction_allocator
from d2caf.allocation.base import Allocator
from d2caf.allocation.lalliance import LAllianceAllocator
from d2caf.allocation.oracle import OracleAllocator, solve_makespan
from d2caf.allocation.solo import SoloScheduler
from d2caf.allocation.testbed import SimTask, SimVehicle, oracle_instance, run_testbed
from d2caf.errors import ConfigError
from d2caf.tasks import TaskId

BOTH = frozenset({"reacquire", "identify"})


def scenario(seed: int) -> tuple[list[SimVehicle], list[SimTask]]:
    """4 heterogeneous vehicles (one reacquires only), 10 point tasks in 1.5 km x 1.5 km."""
    rng = random.Random(seed)
    kinds = [BOTH, BOTH, frozenset({"reacquire"}), BOTH]
    vehicles = [
        SimVehicle(
            i + 1, rng.uniform(0, 1500), rng.uniform(0, 1500), rng.choice([1.0, 1.5, 2.0]), kinds[i]
        )
        for i in range(4)
    ]
    tasks = [
        SimTask(rng.choice(["reacquire", "identify"]), rng.uniform(0, 1500), rng.uniform(0, 1500))
        for _ in range(10)
    ]
    return vehicles, tasks


def follower(routes: Mapping[int, Sequence[TaskId]]) -> Callable[[SimVehicle], Allocator]:
    return lambda vehicle: OracleAllocator(routes)


@pytest.mark.parametrize("loss", [0.0, 0.5])
def test_lalliance_does_every_task_with_little_duplicate_effort(loss: float) -> None:
    vehicles, tasks = scenario(3)
    result = run_testbed(vehicles, tasks, lambda v: LAllianceAllocator(), loss=loss, seed=3)
    assert result.completed == result.total == 10
    assert result.makespan_s is not None
    assert result.duplicate_fraction < 0.05
    if loss:
        assert result.deliveries_lost > 0


def test_lalliance_is_near_the_oracle_on_a_clean_link() -> None:
    gaps = []
    for seed in (1, 8):
        vehicles, tasks = scenario(seed)
        plan = solve_makespan(*oracle_instance(vehicles, tasks))
        result = run_testbed(vehicles, tasks, lambda v: LAllianceAllocator(), seed=seed)
        assert result.makespan_s is not None
        gaps.append(result.makespan_s / plan.makespan_s - 1.0)
        # the oracle's plan, executed in the same testbed, meets its makespan within steps
        followed = run_testbed(vehicles, tasks, follower(plan.routes), seed=seed)
        assert followed.makespan_s is not None
        assert followed.makespan_s == pytest.approx(plan.makespan_s, abs=5.0 * 11)
        assert followed.duplicate_effort_s == 0.0
    assert max(gaps) < 0.15


def test_a_blackout_falls_back_to_solo_and_loses_no_task() -> None:
    vehicles, tasks = scenario(5)
    result = run_testbed(
        vehicles, tasks, lambda v: LAllianceAllocator(), seed=5, blackout=(200.0, 800.0)
    )
    assert result.completed == result.total
    assert all(a.trace.events() for a in result.allocators.values())
    fell_back = [
        vid
        for vid, allocator in result.allocators.items()
        if any(e.kind == "solo" and e.time_s > 200.0 for e in allocator.trace.events())
    ]
    assert sorted(fell_back) == [1, 2, 3, 4]


def test_auction_and_solo_complete_too() -> None:
    vehicles, tasks = scenario(4)
    for factory in (lambda v: AuctionAllocator(), lambda v: SoloScheduler()):
        result = run_testbed(vehicles, tasks, factory, loss=0.25, seed=4)
        assert result.completed == result.total
    with pytest.raises(ConfigError, match=r"allocator\.alive_periods: must be > 0"):
        auction_allocator({"alive_periods": -1})


def test_learned_task_times_come_from_observed_outcomes() -> None:
    vehicles, tasks = scenario(6)
    result = run_testbed(vehicles, tasks, lambda v: LAllianceAllocator(), seed=6, work_noise=0.2)
    assert result.completed == result.total
    allocator = result.allocators[1]
    assert isinstance(allocator, LAllianceAllocator)
    learned = {key for key in allocator._durations}  # own and teammates' outcomes
    assert any(vehicle != 1 for vehicle, _ in learned)
