"""The data model of a task: :class:`Task` (definition and merged status), its area, and what a
change or a local transition reports (:class:`Change`, :class:`TaskTransition`).

A task's *definition* (type, place, priority, parameter; the ``d2caf.Task`` message) is fixed
when it is created; its *status* (state, epoch, vehicle, progress; the ``d2caf.TaskUpdate``
message) changes as vehicles work on it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from d2caf.errors import DecodeError, UsageError
from d2caf.numbers import is_finite
from d2caf.tasks.states import EPOCHS, Cause, TaskId, TaskState
from d2caf.tasks.values import finite_float, optional_int

__all__ = ["Change", "Geometry", "Task", "TaskArea", "TaskTransition"]

_ORIENTATION_STEP_DEG = 360 / 256  # step of d2caf.Task area.orientation_deg (0 .. 180 - step)


class Geometry(StrEnum):
    """Whether a task is done at a point or over an area."""

    POINT = "point"
    AREA = "area"


@dataclass(frozen=True)
class TaskArea:
    """A rectangle centred on the task's position: ``length_m`` along the axis at
    ``orientation_deg`` (clockwise from north, modulo 180: a rectangle has no direction)."""

    width_m: float
    length_m: float
    orientation_deg: float = 0.0

    def __post_init__(self) -> None:
        for name in ("width_m", "length_m", "orientation_deg"):
            value = getattr(self, name)
            if not is_finite(value):
                raise UsageError(f"area {name}: {value!r} is not a finite number")
        if self.width_m < 0 or self.length_m < 0:
            raise UsageError(f"area {self.width_m} x {self.length_m} m has a negative side")

    def folded(self) -> TaskArea:
        """The same rectangle with its orientation in [0, 180) as the wire carries it."""
        orientation_deg = self.orientation_deg % 180.0
        if orientation_deg > 180.0 - _ORIENTATION_STEP_DEG / 2:
            orientation_deg = 0.0  # would round to 180, which is 0 and beyond the wire's maximum
        return dataclasses.replace(self, orientation_deg=orientation_deg + 0.0)


@dataclass(frozen=True)
class Task:
    """One task as this instance knows it: its definition and its current (merged) status.

    ``vehicle`` is the vehicle that claimed or works it (for ``cancelled``, the instance that
    cancelled it; None while open). ``reason`` is the fail reason (failed only); it is known only on
    the instance that failed the task until ``d2caf.TaskUpdate`` carries a reason field.
    ``updated_s`` (this instance's clock) is when this instance last saw the task change: it is
    not part of the task's state and is ignored by ``==``. A ``pending`` task is a placeholder for
    updates heard before the task's ``d2caf.Task``: its status is real, its definition empty
    (type ``""``, position 0); it appears in :class:`Change` only, never in a :class:`TaskList`.
    """

    id: TaskId
    task_type: str
    east_m: float
    north_m: float
    area: TaskArea | None
    priority: int
    created_s: float
    parameter: int | None
    state: TaskState = TaskState.OPEN
    epoch: int = 0
    vehicle: int | None = None
    progress_pct: float = 0.0
    remaining_s: float | None = None
    updated_s: float = field(default=0.0, compare=False)
    reason: int | None = None
    pending: bool = False
    parent: TaskId | None = None
    """The task this one is a child of in a task tree (part of the definition; None: a root)."""
    composite: bool = False
    """Its type decomposes (:class:`~d2caf.tasks.decomposition.Decomposition`): its state and
    progress follow from its children, and no vehicle is ever allocated to it."""

    def __str__(self) -> str:
        by = f" by {self.vehicle}" if self.vehicle is not None else ""
        kind = "pending" if self.pending else self.task_type
        return f"task {self.id} ({kind}, {self.state}{by}, epoch {self.epoch})"

    def as_dict(self) -> dict[str, Any]:
        """A JSON-serialisable form (``id`` as ``"3/17"``, the state as its word), for the world
        model; :meth:`from_dict` and :meth:`TaskManager.restore` take it back."""
        area = None if self.area is None else dataclasses.asdict(self.area)
        return {
            "id": str(self.id),
            "task_type": self.task_type,
            "east_m": self.east_m,
            "north_m": self.north_m,
            "area": area,
            "priority": self.priority,
            "created_s": self.created_s,
            "parameter": self.parameter,
            "state": self.state.value,
            "epoch": self.epoch,
            "vehicle": self.vehicle,
            "progress_pct": self.progress_pct,
            "remaining_s": self.remaining_s,
            "updated_s": self.updated_s,
            "reason": self.reason,
            "pending": self.pending,
            "parent": None if self.parent is None else str(self.parent),
            "composite": self.composite,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Task:
        """The task of an :meth:`as_dict` form; a malformed one raises ``DecodeError``."""
        try:
            area = data.get("area")
            return cls(
                id=TaskId.parse(str(data["id"])),
                task_type=str(data["task_type"]),
                east_m=finite_float(data["east_m"]),
                north_m=finite_float(data["north_m"]),
                area=None if area is None else TaskArea(**area),
                priority=int(data["priority"]),
                created_s=float(data["created_s"]),
                parameter=optional_int(data.get("parameter")),
                state=TaskState(data["state"]),
                epoch=int(data["epoch"]) % EPOCHS,
                vehicle=optional_int(data.get("vehicle")),
                progress_pct=finite_float(data.get("progress_pct", 0.0)),
                remaining_s=None
                if data.get("remaining_s") is None
                else finite_float(data["remaining_s"]),
                updated_s=float(data.get("updated_s", 0.0)),
                reason=optional_int(data.get("reason")),
                pending=bool(data.get("pending", False)),
                parent=None if data.get("parent") is None else TaskId.parse(str(data["parent"])),
                composite=bool(data.get("composite", False)),
            )
        # UsageError is a ValueError; int(inf) and float(10**400) overflow
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise DecodeError(f"task {data.get('id', '?')}: not a stored task: {exc!r}") from exc


@dataclass(frozen=True)
class Change:
    """A task changed on this instance, for the world model to record.

    ``previous_state`` is None when nothing was known of the task before (created here, or first
    heard of); a task first known from updates has the placeholder's state. ``source`` is the
    instance a heard message came from (None for local transitions). ``previous_vehicle`` lets an
    agent see that it lost a claim (it was the holder, now it is not).
    """

    task: Task
    previous_state: TaskState | None
    cause: Cause
    source: int | None = None
    previous_vehicle: int | None = None


@dataclass(frozen=True)
class TaskTransition:
    """The result of a local transition: the new task, and the message that announces it.

    ``key`` and ``message`` go to ``CommunicationsManager.send(key, message, now_s=...)``.
    """

    task: Task
    key: str
    message: dict[str, Any]
    change: Change
