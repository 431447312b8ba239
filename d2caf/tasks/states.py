"""Who a task is and where it is in its life: ids, states, fail reasons, causes, the state table.

State machine (local transitions; each is a :class:`~d2caf.tasks.manager.TaskManager` method)::

    transition       from                                       to                 wire state   who
    ---------------  -----------------------------------------  -----------------  -----------  --------------------
    create           (new)                                      open, epoch 0      d2caf.Task   any instance
    claim            open                                       claimed            claimed      the claiming vehicle
    start            claimed                                    active             active       the holder
    report_progress  active                                     active             active       the holder
    complete         active                                     done               done         the holder
    fail             claimed, active                            failed (+ reason)  failed       the holder
    abandon          claimed, active                            abandoned          abandoned    the holder
    reopen           failed, abandoned                          open, epoch + 1    reopened     anyone
    cancel           open, claimed, active, failed, abandoned   cancelled          cancelled    anyone (operator)

``done`` and ``cancelled`` are terminal. The holder is the vehicle that claimed the task
(``Task.vehicle``). The state machine validates *local* transitions only: updates heard from the
network are merged whatever their state, because they arrive late, twice and out of order
(:mod:`d2caf.tasks.merge`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum, StrEnum
from typing import Any

from d2caf.errors import DecodeError, UsageError
from d2caf.link.frame_config import MAX_ID_BITS, broadcast_id

__all__ = [
    "EPOCHS",
    "HOLDER_ONLY",
    "MAX_CREATOR",
    "MAX_PARAMETER",
    "MAX_PRIORITY",
    "MAX_REASON",
    "MAX_SEQUENCE",
    "MAX_VEHICLE",
    "MAX_VEHICLE_ID",
    "TASK_KEY",
    "TASK_UPDATE_KEY",
    "TRANSITIONS",
    "WIRE_STATES",
    "Cause",
    "FailReason",
    "TaskId",
    "TaskState",
]

TASK_KEY = "d2caf.Task"
TASK_UPDATE_KEY = "d2caf.TaskUpdate"

MAX_CREATOR = broadcast_id(MAX_ID_BITS)
"""Instance ids up to the widest frame ids (63 at the default 6 bits): the message set of a
squad's links bounds them further (``d2caf`` 63, ``d2caf-wide`` 127)."""
MAX_SEQUENCE = 1023
MAX_VEHICLE_ID = MAX_CREATOR
MAX_VEHICLE = 63
"""The vehicle an open task's status names on the wire (``d2caf.TaskUpdate.vehicle``): the
6-bit all-ones, which every shipped message set carries."""
EPOCHS = 16  # TaskUpdate.epoch is 4 bits
MAX_PRIORITY = 7
MAX_PARAMETER = 1023
MAX_REASON = 15


@dataclass(frozen=True, order=True)
class TaskId:
    """A task's squad-wide identity: the creating instance (0..MAX_CREATOR) and its counter (0..1023)."""

    creator: int
    sequence: int

    def __post_init__(self) -> None:
        if not 0 <= self.creator <= MAX_CREATOR:
            raise UsageError(f"task id creator {self.creator!r} is not in 0..{MAX_CREATOR}")
        if not 0 <= self.sequence <= MAX_SEQUENCE:
            raise UsageError(f"task id sequence {self.sequence!r} is not in 0..{MAX_SEQUENCE}")

    def __str__(self) -> str:
        return f"{self.creator}/{self.sequence}"

    @classmethod
    def parse(cls, text: str) -> TaskId:
        """The id written as ``"creator/sequence"`` (its ``str`` form)."""
        creator, sep, sequence = text.partition("/")
        try:
            if not sep:
                raise ValueError(text)
            return cls(int(creator), int(sequence))
        except ValueError:
            raise UsageError(f"{text!r} is not a task id 'creator/sequence'") from None

    def to_message(self) -> dict[str, int]:
        """The ``d2caf.TaskId`` form."""
        return {"creator": self.creator, "sequence": self.sequence}

    @classmethod
    def from_message(cls, message: Mapping[str, Any]) -> TaskId:
        """From the ``d2caf.TaskId`` form; a malformed one raises ``DecodeError``."""
        try:
            return cls(int(message["creator"]), int(message["sequence"]))
        except (KeyError, TypeError, ValueError, OverflowError) as exc:  # int(inf) overflows
            raise DecodeError(f"task_id: {exc}") from exc


class TaskState(StrEnum):
    """Where a task is in its life. On the wire ``reopened`` is ``open`` in a new epoch."""

    OPEN = "open"
    CLAIMED = "claimed"
    ACTIVE = "active"
    DONE = "done"
    FAILED = "failed"
    ABANDONED = "abandoned"
    CANCELLED = "cancelled"

    @property
    def terminal(self) -> bool:
        """Done or cancelled: no transition leaves it."""
        return self in (TaskState.DONE, TaskState.CANCELLED)


WIRE_STATES: Mapping[str, TaskState] = {
    **{state.value: state for state in TaskState},
    "reopened": TaskState.OPEN,
}
"""``d2caf.TaskUpdate.state`` words to states."""


class FailReason(IntEnum):
    """Why a vehicle failed a task (0..15). Domain dictionaries may use further codes."""

    UNSPECIFIED = 0
    VEHICLE_FAULT = 1
    SENSOR_FAULT = 2
    UNREACHABLE = 3
    LOW_ENERGY = 4
    TIMEOUT = 5
    ENVIRONMENT = 6


class Cause(StrEnum):
    """What made a task change: a local transition (named as its method) or a message heard."""

    CREATE = "create"
    CLAIM = "claim"
    START = "start"
    REPORT_PROGRESS = "report_progress"
    COMPLETE = "complete"
    FAIL = "fail"
    ABANDON = "abandon"
    REOPEN = "reopen"
    CANCEL = "cancel"
    HEARD_TASK = "heard_task"
    HEARD_UPDATE = "heard_update"


_S = TaskState
TRANSITIONS: Mapping[Cause, tuple[frozenset[TaskState], TaskState]] = {
    Cause.CLAIM: (frozenset({_S.OPEN}), _S.CLAIMED),
    Cause.START: (frozenset({_S.CLAIMED}), _S.ACTIVE),
    Cause.REPORT_PROGRESS: (frozenset({_S.ACTIVE}), _S.ACTIVE),
    Cause.COMPLETE: (frozenset({_S.ACTIVE}), _S.DONE),
    Cause.FAIL: (frozenset({_S.CLAIMED, _S.ACTIVE}), _S.FAILED),
    Cause.ABANDON: (frozenset({_S.CLAIMED, _S.ACTIVE}), _S.ABANDONED),
    Cause.REOPEN: (frozenset({_S.FAILED, _S.ABANDONED}), _S.OPEN),
    Cause.CANCEL: (
        frozenset({_S.OPEN, _S.CLAIMED, _S.ACTIVE, _S.FAILED, _S.ABANDONED}),
        _S.CANCELLED,
    ),
}
"""The state table above: each local transition's allowed source states and its target."""


HOLDER_ONLY = frozenset(
    {Cause.START, Cause.REPORT_PROGRESS, Cause.COMPLETE, Cause.FAIL, Cause.ABANDON}
)
