"""The solo scheduler: a vehicle alone (no teammate heard) schedules what it can do by itself.

Greedy and immediate: when idle, start the task it can do with the highest priority, then the
shortest predicted duration (the adapter's, transit included: nearest feasible first). It never
takes a task that a live teammate holds or is heard on. L-ALLIANCE delegates to it while no
teammate is heard within its windows, and takes over again when one is.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, MutableMapping
from typing import Any

from d2caf.allocation.base import (
    HELD_STATES,
    TRACE_RECORDS,
    AllocationView,
    Allocator,
    Decision,
    DecisionKind,
    needs_doing,
)
from d2caf.errors import ConfigError
from d2caf.parameters import Parameters, declares
from d2caf.tasks import Task, TaskId

__all__ = ["SOLO_PARAMETERS", "SoloScheduler", "keep_or_leave", "lost_claim", "solo_allocator"]


def lost_claim(task: Task | None, vehicle_id: int) -> str:
    """Why the own vehicle no longer holds the task it runs ("" if it still does)."""
    if task is None:
        return "task no longer known"
    if task.state.terminal:
        by = f" by {task.vehicle}" if task.vehicle is not None else ""
        return f"task is {task.state}{by}"
    if task.state in HELD_STATES and task.vehicle == vehicle_id:
        return ""
    if task.state in HELD_STATES:
        return f"lost the claim to vehicle {task.vehicle} (merge order, epoch {task.epoch})"
    return f"task is {task.state} in epoch {task.epoch}: no longer ours"


def keep_or_leave(
    view: AllocationView,
    running: TaskId,
    expected_s: MutableMapping[TaskId, float],
    *,
    give_up_factor: float,
    noun: str,
    kept: str,
) -> Decision:
    """What a bid-based allocator does with the task it runs: YIELD it if the claim is lost,
    GIVE_UP if it has run past ``give_up_factor`` x the time expected of it (``expected_s``,
    filled at the first look when the bid is not known), else KEEP it (``kept`` the reason;
    ``{expected}`` in it is the expected time)."""
    why = lost_claim(view.task(running), view.vehicle_id)
    if why:
        return Decision(DecisionKind.YIELD, running, why)
    started = view.own_progress.started_s
    active_s = 0.0 if started is None else view.now_s - started
    expected = expected_s.get(running)
    if expected is None:
        own = view.own_predictions.get(running)
        expected = active_s + (own.duration_s if own is not None else math.inf)
        expected_s[running] = expected
    if active_s > give_up_factor * expected:
        reason = f"active {active_s:.0f} s > {give_up_factor:g} x {noun}{expected:.0f} s"
        return Decision(DecisionKind.GIVE_UP, running, reason)
    return Decision(DecisionKind.KEEP, running, kept.format(expected=expected), expected - active_s)


class SoloScheduler(Allocator):
    """Greedy nearest-feasible scheduling for a vehicle alone."""

    key = "solo"

    def decide(self, view: AllocationView) -> list[Decision]:
        return self.decide_alone(view, live=None)

    def decide_alone(self, view: AllocationView, *, live: Collection[int] | None) -> list[Decision]:
        """As :meth:`decide`; ``live`` (default: teammates marked alive) are the teammates whose
        tasks are left alone."""
        now = view.now_s
        running = view.running_task
        if running is not None:
            task = view.task(running)
            why = lost_claim(task, view.vehicle_id)
            if why:
                return [self._log(now, Decision(DecisionKind.YIELD, running, why))]
            return [Decision(DecisionKind.KEEP, running, "solo: working on it")]
        if live is None:
            live = {t.vehicle_id for t in view.teammates if t.alive}
        best = self.candidates(view, live=live)
        if not best:
            return []
        duration, task = best[0]
        reason = (
            f"solo: priority {task.priority}, shortest predicted {duration:.0f} s "
            f"of {len(best)} doable"
        )
        return [self._log(now, Decision(DecisionKind.START, task.id, reason, duration))]

    def candidates(
        self, view: AllocationView, *, live: Collection[int]
    ) -> list[tuple[float, Task]]:
        """Tasks the own vehicle can do now that no live teammate has, best first."""
        busy = {t.current_task for t in view.teammates if t.vehicle_id in live and t.current_task}
        out: list[tuple[float, Task]] = []
        for task in view.tasks:
            if not needs_doing(task) or task.task_type not in view.capabilities:
                continue
            if task.state in HELD_STATES and task.vehicle in live:
                continue
            if task.id in busy:
                continue
            prediction = view.own_predictions.get(task.id)
            if prediction is None or not prediction.feasible:
                continue
            out.append((prediction.duration_s, task))
        # open tasks before those a silent teammate still holds: a blackout duplicates less
        out.sort(
            key=lambda pair: (
                pair[1].state in HELD_STATES and pair[1].vehicle != view.vehicle_id,
                -pair[1].priority,
                pair[0],
                pair[1].id,
            )
        )
        return out


SOLO_PARAMETERS = Parameters(TRACE_RECORDS)
"""The parameters of the ``solo`` plugin."""


@declares(SOLO_PARAMETERS)
def solo_allocator(params: Mapping[str, Any]) -> SoloScheduler:
    """Plugin ``solo`` (:data:`SOLO_PARAMETERS`)."""
    values = SOLO_PARAMETERS.validate(params, "allocator", error=ConfigError)
    return SoloScheduler(**values)
