"""Implicit reservations: the waterspace a vehicle holds that follows from what the squad hears
anyway, at no byte (``docs/waterspace.md``, "Implicit reservations").

A task that a vehicle has claimed or works on is known to every instance that merged its state,
and so is its definition: the box of its plan follows from that alone. The depth band is the
only thing a peer cannot know from the task, and a vehicle keeps its band from task to task (its
role's depth). So a peer takes for a held task of vehicle ``v``:

- the box: the footprint of the task's plan with the default plan parameters
  (:func:`implied_box`), unless ``v`` said a box of its own for that task;
- the band: the one ``v`` said for that task, else the one it said for its greatest task id
  (:class:`VehicleBands`, a join: the same whatever the order heard), else the band of the
  task type's usual depth (``depth_by_task_type``, the same on every instance), else the whole
  water column (a Status's depth is no guide: a vehicle diving to its band passes through others).

The holder works out the same (:func:`needs_saying`) from what it has said itself, and sends a
``d2caf.Reservation`` only when the peers' derivation would be wrong: a band other than the one
it said last (its first task of the mission), or a box larger than the implied one; and until
its band has gone out :data:`BAND_COPIES` times, so that a lossy link does not leave a peer
without it. Such a message carries the box only when the box cannot be derived. Sans-I/O,
deterministic.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from d2caf.errors import D2cafError, UsageError
from d2caf.plans import PlanParams
from d2caf.tasks import Task, TaskId, TaskState
from d2caf.tasks.task_list import TaskList
from d2caf.waterspace_geometry import Box, DepthBand

if TYPE_CHECKING:
    from d2caf.waterspace_model import WaterspaceSettings

__all__ = [
    "BAND_COPIES",
    "WHOLE_COLUMN",
    "VehicleBands",
    "box_within",
    "default_band",
    "held_tasks",
    "implied_box",
    "needs_saying",
]

WHOLE_COLUMN = DepthBand(0.0, 11000.0)
"""The band of a vehicle that has said none: all of it (conservative)."""
BAND_COPIES = 3
"""A vehicle says its band in its first reservations until it went out this many times (with
a quarter of the frames lost, all three are lost once in 64)."""
_HELD = (TaskState.CLAIMED, TaskState.ACTIVE)
_ENDED = (TaskState.DONE, TaskState.FAILED, TaskState.ABANDONED, TaskState.CANCELLED)


class _Collaborator(Protocol):
    @property
    def id(self) -> int: ...
    @property
    def last_heard_s(self) -> float: ...
    @property
    def current_task(self) -> Mapping[str, Any] | None: ...


class Collaborators(Protocol):
    """What the implicit reservations read of the instance's collaborators."""

    def get(self, collaborator_id: int) -> _Collaborator | None: ...

    # and optionally ``collaborators()``: every one heard (their Status's current task)


@dataclass
class VehicleBands:
    """Per vehicle, the band it said for its greatest task id: a join (max), so two instances
    that heard the same messages in any order and with any copies hold the same bands."""

    _bands: dict[int, tuple[TaskId, DepthBand]] = field(default_factory=dict)

    def merge(self, vehicle: int, task_id: TaskId, band: DepthBand) -> None:
        held = self._bands.get(vehicle)
        if held is None or (task_id, band) > held:
            self._bands[vehicle] = (task_id, band)

    def band(self, vehicle: int) -> DepthBand | None:
        held = self._bands.get(vehicle)
        return None if held is None else held[1]


_BOX_CACHE: dict[tuple[object, float, float], Box | None] = {}
_BOX_CACHE_MAX = 4096


def implied_box(task: Task, band: DepthBand, settings: WaterspaceSettings) -> Box | None:
    """The box a peer derives for ``task`` flown in ``band`` with the default plan parameters
    (None: the task has no plan, so it needs no water)."""
    # the status fields do not change the plan: cache on the definition only
    definition = (task.task_type, task.east_m, task.north_m, task.area, task.parameter)
    key = (definition, settings.margin_m, (band.top_m + band.bottom_m) / 2.0)
    if key in _BOX_CACHE:
        return _BOX_CACHE[key]
    from d2caf.waterspace_model import footprint_of  # the footprint lives with the reservations

    depth_m = min(max(key[2], 0.0), 1000.0)
    try:
        box: Box | None = footprint_of(task, PlanParams(depth_m=depth_m), settings).box
    except UsageError:
        box = None
    if len(_BOX_CACHE) >= _BOX_CACHE_MAX:
        _BOX_CACHE.clear()
    _BOX_CACHE[key] = box
    return box


def default_band(task: Task, settings: WaterspaceSettings) -> DepthBand | None:
    """The band of ``task`` flown at its type's usual depth (``depth_by_task_type``), None when
    the squad has none for its type or the task has no plan."""
    depth_m = settings.default_depth_m(task.task_type)
    if depth_m is None:
        return None
    from d2caf.waterspace_model import footprint_of

    try:
        return footprint_of(task, PlanParams(depth_m=depth_m), settings).band
    except UsageError:
        return None


def box_within(inner: Box, outer: Box) -> bool:
    return (
        outer.east_min_m <= inner.east_min_m
        and outer.north_min_m <= inner.north_min_m
        and inner.east_max_m <= outer.east_max_m
        and inner.north_max_m <= outer.north_max_m
    )


def needs_saying(
    box: Box,
    band: DepthBand,
    task: Task,
    said_band: DepthBand | None,
    settings: WaterspaceSettings,
) -> tuple[bool, bool]:
    """(a message is needed, it must carry the box) for a reservation of ``box`` x ``band``
    for ``task``, by a vehicle whose peers take ``said_band`` as its band (None: it said none)."""
    implied = implied_box(task, band, settings)
    with_box = implied is None or not box_within(box, implied)
    return (with_box or said_band != band, with_box)


def held_tasks(
    tasks: TaskList, own: set[int], collaborators: Collaborators | None = None
) -> list[tuple[int, Task]]:
    """(vehicle, task) for every task held by a vehicle of another instance: claimed or worked
    on by it as the merged task states say, or named as its current task by its last Status (a
    lost claim is told again every status period), in order."""
    out = {
        (t.vehicle, t.id): (t.vehicle, t)
        for t in tasks
        if t.state in _HELD and t.vehicle is not None and t.vehicle not in own
    }
    listed = getattr(collaborators, "collaborators", None)
    for mate in listed() if callable(listed) else ():
        current = mate.current_task
        if mate.id in own or not isinstance(current, Mapping):
            continue
        try:
            task = tasks.get(TaskId.from_message(current["task_id"]))
        except (KeyError, TypeError, ValueError, D2cafError):
            continue  # a Status that names no task id: nothing to derive
        if task is not None and task.state not in _ENDED and not task.composite:
            out.setdefault((mate.id, task.id), (mate.id, task))
    return [out[key] for key in sorted(out)]
