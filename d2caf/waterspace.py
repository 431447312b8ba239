"""Waterspace management: who holds which water, so that two vehicles never work the same
place at the same depth at the same time (the design: ``docs/waterspace.md``).

A vehicle that starts a task *reserves* the waterspace the task needs: the bounding box of the
task's plan (:func:`d2caf.plans.plan_task`, grown by a margin) times the depth band of its
waypoints, until the task's expected end. Mostly this costs no byte: a peer derives the
reservation from the task's claim and definition, which it hears anyway, and the vehicle's band
(:mod:`d2caf.waterspace_implicit`). Only what cannot be derived goes out, as a
``d2caf.Reservation`` (message 8 of ``protocol_specs/d2caf_specs/d2caf.yaml``: 7 bytes, 12 with
a box), said twice (one status period apart) and again to a peer heard after a silence. The
task's outcome, which the squad hears anyway, releases it everywhere. A peer keeps what it
hears in a :class:`ReservationTable`; a reservation of a vehicle not heard within its lifetime
(it fell silent) expires there.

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
  refuses a plan that goes into a no-go zone or beyond the depth limits. A reservation that
  becomes known while a vehicle is on its way to its task's water, across the way, has the
  task planned again from where the vehicle is (:mod:`d2caf.waterspace_transit`).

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
from d2caf.plans import PerformanceModel, PlanParams, plan_task, predict_plan
from d2caf.tasks import Task, TaskId, TaskManager, TaskState
from d2caf.waterspace_geometry import Box, DepthBand
from d2caf.waterspace_implicit import (
    BAND_COPIES,
    WHOLE_COLUMN,
    Collaborators,
    VehicleBands,
    default_band,
    held_tasks,
    implied_box,
    needs_saying,
)
from d2caf.waterspace_model import (
    RESERVATION_KEY,
    RESERVATION_QUEUE_POLICY,
    Footprint,
    NoGoZone,
    Reservation,
    ReservationTable,
    WaterspaceSettings,
    footprint_of,
    reservation_from_message,
    winner,
)
from d2caf.waterspace_transit import replan_transit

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

_HELD = frozenset({TaskState.CLAIMED, TaskState.ACTIVE})
_ENDED = frozenset({TaskState.DONE, TaskState.FAILED, TaskState.ABANDONED, TaskState.CANCELLED})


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
    implicit: int = 0
    """Reservations made that needed no message (the peers derive them)."""
    sent: int = 0
    """``d2caf.Reservation`` messages sent."""
    renewed: int = 0
    """Messages that said a held reservation again (its repeat, a catch-up)."""
    released: int = 0
    expired: int = 0
    """Reservations of others that died unreleased (their vehicle fell silent)."""
    resolved: int = 0
    """Double reservations this instance's vehicles yielded by the rule."""
    blocked: int = 0
    """Starts the screen refused (a task in another's live waterspace), counted per decision."""
    rerouted: int = 0
    """Transits planned again around water reserved after their plan was made."""


@dataclass
class _Held:
    reservation: Reservation
    say_s: float
    """When it is said (again): infinity when the peers derive it."""
    with_box: bool = False
    routed_around: set[tuple[int, TaskId]] = field(default_factory=set)
    """The others' reservations live when the task's plan was made (its route knows them)."""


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
    tasks: TaskManager | None = None
    """The instance's tasks (the implicit reservations follow from the held ones)."""
    collaborators: Collaborators | None = None
    """When each other vehicle was last heard, and its depth."""
    _own: set[int] = field(default_factory=set)
    _bands: VehicleBands = field(default_factory=VehicleBands)
    _said: VehicleBands = field(default_factory=VehicleBands)
    _copies: dict[int, int] = field(default_factory=dict)
    _unplaced: dict[tuple[int, TaskId], list[tuple[dict[str, Any], float]]] = field(
        default_factory=dict
    )

    @property
    def lifetime_s(self) -> float:
        return self.settings.lifetime_periods * self.status_period_s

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
        box = None
        if message.get("box") is None:
            box = self._derived_box(message)
            if box is None:  # its task is not known here yet: placed once it is
                key = (int(message.get("vehicle", -1)), TaskId.from_message(message["task_id"]))
                # every copy is kept: their join is the same in any order
                self._unplaced.setdefault(key, []).append((dict(message), now_s))
                if source is not None:
                    self._source[key] = source
                return None
        reservation = reservation_from_message(
            message, now_s=now_s, lifetime_s=self.lifetime_s, box=box
        )
        if reservation.vehicle in self._held or reservation.vehicle in self._own:
            return None
        if source is not None:
            self._source[reservation.key] = source
            self.heard_from(source, now_s)
        self._bands.merge(reservation.vehicle, reservation.task_id, reservation.band)
        return self.table.merge(reservation)

    def _derived_box(self, message: Mapping[str, Any]) -> Box | None:
        """The box of a message that carries none: its task's implied box (None: unknown)."""
        try:
            task_id = TaskId.from_message(message["task_id"])
            top = float(message["top_m"])
            band = DepthBand(top, top + float(message["thickness_m"]))
        except (KeyError, TypeError, ValueError, D2cafError) as exc:
            raise DecodeError(f"d2caf.Reservation: {exc}") from exc
        task = None if self.tasks is None else self.tasks.get(task_id)
        return None if task is None else implied_box(task, band, self.settings)

    def _place_unplaced(self, now_s: float) -> None:
        for key, copies in list(self._unplaced.items()):
            waiting = [(m, heard_s) for m, heard_s in copies if now_s - heard_s <= self.lifetime_s]
            self._unplaced[key] = waiting
            if not waiting or self._derived_box(waiting[0][0]) is None:
                if not waiting:
                    del self._unplaced[key]
                continue
            del self._unplaced[key]
            for message, heard_s in waiting:
                reservation = reservation_from_message(
                    message,
                    now_s=heard_s,
                    lifetime_s=self.lifetime_s,
                    box=self._derived_box(message),
                )
                if reservation.vehicle not in self._own:
                    self._bands.merge(reservation.vehicle, reservation.task_id, reservation.band)
                    self.table.merge(reservation)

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
        reservation made meanwhile is settled now."""
        for held in self._held.values():
            held.say_s = min(held.say_s, now_s)

    # -- the step --------------------------------------------------------------------------------
    def step(
        self, now_s: float, agents: Sequence[_AgentLike], tasks: TaskManager | None
    ) -> list[tuple[str, dict[str, Any]]]:
        """Reserve, say and release for the agents' current tasks; the messages to send (only
        what the peers cannot derive)."""
        self.now_s = max(self.now_s, now_s)
        out: list[tuple[str, dict[str, Any]]] = []
        if not self.settings.enabled or tasks is None:
            return out
        self.tasks = tasks
        self._own.update(agent.vehicle_id for agent in agents)
        self._place_unplaced(now_s)
        for agent in agents:
            task = _current_task(agent, tasks)
            held = self._held.get(agent.vehicle_id)
            if held is not None and (task is None or task.id != held.reservation.task_id):
                self._release(agent.vehicle_id)
                held = None
            if task is None:
                continue
            if held is None:
                held = self._reserve(agent, task, now_s)
                if held is None:
                    continue
                self._held[agent.vehicle_id] = held
                held.routed_around = {r.key for r in self.live(now_s, exclude=(agent.vehicle_id,))}
                self.counts.made += 1
                if held.say_s == math.inf:
                    self.counts.implicit += 1
                    continue
                # said again one status period later: one lost frame must not leave the squad
                # to guess its band
                out.append(self._say(held, now_s))
                held.say_s = now_s + self.status_period_s
                continue
            self._keep_transit_clear(agent, task, held, now_s)
            if now_s >= held.say_s:
                held.reservation = self.table.merge(
                    replace(
                        held.reservation,
                        ends_s=now_s + _remaining_s(agent, task, now_s),
                        expires_s=now_s + self.lifetime_s,
                    )
                )
                self.counts.renewed += 1
                out.append(self._say(held, now_s))
                held.say_s = math.inf
        self._count_expired(now_s, tasks)
        return out

    def _keep_transit_clear(self, agent: _AgentLike, task: Task, held: _Held, now_s: float) -> None:
        """Plan the task again when its transit crosses water reserved since its plan was made
        (:mod:`d2caf.waterspace_transit`)."""
        status: VehicleStatus | None = agent.adapter.status
        own_box = held.reservation.box
        if status is None:
            return
        position = (float(status.east_m), float(status.north_m))
        if own_box.contains(position):
            return  # at work in its own water: no transit to keep clear
        others = self.live(now_s, exclude=(agent.vehicle_id,))
        if not {r.key for r in others} - held.routed_around:
            return
        params = plan_params_of(agent.adapter)
        crossed = replan_transit(
            agent.adapter, task, params, position, own_box, others, held.routed_around, now_s
        )
        if crossed is not None:
            self.counts.rerouted += 1

    def _say(self, held: _Held, now_s: float) -> tuple[str, dict[str, Any]]:
        reservation = held.reservation
        self._said.merge(reservation.vehicle, reservation.task_id, reservation.band)
        self._copies[reservation.vehicle] = self._copies.get(reservation.vehicle, 0) + 1
        self.counts.sent += 1
        return (RESERVATION_KEY, reservation.message(now_s, with_box=held.with_box))

    def _reserve(self, agent: _AgentLike, task: Task, now_s: float) -> _Held | None:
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
        said_band = self._said.band(agent.vehicle_id)
        derived = said_band or default_band(task, self.settings)
        needed, with_box = needs_saying(footprint.box, footprint.band, task, derived, self.settings)
        if said_band is not None or derived is None:  # the peers rely on a band said
            needed = needed or self._copies.get(agent.vehicle_id, 0) < BAND_COPIES
        return _Held(self.table.merge(reservation), now_s if needed else math.inf, with_box)

    def _release(self, vehicle_id: int) -> None:
        """The task ended: the squad hears it from the task's outcome (every end of a task is
        announced: done, failed, abandoned, cancelled), so no message of its own is sent."""
        held = self._held.pop(vehicle_id)
        self.table.merge(replace(held.reservation, released=True))
        self.counts.released += 1

    def _count_expired(self, now_s: float, tasks: TaskManager) -> None:
        # a task's outcome heard ends its reservations (if it is reopened and taken again by
        # the same vehicle, its claim brings the reservation back)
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
        for vehicle, task in held_tasks(tasks.tasks, self._own, self.collaborators):
            key = (vehicle, task.id)  # an implicit one of a silent vehicle
            heard_s = self._vehicle_heard_s(key[0])
            said = self.table.get(*key)
            silent = math.isfinite(heard_s) and now_s >= heard_s + self.lifetime_s
            if (
                silent
                and key not in self._expired
                and (said is None or not self._alive(said, now_s))
            ):
                self._expired.add(key)
                self.counts.expired += 1
        self.table.forget(now_s)

    def _vehicle_heard_s(self, vehicle: int) -> float:
        """When this instance last heard anything of ``vehicle`` (its instance, or its Status
        relayed)."""
        heard_s = self._heard_s.get(vehicle, -math.inf)
        known = None if self.collaborators is None else self.collaborators.get(vehicle)
        return heard_s if known is None else max(heard_s, known.last_heard_s)

    def _band_of(self, vehicle: int, task: Task) -> DepthBand:
        said = self._bands.band(vehicle)
        if said is not None:
            return said
        return default_band(task, self.settings) or WHOLE_COLUMN

    def _implicit(self, now_s: float) -> list[Reservation]:
        """The reservations that follow from the tasks held by other instances' vehicles heard
        within the lifetime (see :mod:`d2caf.waterspace_implicit`)."""
        if self.tasks is None:
            return []
        out = []
        for vehicle, task in held_tasks(self.tasks.tasks, self._own, self.collaborators):
            heard_s = self._vehicle_heard_s(vehicle)
            if not now_s < heard_s + self.lifetime_s:
                continue
            said = self.table.get(vehicle, task.id)
            if said is not None:
                box, band = said.box, said.band
            else:
                band = self._band_of(vehicle, task)
                implied = implied_box(task, band, self.settings)
                if implied is None:
                    continue
                box = implied
            expires_s = heard_s + self.lifetime_s
            out.append(Reservation(vehicle, task.id, box, band, task.priority, now_s, expires_s))
        return out

    # -- what allocators and plans see ------------------------------------------------------------
    def live(self, now_s: float, *, exclude: Iterable[int] = ()) -> list[Reservation]:
        """The live reservations of vehicles not in ``exclude``: those said (not released, for a
        task whose outcome this instance has not heard, of an instance heard within the lifetime
        and not a lifetime past the window's end) and the implicit ones of held tasks."""
        skip = set(exclude)
        said = [r for r in self.table.entries() if r.vehicle not in skip and self._alive(r, now_s)]
        keys = {r.key for r in said}
        implicit = [r for r in self._implicit(now_s) if r.vehicle not in skip and r.key not in keys]
        return sorted(said + implicit)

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
