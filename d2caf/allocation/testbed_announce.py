"""What a testbed vehicle's announcement carries besides its Status: at most one TaskUpdate.

A Status (124 bits) and one TaskUpdate (48 bits) fill one 32-byte frame; a second update would
not fit. :class:`Announcer` picks it: first an answer (a teammate is behind on a task this
vehicle did, or is on the task it runs: it missed the completion or the claim), else of the tasks
just finished and the one running, the one repeated least: a completion ``COMPLETION_REPEATS``
times, the running task's claim ``CLAIM_REPEATS`` times (its holder's Status says it is on it
every period). Pure: the testbed calls it with what was heard and when it announces.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from d2caf.tasks import TaskId, TaskManager, TaskState

__all__ = ["CLAIM_REPEATS", "COMPLETION_REPEATS", "Announcer"]

COMPLETION_REPEATS = 8
"""At 50 % loss a receiver misses a completion sent once and repeated eight times 0.2 % of
the time (and is answered if it then acts on the task); a missed completion costs more than a
missed claim, which the holder's Status stands in for."""
CLAIM_REPEATS = 1


def _task_id(message: Mapping[str, Any]) -> TaskId | None:
    try:
        return TaskId.from_message(message["task_id"])
    except (KeyError, TypeError, ValueError):
        return None


@dataclass
class Announcer:
    """One vehicle's choice of the TaskUpdate that goes with its next Status."""

    vehicle_id: int
    repeats: dict[TaskId, int] = field(default_factory=dict)
    answers: list[TaskId] = field(default_factory=list)

    def heard_update(self, tasks: TaskManager, message: Mapping[str, Any]) -> None:
        """A teammate's update of a task this vehicle did, saying it is not done: answer with
        the completion (as anti-entropy does on the link)."""
        task_id = _task_id(message)
        task = tasks.get(task_id) if task_id is not None else None
        if task is None or task.state is not TaskState.DONE or task.vehicle != self.vehicle_id:
            return
        if message.get("state") != TaskState.DONE.value:
            self._answer(task.id)

    def heard_status(self, running: TaskId | None, status: Mapping[str, Any]) -> None:
        """A teammate's Status says it is on the task this vehicle runs: answer with the claim,
        so that the merge settles who keeps it."""
        current = status.get("current_task")
        if running is not None and isinstance(current, Mapping) and _task_id(current) == running:
            self._answer(running)

    def choose(self, recent: Iterable[TaskId], running: TaskId | None) -> TaskId | None:
        """The task whose update goes out with this announcement (None: the Status alone)."""
        if self.answers:
            return self.answers.pop(0)
        candidates = [*recent, *([running] if running is not None else [])]
        for task_id in list(self.repeats):
            if task_id not in candidates:
                del self.repeats[task_id]

        def limit(task_id: TaskId) -> int:
            return CLAIM_REPEATS if task_id == running else COMPLETION_REPEATS

        due = [j for j in candidates if self.repeats.get(j, 0) < limit(j)]
        if not due:
            return None
        chosen = min(due, key=lambda j: (self.repeats.get(j, 0), j == running))
        self.repeats[chosen] = self.repeats.get(chosen, 0) + 1
        return chosen

    def _answer(self, task_id: TaskId) -> None:
        if task_id not in self.answers:
            self.answers.append(task_id)
