"""The VehicleAdapter: how d2caf invokes a vehicle's own autonomy (paper III.D, Fig. 6).

Vehicles know missions, waypoints and guidance modes; d2caf knows tasks. An adapter turns one into
the other and keeps the task-centric state (which task, its phase and progress, done or failed
and why) for vehicles that have no notion of a task id. The base class does that bookkeeping; an
integrator implements five hooks:

===============================  ===============================================================
``capabilities(now_s)``           the task types the vehicle can do now (they change: a sensor fails)
``predict(task, now_s)``          expected duration, energy, feasibility (and why not)
``start_task(task, now_s)``       make the vehicle do the task (upload a mission, send a command)
``stop_task(now_s)``              stop it (hold, or clear the mission)
``poll(now_s)``                   read the vehicle: its :class:`VehicleStatus` and how the task goes
===============================  ===============================================================

Hooks raise :class:`~d2caf.errors.AdapterError` (driver errors chained) when the vehicle refuses
or cannot be reached. Time is always given: the same adapter runs in the simulator and at sea.

One optional hook, ``reattach(task, now_s)``, lets an adapter restarted mid-task check that the
vehicle still does the task it was given (see :meth:`VehicleAdapter.resume`).

The base class fails a running task on its own when the vehicle stops making progress for
``stall_timeout_s`` or, when ``link_timeout_s`` is set, when no status has come from the vehicle
for that long (``poll`` returns a status only when something new was read).
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from d2caf.errors import AdapterError
from d2caf.tasks import FailReason, Task, TaskId

__all__ = [
    "Poll",
    "Prediction",
    "TaskPhase",
    "TaskProgress",
    "VehicleAdapter",
    "VehicleStatus",
]


@dataclass(frozen=True)
class VehicleStatus:
    """What a vehicle says of itself: where it is, how it moves, what energy it has left."""

    time_s: float
    east_m: float
    north_m: float
    depth_m: float
    heading_deg: float
    speed_mps: float
    energy_pct: float
    faults: tuple[str, ...] = ()


@dataclass(frozen=True)
class Prediction:
    """The vehicle's own estimate for one task (foreign members are estimated by simpler models)."""

    feasible: bool
    duration_s: float = 0.0
    energy_wh: float = 0.0
    coverage: float | None = None
    reason: str = ""


class TaskPhase(enum.StrEnum):
    """Where the vehicle is with the task d2caf gave it, as the adapter follows it."""

    IDLE = "idle"
    """No task."""
    RUNNING = "running"
    """Started and not finished."""
    DONE = "done"
    FAILED = "failed"
    """It failed; ``reason`` says why (the vehicle's word, a timeout, heartbeat loss, ...)."""
    STOPPED = "stopped"
    """Stopped by d2caf (cancel, yield)."""


@dataclass(frozen=True)
class TaskProgress:
    """Task-centric state kept by the adapter for vehicles that know no task ids."""

    task_id: TaskId | None = None
    phase: TaskPhase = TaskPhase.IDLE
    progress_pct: float = 0.0
    reason: str = ""
    started_s: float | None = None
    updated_s: float | None = None
    remaining_s: float | None = None
    fail_code: int = FailReason.UNSPECIFIED
    """Failed only: the :class:`~d2caf.tasks.FailReason` (or domain code) told to the squad."""


@dataclass(frozen=True)
class Poll:
    """What :meth:`VehicleAdapter.poll` read from the vehicle.

    ``status`` is None when nothing new came from the vehicle since the last poll (the base class
    times the link out on that). ``failed_reason`` fails the running task; ``fail_code`` says
    which :class:`~d2caf.tasks.FailReason` the squad hears.
    """

    status: VehicleStatus | None = None
    progress_pct: float | None = None
    remaining_s: float | None = None
    finished: bool = False
    failed_reason: str | None = None
    fail_code: int = FailReason.VEHICLE_FAULT
    details: Mapping[str, Any] = field(default_factory=dict)


class VehicleAdapter(ABC):
    """Base of every adapter: implement the five hooks; the rest is done here."""

    def __init__(
        self,
        *,
        vehicle_id: int,
        name: str = "vehicle",
        stall_timeout_s: float = 600.0,
        link_timeout_s: float | None = None,
    ):
        self.vehicle_id = vehicle_id
        self.name = name
        self.stall_timeout_s = stall_timeout_s
        self.link_timeout_s = link_timeout_s
        self._progress = TaskProgress()
        self._status: VehicleStatus | None = None
        self._last_change_s: float | None = None
        self._last_heard_s: float | None = None
        self._closed = False

    # -- the five hooks ----------------------------------------------------------------------------
    @abstractmethod
    def capabilities(self, now_s: float) -> frozenset[str]:
        """The task types the vehicle can do now."""

    @abstractmethod
    def predict(self, task: Task, now_s: float) -> Prediction:
        """The vehicle's estimate for ``task``."""

    @abstractmethod
    def start_task(self, task: Task, now_s: float) -> None:
        """Make the vehicle do ``task``; raise ``AdapterError`` if it refuses."""

    @abstractmethod
    def stop_task(self, now_s: float) -> None:
        """Stop the current task (hold or clear)."""

    @abstractmethod
    def poll(self, now_s: float) -> Poll:
        """Read the vehicle."""

    def reattach(self, task: Task, now_s: float) -> bool:
        """After a restart: is the vehicle still on ``task``? (default: trust it is)."""
        return True

    def predict_folded(
        self, primary: Task, secondaries: Sequence[Task], now_s: float
    ) -> Prediction:
        """The cost of the running ``primary`` with ``secondaries`` folded in (parallel
        execution, :mod:`d2caf.agent_tasks`): the duration is until the last secondary is done.

        The default costs the combined plan with the shared geometry (:func:`d2caf.plans.
        predict_folded`) and the adapter's ``performance`` and ``plan_params`` (or ``plan``):
        what is left of the primary (its ``remaining_s``, else its prediction scaled by the
        progress), then each secondary's plan from where the one before ends."""
        from d2caf.plans import (
            PerformanceModel,
            PlanParams,
            predict_folded,
        )  # plans imports this module

        model = getattr(self, "performance", None)
        model = model if isinstance(model, PerformanceModel) else PerformanceModel()
        params = next(
            (
                p
                for p in (getattr(self, "plan_params", None), getattr(self, "plan", None))
                if isinstance(p, PlanParams)
            ),
            PlanParams(),
        )
        left_s = self._progress.remaining_s
        if self._progress.task_id != primary.id or left_s is None:
            whole = self.predict(primary, now_s)
            if not whole.feasible:
                return whole
            done = self._progress.progress_pct if self._progress.task_id == primary.id else 0.0
            left_s = whole.duration_s * max(0.0, 1.0 - done / 100.0)
        return predict_folded(left_s, primary, secondaries, model, params)

    # -- the generic work ------------------------------------------------------------------------
    @property
    def progress(self) -> TaskProgress:
        return self._progress

    @property
    def status(self) -> VehicleStatus | None:
        return self._status

    @property
    def busy(self) -> bool:
        return self._progress.phase is TaskPhase.RUNNING

    @property
    def last_heard_s(self) -> float | None:
        """When the vehicle last said something (a poll with a status)."""
        return self._last_heard_s

    def execute(self, task: Task, now_s: float) -> TaskProgress:
        """Start ``task`` (stopping the one in progress first, if any)."""
        if self._closed:
            raise AdapterError(f"{self.name}: the adapter is closed")
        if task.task_type not in self.capabilities(now_s):
            raise AdapterError(f"{self.name}: cannot do {task.task_type} tasks now")
        if self.busy:
            self.cancel(now_s, reason=f"replaced by task {task.id}")
        self.start_task(task, now_s)
        self._progress = TaskProgress(task.id, TaskPhase.RUNNING, 0.0, "", now_s, now_s)
        self._last_change_s = now_s
        if self._last_heard_s is None:
            self._last_heard_s = now_s
        return self._progress

    def resume(
        self,
        task: Task,
        now_s: float,
        *,
        progress_pct: float = 0.0,
        started_s: float | None = None,
    ) -> TaskProgress:
        """Take up ``task`` again after a restart of the adapter (the vehicle went on with it).

        The vehicle is not told anything: :meth:`reattach` asks it whether it is still on the
        task; if not, the task is failed with that reason.
        """
        if self._closed:
            raise AdapterError(f"{self.name}: the adapter is closed")
        self._last_change_s = self._last_heard_s = now_s
        started = now_s if started_s is None else started_s
        try:
            still_on = self.reattach(task, now_s)
        except AdapterError as exc:
            still_on, why = False, f"vehicle unreachable after restart: {exc}"
        else:
            why = "the vehicle is no longer on the task after a restart"
        if still_on:
            self._progress = TaskProgress(
                task.id, TaskPhase.RUNNING, progress_pct, "", started, now_s
            )
        else:
            self._progress = TaskProgress(
                task.id,
                TaskPhase.FAILED,
                progress_pct,
                why,
                started,
                now_s,
                fail_code=FailReason.VEHICLE_FAULT,
            )
        return self._progress

    def cancel(self, now_s: float, *, reason: str = "cancelled") -> TaskProgress:
        """Stop the task in progress, if any; the progress records why."""
        if self.busy:
            self.stop_task(now_s)
            self._progress = replace(
                self._progress, phase=TaskPhase.STOPPED, reason=reason, updated_s=now_s
            )
        return self._progress

    def update(self, now_s: float) -> TaskProgress:
        """Poll the vehicle and bring the task-centric state up to date."""
        if self._closed:
            return self._progress
        try:
            polled = self.poll(now_s)
        except AdapterError as exc:
            if self.busy:
                self._mark_failed(now_s, f"vehicle unreachable: {exc}", FailReason.UNREACHABLE)
            return self._progress
        if polled.status is not None:
            self._status = polled.status
            self._last_heard_s = now_s
        if not self.busy:
            return self._progress
        heard_s = self._last_heard_s if self._last_heard_s is not None else now_s
        if polled.failed_reason is not None:
            self._mark_failed(now_s, polled.failed_reason, polled.fail_code)
        elif self.link_timeout_s is not None and now_s - heard_s > self.link_timeout_s:
            reason = f"link lost: nothing from the vehicle for {now_s - heard_s:.0f} s"
            self._mark_failed(now_s, reason, FailReason.UNREACHABLE)
        elif polled.finished:
            self._progress = replace(
                self._progress,
                phase=TaskPhase.DONE,
                progress_pct=100.0,
                remaining_s=0.0,
                updated_s=now_s,
            )
        else:
            self._follow_progress(polled, now_s)
        return self._progress

    def _follow_progress(self, polled: Poll, now_s: float) -> None:
        """A running task's progress, and a stop if it stalled for ``stall_timeout_s``."""
        progress = self._progress
        pct = progress.progress_pct if polled.progress_pct is None else polled.progress_pct
        if pct > progress.progress_pct:
            self._last_change_s = now_s
        self._progress = replace(
            progress,
            progress_pct=max(progress.progress_pct, pct),
            remaining_s=polled.remaining_s,
            updated_s=now_s,
        )
        stalled_since = self._last_change_s if self._last_change_s is not None else now_s
        if now_s - stalled_since > self.stall_timeout_s:
            self.stop_task(now_s)
            self._mark_failed(
                now_s, f"no progress for {self.stall_timeout_s:.0f} s", FailReason.TIMEOUT
            )

    def _mark_failed(self, now_s: float, reason: str, fail_code: int) -> None:
        self._progress = replace(
            self._progress,
            phase=TaskPhase.FAILED,
            reason=reason,
            updated_s=now_s,
            fail_code=fail_code,
        )

    def close(self, now_s: float | None = None) -> None:
        """Stop any task and release the vehicle link; safe to call twice."""
        if self._closed:
            return
        if self.busy and now_s is not None:
            self.cancel(now_s, reason="shutting down")
        self._closed = True
        self.release()

    def release(self) -> None:  # noqa: B027 - optional: adapters with a link close it here
        """Release the vehicle link (sockets, buses)."""
