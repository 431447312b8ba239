"""Allocators in the multi-agent testbed: real TaskManagers and messages over a lossy link."""

from __future__ import annotations

import random
import statistics
from collections.abc import Callable, Mapping, Sequence

import pytest
from hypothesis import Phase, example, given, settings
from hypothesis import strategies as st

from d2caf.allocation.auction import AuctionAllocator, auction_allocator
from d2caf.allocation.base import Allocator
from d2caf.allocation.lalliance import LAllianceAllocator
from d2caf.allocation.oracle import OracleAllocator, solve_makespan
from d2caf.allocation.problems import mcm_problem
from d2caf.allocation.solo import SoloScheduler
from d2caf.allocation.testbed import (
    MESSAGE_BITS,
    SimTask,
    SimVehicle,
    oracle_instance,
    run_testbed,
    small_instance,
)
from d2caf.errors import ConfigError, UsageError
from d2caf.link.frames import FrameConfig
from d2caf.tasks import TaskId
from d2caf_codecs.sets import d2caf_message_set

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
    with pytest.raises(
        ConfigError, match=r"allocator\.alive_periods: expected a finite number > 0, got -1"
    ):
        auction_allocator({"alive_periods": -1})


def test_learned_task_times_come_from_observed_outcomes() -> None:
    vehicles, tasks = scenario(6)
    result = run_testbed(vehicles, tasks, lambda v: LAllianceAllocator(), seed=6, work_noise=0.2)
    assert result.completed == result.total
    allocator = result.allocators[1]
    assert isinstance(allocator, LAllianceAllocator)
    learned = {key for key in allocator._durations}  # own and teammates' outcomes
    assert any(vehicle != 1 for vehicle, _ in learned)


def test_small_instance_is_the_seeded_scenario_of_these_tests() -> None:
    for seed in (1, 9):
        assert small_instance(seed) == scenario(seed)
    assert small_instance(2) != small_instance(3)
    fleet, points = small_instance(1, vehicles=8, tasks=3)
    assert [v.capabilities for v in fleet].count(frozenset({"reacquire"})) == 2
    assert len(points) == 3
    with pytest.raises(UsageError, match=r"1\.\.63 vehicles"):
        small_instance(1, vehicles=0)


def test_message_bits_are_the_shipped_specs_largest_sizes() -> None:
    messages = {m.key: m.max_bits for m in d2caf_message_set().messages}
    assert {key: messages[key] for key in MESSAGE_BITS} == MESSAGE_BITS


def test_link_bytes_count_frames_around_the_messages() -> None:
    vehicles, tasks = scenario(3)
    result = run_testbed(vehicles, tasks, lambda v: LAllianceAllocator(), seed=3)
    assert result.makespan_s is not None
    # a frame carries at least one message, and at most 32 bytes of header, messages and CRC
    assert 0 < result.frames_sent <= result.messages_sent
    assert result.link_bytes_sent <= 32 * result.frames_sent
    smallest = (26 + 48 + 7) // 8 + 2  # one TaskUpdate alone
    assert result.link_bytes_sent >= smallest * result.frames_sent
    minutes = 4 * result.makespan_s / 60.0
    assert result.link_bytes_per_vehicle_per_min == pytest.approx(result.link_bytes_sent / minutes)
    assert result.message_bytes_per_vehicle_per_min == pytest.approx(result.bytes_sent / minutes)
    # a tag adds its bytes to every frame; smaller frames need more of them
    tagged = run_testbed(
        vehicles,
        tasks,
        lambda v: LAllianceAllocator(),
        seed=3,
        frame=FrameConfig(auth_key=bytes(32)),
    )
    assert tagged.frames_sent >= result.frames_sent
    assert tagged.link_bytes_sent >= result.link_bytes_sent + 4 * result.frames_sent


@pytest.mark.parametrize("loss", [0.0, 0.5])
def test_the_link_carries_at_most_30_bytes_per_vehicle_per_minute(loss: float) -> None:
    # issue 18's goal, over instances as the benchmark's mean: a Status and at most one
    # TaskUpdate per announcement, in one frame (two frames were 37-39 B)
    use = []
    for seed in (70_001, 70_002, 70_003, 70_004):
        vehicles, tasks = mcm_problem(seed, vehicles=4, tasks=10)
        result = run_testbed(vehicles, tasks, lambda v: LAllianceAllocator(), loss=loss, seed=seed)
        assert result.completed == result.total
        use.append(result.link_bytes_per_vehicle_per_min)
    assert statistics.fmean(use) <= 30.0
    assert max(use) <= 32.0


@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="not met yet (issue 18): on small instances at no loss the squad can be slower "
    "than its vehicles each working solo (mcm_problem(64185, 3, 3): 600 s against 575 s; 6 of "
    "150 instances of 2-3 vehicles x 3-6 tasks, by 5 to 35 s: first tasks two members took at "
    "once, settled by vehicle id, and plans made on positions heard at different times)",
)
@example(seed=64_185, vehicles=3, tasks=3)
@settings(max_examples=10, phases=[Phase.explicit, Phase.generate])
@given(
    seed=st.integers(min_value=60_000, max_value=69_999),
    vehicles=st.integers(min_value=2, max_value=3),
    tasks=st.integers(min_value=3, max_value=6),
)
def test_the_squad_is_never_slower_than_its_vehicles_each_working_solo(
    seed: int, vehicles: int, tasks: int
) -> None:
    # the baseline is the benchmark's `solo` contender: the same vehicles, each running the
    # solo scheduler (greedy, nearest feasible first, leaving alone what a teammate holds)
    fleet, points = mcm_problem(seed, vehicles=vehicles, tasks=tasks)
    squad = run_testbed(fleet, points, lambda v: LAllianceAllocator(), seed=seed)
    solo = run_testbed(fleet, points, lambda v: SoloScheduler(), seed=seed)
    assert squad.makespan_s is not None and solo.makespan_s is not None
    assert squad.makespan_s <= solo.makespan_s


def test_the_first_tasks_taken_alone_are_kept_unless_the_plan_gains_more_than_the_margin() -> None:
    # mcm_problem(60014, 3, 6): every member yielded its first task after the warm-up for a
    # plan made on positions heard at different times (1245 s against 985 s solo)
    fleet, points = mcm_problem(60_014, vehicles=3, tasks=6)
    squad = run_testbed(fleet, points, lambda v: LAllianceAllocator(), seed=60_014)
    solo = run_testbed(fleet, points, lambda v: SoloScheduler(), seed=60_014)
    assert squad.makespan_s is not None and solo.makespan_s is not None
    assert squad.makespan_s <= solo.makespan_s
    kept = [
        e
        for allocator in squad.allocators.values()
        for e in allocator.trace.events()
        if e.kind == "keep" and "by a switch" in e.reason
    ]
    assert kept  # the trace says what a switch would have gained, and the margin
