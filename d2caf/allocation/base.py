"""The allocator interface: what an allocator sees (:class:`AllocationView`), what it decides
(:class:`Decision`), and the helpers every allocator and its caller share.

An allocator is a plain object: :meth:`Allocator.decide` takes a view of the world at ``now_s``
and returns decisions; it does no I/O and reads no clock. The caller (the Agent) turns decisions
into task transitions with :func:`prepare` and into vehicle commands (execute / cancel).

Who wins a task two vehicles claim at once is not the allocator's business: the TaskManager's
merge order settles it (within an epoch active > claimed, then the lower vehicle id), and every
allocator yields a task whose merged holder is no longer its own vehicle.

A *takeover* (starting a task that a silent or slow teammate holds) is done with the existing
messages: the taker abandons the task on the holder's behalf, reopens it (the next epoch, which
outranks every update of the holder's attempt) and claims it; the holder, on hearing it, sees
that it lost the task and yields.
"""

from __future__ import annotations

import enum
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from d2caf.adapter import Prediction, TaskPhase, TaskProgress
from d2caf.allocation.trace import MotivationTrace
from d2caf.collaborators import Collaborator
from d2caf.errors import DecodeError, UsageError
from d2caf.numbers import is_finite
from d2caf.parameters import Parameter
from d2caf.plans import PerformanceModel, PlanParams, predict_task
from d2caf.tasks import Task, TaskDictionary, TaskId, TaskManager, TaskState, TaskTransition
from d2caf.validation import Integer

__all__ = [
    "DEFAULT_PLAN",
    "HELD_STATES",
    "TRACE_RECORDS",
    "AllocationView",
    "Allocator",
    "AllocatorMessage",
    "Decision",
    "DecisionKind",
    "Estimator",
    "Teammate",
    "mate_model",
    "needs_doing",
    "plans_estimator",
    "prepare",
    "teammate_predictions",
    "teammates_from",
]

DEFAULT_PLAN = PlanParams()
"""The plan parameters used when none are given."""

HELD_STATES = frozenset({TaskState.CLAIMED, TaskState.ACTIVE})
"""States in which a task has a holder working (or about to work) on it."""

Estimator = Callable[[int, float, float, Task], Prediction]
"""``estimate(vehicle_id, east_m, north_m, task)``: what ``vehicle_id`` would need for ``task``
starting from (east, north): for chained plans (the auction), beyond the current position."""


@dataclass(frozen=True)
class Teammate:
    """What is known of one other squad member, from its ``d2caf.Status`` broadcasts.

    ``current_task`` / ``progress_pct`` are from its last Status (None: idle), heard at
    ``status_s``: the time it was last *heard on* that task.
    ``alive`` is the caller's liveness verdict; allocators also apply their own windows.
    """

    vehicle_id: int
    east_m: float
    north_m: float
    capabilities: frozenset[str]
    energy_pct: float | None
    current_task: TaskId | None
    progress_pct: float
    last_heard_s: float
    alive: bool
    speed_mps: float | None = None
    status_s: float | None = None
    """When its last Status was heard (None: never)."""


def teammates_from(
    collaborators: Iterable[Collaborator],
    dictionary: TaskDictionary,
    now_s: float,
    *,
    alive_within_s: float,
    exclude: Iterable[int] = (),
) -> list[Teammate]:
    """Teammates from the CollaboratorManager's records; those never heard of with a position
    are left out. ``alive`` means heard within ``alive_within_s`` of ``now_s``."""
    if not alive_within_s > 0:
        raise UsageError(f"alive_within_s must be > 0, got {alive_within_s!r}")
    skip = set(exclude)
    out: list[Teammate] = []
    for c in collaborators:
        if c.id in skip or c.east_m is None or c.north_m is None:
            continue
        bits = c.capability_bits or 0
        capabilities = frozenset(t.name for t in dictionary if bits & t.capability_mask)
        current: TaskId | None = None
        progress = 0.0
        if c.current_task is not None:
            try:
                current = TaskId.from_message(c.current_task["task_id"])
                progress = float(c.current_task.get("progress_pct", 0.0))
            except (DecodeError, KeyError, TypeError, ValueError):
                current = None  # a malformed task id: the teammate is known, its task is not
        out.append(
            Teammate(
                vehicle_id=c.id,
                east_m=float(c.east_m),
                north_m=float(c.north_m),
                capabilities=capabilities,
                energy_pct=c.energy_pct,
                current_task=current,
                progress_pct=progress,
                last_heard_s=c.last_heard_s,
                alive=now_s - c.last_heard_s < alive_within_s,
                speed_mps=c.speed_mps,
                status_s=c.status_s,
            )
        )
    return sorted(out, key=lambda t: t.vehicle_id)


def plans_estimator(
    models: Mapping[int, PerformanceModel],
    *,
    capabilities: Mapping[int, frozenset[str]],
    plan_params: PlanParams = DEFAULT_PLAN,
) -> Estimator:
    """An :data:`Estimator` from :mod:`d2caf.plans`: per vehicle its PerformanceModel and the task
    types it can do (a type it cannot do, or a vehicle without a model, is infeasible)."""

    def estimate(vehicle_id: int, east_m: float, north_m: float, task: Task) -> Prediction:
        model = models.get(vehicle_id)
        if model is None:
            return Prediction(False, math.inf, math.inf, reason=f"no model for {vehicle_id}")
        if task.task_type not in capabilities.get(vehicle_id, frozenset()):
            return Prediction(False, math.inf, math.inf, reason=f"cannot do {task.task_type}")
        return predict_task(task, (east_m, north_m), model, plan_params)

    return estimate


def mate_model(
    mate: Teammate,
    models: Mapping[int, PerformanceModel] | None,
    battery_wh: float | None,
    min_speed_mps: float,
    default_speed_mps: float,
) -> tuple[PerformanceModel, float | None]:
    """A teammate's performance model and the energy it has left (Wh, None if unknown), as
    :func:`teammate_predictions` costs it."""
    model = (models or {}).get(mate.vehicle_id)
    if model is None:
        speed = mate.speed_mps
        if speed is None or speed < min_speed_mps:
            speed = default_speed_mps
        model = PerformanceModel(cruise_speed_mps=speed)
    energy_left = None
    if battery_wh is not None and mate.energy_pct is not None:
        energy_left = mate.energy_pct / 100.0 * battery_wh
    return model, energy_left


def teammate_predictions(
    teammates: Iterable[Teammate],
    tasks: Iterable[Task],
    *,
    default_speed_mps: float = 1.5,
    min_speed_mps: float = 0.3,
    models: Mapping[int, PerformanceModel] | None = None,
    plan_params: PlanParams = DEFAULT_PLAN,
    battery_wh: float | None = None,
) -> dict[tuple[int, TaskId], Prediction]:
    """Plans-based predictions for every teammate and every task it could do, from its broadcast
    position: the same geometry (:func:`d2caf.plans.predict_task`) the own adapter uses.

    A teammate's model is ``models[id]`` if given, else cruise at its reported speed (or
    ``default_speed_mps`` when it reports less than ``min_speed_mps``: on station it will transit).
    With ``battery_wh``, the reported ``energy_pct`` bounds feasibility."""
    out: dict[tuple[int, TaskId], Prediction] = {}
    task_list = [t for t in tasks if not t.pending and not t.state.terminal]
    for mate in teammates:
        model, energy_left = mate_model(mate, models, battery_wh, min_speed_mps, default_speed_mps)
        for task in task_list:
            if task.task_type not in mate.capabilities:
                continue
            try:
                prediction = predict_task(
                    task,
                    (mate.east_m, mate.north_m),
                    model,
                    plan_params,
                    energy_left_wh=energy_left,
                )
            except UsageError as exc:
                prediction = Prediction(False, reason=str(exc))
            out[(mate.vehicle_id, task.id)] = prediction
    return out


@dataclass(frozen=True)
class AllocationView:
    """Everything an allocator may look at, at ``now_s``, for the own vehicle ``vehicle_id``.

    ``tasks``: every known task, any state. ``own_predictions``: the adapter's, for tasks the own
    vehicle could do. ``own_progress``: what the adapter says the vehicle is doing.
    ``teammate_predictions``: keyed ``(vehicle_id, task_id)``. ``announcement_period_s``: the
    link's expected time between two announcements of one member (windows scale to it).
    ``estimate`` (optional): predictions from any position, for allocators that plan ahead.
    """

    now_s: float
    vehicle_id: int
    tasks: Sequence[Task]
    own_predictions: Mapping[TaskId, Prediction]
    own_progress: TaskProgress
    teammates: Sequence[Teammate]
    teammate_predictions: Mapping[tuple[int, TaskId], Prediction]
    announcement_period_s: float
    capabilities: frozenset[str]
    own_position: tuple[float, float] | None = None
    estimate: Estimator | None = None
    concurrent: Callable[[str, str], bool] | None = None
    """Whether a vehicle may hold tasks of two types at once (the dictionary's declaration,
    :meth:`d2caf.tasks.TaskDictionary.concurrent`); None: never."""

    def __post_init__(self) -> None:
        if not (is_finite(self.announcement_period_s) and self.announcement_period_s > 0):
            raise UsageError(
                f"announcement_period_s must be > 0 seconds, got {self.announcement_period_s!r}"
            )

    def task(self, task_id: TaskId) -> Task | None:
        for task in self.tasks:
            if task.id == task_id:
                return task
        return None

    @property
    def running_task(self) -> TaskId | None:
        """The task the own vehicle is running (adapter's word), or None."""
        progress = self.own_progress
        if progress.task_id is not None and progress.phase is TaskPhase.RUNNING:
            return progress.task_id
        return None


class DecisionKind(enum.StrEnum):
    """What an allocator decides about one task for its vehicle."""

    START = "start"
    """Claim and start the task (after :func:`prepare`, which reopens it if needed)."""
    KEEP = "keep"
    """Go on with the task in progress."""
    YIELD = "yield"
    """Stop the task: a teammate has it (lost claim, acquiescence to a teammate)."""
    GIVE_UP = "give_up"
    """Stop the task: it takes too long (λ); it is left abandoned for anyone to reopen."""
    FOLD = "fold"
    """Hold the task beside the running one (parallel execution, d2caf.allocation.parallel)."""


@dataclass(frozen=True)
class Decision:
    """One decision for the own vehicle, with the reason the trace also records."""

    kind: DecisionKind
    task_id: TaskId
    reason: str
    expected_duration_s: float | None = None


@dataclass(frozen=True)
class AllocatorMessage:
    """A message an allocator sends: its name (one of its ``message_keys``), its decoded value,
    and its size in bits when the allocator knows it (the testbed counts bytes with it; an
    instance's codecs count the real ones)."""

    key: str
    message: dict[str, Any]
    bits: int | None = None


class Allocator(ABC):
    """Base of every allocator: :meth:`decide` is the one required method.

    ``decide`` returns at most one START per call; a YIELD/GIVE_UP of the current task comes
    before a START of another. An empty list means: nothing to do now (idle, waiting).
    """

    key: str = "allocator"
    message_keys: frozenset[str] = frozenset()
    """The message names (``<set>.<Name>``) this allocator speaks on the link, beside the task
    messages: those heard are handed to :meth:`hear`, and :meth:`outgoing` says what to send
    (:mod:`d2caf.allocation.channel`). Most allocators speak none."""

    def __init__(self, *, trace_records: int = 64) -> None:
        self.trace = MotivationTrace(max_records=trace_records)

    @abstractmethod
    def decide(self, view: AllocationView) -> list[Decision]:
        """The decisions for the own vehicle at ``view.now_s``."""

    def observe_outcome(
        self,
        vehicle_id: int,
        task_type: str,
        duration_s: float,
        *,
        predicted_s: float | None = None,
    ) -> None:
        """A task of ``task_type`` was seen done by ``vehicle_id`` in ``duration_s`` (from its
        start, or first heard start, to done); ``predicted_s`` is what was predicted for it at
        the start, if known. Learning allocators use it; the default ignores it."""
        del vehicle_id, task_type, duration_s, predicted_s

    def hear(self, source: int, key: str, message: Mapping[str, Any], now_s: float) -> None:
        """A message of one of :attr:`message_keys` from instance ``source``, heard at ``now_s``
        (decoded; it may repeat, come late or out of order). The default ignores it."""
        del source, key, message, now_s

    def outgoing(self, now_s: float) -> list[AllocatorMessage]:
        """The messages to send now, asked after each :meth:`decide`; each key is one of
        :attr:`message_keys`. The default sends none."""
        del now_s
        return []

    def fold(self, view: AllocationView, combined: Mapping[TaskId, Prediction]) -> list[Decision]:
        """While the vehicle runs a task: the tasks to hold beside it, of those ``combined``
        offers with their combined plans (d2caf.allocation.parallel; default: one done sooner
        than by any teammate)."""
        from d2caf.allocation.parallel import fold_decisions  # it imports this module

        return [self._log(view.now_s, d) for d in fold_decisions(view, combined)]

    def _log(self, now_s: float, decision: Decision) -> Decision:
        self.trace.event(now_s, decision.task_id, str(decision.kind), decision.reason)
        return decision


def needs_doing(task: Task) -> bool:
    """The task is defined, not finished or cancelled, and not composite (a parent of a task
    tree is done through its children: allocators see only the leaves)."""
    return not task.pending and not task.state.terminal and not task.composite


def prepare(
    decision: Decision, tasks: TaskManager, *, vehicle_id: int, now_s: float
) -> list[TaskTransition]:
    """The task transitions a decision needs before the vehicle acts (send each message).

    START: an open task needs none (the Agent then claims and starts it); a failed or abandoned
    one is reopened; one held by another vehicle (a takeover) or by this vehicle in a past life is
    abandoned on its holder's behalf and reopened in the next epoch. YIELD/GIVE_UP: the task is
    abandoned if this vehicle still holds it; nothing if it lost it (then only stop the vehicle,
    and do not abandon it again when the adapter reports the stop). KEEP: nothing.
    """
    task = tasks.get(decision.task_id)
    if task is None:
        raise UsageError(f"no task {decision.task_id} in this TaskManager")
    out: list[TaskTransition] = []
    if decision.kind is DecisionKind.START:
        if task.state.terminal:
            raise UsageError(f"{task}: cannot start a {task.state} task")
        if task.state in HELD_STATES:
            out.append(tasks.abandon(task.id, now_s=now_s, vehicle=task.vehicle))
        if out or task.state in (TaskState.FAILED, TaskState.ABANDONED):
            out.append(tasks.reopen(task.id, now_s=now_s, vehicle=vehicle_id))
    elif (
        decision.kind in (DecisionKind.YIELD, DecisionKind.GIVE_UP)
        and task.state in HELD_STATES
        and task.vehicle == vehicle_id
    ):
        out.append(tasks.abandon(task.id, now_s=now_s, vehicle=vehicle_id))
    return out


# -- parameters --------------------------------------------------------------------------------
TRACE_RECORDS = Parameter(
    "trace_records",
    Integer(at_least=1),
    64,
    "motivation samples and events kept per task in the trace",
)
"""The parameter every shipped allocator takes: the length of its motivation trace."""
