"""Task trees: how a task type decomposes, and the state a parent takes from its children.

A type of a task dictionary may declare a :class:`Decomposition` (``TaskType.decomposition``).
A task of that type is *composite*: no vehicle is ever allocated to it, its children are.

Children come two ways:

- **derived** children, made by :meth:`Decomposition.split` from the parent's definition and the
  :class:`Worker` table every instance holds. A derived child's id is ``(parent.creator,
  parent.sequence + offset)`` (mod 1024) for an ``offset`` in 1..:data:`MAX_DERIVED_CHILDREN`;
  the creator of a composite task leaves those sequence numbers free. Its definition takes the
  parent's creation time and priority, and its position and area are rounded to the grid of the
  ``d2caf.Task`` message, so two instances that decompose the same parent make the very same
  children (same ids, same definitions), and the merge keeps them one set;
- **adopted** children: a task of a type in :attr:`Decomposition.adopts` created inside the area
  of a composite task that is not cancelled (e.g. a contact's ``reacquire`` inside a clearance)
  names it as its parent when it is created (:func:`adopting_parent`).

The state of a parent (:func:`tree_state`), a pure function of its children's merged states:

- ``cancelled`` when the parent itself was cancelled (its own TaskUpdate);
- ``open`` with no child yet, or every child open;
- ``done`` when every child is done or cancelled and at least one is done;
- ``cancelled`` when every child is cancelled;
- ``failed`` when no child is open, claimed or active, and some child is failed or abandoned
  (reopening that child makes the parent active again);
- ``active`` otherwise (some child claimed, active, or done while others are open).

Its progress is the mean of its children's progress weighted by their predicted durations
(:meth:`Decomposition.weight_s`), cancelled children left out.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

from d2caf.errors import UsageError
from d2caf.tasks.model import Task, TaskArea
from d2caf.tasks.states import MAX_SEQUENCE, TaskId, TaskState

__all__ = [
    "MAX_DERIVED_CHILDREN",
    "AreaSplit",
    "ChildSpec",
    "Decomposition",
    "Worker",
    "adopting_parent",
    "derived_id",
    "derived_offset",
    "tree_progress",
    "tree_state",
]

MAX_DERIVED_CHILDREN = 8
"""Derived children per parent: ``d2caf.Task.parent_offset`` is 1..8 (3 bits)."""

_POSITION_STEP_M = 2.0  # d2caf.Task east_m/north_m: -32768 + 2 k
_SIDE_STEP_M = 4.0  # d2caf.Task area width_m/length_m: 4 k


@dataclass(frozen=True)
class Worker:
    """A vehicle a decomposition sizes work for: its id, the task types it can do, and its
    predicted rate at its cruise speed (m/s) from the performance model the instances share."""

    vehicle_id: int
    capabilities: frozenset[str]
    cruise_speed_mps: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cruise_speed_mps) and self.cruise_speed_mps > 0):
            raise UsageError(
                f"worker {self.vehicle_id}: cruise_speed_mps {self.cruise_speed_mps!r} is not > 0"
            )


@dataclass(frozen=True)
class ChildSpec:
    """One derived child: its offset (1..8, its id is the parent's plus it) and definition."""

    offset: int
    task_type: str
    east_m: float
    north_m: float
    area: TaskArea | None = None
    parameter: int | None = None


class Decomposition(ABC):
    """How a task type decomposes (``TaskType.decomposition``); see the module docstring."""

    adopts: frozenset[str] = frozenset()
    """Types adopted as children when created inside the parent's area."""

    @abstractmethod
    def split(self, parent: Task, workers: Sequence[Worker]) -> list[ChildSpec]:
        """The derived children of ``parent`` for ``workers`` (every vehicle the table lists;
        a rule picks the capable ones). A pure function: same inputs, same children. An empty
        list: nothing to split for yet (no capable worker)."""

    def weight_s(self, child: Task) -> float:
        """The predicted duration of a child, s: its weight in the parent's progress."""
        return 1.0 if child.remaining_s is None else max(1.0, child.remaining_s)


@dataclass(frozen=True)
class AreaSplit(Decomposition):
    """Split the parent's rectangle into strips across its width, one per capable worker, each
    with a whole number of survey lanes in proportion to the worker's coverage rate, so that
    the strips take about as long.

    The lanes are ``lane_spacing_m`` apart at most (the parent's parameter, else
    ``default_lane_spacing_m``); every strip is a ``child_type`` task carrying the same spacing.
    The workers are ordered by vehicle id and strip k goes to the k-th (lanes by largest
    remainder, ties to the lower vehicle id), which makes the split one pure function.
    """

    child_type: str = "survey"
    adopts: frozenset[str] = field(default_factory=frozenset)
    default_lane_spacing_m: float = 180.0
    point_weight_s: float = 600.0
    """The weight of a point child with no estimate yet (about one reacquisition)."""

    def split(self, parent: Task, workers: Sequence[Worker]) -> list[ChildSpec]:
        area = parent.area
        if area is None:
            raise UsageError(f"{parent}: an area split needs an area")
        capable = sorted(
            (w for w in workers if self.child_type in w.capabilities), key=lambda w: w.vehicle_id
        )[:MAX_DERIVED_CHILDREN]
        if not capable or area.width_m <= 0 or area.length_m <= 0:
            return []
        spacing_m = float(parent.parameter or self.default_lane_spacing_m)
        total_lanes = max(len(capable), math.ceil(area.width_m / spacing_m - 1e-9))
        lanes = _apportion(total_lanes, [w.cruise_speed_mps for w in capable])
        lane_m = area.width_m / total_lanes
        rad = math.radians(area.orientation_deg)
        across_e, across_n = math.cos(rad), -math.sin(rad)  # across the legs (legs run along)
        children: list[ChildSpec] = []
        first_lane = 0
        for index, count in enumerate(lanes):
            if count == 0:
                continue
            offset_m = -area.width_m / 2.0 + lane_m * (first_lane + count / 2.0)
            first_lane += count
            # rounded down to the wire's 4 m: never more lanes than apportioned
            width_m = _SIDE_STEP_M * math.floor(lane_m * count / _SIDE_STEP_M + 1e-9)
            children.append(
                ChildSpec(
                    offset=index + 1,
                    task_type=self.child_type,
                    east_m=_on_grid(parent.east_m + offset_m * across_e),
                    north_m=_on_grid(parent.north_m + offset_m * across_n),
                    area=TaskArea(width_m, area.length_m, area.orientation_deg),
                    parameter=parent.parameter,
                )
            )
        return children

    def weight_s(self, child: Task) -> float:
        if child.area is not None:
            spacing_m = float(child.parameter or self.default_lane_spacing_m)
            return max(1.0, child.area.width_m * child.area.length_m / spacing_m)
        if child.remaining_s is not None:
            return max(1.0, child.remaining_s)
        return self.point_weight_s


def _apportion(total: int, rates: Sequence[float]) -> list[int]:
    """``total`` lanes shared in proportion to ``rates``: largest remainder, ties to the first;
    every worker gets at least one lane while there are enough."""
    rate_sum = sum(rates)
    quotas = [total * r / rate_sum for r in rates]
    counts = [max(1, math.floor(q)) if total >= len(rates) else math.floor(q) for q in quotas]
    while sum(counts) > total:  # the minimum of one lane overdrew: take from the largest
        largest = max(range(len(counts)), key=lambda i: (counts[i] - quotas[i], -i))
        counts[largest] -= 1
    order = sorted(range(len(rates)), key=lambda i: (-(quotas[i] - counts[i]), i))
    for i in order[: total - sum(counts)]:
        counts[i] += 1
    return counts


def _on_grid(value_m: float) -> float:
    # rounded as the d2caf.Task message rounds it, so that made and heard children are equal
    return float(_POSITION_STEP_M * round(value_m / _POSITION_STEP_M)) + 0.0


def derived_id(parent: TaskId, offset: int) -> TaskId:
    """The id of the derived child ``offset`` (1..8) of ``parent``."""
    if not 1 <= offset <= MAX_DERIVED_CHILDREN:
        raise UsageError(f"child offset {offset} is not in 1..{MAX_DERIVED_CHILDREN}")
    return TaskId(parent.creator, (parent.sequence + offset) % (MAX_SEQUENCE + 1))


def derived_offset(child: TaskId, parent: TaskId) -> int | None:
    """The offset of ``child`` as a derived child of ``parent`` (None: it is not one by id)."""
    if child.creator != parent.creator:
        return None
    offset = (child.sequence - parent.sequence) % (MAX_SEQUENCE + 1)
    return offset if 1 <= offset <= MAX_DERIVED_CHILDREN else None


def _contains(area_task: Task, east_m: float, north_m: float) -> bool:
    area = area_task.area
    if area is None:
        return False
    rad = math.radians(area.orientation_deg)
    de, dn = east_m - area_task.east_m, north_m - area_task.north_m
    along = de * math.sin(rad) + dn * math.cos(rad)
    across = de * math.cos(rad) - dn * math.sin(rad)
    return abs(along) <= area.length_m / 2.0 and abs(across) <= area.width_m / 2.0


def adopting_parent(
    candidates: Iterable[Task],
    task_type: str,
    east_m: float,
    north_m: float,
    rules: Callable[[str], Decomposition | None],
) -> TaskId | None:
    """The parent a new ``task_type`` task at (east, north) joins: the composite task, not
    cancelled, with the lowest id whose area holds the point and whose rule (``rules(type)``)
    adopts the type (None: none). A parent done so far takes the child too: its state follows
    its children, and the new one is part of its work."""
    for task in sorted(candidates, key=lambda t: t.id):
        rule = rules(task.task_type)
        if (
            rule is not None
            and task_type in rule.adopts
            and task.state is not TaskState.CANCELLED
            and _contains(task, east_m, north_m)
        ):
            return task.id
    return None


def tree_state(own: TaskState | None, children: Sequence[Task]) -> TaskState:
    """A parent's state from its own status (None: nothing but its definition) and its
    children's (see the module docstring)."""
    if own is TaskState.CANCELLED:
        return TaskState.CANCELLED
    states = [child.state for child in children]
    if not states or all(s is TaskState.OPEN for s in states):
        return TaskState.OPEN
    if all(s.terminal for s in states):
        return TaskState.DONE if TaskState.DONE in states else TaskState.CANCELLED
    working = {TaskState.OPEN, TaskState.CLAIMED, TaskState.ACTIVE}
    if not any(s in working for s in states):
        return TaskState.FAILED
    return TaskState.ACTIVE


def tree_progress(rule: Decomposition, children: Sequence[Task]) -> float:
    """A parent's progress, %: its children's weighted by predicted duration, cancelled ones
    left out (0 with none)."""
    weighed = [
        (rule.weight_s(child), 100.0 if child.state is TaskState.DONE else child.progress_pct)
        for child in children
        if child.state is not TaskState.CANCELLED
    ]
    total = sum(weight for weight, _ in weighed)
    if total <= 0:
        return 0.0
    return min(100.0, sum(weight * pct for weight, pct in weighed) / total) + 0.0
