"""When an instance decomposes a composite task (a clearance), and for which workers.

Sans-I/O, like the managers: :meth:`Decomposer.step` takes the time and returns the task
transitions to record and send. The rules of a decomposition are in
:mod:`d2caf.tasks.decomposition`; this is the policy of one instance:

- the instance that created a composite task decomposes it at once when it has the squad's
  table (as soon as some worker can do its children); any other instance, and a creator with
  no table, does it when it has known the task for ``grace_s`` (the Application gives the span
  of a Task's repeats and one status period more: 5 periods) and still heard no child of it: a creator that fell silent does not stall the tree, a creator
  without a table has heard the squad's Status by then, and in the usual case one instance
  speaks for the tree;
- the workers are the squad's table when the shell gives one (:attr:`Decomposer.workers`: the
  performance models every instance shares, e.g. loaded with the mission). Without one, they
  are the vehicles this instance knows that can do the children (its own agents, and the
  collaborators by their announced capability bits), all at the default cruise speed: boxes of
  equal lanes. Two instances that decompose the same parent with the same table make the same
  children (:meth:`~d2caf.tasks.TaskManager.decompose`), and the merge keeps them one set;
- a composite task cancelled (by the operator, here or on another instance): the instance
  cancels the open children it created itself (:meth:`Decomposer.step`). The instance that
  cancels a tree cancels the children it knows; this catches those it had not heard of yet
  (e.g. a contact's reacquire created just before the cancel reached its vehicle), whose
  creator is the one instance sure to know them;
- children heard from another instance are compared with what this instance's table makes
  of the parent; a difference is reported (:meth:`Decomposer.take_problems`, the instance's
  log): the squad's tables differ, which the configurations must not let happen;
- the world model records a composite task again whenever its derived state or progress
  changes (:meth:`Decomposer.tree_events`), so that the store, ``d2caf log STORE`` and a
  restarted instance see the tree's state, which is never sent.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from d2caf.agent import Agent
from d2caf.collaborators import CollaboratorManager
from d2caf.errors import D2cafError
from d2caf.tasks import Task, TaskId, TaskManager, TaskState, TaskTransition
from d2caf.tasks.decomposition import ChildSpec, Worker, derived_offset
from d2caf.world import TASK, Event

__all__ = ["DEFAULT_CRUISE_MPS", "Decomposer"]

DEFAULT_CRUISE_MPS = 1.5
"""The cruise speed of a worker when no table says better (as the allocators' default)."""


class Decomposer:
    """One instance's decomposition policy (see the module docstring)."""

    def __init__(
        self,
        local_id: int,
        *,
        grace_s: float = 120.0,
        workers: Sequence[Worker] | None = None,
    ) -> None:
        self.local_id = local_id
        self.grace_s = grace_s
        self.workers: Sequence[Worker] | None = workers
        """The squad's table of workers (the configuration's ``workers``, d2caf.worker_table;
        None: what this instance knows, at the default speed)."""
        self._first_seen_s: dict[TaskId, float] = {}
        self._settled: set[TaskId] = set()  # decomposed, finished or cancelled: never again
        self._recorded: dict[TaskId, tuple[object, ...]] = {}  # a tree's view last recorded
        self._checked: set[TaskId] = set()  # children heard, compared with this table
        self._problems: list[str] = []

    def step(
        self,
        tasks: TaskManager | None,
        agents: Iterable[Agent],
        collaborators: CollaboratorManager,
        now_s: float,
    ) -> list[TaskTransition]:
        """The children this instance makes now (each transition's message is a d2caf.Task)."""
        if tasks is None:
            return []
        out: list[TaskTransition] = []
        workers: Sequence[Worker] | None = None
        for task_id in tasks.composite_ids():
            task = tasks.get(task_id)
            if task is None:
                continue
            if task.state is TaskState.CANCELLED:
                out.extend(self._cancel_own_children(tasks, task_id, now_s))
            if task_id in self._settled:
                continue
            if task.state.terminal or tasks.is_decomposed(task_id):
                self._settled.add(task_id)
                continue
            first_s = self._first_seen_s.setdefault(task_id, now_s)
            waits = task_id.creator != self.local_id or self.workers is None
            if waits and now_s - first_s < self.grace_s:
                continue
            if workers is None:
                workers = self._workers(tasks, agents, collaborators, now_s)
            made = tasks.decompose(task_id, workers, now_s=now_s)
            if made:
                self._settled.add(task_id)
                self._checked.add(task_id)  # its children are this table's
                out.extend(made)
        for task_id in sorted(self._settled - self._checked):
            self._check_table(tasks, task_id)
        return out

    def take_problems(self) -> list[str]:
        """What went wrong since the last call, for the instance's log: children heard that
        this instance's worker table would not make (the squad's tables differ)."""
        problems, self._problems = self._problems, []
        return problems

    def _check_table(self, tasks: TaskManager, parent_id: TaskId) -> None:
        # another instance decomposed it: with the same table, its children are ours
        if self.workers is None or parent_id in self._checked:
            return
        parent = tasks.get(parent_id)
        rule = None if parent is None else tasks.dictionary.decomposition(parent.task_type)
        if parent is None or rule is None:
            self._checked.add(parent_id)
            return
        try:
            specs = {spec.offset: spec for spec in rule.split(parent, self.workers)}
        except D2cafError as exc:  # a parent this table cannot split: nothing to compare
            self._checked.add(parent_id)
            self._problems.append(f"{parent}: cannot compare its children: {exc}")
            return
        heard = {
            offset: child
            for child in tasks.children(parent_id)
            if (offset := derived_offset(child.id, parent_id)) is not None
        }
        if not heard and parent.state.terminal:  # finished or cancelled undecomposed
            self._checked.add(parent_id)
            return
        for offset, child in sorted(heard.items()):
            spec = specs.get(offset)
            if spec is None or not _same_child(child, spec):
                self._checked.add(parent_id)
                self._problems.append(
                    f"{parent}: child {child.id} is not what this instance's worker table "
                    "makes of it: the squad's tables differ (check every instance's workers)"
                )
                return
        if set(specs) <= set(heard):
            self._checked.add(parent_id)

    def _cancel_own_children(
        self, tasks: TaskManager, parent_id: TaskId, now_s: float
    ) -> list[TaskTransition]:
        # the parent's cancel reached here: what this instance created under it goes too
        out: list[TaskTransition] = []
        for child in tasks.children(parent_id):
            if child.state.terminal or child.id.creator != self.local_id:
                continue
            if child.composite:
                out.extend(tasks.cancel_tree(child.id, now_s=now_s, vehicle=self.local_id))
            else:
                out.append(tasks.cancel(child.id, now_s=now_s, vehicle=self.local_id))
        return out

    def tree_events(self, tasks: TaskManager | None, now_s: float) -> list[Event]:
        """A world-model event for each composite task whose derived view (state, progress,
        who cancelled it) changed since it was last recorded here: its data is the task's
        :meth:`~d2caf.tasks.Task.as_dict`, its parent link included."""
        if tasks is None:
            return []
        out: list[Event] = []
        for task_id in tasks.composite_ids():
            task = tasks.get(task_id)
            if task is None:
                continue
            view = (task.state, task.epoch, task.vehicle, round(task.progress_pct, 1))
            if self._recorded.get(task_id) == view:
                continue
            self._recorded[task_id] = view
            cause = "its children changed"
            out.append(Event(now_s, TASK, f"task:{task_id}", task.as_dict(), None, cause))
        return out

    def _workers(
        self,
        tasks: TaskManager,
        agents: Iterable[Agent],
        collaborators: CollaboratorManager,
        now_s: float,
    ) -> Sequence[Worker]:
        if self.workers is not None:
            return self.workers
        known: dict[int, frozenset[str]] = {}
        for collaborator in collaborators.collaborators():
            bits = collaborator.capability_bits or 0
            names = frozenset(t.name for t in tasks.dictionary if bits & t.capability_mask)
            if names:
                known[collaborator.id] = names
        for agent in agents:
            known[agent.vehicle_id] = frozenset(agent.adapter.capabilities(now_s))
        return [
            Worker(vehicle_id, names, DEFAULT_CRUISE_MPS)
            for vehicle_id, names in sorted(known.items())
            if names
        ]


def _same_child(child: Task, spec: ChildSpec) -> bool:
    # within the d2caf.Task message's steps (2 m positions, 4 m sides, 1.4 degrees)
    if (child.task_type, child.parameter) != (spec.task_type, spec.parameter):
        return False
    if abs(child.east_m - spec.east_m) > 1.0 or abs(child.north_m - spec.north_m) > 1.0:
        return False
    if child.area is None or spec.area is None:
        return child.area is None and spec.area is None
    mine = spec.area.folded()
    return (
        abs(child.area.width_m - mine.width_m) <= 2.0
        and abs(child.area.length_m - mine.length_m) <= 2.0
        and abs(child.area.orientation_deg - mine.orientation_deg) <= 1.0
    )
