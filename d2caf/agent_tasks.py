"""Parallel execution: the tasks an agent holds beside the one its vehicle runs.

A task type of the dictionary may declare the types a vehicle can hold at the same time as it
(:attr:`d2caf.tasks.TaskType.concurrent`; MCM: ``reacquire`` beside ``identify``). The vehicle
runs one task at a time, the *primary* (the adapter's task); with parallel execution on, the
agent may hold *secondaries* beside it, each of a type concurrent with the primary's and with
every other one held. The combined plan is the primary's with each secondary's plan after it
(:meth:`d2caf.adapter.VehicleAdapter.predict_folded` costs it): a reacquisition vehicle that
takes an identify while it reacquires ends its pass with the identify's hold.

On the link a secondary costs its claim and start (``d2caf.TaskUpdate``), whose ``remaining_s``
is the combined plan's duration, so that teammates wait for it that long; and, since no Status
names it, its start rides again in the frames of the next two Statuses (5 to 6 bytes each). The
``d2caf.Status`` is unchanged (it names the task the vehicle runs); a teammate keeps a held claim
as "heard on it" while the holder's Status names a task of a concurrent type.

Pure, like the agent: the time comes in, transitions go out.
"""

from __future__ import annotations

from collections.abc import Iterable

from d2caf.tasks import Task, TaskDictionary, TaskId, TaskManager, TaskState

__all__ = ["MAX_SECONDARIES", "fold_problem", "held_secondaries"]

MAX_SECONDARIES = 2
"""Secondaries an agent holds at most beside its primary (the plan grows with each one)."""

_HELD = frozenset({TaskState.CLAIMED, TaskState.ACTIVE})


def fold_problem(
    dictionary: TaskDictionary,
    task: Task,
    held: Iterable[Task],
    capabilities: Iterable[str],
) -> str:
    """Why the vehicle may not hold ``task`` beside the ``held`` ones (its primary first):
    "" when it may. The task must be a leaf that needs doing and nobody holds, of a type the
    vehicle can do now, concurrent with the type of every task held."""
    held = list(held)
    if not held:
        return "the vehicle runs no task to hold it beside"
    if task.composite:
        return f"{task.id} is composite: no vehicle holds it"
    if any(h.id == task.id for h in held):
        return f"{task.id} is held already"
    if task.pending or task.state is not TaskState.OPEN:
        holder = "" if task.vehicle is None else f" by vehicle {task.vehicle}"
        return f"{task.id} is {task.state}{holder}: only an open task is held beside another"
    if task.task_type not in set(capabilities):
        return f"the vehicle cannot do {task.task_type} tasks now"
    if len(held) > MAX_SECONDARIES:
        return f"the vehicle holds {MAX_SECONDARIES} tasks beside its primary already"
    for other in held:
        if not dictionary.concurrent(other.task_type, task.task_type):
            return (
                f"{task.task_type} is not concurrent with {other.task_type} "
                f"(task {other.id}) in task dictionary {dictionary.name!r}"
            )
    return ""


def held_secondaries(
    secondaries: Iterable[TaskId], tasks: TaskManager, *, vehicle_id: int
) -> list[TaskId]:
    """The secondaries still this vehicle's: those finished, cancelled or taken by another
    meanwhile (the merge decided) are let go."""
    kept = []
    for task_id in secondaries:
        task = tasks.get(task_id)
        if task is not None and task.state in _HELD and task.vehicle == vehicle_id:
            kept.append(task_id)
    return kept
