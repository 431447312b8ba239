"""Routes that keep out of reserved and forbidden water: the :class:`~d2caf.plans.Avoidance`
a vehicle's adapter plans through when its instance manages waterspace (``docs/waterspace.md``).

:func:`attach` wires an instance's :class:`~d2caf.waterspace.Waterspace` in: each agent's adapter
plans through a :class:`WaterspaceRouter`, each allocation screens its starts through it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol

from d2caf.errors import UsageError
from d2caf.plans import PlanParams, Waypoint
from d2caf.waterspace import Waterspace, WaterspaceSettings
from d2caf.waterspace_geometry import route

__all__ = ["WaterspaceRouter", "attach", "use_avoidance"]


class _Clock(Protocol):
    @property
    def now_s(self) -> float: ...


@dataclass
class WaterspaceRouter:
    """Routes a vehicle's plans around the others' reserved boxes and the no-go zones, and
    refuses a plan that goes into a no-go zone or beyond the depth limits
    (:class:`~d2caf.plans.Avoidance`)."""

    waterspace: Waterspace
    vehicle_id: int
    adapter: Any
    clock: _Clock

    def detour(self, plan: list[Waypoint]) -> list[Waypoint]:
        settings = self.waterspace.settings
        blocked = self.waterspace.obstacles(self.vehicle_id, self.clock.now_s)
        blocked += [(zone.box, zone.band) for zone in settings.no_go]
        status = self.adapter.status
        here = None if status is None else (float(status.east_m), float(status.north_m))
        out: list[Waypoint] = []
        for point in plan:
            _check_point(point, settings)
            goal = (point.east_m, point.north_m)
            if here is not None:
                boxes = [box for box, band in blocked if band.contains(point.depth_m)]
                path = route(here, goal, boxes)
                if path is None:
                    raise UsageError(
                        f"no route to ({goal[0]:.0f}, {goal[1]:.0f}) around the reserved and no-go water"
                    )
                out.extend(Waypoint(e, n, point.depth_m) for e, n in path[:-1])
            out.append(point)
            here = goal
        return out


def _check_point(point: Waypoint, settings: WaterspaceSettings) -> None:
    if not settings.min_depth_m <= point.depth_m <= settings.max_depth_m:
        raise UsageError(
            f"waypoint depth {point.depth_m} m is outside the depth limits "
            f"{settings.min_depth_m}..{settings.max_depth_m} m"
        )
    for zone in settings.no_go:
        if zone.box.contains((point.east_m, point.north_m)) and zone.band.contains(point.depth_m):
            raise UsageError(
                f"waypoint ({point.east_m:.0f}, {point.north_m:.0f}) is in no-go zone {zone.name!r}"
            )


class _AppLike(Protocol):
    @property
    def agents(self) -> Sequence[Any]: ...
    @property
    def allocations(self) -> Mapping[str, Any]: ...


def attach(
    app: _AppLike, settings: WaterspaceSettings | None, status_period_s: float
) -> Waterspace | None:
    """The waterspace manager of an instance whose configuration has a ``waterspace`` section
    (None without one): each agent's adapter plans through its router, each allocation screens
    its starts through it."""
    if settings is None:
        return None
    waterspace = Waterspace(settings, status_period_s)
    # the implicit reservations follow from the held tasks and when their vehicles were heard
    waterspace.tasks = getattr(app, "tasks", None)
    waterspace.collaborators = getattr(app, "collaborators", None)
    for agent in app.agents:
        router = WaterspaceRouter(waterspace, agent.vehicle_id, agent.adapter, waterspace)
        use_avoidance(agent.adapter, router)
    for allocation in app.allocations.values():
        allocation.waterspace = waterspace
    return waterspace


def use_avoidance(adapter: Any, avoid: WaterspaceRouter) -> None:
    """Make ``adapter`` plan through ``avoid``: its ``set_avoidance`` if it has one, else its
    :class:`~d2caf.plans.PlanParams` attribute (``plan_params`` or ``plan``) replaced."""
    hook = getattr(adapter, "set_avoidance", None)
    if callable(hook):
        hook(avoid)
        return
    for name in ("plan_params", "plan"):
        params = getattr(adapter, name, None)
        if isinstance(params, PlanParams):
            setattr(adapter, name, replace(params, avoid=avoid))
            return
