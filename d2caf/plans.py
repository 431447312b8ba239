"""From a task to a path, and from a path to a cost: the geometry every go-to vehicle shares.

Adapters turn tasks into what their vehicle understands (mission items, go-to commands, CCL
redirects); most vehicles understand waypoints. :func:`plan_task` gives the waypoints of an MCM
task for a vehicle at a given place: ``survey`` flies lawnmower legs over the task's area;
``reacquire`` approaches the contact and flies a small box around it, then dwells; ``identify``
and ``neutralize`` hold at the contact. :func:`predict_plan` costs a plan for a vehicle's
:class:`PerformanceModel` (speed, hotel load, propulsion growing with speed cubed). Allocators
use the same model to predict what a teammate would take, from its broadcast position and
capabilities, so that every instance costs a task the same way.

Positions are metres east/north of the squad's datum, depths metres below the surface.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Protocol

from d2caf.adapter import Prediction
from d2caf.errors import UsageError
from d2caf.numbers import is_finite
from d2caf.tasks import Task, TaskArea

__all__ = [
    "Avoidance",
    "PerformanceModel",
    "PlanParams",
    "Waypoint",
    "path_length_m",
    "plan_end",
    "plan_task",
    "predict_folded",
    "predict_plan",
    "predict_task",
    "survey_legs",
]


@dataclass(frozen=True)
class Waypoint:
    """Go to (east, north, depth); then stay ``hold_s`` there."""

    east_m: float
    north_m: float
    depth_m: float = 0.0
    hold_s: float = 0.0


class Avoidance(Protocol):
    """What keeps a vehicle's plans out of water it must not enter (``d2caf.waterspace``): it
    may add waypoints to go around, and refuses (``UsageError``) a plan it cannot allow."""

    def detour(self, plan: list[Waypoint]) -> list[Waypoint]: ...


@dataclass(frozen=True)
class PlanParams:
    """How a vehicle does MCM tasks (the integrator's numbers for their vehicle)."""

    depth_m: float = 10.0
    survey_lane_spacing_m: float = 150.0
    """Used when the survey task carries no lane spacing (its parameter)."""
    inspect_box_m: float = 20.0
    """Side of the square flown around a contact when reacquiring it."""
    reacquire_dwell_s: float = 120.0
    identify_hold_s: float = 300.0
    neutralize_hold_s: float = 600.0
    avoid: Avoidance | None = field(default=None, metadata={"configured": False})
    """Routes every plan around reserved and no-go water (None: straight lines). Wired by the
    instance (d2caf.waterspace_routes), not a parameter of a configuration."""

    def __post_init__(self) -> None:
        for name in (
            "depth_m",
            "survey_lane_spacing_m",
            "inspect_box_m",
            "reacquire_dwell_s",
            "identify_hold_s",
            "neutralize_hold_s",
        ):
            _check(getattr(self, name), name, positive=name == "survey_lane_spacing_m")


@dataclass(frozen=True)
class PerformanceModel:
    """Speed and power of a vehicle: power = hotel + propulsion * (speed / cruise)³."""

    cruise_speed_mps: float = 1.5
    hotel_w: float = 30.0
    propulsion_w: float = 60.0
    """Propulsion power at cruise speed."""

    def __post_init__(self) -> None:
        _check(self.cruise_speed_mps, "cruise_speed_mps", positive=True)
        _check(self.hotel_w, "hotel_w")
        _check(self.propulsion_w, "propulsion_w")

    def power_w(self, speed_mps: float) -> float:
        return self.hotel_w + self.propulsion_w * (speed_mps / self.cruise_speed_mps) ** 3


def _check(value: float, name: str, *, positive: bool = False) -> None:
    if isinstance(value, bool) or not is_finite(value):
        raise UsageError(f"{name}: {value!r} is not a finite number")
    if value < 0 or (positive and value == 0):
        raise UsageError(f"{name}: {value!r} must be {'positive' if positive else '>= 0'}")


def survey_legs(
    east_m: float, north_m: float, area: TaskArea, lane_spacing_m: float, depth_m: float
) -> list[Waypoint]:
    """Lawnmower legs over ``area`` (centred on east/north): legs along the area's length, lanes
    at most ``lane_spacing_m`` apart, the outer ones half a spacing in from the long sides."""
    _check(lane_spacing_m, "lane_spacing_m", positive=True)
    rad = math.radians(area.orientation_deg)
    along_e, along_n = math.sin(rad), math.cos(rad)
    across_e, across_n = along_n, -along_e
    lanes = max(1, math.ceil(area.width_m / lane_spacing_m - 1e-9))
    step = area.width_m / lanes
    half_length = area.length_m / 2.0
    points: list[Waypoint] = []
    for lane in range(lanes):
        offset = -area.width_m / 2.0 + step * (lane + 0.5)
        ends = (-half_length, half_length) if lane % 2 == 0 else (half_length, -half_length)
        for along in ends:
            points.append(
                Waypoint(
                    east_m + offset * across_e + along * along_e,
                    north_m + offset * across_n + along * along_n,
                    depth_m,
                )
            )
    return points


def plan_task(task: Task, params: PlanParams = PlanParams()) -> list[Waypoint]:
    """The waypoints of an MCM task (see the module documentation), routed by ``params.avoid``
    when given; ``UsageError`` for a type this module does not know, or a plan it refuses."""
    if params.avoid is not None:
        # routes depend on live reservations: never cached
        plan = _make_plan(
            task.task_type, task.east_m, task.north_m, task.area, task.parameter, params
        )
        return params.avoid.detour(plan)
    return list(_plan_of(task, params).points)


@dataclass(frozen=True)
class _Plan:
    """A task's plan with what its cost needs from it, worked out once per task definition."""

    points: tuple[Waypoint, ...]
    legs_m: tuple[float, ...]
    """Length of each leg after the first point, in order (summed in the same order as
    :func:`path_length_m`, so costs are bit for bit the same)."""
    holding_s: float


def _plan_of(task: Task, params: PlanParams) -> _Plan:
    return _cached_plan(
        task.task_type, task.east_m, task.north_m, task.area, task.parameter, params
    )


@functools.lru_cache(maxsize=16384)
def _cached_plan(
    task_type: str,
    east_m: float,
    north_m: float,
    area: TaskArea | None,
    parameter: int | None,
    params: PlanParams,
) -> _Plan:
    # a plan depends only on the task's definition: allocators cost the same tasks for every
    # teammate at every step
    points = tuple(_make_plan(task_type, east_m, north_m, area, parameter, params))
    legs = tuple(
        math.hypot(b.east_m - a.east_m, b.north_m - a.north_m)
        for a, b in itertools.pairwise(points)
    )
    return _Plan(points, legs, sum(point.hold_s for point in points))


def _make_plan(
    task_type: str,
    east_m: float,
    north_m: float,
    area: TaskArea | None,
    parameter: int | None,
    params: PlanParams,
) -> list[Waypoint]:
    depth = params.depth_m
    if task_type == "survey":
        spacing = float(parameter) if parameter else params.survey_lane_spacing_m
        return survey_legs(east_m, north_m, area or TaskArea(0.0, 0.0), spacing, depth)
    if task_type == "reacquire":
        half = params.inspect_box_m / 2.0
        e, n = east_m, north_m
        box = [
            (e - half, n - half),
            (e + half, n - half),
            (e + half, n + half),
            (e - half, n + half),
        ]
        return [
            Waypoint(e, n, depth),
            *(Waypoint(be, bn, depth) for be, bn in box),
            Waypoint(e, n, depth, hold_s=params.reacquire_dwell_s),
        ]
    holds = {"identify": params.identify_hold_s, "neutralize": params.neutralize_hold_s}
    if task_type in holds:
        return [Waypoint(east_m, north_m, depth, hold_s=holds[task_type])]
    raise UsageError(f"no plan for task type {task_type!r}")


def plan_end(task: Task, params: PlanParams = PlanParams()) -> tuple[float, float]:
    """Where the vehicle is (east, north) when it has flown the task's plan."""
    points = _plan_of(task, replace(params, avoid=None)).points
    return (task.east_m, task.north_m) if not points else (points[-1].east_m, points[-1].north_m)


def predict_folded(
    primary_left_s: float,
    primary: Task,
    secondaries: Sequence[Task],
    model: PerformanceModel,
    params: PlanParams = PlanParams(),
    *,
    energy_left_wh: float | None = None,
) -> Prediction:
    """The combined plan of a primary task with secondaries folded in: what is left of the
    primary (``primary_left_s``), then each secondary's plan from where the one before ends.
    Its duration is when the last secondary is done; its energy that of the folded part."""
    duration_s, energy_wh = primary_left_s, 0.0
    start = plan_end(primary, params)
    for task in secondaries:
        part = predict_task(task, start, model, params)
        if not part.feasible:
            return part
        duration_s += part.duration_s
        energy_wh += part.energy_wh
        start = plan_end(task, params)
    if energy_left_wh is not None and energy_wh > energy_left_wh * 0.9:
        reason = f"the folded plan needs {energy_wh:.0f} Wh, {energy_left_wh:.0f} Wh left"
        return Prediction(False, duration_s, energy_wh, reason=reason)
    return Prediction(True, duration_s=duration_s, energy_wh=energy_wh)


def path_length_m(start: tuple[float, float], plan: list[Waypoint]) -> float:
    """Horizontal length of the path from ``start`` (east, north) through the plan."""
    total = 0.0
    e, n = start
    for point in plan:
        total += math.hypot(point.east_m - e, point.north_m - n)
        e, n = point.east_m, point.north_m
    return total


def predict_plan(
    start: tuple[float, float],
    plan: list[Waypoint],
    model: PerformanceModel,
    *,
    energy_left_wh: float | None = None,
    reserve: float = 0.1,
) -> Prediction:
    """Duration and energy of flying ``plan`` from ``start`` at cruise speed. Infeasible when
    ``energy_left_wh`` is given and the plan would leave less than ``reserve`` of it."""
    distance = path_length_m(start, plan)
    holding_s = sum(point.hold_s for point in plan)
    return _cost(distance, holding_s, model, energy_left_wh, reserve)


def _cost(
    distance: float,
    holding_s: float,
    model: PerformanceModel,
    energy_left_wh: float | None,
    reserve: float,
) -> Prediction:
    moving_s = distance / model.cruise_speed_mps
    energy_wh = (
        moving_s * model.power_w(model.cruise_speed_mps) + holding_s * model.hotel_w
    ) / 3600
    duration = moving_s + holding_s
    if energy_left_wh is not None and energy_wh > energy_left_wh * (1.0 - reserve):
        return Prediction(
            False,
            duration_s=duration,
            energy_wh=energy_wh,
            reason=f"needs {energy_wh:.0f} Wh, {energy_left_wh:.0f} Wh left",
        )
    return Prediction(True, duration_s=duration, energy_wh=energy_wh)


def predict_task(
    task: Task,
    start: tuple[float, float],
    model: PerformanceModel,
    params: PlanParams = PlanParams(),
    *,
    energy_left_wh: float | None = None,
) -> Prediction:
    """:func:`plan_task` then :func:`predict_plan` (the plan worked out once per task unless
    it is routed by ``params.avoid``)."""
    if params.avoid is not None:
        return predict_plan(start, plan_task(task, params), model, energy_left_wh=energy_left_wh)
    plan = _plan_of(task, params)
    total = 0.0
    if plan.points:
        first = plan.points[0]
        total += math.hypot(first.east_m - start[0], first.north_m - start[1])
        for leg_m in plan.legs_m:
            total += leg_m
    return _cost(total, plan.holding_s, model, energy_left_wh, 0.1)
