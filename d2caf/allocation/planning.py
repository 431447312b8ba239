"""A squad route planner every member can run on common knowledge (no I/O, deterministic).

:func:`plan_routes` builds one route per vehicle minimising the makespan: a sequential
single-item auction (min-min: repeatedly give the task that can be finished earliest to the
vehicle that finishes it) then local search (move one task, swap two tasks) while the makespan,
then the total route time, goes down. Vehicles start free at ``available_s`` from a position;
legs cost what ``leg_s(vehicle_id, east, north, task_index)`` says (None: it cannot do it).
Ties are broken by vehicle id and task order, so members with the same knowledge agree.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

__all__ = ["PlanVehicle", "Planned", "plan_routes"]

LegCost = Callable[[int, float, float, int], float | None]


@dataclass(frozen=True)
class PlanVehicle:
    vehicle_id: int
    east_m: float
    north_m: float
    available_s: float = 0.0


@dataclass(frozen=True)
class Planned:
    """Per vehicle id its task indices in order, and when it finishes them."""

    routes: dict[int, list[int]]
    finish_s: dict[int, float]
    start_s: dict[int, float]
    """Per task index, when its vehicle leaves for it (the end of its previous leg)."""
    end_s: dict[int, float]
    """Per task index, when its vehicle is done with it."""

    @property
    def makespan_s(self) -> float:
        return max(self.finish_s.values(), default=0.0)


def plan_routes(
    vehicles: Sequence[PlanVehicle],
    positions: Sequence[tuple[float, float]],
    leg_s: LegCost,
    *,
    improve: bool = True,
    max_passes: int = 50,
) -> Planned:
    """Routes over the tasks at ``positions`` (indices); tasks no vehicle can do are left out."""
    n = len(positions)
    vehicles = sorted(vehicles, key=lambda v: v.vehicle_id)  # the same search on every member
    ids = [v.vehicle_id for v in vehicles]
    # leg[v][a][j]: a = -1 is the vehicle's start, else a task index
    leg: dict[int, dict[int, list[float]]] = {}
    for v in vehicles:
        rows: dict[int, list[float]] = {}
        for a in range(-1, n):
            east, north = (v.east_m, v.north_m) if a < 0 else positions[a]
            row = []
            for j in range(n):
                cost = None if a == j else leg_s(v.vehicle_id, east, north, j)
                row.append(math.inf if cost is None else cost)
            rows[a] = row
        leg[v.vehicle_id] = rows
    start = {v.vehicle_id: v.available_s for v in vehicles}

    def _times(routes: dict[int, list[int]]) -> tuple[dict[int, float], dict[int, float]]:
        starts: dict[int, float] = {}
        ends: dict[int, float] = {}
        for vehicle_id, route in routes.items():
            rows, total, here = leg[vehicle_id], start[vehicle_id], -1
            for j in route:
                starts[j] = total
                total += rows[here][j]
                ends[j] = total
                here = j
        return starts, ends

    def route_s(vehicle_id: int, route: list[int]) -> float:
        rows = leg[vehicle_id]
        total, here = start[vehicle_id], -1
        for j in route:
            total += rows[here][j]
            here = j
        return total

    routes: dict[int, list[int]] = {i: [] for i in ids}
    finish = dict(start)
    last = dict.fromkeys(ids, -1)
    left = [j for j in range(n) if any(math.isfinite(leg[i][-1][j]) for i in ids)]
    while left:
        best: tuple[float, int, int] | None = None
        for j in left:
            for i in ids:
                t = finish[i] + leg[i][last[i]][j]
                if math.isfinite(t) and (best is None or (t, i, j) < best):
                    best = (t, i, j)
        if best is None:
            break
        t, i, j = best
        routes[i].append(j)
        finish[i], last[i] = t, j
        left.remove(j)
    if not improve or not ids:
        return Planned(routes, finish, *_times(routes))

    def score(times: dict[int, float]) -> tuple[float, float]:
        return (max(times.values()), sum(times.values()))

    times = {i: route_s(i, routes[i]) for i in ids}
    current = score(times)
    for _ in range(max_passes):
        improved = False
        # move one task anywhere (another route, or another place in its own)
        for a in ids:
            for pos, j in enumerate(list(routes[a])):
                if j not in routes[a]:
                    continue
                shorter = routes[a][:pos] + routes[a][pos + 1 :]
                for b in ids:
                    target = shorter if b == a else routes[b]
                    for place in range(len(target) + 1):
                        longer = [*target[:place], j, *target[place:]]
                        trial = dict(times)
                        if b == a:
                            trial[a] = route_s(a, longer)
                        else:
                            trial[a] = route_s(a, shorter)
                            trial[b] = route_s(b, longer)
                        if math.isfinite(trial[b]) and score(trial) < current:
                            routes[b] = longer
                            if b != a:
                                routes[a] = shorter
                            times, current, improved = trial, score(trial), True
                            break
                    if improved:
                        break
                if improved:
                    break
            if improved:
                break
        if improved:
            continue
        # swap two tasks of two routes
        for ai, a in enumerate(ids):
            for b in ids[ai + 1 :]:
                for pa, ja in enumerate(routes[a]):
                    for pb, jb in enumerate(routes[b]):
                        ra = [*routes[a][:pa], jb, *routes[a][pa + 1 :]]
                        rb = [*routes[b][:pb], ja, *routes[b][pb + 1 :]]
                        trial = dict(times)
                        trial[a], trial[b] = route_s(a, ra), route_s(b, rb)
                        feasible = math.isfinite(trial[a]) and math.isfinite(trial[b])
                        if feasible and score(trial) < current:
                            routes[a], routes[b] = ra, rb
                            times, current, improved = trial, score(trial), True
                            break
                    if improved:
                        break
                if improved:
                    break
            if improved:
                break
        if not improved:
            break
    return Planned(routes, times, *_times(routes))
