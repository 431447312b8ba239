"""L-ALLIANCE's lookahead: the squad plan every member computes, and the fast impatience rates.

:class:`SquadPlan` runs :func:`~d2caf.allocation.planning.plan_routes` on common knowledge (the
tasks that need doing and nobody is committed to, the live teammates where they will be free) to
tell which tasks this vehicle "does best" and when the others' planned tasks are due.
:func:`fast_delays` maps task times onto the delays before the threshold is reached (Parker's
L-ALLIANCE ordering). Both are pure: no I/O, the time comes with the view.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence, Set

from d2caf.allocation.base import HELD_STATES, AllocationView, Teammate, needs_doing
from d2caf.allocation.parallel import held_beside
from d2caf.allocation.planning import LegCost, PlanVehicle, plan_routes
from d2caf.errors import UsageError
from d2caf.tasks import Task, TaskId

__all__ = ["OwnRoute", "PlannedDue", "SquadPlan", "fast_delays", "heard_on_tasks", "leg_cost"]

OwnRoute = tuple[list[TaskId], dict[TaskId, float]]
"""This vehicle's planned tasks in order, and per planned task when its member should be done."""


def leg_cost(view: AllocationView, planned: Sequence[Task]) -> LegCost:
    """The squad plan's cost of a leg: vehicle ``vehicle_id`` from (east, north) doing
    ``planned[index]`` (None: it cannot). The own vehicle from where it is uses its own
    prediction; everything else the view's ``estimate``, which the view must carry."""
    estimate, position, me = view.estimate, view.own_position, view.vehicle_id
    if estimate is None:
        raise UsageError("a squad plan needs the view's estimate")

    def leg(vehicle_id: int, east: float, north: float, index: int) -> float | None:
        task = planned[index]
        if vehicle_id == me:
            if task.task_type not in view.capabilities:
                return None
            own = view.own_predictions.get(task.id)
            if (east, north) == position and own is not None:
                return own.duration_s if own.feasible else None
        prediction = estimate(vehicle_id, east, north, task)
        return prediction.duration_s if prediction.feasible else None

    return leg


class SquadPlan:
    """The squad route plan, recomputed when what it was made from changes or after one period;
    exact up to ``exact_max_tasks`` tasks."""

    def __init__(self, *, exact_max_tasks: int = 0) -> None:
        self.exact_max_tasks = exact_max_tasks
        self._cache: tuple[object, float, OwnRoute] | None = None

    def own_route(
        self,
        view: AllocationView,
        tasks: Mapping[TaskId, Task],
        live: list[Teammate],
        availability: Mapping[int, float],
        committed: Set[TaskId],
        starts: Mapping[int, tuple[float, float]],
        *,
        include_running: bool = False,
    ) -> OwnRoute:
        """The plan over the tasks that need doing but ``committed`` ones (and the own running
        task unless ``include_running``), with every ``live`` teammate free after
        ``availability[k]`` s at ``starts[k]`` (else where it is); ``view`` must carry an
        ``estimate`` and the ``own_position``."""
        estimate, position = view.estimate, view.own_position
        if estimate is None or position is None:
            raise UsageError("a squad plan needs the view's estimate and own_position")
        now, me = view.now_s, view.vehicle_id
        planned = [
            t
            for t in tasks.values()
            if needs_doing(t)
            and t.id not in committed
            and (include_running or t.id != view.running_task)
        ]
        if not planned:
            return [], {}
        key = (
            tuple((t.id, t.state, t.vehicle, t.epoch) for t in planned),
            tuple((m.vehicle_id, starts.get(m.vehicle_id)) for m in live),
        )
        cached = self._cache
        if cached is not None and cached[0] == key and now - cached[1] < view.announcement_period_s:
            return cached[2]
        vehicles = [PlanVehicle(me, position[0], position[1])]
        for mate in live:
            east, north = starts.get(mate.vehicle_id, (mate.east_m, mate.north_m))
            vehicles.append(
                PlanVehicle(mate.vehicle_id, east, north, availability[mate.vehicle_id])
            )

        plan = plan_routes(
            vehicles,
            [(t.east_m, t.north_m) for t in planned],
            leg_cost(view, planned),
            exact_max_tasks=self.exact_max_tasks,
        )
        route = [planned[j].id for j in plan.routes.get(me, [])]
        waits = {planned[j].id: end_s for j, end_s in plan.end_s.items()}
        self._cache = (key, now, (route, waits))
        return route, waits

    def first_route(
        self, view: AllocationView, tasks: Mapping[TaskId, Task], live: list[Teammate]
    ) -> list[TaskId] | None:
        """The own route when every member's first task is planned afresh: every task that
        needs doing, the own running one and those teammates are on included, every ``live``
        member free where it is now (None: no estimate or own position in the view)."""
        if view.estimate is None or view.own_position is None or not live:
            return None
        free = {m.vehicle_id: 0.0 for m in live}
        route, _ = self.own_route(view, tasks, live, free, set(), {}, include_running=True)
        return route


def heard_on_tasks(
    view: AllocationView, tasks: Mapping[TaskId, Task]
) -> dict[int, dict[TaskId, float]]:
    """Per teammate k, the tasks it is heard on and when last: the task of its last Status
    and those it holds by a claim no later Status of it contradicts, each at the last time k
    was heard (nothing heard of it since says it let go); a task released or taken by
    another after k's Status is not one k is on."""
    mates = {m.vehicle_id: m for m in view.teammates}
    heard_by: dict[int, dict[TaskId, float]] = {}
    for mate in view.teammates:
        current = tasks.get(mate.current_task) if mate.current_task is not None else None
        if current is None:
            continue
        when = mate.status_s if mate.status_s is not None else mate.last_heard_s
        holds = current.state in HELD_STATES and current.vehicle == mate.vehicle_id
        if not holds and current.updated_s > when:
            continue  # let go (or taken by another) since that Status: newer news
        # k's last word on what it does is this task and nothing says it let go: anything
        # heard of k since (a repeated claim, a Status whose task was lost) is hearing k on it
        heard_by.setdefault(mate.vehicle_id, {})[current.id] = mate.last_heard_s
    for task in tasks.values():
        k = task.vehicle
        if task.state not in HELD_STATES or k is None or k == view.vehicle_id:
            continue
        # its claim is hearing k on it, unless a later Status of k says otherwise
        holder = mates.get(k)
        status_s = holder.status_s if holder is not None else None
        heard = heard_by.setdefault(k, {})
        if (
            task.id in heard
            or status_s is None
            or task.updated_s >= status_s
            or held_beside(view, tasks, holder, task)
        ):
            last_s = max(task.updated_s, holder.last_heard_s if holder else -math.inf)
            heard[task.id] = max(heard.get(task.id, -math.inf), last_s)
    return heard_by


class PlannedDue:
    """When the others' planned tasks are due (absolute seconds). A due time is anchored when
    first planned: members whose plans differ could otherwise each wait for another, for ever
    (A plans j for B, B for C, C for A). All are dropped when the squad changes (a member back
    or gone): the plan is a new one, and a vehicle that came back must not wait on due times
    planned without it."""

    def __init__(self) -> None:
        self.due: dict[TaskId, float] = {}
        self.members: frozenset[int] = frozenset()

    def squad(self, members: frozenset[int]) -> str | None:
        """Note the live teammates; when they changed and due times were dropped, why."""
        if members == self.members:
            return None
        before, self.members = self.members, members
        had = bool(self.due)
        self.due.clear()
        if not had:
            return None
        back = ", ".join(map(str, sorted(members - before))) or "none"
        gone = ", ".join(map(str, sorted(before - members))) or "none"
        return f"squad changed (back: {back}; gone: {gone}): due times planned afresh"

    def drop(self, tasks: Iterable[TaskId]) -> None:
        """Forget these tasks' due times (done, taken, or someone started them)."""
        for j in list(tasks):
            self.due.pop(j, None)

    def expected(
        self,
        now_s: float,
        waits: Mapping[TaskId, float],
        delays: dict[TaskId, float],
        best: Mapping[TaskId, bool],
        middle_s: float,
    ) -> dict[TaskId, float]:
        """Others' planned tasks: seconds until each is due (its delay moves to ``middle_s``)."""
        expected: dict[TaskId, float] = {}
        for j, done_s in waits.items():
            if j in delays and not best.get(j, True):
                due_s = self.due.setdefault(j, now_s + done_s)
                if due_s > now_s:
                    expected[j] = due_s - now_s
                delays[j] = middle_s
        return expected


def fast_delays(
    times: Mapping[TaskId, float],
    best: Mapping[TaskId, bool],
    delay_range_s: tuple[float, float],
    route: list[TaskId] | None = None,
    *,
    longest_first: bool = True,
) -> dict[TaskId, float]:
    """Seconds to reach θ, in ``delay_range_s`` = [min, max]: best tasks longest first on
    [min, mid] (with the lookahead: in ``route`` order), others shortest first on [mid, max]
    (ties: by task id, so every vehicle orders alike); ``longest_first`` False: best tasks
    shortest first too."""
    lo, hi = delay_range_s
    mid = (lo + hi) / 2.0
    out: dict[TaskId, float] = {}
    if route is not None:
        mine = [j for j in route if j in times and best.get(j)]
        for place, j in enumerate(mine):
            out[j] = lo + (mid - lo) * place / max(1, len(mine) - 1)
    for is_best in (True, False):
        group = {j: t for j, t in times.items() if best.get(j) is is_best}
        finite = [t for t in group.values() if math.isfinite(t)]
        t_min, t_max = (min(finite), max(finite)) if finite else (0.0, 0.0)
        span = t_max - t_min
        for j, t in group.items():
            if j in out:
                continue
            x = 0.5 if span <= 0 or not math.isfinite(t) else (t - t_min) / span
            if is_best:
                x = 1.0 - x if longest_first else x
                out[j] = lo + (mid - lo) * x  # longest first (Parker)
            else:
                out[j] = mid + (hi - mid) * x  # shortest first
    return out
