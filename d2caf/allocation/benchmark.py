"""The allocation benchmark: allocators on generated problems, every instance reported.

Each instance of :mod:`~d2caf.allocation.problems` (a size and a seed) is solved once by the
oracle (:func:`~d2caf.allocation.oracle.solve_makespan`: proven by the subset DP up to 20 tasks,
HiGHS beyond) and then run in the testbed (:func:`~d2caf.allocation.testbed.run_testbed`) under
each allocator and each condition: frame loss 0, 25 and 50 %, and a 10-minute blackout (every
link cut from 300 to 900 s) at no loss. The allocators are plugin keys with parameters
(:class:`Contender`); ``oracle`` is the oracle's own plan followed by every vehicle.

A run's gap is its makespan over the instance's optimum, minus one. Where the oracle proved no
optimum, its lower bound stands in: that gap is an upper bound on the true one, and the instance
is counted as unproven, never dropped. A run that leaves a task undone has an infinite gap. The
summaries (:func:`summarize`) give, per size, allocator and condition, the mean, median, 95th
percentile (nearest rank: the gap of a real instance) and worst gap over every instance, how
many runs were slower than the same vehicles each working solo (the ``solo`` contender under the
same condition), duplicate effort and the bytes each vehicle sends per minute.

Pure: no clock, no files; the shells (``python -m benchmarks``, ``d2caf sweep``) time and print.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from d2caf.allocation.base import Allocator
from d2caf.allocation.oracle import OracleAllocator, OraclePlan, solve_makespan
from d2caf.allocation.problems import BENCHMARK_SEEDS, BENCHMARK_SIZES, Size, mcm_problem
from d2caf.allocation.testbed import (
    SimTask,
    SimVehicle,
    TestbedResult,
    oracle_instance,
    run_testbed,
)
from d2caf.errors import UsageError

__all__ = [
    "BLACKOUT_S",
    "CONDITIONS",
    "DEFAULT_CONTENDERS",
    "Condition",
    "Contender",
    "Reference",
    "RunRecord",
    "Summary",
    "benchmark_cases",
    "nearest_rank",
    "reference_of",
    "run_instance",
    "summarize",
]

BLACKOUT_S = (300.0, 900.0)
"""The blackout: 10 minutes, from about a fifth of a 4 x 10 mission to past its middle."""


@dataclass(frozen=True)
class Condition:
    """How the link behaves in a run: loss per receiver and message, and a blackout."""

    label: str
    loss: float = 0.0
    blackout: tuple[float, float] | None = None


CONDITIONS: tuple[Condition, ...] = (
    Condition("loss 0 %", 0.0),
    Condition("loss 25 %", 0.25),
    Condition("loss 50 %", 0.5),
    Condition("blackout 10 min", 0.0, BLACKOUT_S),
)


@dataclass(frozen=True)
class Contender:
    """An allocator in the benchmark: an ``allocators`` plugin key, its parameters, a label."""

    key: str
    params: Mapping[str, Any] = field(default_factory=dict)
    label: str = ""

    @property
    def name(self) -> str:
        return self.label or self.key


DEFAULT_CONTENDERS: tuple[Contender, ...] = (
    Contender("lalliance"),
    Contender("auction"),
    Contender("cbba"),
    Contender("solo"),
    Contender("oracle", label="oracle plan"),
)
"""What the benchmark compares by default (``solo`` is also the never-worse-than reference)."""


@dataclass(frozen=True)
class Reference:
    """What an instance's gaps are measured against."""

    best_s: float
    """The makespan of the best plan known (the optimum when proven)."""
    lower_bound_s: float
    """No plan is quicker (the optimum itself when proven)."""
    proven: bool
    method: str

    @property
    def basis_s(self) -> float:
        """The optimum when proven, else the lower bound (gaps over it are upper bounds)."""
        return self.best_s if self.proven else self.lower_bound_s


def reference_of(
    vehicles: Sequence[SimVehicle], tasks: Sequence[SimTask], *, time_limit_s: float = 30.0
) -> tuple[Reference, OraclePlan]:
    """The oracle's answer for one instance, and its plan."""
    plan = solve_makespan(*oracle_instance(vehicles, tasks), time_limit_s=time_limit_s)
    bound = plan.makespan_s if plan.optimal else plan.lower_bound_s
    return Reference(plan.makespan_s, bound, plan.optimal, plan.method), plan


@dataclass(frozen=True)
class RunRecord:
    """One run: an instance under one allocator and one condition."""

    vehicles: int
    tasks: int
    seed: int
    allocator: str
    condition: str
    makespan_s: float | None
    completed: int
    total: int
    gap: float
    """Over the optimum (or the lower bound when unproven); inf when a task was left undone."""
    proven: bool
    optimum_s: float | None
    lower_bound_s: float
    duplicate_fraction: float
    link_bytes_per_vehicle_per_min: float
    message_bytes_per_vehicle_per_min: float
    solo_left: int | None = None
    """In a blackout: the vehicles that went solo during it (None elsewhere)."""
    rejoined: int | None = None
    """In a blackout: the vehicles that were back in the squad after it."""

    @property
    def size(self) -> Size:
        return (self.vehicles, self.tasks)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _factory(
    contender: Contender, plan: OraclePlan, load: Callable[[str], Any]
) -> Callable[[SimVehicle], Allocator]:
    if contender.key == "oracle":
        return lambda vehicle: OracleAllocator(plan.routes)
    make = load(contender.key)
    params = dict(contender.params)
    return lambda vehicle: make(params)


def _load(key: str) -> Any:
    from d2caf.plugins import registry

    return registry.load("allocators", key)


def _blackout_counts(result: TestbedResult, blackout: tuple[float, float]) -> tuple[int, int]:
    """Vehicles that went solo during the blackout, and those back in the squad after it."""
    start_s, end_s = blackout
    solo = rejoined = 0
    for allocator in result.allocators.values():
        trace = getattr(allocator, "trace", None)
        if trace is None:
            continue
        events = trace.events()
        solo += any(e.kind == "solo" and start_s <= e.time_s <= end_s for e in events)
        rejoined += any(e.kind == "squad" and e.time_s > end_s for e in events)
    return solo, rejoined


def run_instance(
    size: Size,
    seed: int,
    *,
    contenders: Sequence[Contender] = DEFAULT_CONTENDERS,
    conditions: Sequence[Condition] = CONDITIONS,
    time_limit_s: float = 30.0,
    reference: tuple[Reference, OraclePlan] | None = None,
    load: Callable[[str], Any] = _load,
) -> list[RunRecord]:
    """Every contender under every condition on the instance (``size``, ``seed``)."""
    vehicles, tasks = mcm_problem(seed, vehicles=size[0], tasks=size[1])
    ref, plan = reference or reference_of(vehicles, tasks, time_limit_s=time_limit_s)
    records = []
    for contender in contenders:
        factory = _factory(contender, plan, load)
        for condition in conditions:
            result = run_testbed(
                vehicles,
                tasks,
                factory,
                loss=condition.loss,
                seed=seed,
                blackout=condition.blackout,
            )
            records.append(_record(size, seed, contender, condition, ref, result))
    return records


def _record(
    size: Size,
    seed: int,
    contender: Contender,
    condition: Condition,
    ref: Reference,
    result: TestbedResult,
) -> RunRecord:
    makespan = result.makespan_s
    gap = math.inf if makespan is None else makespan / ref.basis_s - 1.0
    solo_left = rejoined = None
    if condition.blackout is not None:
        solo_left, rejoined = _blackout_counts(result, condition.blackout)
    return RunRecord(
        size[0],
        size[1],
        seed,
        contender.name,
        condition.label,
        makespan,
        result.completed,
        result.total,
        gap,
        ref.proven,
        ref.best_s if ref.proven else None,
        ref.lower_bound_s,
        result.duplicate_fraction,
        result.link_bytes_per_vehicle_per_min,
        result.message_bytes_per_vehicle_per_min,
        solo_left,
        rejoined,
    )


def nearest_rank(values: Sequence[float], fraction: float) -> float:
    """The nearest-rank percentile: the smallest value at or above ``fraction`` of them."""
    if not values or not 0.0 < fraction <= 1.0:
        raise UsageError("nearest_rank: some values and a fraction in (0, 1]")
    ordered = sorted(values)
    return ordered[max(1, math.ceil(fraction * len(ordered))) - 1]


@dataclass(frozen=True)
class Summary:
    """One size, allocator and condition over its instances (every one counted)."""

    vehicles: int
    tasks: int
    allocator: str
    condition: str
    instances: int
    unfinished: int
    unproven: int
    gap_mean: float
    gap_median: float
    gap_p95: float
    gap_worst: float
    worse_than_solo: int | None
    """Runs slower than solo under the same condition (None: no solo run to compare)."""
    duplicate_mean: float
    duplicate_max: float
    link_bytes_mean: float
    link_bytes_max: float
    message_bytes_mean: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _worse_than_solo(mine: list[RunRecord], solo: Mapping[tuple[int, str], RunRecord]) -> int:
    count = 0
    for record in mine:
        other = solo.get((record.seed, record.condition))
        if other is None:
            continue
        squad = math.inf if record.makespan_s is None else record.makespan_s
        alone = math.inf if other.makespan_s is None else other.makespan_s
        count += squad > alone
    return count


def summarize(records: Iterable[RunRecord], *, solo: str = "solo") -> list[Summary]:
    """Per (size, allocator, condition), in the order first seen."""
    groups: dict[tuple[Size, str, str], list[RunRecord]] = {}
    for record in records:
        groups.setdefault((record.size, record.allocator, record.condition), []).append(record)
    out = []
    for (size, allocator, condition), mine in groups.items():
        solo_runs = {
            (r.seed, r.condition): r
            for (s, a, _), runs in groups.items()
            if s == size and a == solo
            for r in runs
        }
        gaps = [r.gap for r in mine]
        out.append(
            Summary(
                size[0],
                size[1],
                allocator,
                condition,
                len(mine),
                sum(r.makespan_s is None for r in mine),
                sum(not r.proven for r in mine),
                statistics.fmean(gaps),
                statistics.median(gaps),
                nearest_rank(gaps, 0.95),
                max(gaps),
                _worse_than_solo(mine, solo_runs) if solo_runs and allocator != solo else None,
                statistics.fmean(r.duplicate_fraction for r in mine),
                max(r.duplicate_fraction for r in mine),
                statistics.fmean(r.link_bytes_per_vehicle_per_min for r in mine),
                max(r.link_bytes_per_vehicle_per_min for r in mine),
                statistics.fmean(r.message_bytes_per_vehicle_per_min for r in mine),
            )
        )
    return out


def benchmark_cases(
    sizes: Sequence[Size] = BENCHMARK_SIZES, seeds: Iterable[int] = BENCHMARK_SEEDS
) -> list[tuple[Size, int]]:
    """The (size, seed) pairs of a run over ``sizes`` and ``seeds``, size by size."""
    chosen = list(seeds)
    return [(size, seed) for size in sizes for seed in chosen]
