"""Task trees in the TaskManager: children, decomposition, cancelling a tree, a parent's view.

A mixin of :class:`~d2caf.tasks.manager.TaskManager` (the rules are in
:mod:`d2caf.tasks.decomposition`); it keeps the manager's module small.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING

from d2caf.errors import UsageError
from d2caf.tasks.decomposition import (
    MAX_DERIVED_CHILDREN,
    Worker,
    derived_id,
    derived_offset,
    tree_progress,
    tree_state,
)
from d2caf.tasks.dictionary import TaskDictionary
from d2caf.tasks.merge import TaskStatus
from d2caf.tasks.model import Task, TaskTransition
from d2caf.tasks.states import MAX_SEQUENCE, TaskId, TaskState
from d2caf.tasks.task_list import TaskList

__all__ = ["TaskTrees"]


class TaskTrees:
    """The task-tree part of the TaskManager (see the module docstring)."""

    dictionary: TaskDictionary
    tasks: TaskList
    _definitions: dict[TaskId, Task]
    _statuses: dict[TaskId, TaskStatus]
    _children: dict[TaskId, set[TaskId]]
    _viewing: set[TaskId]  # composite tasks whose view is being computed (a cycle guard)
    _composites: set[TaskId]

    if TYPE_CHECKING:

        def _require(self, task_id: TaskId) -> Task: ...
        def _view(self, task_id: TaskId, now_s: float) -> Task: ...
        def _created(self, task: Task, now_s: float) -> TaskTransition: ...
        def cancel(
            self, task_id: TaskId, *, now_s: float, vehicle: int | None = None
        ) -> TaskTransition: ...

    def composite_ids(self) -> list[TaskId]:
        """The composite tasks whose definition is known, by id."""
        return sorted(self._composites)

    def children(self, task_id: TaskId) -> list[Task]:
        """The known children of a task (those whose definition names it), by id."""
        return [self._view(child, 0.0) for child in sorted(self._children.get(task_id, ()))]

    def decompose(
        self, parent_id: TaskId, workers: Sequence[Worker], *, now_s: float
    ) -> list[TaskTransition]:
        """Make the derived children of a composite task that are not known yet (each one's
        ``d2caf.Task`` announces it); none once it is finished or cancelled.

        The children are a pure function of the parent's definition and ``workers``
        (:meth:`Decomposition.split`), with ids derived from the parent's: two instances that
        decompose the same parent with the same table make the same children, and the merge
        keeps them one set."""
        parent = self._require(parent_id)
        rule = self.dictionary.decomposition(parent.task_type)
        if rule is None:
            raise UsageError(f"{parent}: its type {parent.task_type!r} does not decompose")
        if parent.state.terminal:
            return []
        out: list[TaskTransition] = []
        for spec in rule.split(parent, workers):
            child_id = derived_id(parent_id, spec.offset)
            if child_id in self._definitions:
                continue  # made here before, or heard from an instance that decomposed it too
            area = None if spec.area is None else spec.area.folded()
            problem = self.dictionary.check_definition(spec.task_type, area, spec.parameter)
            if problem:
                raise UsageError(f"{parent}: its decomposition is wrong: {problem}")
            child = Task(
                id=child_id,
                task_type=spec.task_type,
                east_m=spec.east_m,
                north_m=spec.north_m,
                area=area,
                priority=parent.priority,
                created_s=parent.created_s,
                parameter=spec.parameter,
                updated_s=now_s,
                parent=parent_id,
                composite=self.dictionary.decomposition(spec.task_type) is not None,
            )
            out.append(self._created(child, now_s))
        return out

    def is_decomposed(self, task_id: TaskId) -> bool:
        """Whether some derived child of the task is known (made here or heard)."""
        return any(
            derived_offset(child, task_id) is not None for child in self._children.get(task_id, ())
        )

    def cancel_tree(
        self, task_id: TaskId, *, now_s: float, vehicle: int | None = None
    ) -> list[TaskTransition]:
        """Cancel a task and, under it, every child that is not finished (the task first)."""
        out = [self.cancel(task_id, now_s=now_s, vehicle=vehicle)]
        for child in self.children(task_id):
            if child.state.terminal:
                continue
            if child.composite:
                out.extend(self.cancel_tree(child.id, now_s=now_s, vehicle=vehicle))
            else:
                out.append(self.cancel(child.id, now_s=now_s, vehicle=vehicle))
        return out

    def _kept_for_children(self, task_id: TaskId) -> bool:
        # the sequence numbers after a composite task are its derived children's
        for offset in range(1, MAX_DERIVED_CHILDREN + 1):
            sequence = (task_id.sequence - offset) % (MAX_SEQUENCE + 1)
            parent = self._definitions.get(TaskId(task_id.creator, sequence))
            if parent is not None and parent.composite:
                return True
        return False

    def _define(self, task: Task) -> None:
        # a definition kept (made, heard or restored), and the tree's index of it
        old = self._definitions.get(task.id)
        if old is not None and old.parent is not None:
            self._children.get(old.parent, set()).discard(task.id)
        self._definitions[task.id] = task
        if task.composite:
            self._composites.add(task.id)
        if task.parent is not None:
            self._children.setdefault(task.parent, set()).add(task.id)

    def _refresh_parent(self, task: Task, now_s: float) -> None:
        # a child changed: its parent's view (state, progress) follows, up the tree
        seen = {task.id}
        parent_id = task.parent
        while parent_id is not None and parent_id in self._definitions and parent_id not in seen:
            seen.add(parent_id)
            parent = self._view(parent_id, now_s)
            self.tasks._put(parent)
            parent_id = parent.parent

    def _tree_view(self, definition: Task, status: TaskStatus | None, now_s: float) -> Task:
        # a composite task: its state and progress follow its children (decomposition module);
        # a cycle of parent links (a malformed tree heard) counts a task once, as childless
        viewing = self._viewing
        kids = () if definition.id in viewing else sorted(self._children.get(definition.id, ()))
        viewing.add(definition.id)
        try:
            children = [self._view(child, now_s) for child in kids]
        finally:
            viewing.discard(definition.id)
        cancelled = status is not None and status.state is TaskState.CANCELLED
        rule = self.dictionary.decomposition(definition.task_type)
        return dataclasses.replace(
            definition,
            state=tree_state(None if status is None else status.state, children),
            epoch=0 if status is None else status.epoch,
            vehicle=status.by if cancelled and status is not None else None,
            progress_pct=0.0 if rule is None else tree_progress(rule, children),
            remaining_s=None,
            updated_s=now_s,
        )
