"""Transits re-planned around water reserved after their plan was made (``docs/waterspace.md``).

A go-to plan is routed around the others' live reservations when its task starts
(:class:`d2caf.waterspace_routes.WaterspaceRouter`). A reservation that appears later (a vehicle
starts a task, or its claim is heard only now, under loss) is not in that route, and a transit
holds no water of its own, so nothing else keeps the vehicle out of it. So each step, while a
vehicle is still on its way to its task's water, the leg from where it is to the task's first
waypoint is checked against the live reservations its plan was not routed around; if it crosses
one, the task is planned again from here (the adapter's ``start_task`` with the same task: its
progress is kept), which routes it around everything live now.

Deterministic: it depends on the reservations known and the vehicle's reported position only.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable
from dataclasses import replace
from typing import Any

from d2caf.errors import D2cafError, UsageError
from d2caf.plans import PlanParams, plan_task
from d2caf.tasks import Task, TaskId
from d2caf.waterspace_geometry import Box, segment_crosses
from d2caf.waterspace_model import Reservation

__all__ = ["newly_crossed", "replan_transit"]


def newly_crossed(
    position: tuple[float, float],
    goal: tuple[float, float],
    depth_m: float,
    own_box: Box,
    others: Iterable[Reservation],
    routed_around: Collection[tuple[int, TaskId]],
) -> Reservation | None:
    """The first of ``others`` (not in ``routed_around``) whose water the straight leg from
    ``position`` to ``goal`` at ``depth_m`` crosses, or None. A vehicle inside its own box is at
    work, not in transit; water that holds the goal or the vehicle already is the yield rule's
    business (a route cannot keep out of it)."""
    if own_box.contains(position):
        return None
    for other in others:
        if other.key in routed_around or not other.band.contains(depth_m):
            continue
        if other.box.contains(goal) or other.box.contains(position):
            continue
        if segment_crosses(position, goal, other.box):
            return other
    return None


def replan_transit(
    adapter: Any,
    task: Task,
    params: PlanParams,
    position: tuple[float, float],
    own_box: Box,
    others: list[Reservation],
    routed_around: set[tuple[int, TaskId]],
    now_s: float,
) -> Reservation | None:
    """Plan ``task`` again through ``adapter`` (flying with ``params``, now at ``position``) when
    its transit now crosses one of ``others`` (see the module documentation); the reservation it
    went around, or None. ``routed_around`` is updated to every reservation the current plan
    knows (also after a plan that failed: it is not tried again each step)."""
    try:
        first = plan_task(task, replace(params, avoid=None))[0]
    except (UsageError, IndexError):
        return None  # a task with no plan has no transit
    goal = (first.east_m, first.north_m)
    crossed = newly_crossed(position, goal, first.depth_m, own_box, others, routed_around)
    if crossed is None:
        return None
    routed_around.update(other.key for other in others)
    try:
        adapter.start_task(task, now_s)
    except D2cafError:
        return None  # the plan in flight goes on; the allocator and the yield rule still apply
    return crossed
