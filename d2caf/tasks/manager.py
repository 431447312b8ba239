"""The TaskManager: the tasks of one instance, local transitions out, merged network updates in.

Sans-I/O: every method takes the time as an argument and returns the messages to send; nothing
here reads a clock or touches a link. Messages are decoded dicts, never bytes. The state table is
in :mod:`d2caf.tasks.states`, the merge order in :mod:`d2caf.tasks.merge`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from typing import Any

from d2caf.errors import UsageError
from d2caf.numbers import is_finite
from d2caf.tasks.decomposition import adopting_parent
from d2caf.tasks.dictionary import TaskDictionary
from d2caf.tasks.merge import (
    BOTTOM,
    TaskStatus,
    definition_key,
    join,
    status_from_update,
    status_of,
    wire_update,
)
from d2caf.tasks.model import Change, Task, TaskArea, TaskTransition
from d2caf.tasks.states import (
    EPOCHS,
    HOLDER_ONLY,
    MAX_PARAMETER,
    MAX_PRIORITY,
    MAX_REASON,
    MAX_SEQUENCE,
    MAX_VEHICLE_ID,
    TASK_KEY,
    TASK_UPDATE_KEY,
    TRANSITIONS,
    Cause,
    TaskId,
    TaskState,
)
from d2caf.tasks.task_list import TaskList
from d2caf.tasks.time_of_day import clock_s_from_time_of_day, time_of_day_s
from d2caf.tasks.trees import TaskTrees
from d2caf.tasks.values import finite_float

__all__ = ["TaskManager"]


class TaskManager(TaskTrees):
    """The tasks of one instance: local transitions out, merged network updates in.

    ``local_id`` (0..MAX_VEHICLE_ID) is the instance id: it creates tasks as ``(local_id, sequence)`` and is the
    default ``vehicle`` of local transitions (an instance acting for other vehicles, e.g. a gateway
    in detached mode, passes theirs). The state table is in :mod:`d2caf.tasks.states`, the merge
    order in :mod:`d2caf.tasks.merge`.
    """

    def __init__(
        self,
        dictionary: TaskDictionary,
        local_id: int,
        *,
        utc_offset_s: float = 0.0,
        first_sequence: int = 0,
    ) -> None:
        _check_vehicle(local_id, "local_id")
        if not 0 <= first_sequence <= MAX_SEQUENCE:
            raise UsageError(f"first_sequence {first_sequence} is not in 0..{MAX_SEQUENCE}")
        self.dictionary = dictionary
        self.local_id = local_id
        self.utc_offset_s = utc_offset_s
        self.tasks = TaskList()
        self._definitions: dict[TaskId, Task] = {}  # open, epoch 0: the d2caf.Task content
        self._statuses: dict[TaskId, TaskStatus] = {}  # the join of every status heard or made
        self._children: dict[TaskId, set[TaskId]] = {}  # parent -> children (by definition)
        self._viewing: set[TaskId] = set()
        self._composites: set[TaskId] = set()
        self._next_sequence = first_sequence

    def get(self, task_id: TaskId) -> Task | None:
        return self.tasks.get(task_id)

    def pending_ids(self) -> list[TaskId]:
        """Tasks heard of only through updates: their ``d2caf.Task`` has not arrived yet."""
        return sorted(set(self._statuses) - set(self._definitions))

    def pending_tasks(self) -> list[Task]:
        """The ``pending`` placeholders of :meth:`pending_ids`: each one's merged status, with
        an empty definition (they are in no :class:`TaskList`)."""
        return [self._view(task_id, 0.0) for task_id in self.pending_ids()]

    # -- local transitions ------------------------------------------------------------------
    def create(
        self,
        task_type: str,
        east_m: float,
        north_m: float,
        *,
        now_s: float,
        area: TaskArea | None = None,
        priority: int = 0,
        parameter: int | None = None,
        parent: TaskId | None = None,
    ) -> TaskTransition:
        """A new task of this instance, open; the ``d2caf.Task`` message announces it.

        ``created_s`` is ``now_s`` rounded to the wire's 4 s steps, and the area's orientation is
        folded into [0, 180), so that every instance that hears the task holds the same values.
        With no ``parent``, a type that a composite task adopts joins the one whose area holds
        it (:func:`~d2caf.tasks.decomposition.adopting_parent`); a composite task leaves the next
        8 sequence numbers to its derived children.
        """
        east, north = self._check_definition(task_type, east_m, north_m, area, priority, parameter)
        if parent is None:
            parent = adopting_parent(
                self.tasks.filter(), task_type, east, north, self.dictionary.decomposition
            )
        elif parent not in self._definitions:
            raise UsageError(f"cannot create the task: its parent {parent} is not known here")
        created_s = clock_s_from_time_of_day(
            time_of_day_s(now_s, utc_offset_s=self.utc_offset_s),
            now_s=now_s,
            utc_offset_s=self.utc_offset_s,
        )
        task = Task(
            id=self._allocate_id(),
            task_type=task_type,
            east_m=east,
            north_m=north,
            area=None if area is None else area.folded(),
            priority=priority,
            created_s=created_s,
            parameter=parameter,
            updated_s=now_s,
            parent=parent,
            composite=self.dictionary.decomposition(task_type) is not None,
        )
        return self._created(task, now_s)

    def _created(self, task: Task, now_s: float) -> TaskTransition:
        self._define(task)
        new = self._view(task.id, now_s)
        self.tasks._put(new)
        self._refresh_parent(new, now_s)
        message = self.dictionary.to_message(new, utc_offset_s=self.utc_offset_s)
        return TaskTransition(new, TASK_KEY, message, Change(new, None, Cause.CREATE))

    def _check_definition(
        self,
        task_type: str,
        east_m: float,
        north_m: float,
        area: TaskArea | None,
        priority: int,
        parameter: int | None,
    ) -> tuple[float, float]:
        """The position of a new task, once its definition fits the dictionary and the wire."""
        problem = self.dictionary.check_definition(task_type, area, parameter)
        if problem:
            raise UsageError(f"cannot create the task: {problem}")
        if not 0 <= priority <= MAX_PRIORITY:
            raise UsageError(
                f"cannot create the task: priority {priority} is not in 0..{MAX_PRIORITY}"
            )
        if parameter is not None and not 0 <= parameter <= MAX_PARAMETER:
            raise UsageError(
                f"cannot create the task: parameter {parameter} is not in 0..{MAX_PARAMETER}"
            )
        try:
            return finite_float(east_m), finite_float(north_m)
        except (TypeError, ValueError) as exc:
            raise UsageError(f"cannot create the task: position {exc}") from None

    def claim(
        self,
        task_id: TaskId,
        *,
        now_s: float,
        vehicle: int | None = None,
        remaining_s: float | None = None,
    ) -> TaskTransition:
        """Claim an open task for ``vehicle`` (default: this instance); ``remaining_s`` is the
        expected time to do it, if known."""
        return self._transition(Cause.CLAIM, task_id, now_s, vehicle, 0.0, remaining_s)

    def start(
        self,
        task_id: TaskId,
        *,
        now_s: float,
        vehicle: int | None = None,
        remaining_s: float | None = None,
    ) -> TaskTransition:
        """The holder starts working on its claimed task (``remaining_s``: a new estimate; None
        keeps the claim's)."""
        return self._transition(Cause.START, task_id, now_s, vehicle, None, remaining_s)

    def report_progress(
        self,
        task_id: TaskId,
        progress_pct: float,
        *,
        now_s: float,
        vehicle: int | None = None,
        remaining_s: float | None = None,
    ) -> TaskTransition:
        """The holder reports progress (0..100 %). Progress only moves forward within an attempt:
        a report below the merged one is announced as the merged one."""
        return self._transition(
            Cause.REPORT_PROGRESS, task_id, now_s, vehicle, progress_pct, remaining_s
        )

    def complete(
        self, task_id: TaskId, *, now_s: float, vehicle: int | None = None
    ) -> TaskTransition:
        """The holder finished the task."""
        return self._transition(Cause.COMPLETE, task_id, now_s, vehicle, 100.0, None)

    def fail(
        self,
        task_id: TaskId,
        *,
        reason: int,
        now_s: float,
        vehicle: int | None = None,
    ) -> TaskTransition:
        """The holder could not do the task, for ``reason`` (a :class:`FailReason` or a domain
        code, 0..15). The reason stays on this instance: d2caf.TaskUpdate has no field for it."""
        if not 0 <= int(reason) <= MAX_REASON:
            raise UsageError(f"task {task_id}: fail reason {reason} is not in 0..{MAX_REASON}")
        return self._transition(Cause.FAIL, task_id, now_s, vehicle, None, None, int(reason))

    def abandon(
        self, task_id: TaskId, *, now_s: float, vehicle: int | None = None
    ) -> TaskTransition:
        """The holder gives the task up (it can be reopened)."""
        return self._transition(Cause.ABANDON, task_id, now_s, vehicle, None, None)

    def reopen(
        self, task_id: TaskId, *, now_s: float, vehicle: int | None = None
    ) -> TaskTransition:
        """Open a failed or abandoned task again, in the next epoch."""
        return self._transition(Cause.REOPEN, task_id, now_s, vehicle, 0.0, None)

    def cancel(
        self, task_id: TaskId, *, now_s: float, vehicle: int | None = None
    ) -> TaskTransition:
        """Cancel a task that is not terminal (an operator's decision); ``vehicle`` is who cancels."""
        return self._transition(Cause.CANCEL, task_id, now_s, vehicle, None, None)

    def _transition(
        self,
        cause: Cause,
        task_id: TaskId,
        now_s: float,
        vehicle: int | None,
        progress_pct: float | None,  # None: keep the current progress
        remaining_s: float | None,
        reason: int | None = None,
    ) -> TaskTransition:
        task = self._require(task_id)
        by = self.local_id if vehicle is None else vehicle
        _check_vehicle(by, "vehicle")
        if task.composite and cause is not Cause.CANCEL:
            raise UsageError(
                f"{task} is composite: its children are done, not it ({cause} is refused)"
            )
        allowed, target = TRANSITIONS[cause]
        if task.state not in allowed:
            holder = f" by vehicle {task.vehicle}" if task.vehicle is not None else ""
            sources = ", ".join(sorted(state.value for state in allowed))
            raise UsageError(
                f"task {task_id} is {task.state}{holder}: {cause} is refused "
                f"({cause} goes {sources} -> {target})"
            )
        if cause in HOLDER_ONLY and task.vehicle != by:
            raise UsageError(
                f"task {task_id} is {task.state} by vehicle {task.vehicle}: {cause} by vehicle "
                f"{by} is refused (only the vehicle that claimed it can {cause})"
            )
        progress = task.progress_pct if progress_pct is None else _progress(task_id, progress_pct)
        remaining = None if remaining_s is None else _remaining(task_id, remaining_s)
        epoch = (task.epoch + 1) % EPOCHS if cause is Cause.REOPEN else task.epoch
        proposed = TaskStatus(epoch, target, by, progress, remaining, reason)
        current = self._statuses.get(task_id)
        if cause in (Cause.START, Cause.REPORT_PROGRESS) and current is not None:
            if remaining is None:  # no new estimate: keep the last one
                proposed = dataclasses.replace(proposed, remaining_s=current.remaining_s)
            proposed = join(current, proposed)  # a late report cannot move progress back
        # every allowed transition outranks the current status: the merge accepts it everywhere
        self._statuses[task_id] = join(current, proposed)
        new = self._view(task_id, now_s)
        self.tasks._put(new)
        self._refresh_parent(new, now_s)
        change = Change(new, task.state, cause, None, task.vehicle)
        return TaskTransition(new, TASK_UPDATE_KEY, wire_update(task_id, proposed, cause), change)

    # -- merging what the network says ----------------------------------------------------------
    def merge(
        self, key: str, message: Mapping[str, Any], *, source: int, now_s: float
    ) -> Change | None:
        """Merge a ``d2caf.Task`` or ``d2caf.TaskUpdate`` message (by its codec key)."""
        if key == TASK_KEY:
            return self.merge_task(message, source=source, now_s=now_s)
        if key == TASK_UPDATE_KEY:
            return self.merge_update(message, source=source, now_s=now_s)
        raise UsageError(f"a TaskManager merges {TASK_KEY} and {TASK_UPDATE_KEY}, not {key}")

    def merge_task(self, message: Mapping[str, Any], *, source: int, now_s: float) -> Change | None:
        """Merge a heard ``d2caf.Task``: the change, or None if it tells nothing new.

        Updates heard before it apply at once. ``DecodeError`` if the dictionary cannot read it.
        """
        heard = self.dictionary.from_message(message, now_s=now_s, utc_offset_s=self.utc_offset_s)
        known = self._definitions.get(heard.id)
        offset_s = self.utc_offset_s
        if known is not None and definition_key(known, offset_s) >= definition_key(heard, offset_s):
            return None
        before = self._known_view(heard.id)
        self._define(heard)
        return self._refresh(heard.id, before, now_s, Cause.HEARD_TASK, source)

    def restore(self, states: Iterable[Mapping[str, Any]]) -> int:
        """Take back tasks recorded as :meth:`Task.as_dict` (a restarted instance and its world
        model), in any order; returns how many were read.

        Each is merged like a message heard, so restoring into a manager that already holds tasks
        loses nothing either. New sequence numbers continue after the latest task created here.
        """
        count = 0
        latest_own: Task | None = None
        for data in states:
            task = Task.from_dict(data)
            count += 1
            status = status_of(task)
            if task.composite and task.state is not TaskState.CANCELLED:
                status = None  # its state was its children's: they are restored too
            if status is not None:
                self._statuses[task.id] = join(self._statuses.get(task.id), status)
            if not task.pending:
                definition = dataclasses.replace(task, **BOTTOM)
                known = self._definitions.get(task.id)
                offset_s = self.utc_offset_s
                if known is None or definition_key(definition, offset_s) > definition_key(
                    known, offset_s
                ):
                    self._define(definition)
                if task.id.creator == self.local_id and (
                    latest_own is None or task.created_s >= latest_own.created_s
                ):
                    latest_own = task
        for task_id in self._definitions:
            self.tasks._put(self._view(task_id, self._definitions[task_id].updated_s))
        if latest_own is not None:
            self._next_sequence = (latest_own.id.sequence + 1) % (MAX_SEQUENCE + 1)
        return count

    def merge_update(
        self, message: Mapping[str, Any], *, source: int, now_s: float
    ) -> Change | None:
        """Merge a heard ``d2caf.TaskUpdate``: the change, or None if it changes nothing (a
        duplicate or an outranked update).

        Any state is accepted, whatever the local one (see the merge order in
        :mod:`d2caf.tasks.merge`). For a task whose ``d2caf.Task`` has not been heard, the
        change's task is a ``pending`` placeholder (record it: :meth:`restore` takes it back).
        ``DecodeError`` for a malformed message.
        """
        task_id, status = status_from_update(message)
        current = self._statuses.get(task_id)
        merged = join(current, status)
        if merged == current:
            return None
        before = self._known_view(task_id)
        self._statuses[task_id] = merged
        return self._refresh(task_id, before, now_s, Cause.HEARD_UPDATE, source)

    # -- messages for late joiners --------------------------------------------------------------
    def task_message(self, task_id: TaskId) -> dict[str, Any]:
        """The ``d2caf.Task`` of a known task (to announce it again)."""
        return self.dictionary.to_message(self._require(task_id), utc_offset_s=self.utc_offset_s)

    def update_message(self, task_id: TaskId) -> dict[str, Any] | None:
        """The ``d2caf.TaskUpdate`` that states the merged status (None: still open in epoch 0
        with no update heard, which the ``d2caf.Task`` alone says)."""
        status = self._statuses.get(task_id)
        if status is None:
            return None
        cause = Cause.REOPEN if status.state is TaskState.OPEN and status.epoch else None
        return wire_update(task_id, status, cause)

    # -- internals --------------------------------------------------------------------------
    def _require(self, task_id: TaskId) -> Task:
        task = self.tasks.get(task_id)
        if task is not None:
            return task
        if task_id in self._statuses:
            raise UsageError(
                f"task {task_id} is known only from updates: its {TASK_KEY} was not heard yet"
            )
        raise UsageError(f"no task {task_id} in this TaskManager")

    def _allocate_id(self) -> TaskId:
        for step in range(MAX_SEQUENCE + 1):
            sequence = (self._next_sequence + step) % (MAX_SEQUENCE + 1)
            task_id = TaskId(self.local_id, sequence)
            if (
                task_id not in self._definitions
                and task_id not in self._statuses
                and not self._kept_for_children(task_id)
            ):
                self._next_sequence = (sequence + 1) % (MAX_SEQUENCE + 1)
                return task_id
        raise UsageError(
            f"instance {self.local_id} has {MAX_SEQUENCE + 1} tasks: no sequence number is free"
        )

    def _known_view(self, task_id: TaskId) -> Task | None:
        # what this instance knew of the task before a merge (a placeholder if only its status)
        task = self.tasks.get(task_id)
        if task is None and task_id in self._statuses:
            return self._view(task_id, 0.0)
        return task

    def _view(self, task_id: TaskId, now_s: float) -> Task:
        definition = self._definitions.get(task_id)
        if definition is None:
            definition = Task(task_id, "", 0.0, 0.0, None, 0, 0.0, None, pending=True)
        status = self._statuses.get(task_id)
        if definition.composite:
            return self._tree_view(definition, status, now_s)
        if status is None:
            return dataclasses.replace(definition, updated_s=now_s)
        return dataclasses.replace(
            definition,
            state=status.state,
            epoch=status.epoch,
            vehicle=None if status.state is TaskState.OPEN else status.by,
            progress_pct=status.progress_pct,
            remaining_s=status.remaining_s,
            reason=status.reason,
            updated_s=now_s,
        )

    def _refresh(
        self, task_id: TaskId, before: Task | None, now_s: float, cause: Cause, source: int
    ) -> Change | None:
        after = self._view(task_id, now_s)
        if after == before:  # updated_s is not compared: nothing to report
            return None
        if not after.pending:
            self.tasks._put(after)
            self._refresh_parent(after, now_s)
        return Change(
            after,
            None if before is None else before.state,
            cause,
            source,
            None if before is None else before.vehicle,
        )


def _check_vehicle(vehicle: int, name: str) -> None:
    if not 0 <= vehicle <= MAX_VEHICLE_ID:
        raise UsageError(f"{name} {vehicle} is not in 0..{MAX_VEHICLE_ID}")


def _progress(task_id: TaskId, progress_pct: float) -> float:
    if not (isinstance(progress_pct, int | float) and 0.0 <= progress_pct <= 100.0):
        raise UsageError(f"task {task_id}: progress {progress_pct!r} % is not in 0..100")
    return float(progress_pct) + 0.0


def _remaining(task_id: TaskId, remaining_s: float) -> float:
    if not (is_finite(remaining_s) and remaining_s >= 0.0):
        raise UsageError(f"task {task_id}: remaining time {remaining_s!r} s is not >= 0")
    return float(remaining_s) + 0.0
