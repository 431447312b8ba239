"""Tasks (paper Fig. 4): Task, TaskList, TaskManager, the task state machine and task dictionaries.

A task is identified squad-wide by :class:`TaskId` ``(creator, sequence)``. Its *definition* (type,
place, priority, parameter; the ``d2caf.Task`` message) is fixed when it is created; its *status*
(state, epoch, vehicle, progress; the ``d2caf.TaskUpdate`` message) changes as vehicles work on it.
The package is sans-I/O: every method takes the time as an argument and returns the messages to
send; nothing here reads a clock or touches a link. Messages are decoded dicts, never bytes.

Its rooms, each importable on its own, all re-exported here:

- :mod:`d2caf.tasks.states`: ids, states, fail reasons, causes and the state table of the local
  transitions (create, claim, start, report_progress, complete, fail, abandon, reopen, cancel);
- :mod:`d2caf.tasks.time_of_day`: the wire's clock (UTC seconds of the day, 4 s steps);
- :mod:`d2caf.tasks.model`: :class:`Task`, :class:`TaskArea`, :class:`Change`,
  :class:`TaskTransition`;
- :mod:`d2caf.tasks.dictionary`: task dictionaries and the ``d2caf.Task`` form;
- :mod:`d2caf.tasks.merge`: the merge order (a join-semilattice: every instance reaches the same
  state whatever the order of updates, duplicates included) and the ``d2caf.TaskUpdate`` form;
- :mod:`d2caf.tasks.task_list` and :mod:`d2caf.tasks.manager`: :class:`TaskList` and
  :class:`TaskManager`, which makes the local transitions and merges what the network says;
- :mod:`d2caf.tasks.decomposition` and :mod:`d2caf.tasks.trees`: task trees (a type that
  decomposes, :class:`Worker`, the parent's state from its children).
"""

from __future__ import annotations

from d2caf.tasks.decomposition import AreaSplit, Decomposition, Worker
from d2caf.tasks.dictionary import TASK_TYPE_WIRE_NAMES, Spawn, TaskDictionary, TaskType
from d2caf.tasks.manager import TaskManager
from d2caf.tasks.merge import epoch_order
from d2caf.tasks.model import Change, Geometry, Task, TaskArea, TaskTransition
from d2caf.tasks.states import (
    MAX_CREATOR,
    MAX_SEQUENCE,
    TASK_KEY,
    TASK_UPDATE_KEY,
    TRANSITIONS,
    WIRE_STATES,
    Cause,
    FailReason,
    TaskId,
    TaskState,
)
from d2caf.tasks.task_list import TaskList
from d2caf.tasks.time_of_day import (
    SECONDS_PER_DAY,
    TIME_OF_DAY_STEP_S,
    clock_s_from_time_of_day,
    time_of_day_s,
)

__all__ = [
    "MAX_CREATOR",
    "MAX_SEQUENCE",
    "SECONDS_PER_DAY",
    "TASK_KEY",
    "TASK_TYPE_WIRE_NAMES",
    "TASK_UPDATE_KEY",
    "TIME_OF_DAY_STEP_S",
    "TRANSITIONS",
    "WIRE_STATES",
    "AreaSplit",
    "Cause",
    "Change",
    "Decomposition",
    "FailReason",
    "Geometry",
    "Spawn",
    "Task",
    "TaskArea",
    "TaskDictionary",
    "TaskId",
    "TaskList",
    "TaskManager",
    "TaskState",
    "TaskTransition",
    "TaskType",
    "Worker",
    "clock_s_from_time_of_day",
    "epoch_order",
    "time_of_day_s",
]
