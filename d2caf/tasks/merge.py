"""The merge order of task statuses (a join-semilattice), and the ``d2caf.TaskUpdate`` form.

Every status is ranked, and merging keeps the higher one, so the merged state is the maximum of
every status heard: it does not depend on order or duplicates (commutative, associative,
idempotent). A status ``a`` outranks ``b`` when, compared in this order:

1. finality: cancelled > done > every other state, in any epoch (an operator's cancel and a
   finished task are not undone by a reopen that crossed them in flight);
2. epoch, mod 16 with wrap-around: ``a`` is newer when ``(a - b) mod 16`` is 1..7, older when it
   is 9..15; at exactly 8 the numerically larger one is newer. This is a total order as long as
   the updates of one task in flight span fewer than 8 epochs (fewer than 8 reopenings between an
   update and the oldest one still travelling); beyond that no 4-bit epoch can order them;
3. state within the epoch: open < claimed < active < abandoned < failed < done < cancelled;
4. vehicle: the lower id wins (two vehicles claiming at once: both learn the same winner);
5. progress_pct: higher wins; then remaining_s: a known estimate beats none, a smaller one a larger
   one; then the fail reason (when the wire carries one): a known one beats none, larger wins.

An update for a task whose ``d2caf.Task`` has not been heard yet is merged all the same (the
task is *pending*) and shows as soon as the definition arrives: no accepted update is lost.
Two different definitions under one id (a reused sequence number) are resolved the same way:
the greater of the two in a fixed order of their wire values is kept, on every instance.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from d2caf.errors import DecodeError
from d2caf.tasks.model import Task
from d2caf.tasks.states import (
    EPOCHS,
    MAX_REASON,
    MAX_VEHICLE,
    MAX_VEHICLE_ID,
    TASK_UPDATE_KEY,
    WIRE_STATES,
    Cause,
    TaskId,
    TaskState,
)
from d2caf.tasks.time_of_day import time_of_day_s
from d2caf.tasks.values import finite_float, message_field

__all__ = [
    "BOTTOM",
    "TaskStatus",
    "definition_key",
    "epoch_order",
    "join",
    "outranks",
    "status_from_update",
    "status_of",
    "wire_update",
]

_S = TaskState
_STATE_RANK = {
    _S.OPEN: 0,
    _S.CLAIMED: 1,
    _S.ACTIVE: 2,
    _S.ABANDONED: 3,
    _S.FAILED: 4,
    _S.DONE: 5,
    _S.CANCELLED: 6,
}
_FINALITY = {_S.DONE: 1, _S.CANCELLED: 2}


def epoch_order(a: int, b: int) -> int:
    """1 if epoch ``a`` is newer than ``b``, -1 if older, 0 if equal (mod-16 wrap-around:
    1..7 ahead is newer; exactly 8 apart, the numerically larger is newer)."""
    ahead = (a - b) % EPOCHS
    if ahead == 0:
        return 0
    if ahead == EPOCHS // 2:
        return 1 if a > b else -1
    return 1 if ahead < EPOCHS // 2 else -1


@dataclass(frozen=True)
class TaskStatus:
    """One task status as a TaskUpdate states it; merged by :func:`outranks`."""

    epoch: int
    state: TaskState
    by: int  # the update's vehicle
    progress_pct: float
    remaining_s: float | None
    reason: int | None = None

    def tail(self) -> tuple[int, int, float, bool, float, int]:
        # every field but the epoch, ranked: equal tails and epochs mean equal statuses
        return (
            _STATE_RANK[self.state],
            -self.by,
            self.progress_pct,
            self.remaining_s is not None,
            -(self.remaining_s or 0.0),
            -1 if self.reason is None else self.reason,
        )


def outranks(a: TaskStatus, b: TaskStatus) -> bool:
    """Whether ``a`` is above ``b`` in the merge order (see the module docstring)."""
    final_a, final_b = _FINALITY.get(a.state, 0), _FINALITY.get(b.state, 0)
    if final_a != final_b:
        return final_a > final_b
    newer = epoch_order(a.epoch, b.epoch)
    if newer:
        return newer > 0
    return a.tail() > b.tail()


def join(current: TaskStatus | None, other: TaskStatus) -> TaskStatus:
    """The higher of two statuses (``other`` if nothing is known yet)."""
    return other if current is None or outranks(other, current) else current


def definition_key(task: Task, utc_offset_s: float) -> tuple[Any, ...]:
    """The order of two definitions under one id: their wire-level values, identical on every
    instance that heard the same ``d2caf.Task``; the greater is kept."""
    area = (
        ()
        if task.area is None
        else (task.area.width_m, task.area.length_m, task.area.orientation_deg)
    )
    return (
        task.task_type,
        task.east_m,
        task.north_m,
        area,
        task.priority,
        time_of_day_s(task.created_s, utc_offset_s=utc_offset_s),
        -1 if task.parameter is None else task.parameter,
        () if task.parent is None else (task.parent.creator, task.parent.sequence),
    )


BOTTOM: dict[str, Any] = {
    "state": TaskState.OPEN,
    "epoch": 0,
    "vehicle": None,
    "progress_pct": 0.0,
    "remaining_s": None,
    "reason": None,
}
"""The status fields of a task nothing was heard of but its definition (open in epoch 0)."""


def status_of(task: Task) -> TaskStatus | None:
    """The status a task view shows (None: :data:`BOTTOM`, nothing heard but the definition)."""
    # the status a task view shows; an open task's vehicle (who reopened it) is not shown, and
    # only breaks ties between equal open statuses, which look the same: the highest id stands in
    fields = {name: getattr(task, name) for name in BOTTOM}
    if fields == BOTTOM:
        return None
    by = MAX_VEHICLE if task.vehicle is None else task.vehicle
    return TaskStatus(task.epoch, task.state, by, task.progress_pct, task.remaining_s, task.reason)


def wire_update(task_id: TaskId, status: TaskStatus, cause: Cause | None) -> dict[str, Any]:
    """The ``d2caf.TaskUpdate`` that states ``status`` (a reopen says ``"reopened"``)."""
    return {
        "task_id": task_id.to_message(),
        "state": "reopened" if cause is Cause.REOPEN else status.state.value,
        "vehicle": status.by,
        "progress_pct": status.progress_pct,
        "remaining_s": status.remaining_s,
        "epoch": status.epoch,
    }


def status_from_update(message: Mapping[str, Any]) -> tuple[TaskId, TaskStatus]:
    """The task id and status a ``d2caf.TaskUpdate`` states; ``DecodeError`` if malformed."""
    task_id = TaskId.from_message(message_field(message, "task_id", TASK_UPDATE_KEY))
    where = f"{TASK_UPDATE_KEY} {task_id}"
    word = message_field(message, "state", where)
    state = WIRE_STATES.get(word) if isinstance(word, str) else None
    if state is None:
        raise DecodeError(f"{where}: state {word!r} is not one of {', '.join(WIRE_STATES)}")
    try:
        vehicle = int(message_field(message, "vehicle", where))
        epoch = int(message_field(message, "epoch", where))
        progress = finite_float(message_field(message, "progress_pct", where))
        remaining = message.get("remaining_s")
        remaining = None if remaining is None else finite_float(remaining)
        reason = message.get("reason")  # not in d2caf.TaskUpdate yet; read if a spec adds it
        reason = None if reason is None else int(reason)
    except (TypeError, ValueError, OverflowError) as exc:  # int(inf) overflows
        raise DecodeError(f"{where}: {exc}") from exc
    if not 0 <= vehicle <= MAX_VEHICLE_ID:
        raise DecodeError(f"{where}: vehicle {vehicle} is not in 0..{MAX_VEHICLE_ID}")
    if not 0 <= epoch < EPOCHS:
        raise DecodeError(f"{where}: epoch {epoch} is not in 0..{EPOCHS - 1}")
    if not 0.0 <= progress <= 100.0:
        raise DecodeError(f"{where}: progress {progress} % is not in 0..100")
    if remaining is not None and remaining < 0.0:
        raise DecodeError(f"{where}: remaining time {remaining} s is negative")
    if reason is not None and not 0 <= reason <= MAX_REASON:
        raise DecodeError(f"{where}: reason {reason} is not in 0..{MAX_REASON}")
    return task_id, TaskStatus(epoch, state, vehicle, progress, remaining, reason)
