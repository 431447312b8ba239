"""Waterspace management: who holds which water, so that two vehicles never work the same
place at the same depth at the same time (the design: ``docs/waterspace.md``).

A vehicle that starts a task *reserves* the waterspace the task needs: the bounding box of the
task's plan (:func:`d2caf.plans.plan_task`, grown by a margin) times the depth band of its
waypoints, until the task's expected end. The reservation goes out as a ``d2caf.Reservation``
(message 8 of ``protocol_specs/d2caf_specs/d2caf.yaml``, 12 bytes), is said again one status
period after it was made, before its window ends if the task runs on, and at least every
:attr:`WaterspaceSettings.renew_periods` status periods, and is released when it ends: the
task's outcome, which the squad hears anyway, releases it everywhere, so a release costs no
message. A peer keeps what it hears in a :class:`ReservationTable`; a reservation neither
renewed nor backed by anything heard of its vehicle's instance within its lifetime (the vehicle
fell silent) expires there.

What the squad does with the table:

- **No start into a conflict.** :meth:`Waterspace.screen` marks infeasible, for an allocator,
  every task whose footprint overlaps a live reservation of another vehicle in a depth band
  that overlaps too and a window that overlaps too (a later window or another depth band
  resolve a conflict). Every allocator reads its own predictions' feasibility, so L-ALLIANCE,
  the auction and solo all keep out.
- **Double reservations** (a partition that heals, two vehicles that decided in the same
  instant) are settled by one rule that every instance applies to the same messages: the
  higher task priority keeps the water, then the lower vehicle id; the other yields
  (:meth:`Waterspace.must_yield`) and its allocator chooses again. A peer heard again after a
  silence is told the reservations held here at once, so this takes one allocation period
  after the first frame gets through.
- **Routes.** :class:`d2caf.waterspace_routes.WaterspaceRouter` gives a vehicle's adapter an
  :class:`~d2caf.plans.Avoidance` that routes every leg of its plans around the boxes of the
  others' live reservations in its depth band and around the operator's no-go zones, and
  refuses a plan that goes into a no-go zone or beyond the depth limits.

The merge is a join (:meth:`Reservation.join`): whatever the order and however many copies of
the messages are heard, the table ends the same. Sans-I/O: every method takes the time.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

from d2caf.adapter import Prediction, TaskProgress, VehicleStatus
from d2caf.allocation.base import Decision, DecisionKind
from d2caf.errors import D2cafError, DecodeError, UsageError
from d2caf.link.queue import QueuePolicy
from d2caf.plans import PerformanceModel, PlanParams, plan_task, predict_plan
from d2caf.tasks import Task, TaskId, TaskManager, TaskState
from d2caf.waterspace_geometry import Box, DepthBand

__all__ = [
    "RESERVATION_KEY",
    "RESERVATION_QUEUE_POLICY",
    "Footprint",
    "NoGoZone",
    "Reservation",
    "ReservationTable",
    "Waterspace",
    "WaterspaceCounts",
    "WaterspaceSettings",
    "footprint_of",
    "plan_params_of",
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
_HELD = frozenset({TaskState.CLAIMED, TaskState.ACTIVE})
_ENDED = frozenset({TaskState.DONE, TaskState.FAILED, TaskState.ABANDONED, TaskState.CANCELLED})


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
    """A held reservation is said again every this many status periods at most (it is also said
    one period after it is made, and again before its window ends if the task runs on)."""
    lifetime_periods: float = 12.0
    """A reservation whose vehicle's instance has not been heard (any message) for this many
    status periods, and that was not renewed meanwhile, has expired; so has one that many
    periods past its window's end."""
    window_guard_s: float = 300.0
    """A later window resolves a conflict only if it starts this long after the other ends."""
    no_go: tuple[NoGoZone, ...] = ()
    min_depth_m: float = 0.0
    max_depth_m: float = 11000.0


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

    def message(self, now_s: float) -> dict[str, Any]:
        """The ``d2caf.Reservation`` of this state."""
        east = (self.box.east_min_m + self.box.east_max_m) / 2.0
        north = (self.box.north_min_m + self.box.north_max_m) / 2.0
        return {
            "vehicle": self.vehicle,
            "task_id": self.task_id.to_message(),
            "east_m": east,
            "north_m": north,
            "half_east_m": min((self.box.east_max_m - self.box.east_min_m) / 2.0, _MAX_HALF_M),
            "half_north_m": min((self.box.north_max_m - self.box.north_min_m) / 2.0, _MAX_HALF_M),
            "top_m": self.band.top_m,
            "thickness_m": self.band.bottom_m - self.band.top_m,
            "ends_in_s": min(max(self.ends_s - now_s, 0.0), _MAX_ENDS_IN_S),
            "priority": self.priority,
            "released": self.released,
        }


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
    message: Mapping[str, Any], *, now_s: float, lifetime_s: float
) -> Reservation:
    """A decoded ``d2caf.Reservation`` heard at ``now_s``; ``DecodeError`` naming what is wrong."""
    try:
        east, north = float(message["east_m"]), float(message["north_m"])
        half_e, half_n = float(message["half_east_m"]), float(message["half_north_m"])
        top = float(message["top_m"])
        return Reservation(
            vehicle=int(message["vehicle"]),
            task_id=TaskId.from_message(message["task_id"]),
            box=Box(east - half_e, north - half_n, east + half_e, north + half_n),
            band=DepthBand(top, top + float(message["thickness_m"])),
            priority=int(message["priority"]),
            ends_s=now_s + float(message["ends_in_s"]),
            expires_s=now_s + lifetime_s,
            released=bool(message["released"]),
        )
    except (KeyError, TypeError, ValueError, D2cafError) as exc:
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


class _AgentLike(Protocol):
    @property
    def name(self) -> str: ...
    @property
    def vehicle_id(self) -> int: ...
    @property
    def adapter(self) -> Any: ...


@dataclass
class WaterspaceCounts:
    """What an instance did and saw (the simulator's report sums them)."""

    made: int = 0
    renewed: int = 0
    released: int = 0
    expired: int = 0
    """Reservations of others that died unrenewed and unreleased."""
    resolved: int = 0
    """Double reservations this instance's vehicles yielded by the rule."""
    blocked: int = 0
    """Starts the screen refused (a task in another's live waterspace), counted per decision."""


@dataclass
class _Held:
    reservation: Reservation
    renew_s: float


@dataclass
class Waterspace:
    """One instance's waterspace manager (see the module documentation)."""

    settings: WaterspaceSettings
    status_period_s: float
    table: ReservationTable = field(default_factory=ReservationTable)
    counts: WaterspaceCounts = field(default_factory=WaterspaceCounts)
    now_s: float = -math.inf
    """The latest time this manager was told (its routers plan at it)."""
    _held: dict[int, _Held] = field(default_factory=dict)
    _heard_s: dict[int, float] = field(default_factory=dict)
    _source: dict[tuple[int, TaskId], int] = field(default_factory=dict)
    _expired: set[tuple[int, TaskId]] = field(default_factory=set)
    _ended: set[TaskId] = field(default_factory=set)

    @property
    def lifetime_s(self) -> float:
        return self.settings.lifetime_periods * self.status_period_s

    @property
    def renew_s(self) -> float:
        return self.settings.renew_periods * self.status_period_s

    def held(self) -> list[Reservation]:
        """The reservations this instance's vehicles hold now."""
        return [h.reservation for h in self._held.values()]

    # -- messages in --------------------------------------------------------------------------------
    def heard(
        self, message: Mapping[str, Any], now_s: float, *, source: int | None = None
    ) -> Reservation | None:
        """A ``d2caf.Reservation`` heard from instance ``source``; our own vehicles' come back
        from relays and are left alone (this instance knows them best)."""
        self.now_s = max(self.now_s, now_s)
        reservation = reservation_from_message(message, now_s=now_s, lifetime_s=self.lifetime_s)
        if reservation.vehicle in self._held:
            return None
        if source is not None:
            self._source[reservation.key] = source
            self.heard_from(source, now_s)
        return self.table.merge(reservation)

    def heard_from(self, source: int, now_s: float) -> None:
        """Any message of instance ``source``: its reservations live on while it talks."""
        self._heard_s[source] = max(self._heard_s.get(source, -math.inf), now_s)

    def _alive(self, reservation: Reservation, now_s: float) -> bool:
        if reservation.released or reservation.task_id in self._ended:
            return False
        if reservation.vehicle in self._held or now_s < reservation.expires_s:
            return True
        source = self._source.get(reservation.key)
        heard_s = -math.inf if source is None else self._heard_s.get(source, -math.inf)
        lifetime_s = self.lifetime_s
        return now_s < heard_s + lifetime_s and now_s < reservation.ends_s + lifetime_s

    def lives_until_s(self, reservation: Reservation) -> float:
        """When a live reservation dies if nothing more is heard (inf: held by our vehicle)."""
        if reservation.vehicle in self._held:
            return math.inf
        source = self._source.get(reservation.key)
        heard_s = -math.inf if source is None else self._heard_s.get(source, -math.inf)
        end_s = min(heard_s, reservation.ends_s) + self.lifetime_s
        return max(reservation.expires_s, end_s)

    def catch_up(self, now_s: float) -> None:
        """A peer heard again after a silence: say what we hold at once, so that a double
        reservation made meanwhile is settled now, not at the next renewal."""
        for held in self._held.values():
            held.renew_s = min(held.renew_s, now_s)

    # -- the step --------------------------------------------------------------------------------
    def step(
        self, now_s: float, agents: Sequence[_AgentLike], tasks: TaskManager | None
    ) -> list[tuple[str, dict[str, Any]]]:
        """Reserve, renew and release for the agents' current tasks; the messages to send."""
        self.now_s = max(self.now_s, now_s)
        out: list[tuple[str, dict[str, Any]]] = []
        if not self.settings.enabled or tasks is None:
            return out
        for agent in agents:
            task = _current_task(agent, tasks)
            held = self._held.get(agent.vehicle_id)
            if held is not None and (task is None or task.id != held.reservation.task_id):
                self._release(agent.vehicle_id)
                held = None
            if task is None:
                continue
            if held is None:
                reservation = self._reserve(agent, task, now_s)
                if reservation is None:
                    continue
                self.counts.made += 1
                # said again one status period later: one lost frame must not leave the squad
                # blind to it until the first renewal
                first_renewal_s = now_s + self.status_period_s
                self._held[agent.vehicle_id] = _Held(reservation, first_renewal_s)
                out.append((RESERVATION_KEY, reservation.message(now_s)))
            elif now_s >= held.renew_s:
                renewed = replace(
                    held.reservation,
                    ends_s=now_s + _remaining_s(agent, task, now_s),
                    expires_s=now_s + self.lifetime_s,
                )
                held.reservation = self.table.merge(renewed)
                # again before peers would give it up, a lifetime past the window's end (the
                # task overran its estimate), and at the latest renew_s on
                before_end_s = renewed.ends_s + self.lifetime_s - 2 * self.status_period_s
                held.renew_s = max(
                    now_s + self.status_period_s, min(now_s + self.renew_s, before_end_s)
                )
                self.counts.renewed += 1
                out.append((RESERVATION_KEY, held.reservation.message(now_s)))
        self._count_expired(now_s, tasks)
        return out

    def _reserve(self, agent: _AgentLike, task: Task, now_s: float) -> Reservation | None:
        try:
            footprint = footprint_of(task, plan_params_of(agent.adapter), self.settings)
        except UsageError:
            return None  # a task with no plan needs no water
        reservation = Reservation(
            vehicle=agent.vehicle_id,
            task_id=task.id,
            box=footprint.box,
            band=footprint.band,
            priority=task.priority,
            ends_s=now_s + _remaining_s(agent, task, now_s),
            expires_s=now_s + self.lifetime_s,
        )
        return self.table.merge(reservation)

    def _release(self, vehicle_id: int) -> None:
        """The task ended: the squad hears it from the task's outcome (every end of a task is
        announced: done, failed, abandoned, cancelled), so no message of its own is sent."""
        held = self._held.pop(vehicle_id)
        self.table.merge(replace(held.reservation, released=True))
        self.counts.released += 1

    def _count_expired(self, now_s: float, tasks: TaskManager) -> None:
        # a task's outcome heard ends its reservations (if it is reopened and taken again by
        # the same vehicle, its renewals bring the reservation back)
        self._ended = {
            entry.task_id
            for entry in self.table.entries()
            if (task := tasks.get(entry.task_id)) is not None and task.state in _ENDED
        }
        for entry in self.table.entries():
            if entry.task_id in self._ended or entry.released:
                continue
            if not self._alive(entry, now_s) and entry.key not in self._expired:
                self._expired.add(entry.key)
                self.counts.expired += 1
        self.table.forget(now_s)

    # -- what allocators and plans see ------------------------------------------------------------
    def live(self, now_s: float, *, exclude: Iterable[int] = ()) -> list[Reservation]:
        """The live reservations of vehicles not in ``exclude``: not released, for a task whose
        outcome this instance has not heard, and renewed within the lifetime or of an instance
        heard within it (and not a lifetime past the window's end)."""
        skip = set(exclude)
        return [r for r in self.table.entries() if r.vehicle not in skip and self._alive(r, now_s)]

    def screen(
        self,
        vehicle_id: int,
        predictions: Mapping[TaskId, Prediction],
        tasks: Iterable[Task],
        params: PlanParams,
        now_s: float,
        *,
        running: TaskId | None = None,
    ) -> dict[TaskId, Prediction]:
        """The own predictions with every task that would start into another vehicle's live
        waterspace made infeasible (the running task is left alone: see :meth:`must_yield`)."""
        self.now_s = max(self.now_s, now_s)
        if not self.settings.enabled:
            return dict(predictions)
        others = self.live(now_s, exclude=(vehicle_id,))
        by_id = {task.id: task for task in tasks}
        out = dict(predictions)
        if not others:
            return out
        for task_id, prediction in predictions.items():
            task = by_id.get(task_id)
            if task is None or task_id == running or not prediction.feasible:
                continue
            try:
                footprint = footprint_of(task, params, self.settings)
            except UsageError:
                continue
            for other in others:
                if other.task_id == task_id:
                    continue  # the task itself: who does it is the allocator's business
                if other.conflicts(
                    footprint.box,
                    footprint.band,
                    start_s=now_s,
                    now_s=now_s,
                    guard_s=self.settings.window_guard_s,
                ):
                    self.counts.blocked += 1
                    out[task_id] = Prediction(
                        False,
                        prediction.duration_s,
                        prediction.energy_wh,
                        reason=f"waterspace held by vehicle {other.vehicle} for {other.task_id}",
                    )
                    break
        return out

    def must_yield(self, vehicle_id: int, now_s: float) -> Reservation | None:
        """The reservation of another vehicle that wins over the one ``vehicle_id`` holds (the
        yield rule), or None: then the vehicle may go on."""
        held = self._held.get(vehicle_id)
        if held is None or not self.settings.enabled:
            return None
        own = held.reservation
        for other in self.live(now_s, exclude=(vehicle_id,)):
            if other.task_id == own.task_id:
                continue
            overlaps = other.box.overlaps(own.box) and other.band.overlaps(own.band)
            if overlaps and winner(own, other) is other:
                self.counts.resolved += 1
                return other
        return None

    def yields(self, vehicle_id: int, running: TaskId | None, now_s: float) -> list[Decision]:
        """A YIELD of the running task when another vehicle's reservation wins over ours (the
        allocator chooses again at its next decision), else nothing."""
        other = self.must_yield(vehicle_id, now_s)
        if other is None or running is None:
            return []
        reason = f"waterspace: vehicle {other.vehicle} keeps it for {other.task_id} (yield rule)"
        return [Decision(DecisionKind.YIELD, running, reason)]

    def obstacles(self, vehicle_id: int, now_s: float) -> list[tuple[Box, DepthBand]]:
        """What a plan of ``vehicle_id`` keeps out of: the others' live reservations."""
        if not self.settings.enabled:
            return []
        return [(r.box, r.band) for r in self.live(now_s, exclude=(vehicle_id,))]


def plan_params_of(adapter: Any) -> PlanParams:
    """The plan parameters an adapter flies with (``plan_params`` or ``plan``), or defaults."""
    for name in ("plan_params", "plan"):
        params = getattr(adapter, name, None)
        if isinstance(params, PlanParams):
            return params
    return PlanParams()


def _current_task(agent: _AgentLike, tasks: TaskManager) -> Task | None:
    """The task the agent's vehicle holds and works on, if any."""
    progress: TaskProgress = agent.adapter.progress
    if progress.task_id is None:
        return None
    task = tasks.get(progress.task_id)
    if task is None or task.state not in _HELD or task.vehicle != agent.vehicle_id:
        return None
    return task


def _remaining_s(agent: _AgentLike, task: Task, now_s: float) -> float:
    """How long the task still needs: the adapter's word, else the plan's cost from here."""
    remaining = agent.adapter.progress.remaining_s
    if isinstance(remaining, (int, float)) and math.isfinite(remaining):
        return float(remaining)
    status: VehicleStatus | None = agent.adapter.status
    start = (task.east_m, task.north_m) if status is None else (status.east_m, status.north_m)
    model = getattr(agent.adapter, "performance", None)
    if not isinstance(model, PerformanceModel):
        model = PerformanceModel()
    try:
        plan = plan_task(task, replace(plan_params_of(agent.adapter), avoid=None))
    except UsageError:
        return 0.0
    del now_s
    return predict_plan(start, plan, model).duration_s
