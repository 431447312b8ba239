"""The allocators' side of parallel execution: take a compatible task while busy.

While its vehicle runs a task, an allocator may decide to *fold* another task in
(:attr:`~d2caf.allocation.base.DecisionKind.FOLD`): the agent holds it beside the running one
and the vehicle flies it when the running one ends (:mod:`d2caf.agent_tasks`). Only tasks whose
type the dictionary declares concurrent with every task held are offered, each with the cost of
the combined plan (:meth:`d2caf.agent.Agent.predict_fold`). The default rule
(:func:`fold_decisions`, :meth:`~d2caf.allocation.base.Allocator.fold`) folds a task in when the
combined plan has it done sooner than any live teammate would, from when that teammate is free,
with a margin: better than leaving it to the others. The motivation of the running task (L-ALLIANCE's
equations) is not touched.

Pure: the time comes with the view.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

from d2caf.adapter import Prediction
from d2caf.allocation.base import (
    HELD_STATES,
    AllocationView,
    Decision,
    DecisionKind,
    Teammate,
)
from d2caf.tasks import Task, TaskId, TaskManager, TaskState

if TYPE_CHECKING:
    from d2caf.agent import Agent
    from d2caf.allocation.base import Allocator

__all__ = [
    "FOLD_MARGIN",
    "fold_candidates",
    "fold_decisions",
    "free_in_s",
    "held_beside",
    "offer_folds",
]


def held_beside(
    view: AllocationView, tasks: Mapping[TaskId, Task], mate: Teammate | None, task: Task
) -> bool:
    """A teammate's claim on ``task`` stands beside the task its later Status names: that one
    is of a type concurrent with ``task``'s, and the teammate holds it or has done it (the
    Status names only the task the vehicle runs; once that is done, the vehicle flies the one
    held beside it, and its next Status says so)."""
    if view.concurrent is None or mate is None or mate.current_task is None:
        return False
    running = tasks.get(mate.current_task)
    return (
        running is not None
        and running.id != task.id
        and (running.state in HELD_STATES or running.state is TaskState.DONE)
        and running.vehicle == mate.vehicle_id
        and view.concurrent(running.task_type, task.task_type)
    )


def free_in_s(mate: Teammate, tasks: Mapping[TaskId, Task], view: AllocationView) -> float:
    """When a teammate is free, from what its last Status says it runs (0: idle, or unknown)."""
    if mate.current_task is None:
        return 0.0
    task = tasks.get(mate.current_task)
    if task is None or task.state.terminal:
        return 0.0
    left = 1.0 - min(100.0, max(0.0, mate.progress_pct)) / 100.0
    if task.remaining_s is not None and math.isfinite(task.remaining_s):
        return task.remaining_s * left
    prediction = view.teammate_predictions.get((mate.vehicle_id, task.id))
    if prediction is None or not prediction.feasible:
        return 0.0
    return prediction.duration_s * left


FOLD_MARGIN = 0.25
"""A fold must beat every teammate with this slack on its combined plan (predictions err, and
a claim made while busy is a commitment the others wait on)."""


def fold_decisions(view: AllocationView, combined: Mapping[TaskId, Prediction]) -> list[Decision]:
    """At most one FOLD: of the tasks offered with their combined plans, the one done soonest
    among those the combined plan, with :data:`FOLD_MARGIN`, has done before any live teammate
    (free, then doing it)."""
    tasks = {t.id: t for t in view.tasks}
    best: tuple[float, TaskId, str] | None = None
    for task_id, prediction in combined.items():
        task = tasks.get(task_id)
        if task is None or not prediction.feasible:
            continue
        rival_s, rival = math.inf, None
        for mate in view.teammates:
            theirs = view.teammate_predictions.get((mate.vehicle_id, task_id))
            if not mate.alive or theirs is None or not theirs.feasible:
                continue
            when = free_in_s(mate, tasks, view) + theirs.duration_s
            if when < rival_s:
                rival_s, rival = when, mate.vehicle_id
        if prediction.duration_s * (1.0 + FOLD_MARGIN) >= rival_s:
            continue
        who = "no teammate can" if rival is None else f"vehicle {rival} in {rival_s:.0f} s"
        reason = f"fold: done in {prediction.duration_s:.0f} s beside the running task ({who})"
        if best is None or (prediction.duration_s, task_id) < best[:2]:
            best = (prediction.duration_s, task_id, reason)
    if best is None:
        return []
    duration_s, task_id, reason = best
    return [Decision(DecisionKind.FOLD, task_id, reason, duration_s)]


def fold_candidates(
    agent: Agent, view: AllocationView, tasks: TaskManager
) -> dict[TaskId, Prediction]:
    """The open tasks the agent could hold beside what it runs, with their combined plans:
    those its own (screened) predictions find feasible, of types concurrent with all it holds."""
    held = agent.held(tasks)
    if not held:
        return {}
    out: dict[TaskId, Prediction] = {}
    for task in view.tasks:
        own = view.own_predictions.get(task.id)
        if own is None or not own.feasible:
            continue
        # predict_fold refuses (fold_problem) a task not open or not concurrent with all held
        prediction = agent.predict_fold(task, tasks, view.now_s)
        if prediction.feasible:
            out[task.id] = prediction
    return out


def offer_folds(
    allocator: Allocator,
    agent: Agent,
    view: AllocationView,
    tasks: TaskManager,
    decisions: Sequence[Decision],
) -> list[Decision]:
    """The allocator's FOLD decisions (none unless parallel execution is on, the vehicle runs a
    task and the allocator only kept it)."""
    if not agent.parallel or view.running_task is None:
        return []
    if any(d.kind is not DecisionKind.KEEP for d in decisions):
        return []
    combined = fold_candidates(agent, view, tasks)
    return allocator.fold(view, combined) if combined else []
