"""L-ALLIANCE's check of the first task, taken before any teammate was heard, after the warm-up.

A vehicle that heard nobody at the start takes at once what the solo scheduler would. When the
warm-up is over it compares two squad plans over every task that needs doing, every live
teammate free where it was last heard: one with the own vehicle free where it is now, one with
it kept on its first task (free at that task when done). It yields the first task only when
the free plan's makespan is shorter by more than a margin. Members plan on what each has
heard (positions heard at different times), so their plans differ a little; a switch that only
wins a few seconds on one member's plan is as likely to lose them on the squad's, and the
solo choice it would undo is what a squad must never be slower than. Pure: no I/O, the time
comes with the view.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from d2caf.allocation.base import AllocationView, Teammate, needs_doing
from d2caf.allocation.lalliance_plan import leg_cost
from d2caf.allocation.planning import PlanVehicle, plan_routes
from d2caf.tasks import Task, TaskId

__all__ = ["FirstTaskCheck", "check_first_task"]


@dataclass(frozen=True)
class FirstTaskCheck:
    """The two plans' makespans (seconds from now) and the own route of the free one."""

    free_s: float
    kept_s: float
    free_route: list[TaskId]

    def switch(self, margin_s: float) -> bool:
        """Yield the first task: the free plan is shorter by more than ``margin_s``."""
        return self.free_s < self.kept_s - margin_s


def check_first_task(
    view: AllocationView,
    tasks: Mapping[TaskId, Task],
    live: list[Teammate],
    running: TaskId,
    *,
    exact_max_tasks: int,
) -> FirstTaskCheck | None:
    """Plan the squad with the own vehicle free and kept on ``running`` (None: the view has
    no ``estimate`` or ``own_position``, or ``running`` is not a known task)."""
    estimate, position = view.estimate, view.own_position
    first = tasks.get(running)
    own = view.own_predictions.get(running)
    if estimate is None or position is None or first is None or own is None:
        return None
    me = view.vehicle_id
    # a canonical task order: every member plans the same tasks in the same order
    open_tasks = sorted((t for t in tasks.values() if needs_doing(t)), key=lambda t: t.id)
    mates = sorted(live, key=lambda m: m.vehicle_id)

    def plan(own_vehicle: PlanVehicle, planned: list[Task]) -> tuple[float, list[TaskId]]:
        vehicles = [own_vehicle] + [
            PlanVehicle(m.vehicle_id, m.east_m, m.north_m) for m in mates if m.vehicle_id != me
        ]

        result = plan_routes(
            vehicles,
            [(t.east_m, t.north_m) for t in planned],
            leg_cost(view, planned),
            exact_max_tasks=exact_max_tasks,
        )
        makespan = max(result.makespan_s, own_vehicle.available_s)
        return makespan, [planned[j].id for j in result.routes.get(me, [])]

    free_s, free_route = plan(PlanVehicle(me, position[0], position[1]), open_tasks)
    kept = PlanVehicle(me, first.east_m, first.north_m, own.duration_s if own.feasible else 0.0)
    kept_s, _ = plan(kept, [t for t in open_tasks if t.id != running])
    return FirstTaskCheck(free_s, kept_s, free_route)
