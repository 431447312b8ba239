"""The values of waterspace management: settings, no-go zones, footprints, reservations, the
``d2caf.Reservation`` message and the table that joins what is heard (``docs/waterspace.md``).
:mod:`d2caf.waterspace` is the manager that uses them (and exports them again). Sans-I/O."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from d2caf.errors import D2cafError, DecodeError, UsageError
from d2caf.link.queue import QueuePolicy
from d2caf.plans import PlanParams, plan_task
from d2caf.tasks import Task, TaskId
from d2caf.waterspace_geometry import Box, DepthBand

__all__ = [
    "RESERVATION_KEY",
    "RESERVATION_QUEUE_POLICY",
    "Footprint",
    "NoGoZone",
    "Reservation",
    "ReservationTable",
    "WaterspaceSettings",
    "footprint_of",
    "reservation_from_message",
    "winner",
]

RESERVATION_KEY = "d2caf.Reservation"
RESERVATION_QUEUE_POLICY = QueuePolicy(priority=3.0, ttl_s=300.0, max_queued=4)
"""Like a task update: a reservation and its release should go out in the next frame."""

_GRID_M = 8.0
"""The box's resolution in ``d2caf.Reservation``: a box is grown to the grid, never shrunk."""
_DEPTH_GRID_M = 2.0
_MAX_HALF_M = 2040.0
_MAX_ENDS_IN_S = 15300.0


@dataclass(frozen=True)
class NoGoZone:
    """An operator's no-go zone: no plan goes into ``box`` within ``band``."""

    name: str
    box: Box
    band: DepthBand = field(default_factory=lambda: DepthBand(0.0, 11000.0))


@dataclass(frozen=True)
class WaterspaceSettings:
    """How an instance manages waterspace (the ``waterspace`` section of its configuration)."""

    enabled: bool = True
    """Off: nothing is reserved, screened or routed (no-go zones and depth limits still apply
    to plans when given)."""
    margin_m: float = 15.0
    """Added around a plan's bounding box: the water a vehicle needs beside its track."""
    band_half_m: float = 3.0
    """Added above and below the plan's depths."""
    renew_periods: float = 30.0
    """Kept for configurations that set it: reservations are no longer renewed by message (a
    held task's reservation lives while its vehicle is heard)."""
    lifetime_periods: float = 12.0
    """A reservation whose vehicle (or for a said one, its instance) has not been heard for
    this many status periods has expired; so has a said one that many periods past its
    window's end while its task is not held."""
    window_guard_s: float = 300.0
    """A later window resolves a conflict only if it starts this long after the other ends."""
    no_go: tuple[NoGoZone, ...] = ()
    min_depth_m: float = 0.0
    max_depth_m: float = 11000.0
    depth_by_task_type: tuple[tuple[str, float], ...] = ()
    """The squad's usual plan depth of each task type (every instance has the same): a
    reservation in the band it gives is derived by the peers with no message at all."""

    def default_depth_m(self, task_type: str) -> float | None:
        return dict(self.depth_by_task_type).get(task_type)


@dataclass(frozen=True)
class Footprint:
    """The waterspace a task needs: a box times a depth band."""

    box: Box
    band: DepthBand


@dataclass(frozen=True, order=True)
class Reservation:
    """One vehicle's hold on a footprint for one task, as a table keeps it (absolute times on
    the keeper's clock)."""

    vehicle: int
    task_id: TaskId
    box: Box
    band: DepthBand
    priority: int
    ends_s: float
    """The expected end of the window."""
    expires_s: float
    """Last renewal heard plus the lifetime: past it, the reservation is dead."""
    released: bool = False

    @property
    def key(self) -> tuple[int, TaskId]:
        return (self.vehicle, self.task_id)

    def live(self, now_s: float) -> bool:
        return not self.released and now_s < self.expires_s

    def join(self, other: Reservation) -> Reservation:
        """The merge of two states of one reservation: commutative, associative, idempotent
        (released wins, the latest expiry and end win; box, band and priority, which one
        vehicle's task does not change, from the greater state by one total order)."""
        if other.key != self.key:
            raise UsageError(f"cannot join reservations {self.key} and {other.key}")
        greater = max(self, other, key=_order)
        return replace(
            greater,
            released=self.released or other.released,
            expires_s=max(self.expires_s, other.expires_s),
            ends_s=max(self.ends_s, other.ends_s),
        )

    def conflicts(
        self, box: Box, band: DepthBand, *, start_s: float, now_s: float, guard_s: float
    ) -> bool:
        """A footprint needed from ``start_s`` meets this reservation: the boxes and the bands
        overlap, and the window starts before this one ends (an overrunning window ends no
        sooner than now), with ``guard_s`` to spare."""
        if not (self.box.overlaps(box) and self.band.overlaps(band)):
            return False
        return start_s < max(self.ends_s, now_s) + guard_s

    def message(self, now_s: float, *, with_box: bool = True) -> dict[str, Any]:
        """The ``d2caf.Reservation`` of this state (without its box when the peers derive it
        from the task's definition)."""
        out: dict[str, Any] = {"vehicle": self.vehicle, "task_id": self.task_id.to_message()}
        if with_box:
            out["box"] = {
                "east_m": (self.box.east_min_m + self.box.east_max_m) / 2.0,
                "north_m": (self.box.north_min_m + self.box.north_max_m) / 2.0,
                "half_east_m": min((self.box.east_max_m - self.box.east_min_m) / 2.0, _MAX_HALF_M),
                "half_north_m": min(
                    (self.box.north_max_m - self.box.north_min_m) / 2.0, _MAX_HALF_M
                ),
            }
        out.update(
            top_m=self.band.top_m,
            thickness_m=self.band.bottom_m - self.band.top_m,
            ends_in_s=min(max(self.ends_s - now_s, 0.0), _MAX_ENDS_IN_S),
            priority=self.priority,
        )
        return out


def _order(r: Reservation) -> tuple[Any, ...]:
    # the fields not joined one by one, under one total order: a join of its own
    return (r.box, r.band, r.priority)


def winner(a: Reservation, b: Reservation) -> Reservation:
    """The yield rule, the same on every instance: the higher task priority keeps the water,
    then the lower vehicle id."""
    return min(a, b, key=lambda r: (-r.priority, r.vehicle))


def _on_grid(box: Box, band: DepthBand) -> tuple[Box, DepthBand]:
    """The box and band as the message carries them, grown (never shrunk) to its grid."""

    def axis(low: float, high: float) -> tuple[float, float]:
        centre = round((low + high) / 2.0 / _GRID_M) * _GRID_M
        half = math.ceil(max(centre - low, high - centre) / _GRID_M - 1e-9) * _GRID_M
        half = min(half, _MAX_HALF_M)
        return centre - half, centre + half

    east = axis(box.east_min_m, box.east_max_m)
    north = axis(box.north_min_m, box.north_max_m)
    top = max(0.0, math.floor(band.top_m / _DEPTH_GRID_M) * _DEPTH_GRID_M)
    thickness = min(math.ceil((band.bottom_m - top) / _DEPTH_GRID_M - 1e-9) * _DEPTH_GRID_M, 62.0)
    return Box(east[0], north[0], east[1], north[1]), DepthBand(top, top + thickness)


def footprint_of(task: Task, params: PlanParams, settings: WaterspaceSettings) -> Footprint:
    """The waterspace ``task`` needs when flown with ``params``: its plan's bounding box grown
    by the margin, its waypoints' depths widened by the band; on the message's grid.
    ``UsageError`` when the task has no plan."""
    plan = plan_task(task, replace(params, avoid=None))
    if not plan:
        raise UsageError(f"task {task.id} has no waypoint: no footprint")
    box = Box.around(((p.east_m, p.north_m) for p in plan), settings.margin_m)
    depths = [p.depth_m for p in plan]
    band = DepthBand(
        max(0.0, min(depths) - settings.band_half_m), max(depths) + settings.band_half_m
    )
    grid_box, grid_band = _on_grid(box, band)
    return Footprint(grid_box, grid_band)


def reservation_from_message(
    message: Mapping[str, Any], *, now_s: float, lifetime_s: float, box: Box | None = None
) -> Reservation:
    """A decoded ``d2caf.Reservation`` heard at ``now_s``, with ``box`` (the one derived from its
    task) when it carries none; ``DecodeError`` naming what is wrong."""
    try:
        said = message.get("box")
        if said is not None:
            east, north = float(said["east_m"]), float(said["north_m"])
            half_e, half_n = float(said["half_east_m"]), float(said["half_north_m"])
            box = Box(east - half_e, north - half_n, east + half_e, north + half_n)
        if box is None:
            raise DecodeError("d2caf.Reservation: no box, and none derived from its task")
        top = float(message["top_m"])
        return Reservation(
            vehicle=int(message["vehicle"]),
            task_id=TaskId.from_message(message["task_id"]),
            box=box,
            band=DepthBand(top, top + float(message["thickness_m"])),
            priority=int(message["priority"]),
            ends_s=now_s + float(message["ends_in_s"]),
            expires_s=now_s + lifetime_s,
        )
    except (KeyError, TypeError, ValueError, AttributeError, D2cafError) as exc:
        if isinstance(exc, DecodeError):
            raise
        raise DecodeError(f"d2caf.Reservation: {exc}") from exc


class ReservationTable:
    """The reservations an instance knows, its own and those heard, merged by join."""

    def __init__(self, *, forget_after_s: float = 7200.0) -> None:
        self._entries: dict[tuple[int, TaskId], Reservation] = {}
        self.forget_after_s = forget_after_s
        """A dead reservation is forgotten this long after it expired."""

    def merge(self, reservation: Reservation) -> Reservation:
        """Join a state in; gives the merged state."""
        held = self._entries.get(reservation.key)
        merged = reservation if held is None else held.join(reservation)
        self._entries[reservation.key] = merged
        return merged

    def get(self, vehicle: int, task_id: TaskId) -> Reservation | None:
        return self._entries.get((vehicle, task_id))

    def entries(self) -> list[Reservation]:
        return sorted(self._entries.values())

    def live(self, now_s: float, *, exclude: Iterable[int] = ()) -> list[Reservation]:
        """The live reservations of vehicles not in ``exclude``."""
        skip = set(exclude)
        return [r for r in self.entries() if r.vehicle not in skip and r.live(now_s)]

    def forget(self, now_s: float) -> None:
        for key, entry in list(self._entries.items()):
            if now_s - entry.expires_s > self.forget_after_s:
                del self._entries[key]
