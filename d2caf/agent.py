"""The Agent: acts for one vehicle inside an instance (paper Fig. 2).

It binds a :class:`~d2caf.adapter.VehicleAdapter` to the instance's task manager: it announces the
vehicle's ``d2caf.Status`` every ``status_period_s``, turns what the adapter reports of the task in
progress into task transitions (start, progress, done, failed) for the squad, and executes the
tasks its allocator chooses. An agent may run on the vehicle, or on a gateway for a vehicle it
tasks through the vehicle's own command link (detached mode): the agent does not care which.
With parallel execution on, it may hold compatible tasks beside the one the vehicle runs, flown
when that one ends (:mod:`d2caf.agent_tasks`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from d2caf.adapter import Prediction, TaskPhase, TaskProgress, VehicleAdapter
from d2caf.agent_tasks import fold_problem, held_secondaries
from d2caf.errors import AdapterError, D2cafError
from d2caf.tasks import (
    TASK_UPDATE_KEY,
    FailReason,
    Task,
    TaskDictionary,
    TaskId,
    TaskManager,
    TaskState,
    TaskTransition,
    time_of_day_s,
)

__all__ = ["Agent", "AgentStep"]

_EAST_NORTH_LIMIT_M = 32766.0
_SECONDARY_REPEATS = 2
"""How many Statuses after a fold carry the secondary's start again (5 to 6 bytes each)."""


@dataclass
class AgentStep:
    """What one agent step produced: messages to send and task transitions to record."""

    messages: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
    transitions: list[TaskTransition] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)


class Agent:
    """One vehicle's representative in the squad."""

    def __init__(
        self,
        name: str,
        vehicle_id: int,
        adapter: VehicleAdapter,
        dictionary: TaskDictionary,
        *,
        status_period_s: float = 60.0,
        progress_step_pct: float = 50.0,
        parallel: bool = False,
    ) -> None:
        self.name = name
        self.vehicle_id = vehicle_id
        self.adapter = adapter
        self.dictionary = dictionary
        self.status_period_s = status_period_s
        self.progress_step_pct = progress_step_pct
        """A TaskUpdate for progress goes out each time the task moves on by this much (the
        Status carries the finer progress every status period: the link is tens of B/min)."""
        self._last_status_s: float | None = None
        self._reported: TaskProgress = TaskProgress()
        self._resumed = False
        self.parallel = parallel
        """Whether the agent may hold tasks beside the one its vehicle runs."""
        self.secondaries: list[TaskId] = []
        """Tasks held beside the running one, in the order the vehicle will fly them."""
        self._repeats: dict[TaskId, tuple[dict[str, Any], int]] = {}

    def capability_bits(self, now_s: float) -> int:
        names = [name for name in self.adapter.capabilities(now_s) if name in self.dictionary.names]
        return self.dictionary.capability_bits(names)

    # -- acting ----------------------------------------------------------------------------------
    def execute(self, task_id: TaskId, tasks: TaskManager, now_s: float) -> list[TaskTransition]:
        """Claim and start a task (the allocator's decision): the transitions to record and send."""
        task = tasks.get(task_id)
        if task is None:
            raise AdapterError(f"{self.name}: no task {task_id}")
        prediction = self.adapter.predict(task, now_s)
        if not prediction.feasible:
            raise AdapterError(f"{self.name}: task {task_id} is not feasible: {prediction.reason}")
        claim = tasks.claim(
            task_id, now_s=now_s, vehicle=self.vehicle_id, remaining_s=prediction.duration_s
        )
        self.adapter.execute(claim.task, now_s)
        start = tasks.start(task_id, now_s=now_s, vehicle=self.vehicle_id)
        self._reported = self.adapter.progress
        return [claim, start]

    def held(self, tasks: TaskManager) -> list[Task]:
        """The tasks the agent holds: the one its vehicle runs first, then the secondaries."""
        progress = self.adapter.progress
        ids = [progress.task_id] if self.adapter.busy and progress.task_id is not None else []
        held = [tasks.get(task_id) for task_id in [*ids, *self.secondaries]]
        return [task for task in held if task is not None]

    def predict_fold(self, task: Task, tasks: TaskManager, now_s: float) -> Prediction:
        """The combined plan if ``task`` joined the held ones (infeasible, with the reason,
        when the agent may not hold it)."""
        if not self.parallel:
            return Prediction(False, reason="parallel execution is off")
        held = self.held(tasks)
        problem = fold_problem(self.dictionary, task, held, self.adapter.capabilities(now_s))
        if problem:
            return Prediction(False, reason=problem)
        return self.adapter.predict_folded(held[0], [*held[1:], task], now_s)

    def fold(self, task_id: TaskId, tasks: TaskManager, now_s: float) -> list[TaskTransition]:
        """Hold a task beside the running one (the allocator's decision): claim and start it,
        announcing when the combined plan has it done; the vehicle flies it when the tasks
        before it end. ``AdapterError`` when the agent may not hold it."""
        task = tasks.get(task_id)
        if task is None:
            raise AdapterError(f"{self.name}: no task {task_id}")
        combined = self.predict_fold(task, tasks, now_s)
        if not combined.feasible:
            raise AdapterError(f"{self.name}: cannot hold {task_id}: {combined.reason}")
        claim = tasks.claim(
            task_id, now_s=now_s, vehicle=self.vehicle_id, remaining_s=combined.duration_s
        )
        start = tasks.start(task_id, now_s=now_s, vehicle=self.vehicle_id)
        self.secondaries.append(task_id)
        # no Status names a secondary: its start rides again in the frames of the next
        # Statuses, so that a lost update does not leave a teammate free to take it
        self._repeats[task_id] = (start.message, _SECONDARY_REPEATS)
        return [claim, start]

    def _repeat_secondaries(self, out: AgentStep) -> None:
        for task_id, (message, left) in list(self._repeats.items()):
            if task_id not in self.secondaries or left <= 0:
                del self._repeats[task_id]
                continue
            out.messages.append((TASK_UPDATE_KEY, message))
            self._repeats[task_id] = (message, left - 1)

    def _next_secondary(self, tasks: TaskManager, now_s: float, out: AgentStep) -> None:
        """The running task ended: the vehicle flies the next secondary still held."""
        self.secondaries = held_secondaries(self.secondaries, tasks, vehicle_id=self.vehicle_id)
        if self.adapter.busy or not self.secondaries:
            return
        task_id = self.secondaries.pop(0)
        task = tasks.get(task_id)
        if task is None:
            return
        try:
            self.adapter.execute(task, now_s)
        except D2cafError as exc:
            out.errors.append(f"{self.name}: task {task_id}: {exc}")
            out.transitions.append(
                tasks.fail(
                    task_id, reason=FailReason.VEHICLE_FAULT, now_s=now_s, vehicle=self.vehicle_id
                )
            )
            return
        self._reported = self.adapter.progress

    def stop(self, now_s: float, *, reason: str) -> None:
        """Stop the vehicle's task on the allocator's word (yield, give up): the task's
        transition was made by the allocation, so the stop is not reported again."""
        self._reported = self.adapter.cancel(now_s, reason=reason)

    def step(self, now_s: float, tasks: TaskManager | None, squad_size: int) -> AgentStep:
        """Poll the vehicle; report its status when due and its task's progress when it moves."""
        out = AgentStep()
        if not self._resumed:
            self._resumed = True
            if tasks is not None:
                self._resume(tasks, now_s, out)
        progress = self.adapter.update(now_s)
        if tasks is not None and progress.task_id is not None:
            try:
                out.transitions.extend(self._report(progress, tasks, now_s))
            except D2cafError as exc:
                out.errors.append(f"{self.name}: task {progress.task_id}: {exc}")
        if tasks is not None and self.secondaries:
            self._next_secondary(tasks, now_s, out)
        due = self._last_status_s is None or now_s - self._last_status_s >= self.status_period_s
        status = self.status_message(now_s, squad_size, tasks)
        if due and status is not None:
            out.messages.append(("d2caf.Status", status))
            self._last_status_s = now_s
            if self._repeats:
                self._repeat_secondaries(out)
        return out

    def _resume(self, tasks: TaskManager, now_s: float, out: AgentStep) -> None:
        """After a restart: the task this vehicle held (from the world model) is taken up again
        if the vehicle still does it; otherwise the adapter fails it, and the squad hears so."""
        if self.adapter.busy:
            return
        held = [
            task
            for task in tasks.tasks.by_state(TaskState.ACTIVE)
            if task.vehicle == self.vehicle_id
        ]
        if self.parallel:
            # held beside the one flown: it has the least left (a secondary's claim announced
            # the combined plan), the others come after it, as before
            held.sort(key=lambda task: (_left_s(task), task.id))
            self.secondaries = [task.id for task in held[1:]]
        for task in held[:1]:
            try:
                self.adapter.resume(
                    task, now_s, progress_pct=task.progress_pct, started_s=task.updated_s
                )
            except D2cafError as exc:
                out.errors.append(f"{self.name}: resuming task {task.id}: {exc}")
            # as last reported: a resume that fails is then announced like any failure
            self._reported = TaskProgress(task.id, TaskPhase.RUNNING, task.progress_pct)

    def _report(
        self, progress: TaskProgress, tasks: TaskManager, now_s: float
    ) -> list[TaskTransition]:
        previous, self._reported = self._reported, progress
        task_id = progress.task_id
        if task_id is None or (progress == previous and progress.phase is TaskPhase.RUNNING):
            return []
        if progress.phase is TaskPhase.DONE and previous.phase is not TaskPhase.DONE:
            return [tasks.complete(task_id, now_s=now_s, vehicle=self.vehicle_id)]
        if progress.phase is TaskPhase.FAILED and previous.phase is not TaskPhase.FAILED:
            reason = progress.fail_code or FailReason.VEHICLE_FAULT
            return [tasks.fail(task_id, reason=reason, now_s=now_s, vehicle=self.vehicle_id)]
        if progress.phase is TaskPhase.STOPPED and previous.phase is TaskPhase.RUNNING:
            held = tasks.get(task_id)
            if held is None or held.vehicle != self.vehicle_id or held.state.terminal:
                return []  # it was taken over or finished meanwhile: nothing of ours to abandon
            if held.state not in (TaskState.CLAIMED, TaskState.ACTIVE):
                return []
            return [tasks.abandon(task_id, now_s=now_s, vehicle=self.vehicle_id)]
        if (
            progress.phase is TaskPhase.RUNNING
            and progress.progress_pct >= previous.progress_pct + self.progress_step_pct
        ):
            return [
                tasks.report_progress(
                    task_id,
                    progress.progress_pct,
                    now_s=now_s,
                    vehicle=self.vehicle_id,
                    remaining_s=progress.remaining_s,
                )
            ]
        self._reported = previous if progress.phase is TaskPhase.RUNNING else progress
        return []

    # -- announcing ----------------------------------------------------------------------------
    def status_message(
        self, now_s: float, squad_size: int, tasks: TaskManager | None
    ) -> dict[str, Any] | None:
        """The vehicle's ``d2caf.Status``, or None before the vehicle said anything."""
        status = self.adapter.status
        if status is None:
            return None
        current: dict[str, Any] | None = None
        progress = self.adapter.progress
        if progress.task_id is not None and progress.phase is TaskPhase.RUNNING:
            current = {
                "task_id": progress.task_id.to_message(),
                "progress_pct": 4.0 * round(min(100.0, progress.progress_pct) / 4.0),
            }
        return {
            "sender": self.vehicle_id,
            "time_of_day_s": time_of_day_s(now_s),
            "east_m": _clip(status.east_m, _EAST_NORTH_LIMIT_M),
            "north_m": _clip(status.north_m, _EAST_NORTH_LIMIT_M),
            "depth_m": min(max(status.depth_m, 0.0), 1000.0),
            "heading_deg": _heading(status.heading_deg),
            "speed_mps": max(0.0, status.speed_mps),
            "energy_pct": int(min(max(status.energy_pct, 0.0), 100.0)),
            "current_task": current,
            "capability_bits": self.capability_bits(now_s),
            "squad_size": max(1, min(64, squad_size)),
        }

    def close(self, now_s: float | None = None) -> None:
        """Tell the vehicle: stop the task in progress and release the link."""
        self.adapter.close(now_s)


def _left_s(task: Task) -> float:
    return math.inf if task.remaining_s is None else task.remaining_s


def _clip(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


def _heading(degrees: float) -> float:
    """Into [0, 360), with the last half step folded onto north (the wire's grid ends there)."""
    heading = degrees % 360.0
    return 0.0 if heading >= 360.0 - 360.0 / 512.0 else heading
