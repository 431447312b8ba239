"""What a testbed vehicle's announcement carries besides its Status: at most one TaskUpdate.

A Status (124 bits) and one TaskUpdate (48 bits) fill one 32-byte frame; a second update would
not fit. :class:`Announcer` picks it, spending the bytes where they are missing:

* **by need** first: an answer to a teammate that shows it missed what this vehicle did (its
  update of a task this vehicle completed says the task is not done, or its Status says it is
  on that task: the completion again; its Status says it is on the task this vehicle runs: the
  claim, so that the merge settles who keeps it);
* **by the loss measured**: a completion just made is repeated until every teammate has most
  likely heard it, given the loss this vehicle measures on its teammates' Status (one expected
  every period from each; the link's loss is taken as the same both ways): at 50 % loss up to
  ``COMPLETION_REPEATS`` times, on a clean link once. The running task's claim goes out
  ``CLAIM_REPEATS`` times (its holder's Status says it is on it every period).

Pure: the testbed calls it with what was heard and when it announces.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from d2caf.tasks import TaskId, TaskManager, TaskState

__all__ = ["CLAIM_REPEATS", "COMPLETION_REPEATS", "MISS_TARGET", "Announcer", "LossMeter"]

COMPLETION_REPEATS = 8
"""The most a completion is repeated: at 50 % loss a receiver misses a completion sent once and
repeated eight times 0.2 % of the time (and is answered if it then acts on the task)."""
CLAIM_REPEATS = 1
MISS_TARGET = 0.005
"""A completion is repeated until a teammate misses every copy with at most this probability."""
_PRIOR_PERIODS = 4.0
_PRIOR_LOSS = 0.5
"""Before much is heard the loss is taken as 50 % over four periods (so a vehicle repeats as
much as at 50 % loss until it has measured better)."""


def _task_id(message: Mapping[str, Any]) -> TaskId | None:
    try:
        return TaskId.from_message(message["task_id"])
    except (KeyError, TypeError, ValueError):
        return None


@dataclass
class LossMeter:
    """The frame loss from each teammate, from how many of its Status (one per period) were
    heard since the first; the squad's loss is the mean over teammates, with a prior."""

    period_s: float
    first_s: dict[int, float] = field(default_factory=dict)
    last_s: dict[int, float] = field(default_factory=dict)
    heard: dict[int, int] = field(default_factory=dict)

    def status(self, source: int, now_s: float) -> None:
        self.first_s.setdefault(source, now_s)
        self.last_s[source] = now_s
        self.heard[source] = self.heard.get(source, 0) + 1

    def loss(self, now_s: float) -> float:
        """The estimated probability that a frame to a teammate is lost."""
        expected = missed = 0.0
        for source, first_s in self.first_s.items():
            # Status sent since the first heard (those after the last heard count as missed)
            sent = math.floor((now_s - first_s) / self.period_s + 1e-9) + 1
            expected += sent
            missed += max(0, sent - self.heard[source])
        prior = _PRIOR_PERIODS
        return (missed + prior * _PRIOR_LOSS) / (expected + prior)


def completion_repeats(loss: float) -> int:
    """Repeats after the first send so that all copies are lost with at most MISS_TARGET."""
    if loss <= 0.0:
        return 0
    if loss >= 1.0:
        return COMPLETION_REPEATS
    sends = math.ceil(math.log(MISS_TARGET) / math.log(loss) - 1e-9)
    return max(0, min(COMPLETION_REPEATS, sends - 1))


@dataclass
class Announcer:
    """One vehicle's choice of the TaskUpdate that goes with its next Status."""

    vehicle_id: int
    period_s: float = 60.0
    repeats: dict[TaskId, int] = field(default_factory=dict)
    answers: list[TaskId] = field(default_factory=list)
    meter: LossMeter | None = None

    def __post_init__(self) -> None:
        if self.meter is None:
            self.meter = LossMeter(self.period_s)

    def heard_update(self, tasks: TaskManager, message: Mapping[str, Any]) -> None:
        """A teammate's update of a task this vehicle did, saying it is not done: answer with
        the completion (as anti-entropy does on the link)."""
        task_id = _task_id(message)
        if task_id is not None and message.get("state") != TaskState.DONE.value:
            self._answer_if_done(tasks, task_id)

    def heard_status(
        self,
        running: TaskId | None,
        status: Mapping[str, Any],
        *,
        source: int | None = None,
        now_s: float | None = None,
        tasks: TaskManager | None = None,
    ) -> None:
        """A teammate's Status: counted for the loss; if it says the teammate is on the task
        this vehicle runs, answer with the claim (the merge settles who keeps it); if on a task
        this vehicle completed, with the completion."""
        if source is not None and now_s is not None and self.meter is not None:
            self.meter.status(source, now_s)
        current = status.get("current_task")
        if not isinstance(current, Mapping):
            return
        task_id = _task_id(current)
        if task_id is None:
            return
        if task_id == running:
            self._answer(running)
        elif tasks is not None:
            self._answer_if_done(tasks, task_id)

    def completion_limit(self, now_s: float | None) -> int:
        """How often a completion is repeated now (:data:`COMPLETION_REPEATS` without a clock)."""
        if now_s is None or self.meter is None:
            return COMPLETION_REPEATS
        return completion_repeats(self.meter.loss(now_s))

    def choose(
        self, recent: Iterable[TaskId], running: TaskId | None, now_s: float | None = None
    ) -> TaskId | None:
        """The task whose update goes out with this announcement (None: the Status alone)."""
        if self.answers:
            return self.answers.pop(0)
        candidates = [*recent, *([running] if running is not None else [])]
        for task_id in list(self.repeats):
            if task_id not in candidates:
                del self.repeats[task_id]
        completions = self.completion_limit(now_s)

        def limit(task_id: TaskId) -> int:
            return CLAIM_REPEATS if task_id == running else completions

        due = [j for j in candidates if self.repeats.get(j, 0) < limit(j)]
        if not due:
            return None
        chosen = min(due, key=lambda j: (self.repeats.get(j, 0), j == running))
        self.repeats[chosen] = self.repeats.get(chosen, 0) + 1
        return chosen

    def _answer_if_done(self, tasks: TaskManager, task_id: TaskId) -> None:
        task = tasks.get(task_id)
        if task is not None and task.state is TaskState.DONE and task.vehicle == self.vehicle_id:
            self._answer(task.id)

    def _answer(self, task_id: TaskId) -> None:
        if task_id not in self.answers:
            self.answers.append(task_id)
