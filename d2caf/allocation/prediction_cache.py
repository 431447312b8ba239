"""Teammate predictions kept from one allocation step to the next.

An instance costs every open task for every teammate it hears of, at every allocation step
(:func:`d2caf.allocation.base.teammate_predictions`). In a large squad that is most of its
allocation time, yet a teammate's prediction changes only when what it is computed from changes:
the teammate's broadcast position (a new ``d2caf.Status``), its performance model (a faster
cruise seen), its energy, its capabilities, or the task's definition. :class:`PredictionCache`
keeps, per teammate, the inputs its predictions were made from and its predictions by task
definition; a change of the teammate's inputs drops all of its predictions, a task no longer
open is forgotten at the next step. The function computed is pure, so a cached prediction is
the one a fresh computation gives, and cached and fresh views decide alike.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from d2caf.adapter import Prediction
from d2caf.allocation.base import DEFAULT_PLAN, Estimator, Teammate, mate_model, plans_estimator
from d2caf.errors import UsageError
from d2caf.plans import PerformanceModel, PlanParams, predict_task
from d2caf.tasks import Task, TaskArea, TaskId

__all__ = ["CacheStats", "PredictionCache"]

_TaskKey = tuple[TaskId, str, float, float, TaskArea | None, int | None]
_MateInputs = tuple[float, float, PerformanceModel, float | None, frozenset[str]]
_Signature = tuple[PerformanceModel | None, frozenset[str]]
_EstimateKey = tuple[float, float, int]
"""A start and the number of a task definition (PredictionCache._task_numbers)."""

ESTIMATES_PER_VEHICLE = 20_000
"""Estimates kept per vehicle (from task positions: chained plans ask the same legs again);
beyond it the vehicle's table starts afresh, which bounds the memory of a long mission."""


@dataclass(frozen=True)
class CacheStats:
    """How often a prediction came from the cache (``hits``) or was computed (``misses``)."""

    hits: int
    misses: int
    teammates: int
    predictions: int


def _task_key(task: Task) -> _TaskKey:
    """Everything of a task that its plan depends on (its state does not)."""
    return (task.id, task.task_type, task.east_m, task.north_m, task.area, task.parameter)


class PredictionCache:
    """Plans-based teammate predictions, recomputed only for what changed.

    :meth:`teammate_predictions` takes the arguments of, and returns what,
    :func:`d2caf.allocation.base.teammate_predictions` returns for them.
    """

    def __init__(self, plan_params: PlanParams = DEFAULT_PLAN) -> None:
        self.plan_params = plan_params
        self._inputs: dict[int, _MateInputs] = {}
        self._predictions: dict[int, dict[_TaskKey, Prediction]] = {}
        self._last: dict[
            int, tuple[_MateInputs, tuple[_TaskKey, ...], dict[tuple[int, TaskId], Prediction]]
        ] = {}
        """Per teammate, its inputs, the open tasks and its part of the last answer."""
        self._estimates: dict[int, tuple[_Signature, dict[_EstimateKey, Prediction]]] = {}
        self._task_numbers: dict[_TaskKey, int] = {}
        """Every task definition an estimator was asked about, numbered (the tables' keys)."""
        self._hits = 0
        self._misses = 0

    @property
    def stats(self) -> CacheStats:
        return CacheStats(
            self._hits,
            self._misses,
            len(self._inputs),
            sum(len(by_task) for by_task in self._predictions.values()),
        )

    def teammate_predictions(
        self,
        teammates: Iterable[Teammate],
        tasks: Iterable[Task],
        *,
        default_speed_mps: float = 1.5,
        min_speed_mps: float = 0.3,
        models: Mapping[int, PerformanceModel] | None = None,
        battery_wh: float | None = None,
    ) -> dict[tuple[int, TaskId], Prediction]:
        """As :func:`d2caf.allocation.base.teammate_predictions` (same arguments, but the
        plan parameters are the cache's), from the cache where the inputs did not change."""
        out: dict[tuple[int, TaskId], Prediction] = {}
        task_list = [(t, _task_key(t)) for t in tasks if not t.pending and not t.state.terminal]
        keys = tuple(key for _, key in task_list)
        heard: set[int] = set()
        for mate in teammates:
            heard.add(mate.vehicle_id)
            model, energy_left = mate_model(
                mate, models, battery_wh, min_speed_mps, default_speed_mps
            )
            inputs = (mate.east_m, mate.north_m, model, energy_left, mate.capabilities)
            last = self._last.get(mate.vehicle_id)
            if last is not None and last[0] == inputs and last[1] == keys:
                # the same teammate and the same open tasks as last time: the same answer
                self._hits += len(last[2])
                out.update(last[2])
                continue
            by_task = self._for_mate(mate.vehicle_id, inputs, len(task_list))
            mate_out: dict[tuple[int, TaskId], Prediction] = {}
            for task, key in task_list:
                if task.task_type not in mate.capabilities:
                    continue
                prediction = by_task.get(key)
                if prediction is None:
                    self._misses += 1
                    prediction = by_task[key] = self._predict(
                        task, (mate.east_m, mate.north_m), model, energy_left
                    )
                else:
                    self._hits += 1
                mate_out[(mate.vehicle_id, task.id)] = prediction
            self._last[mate.vehicle_id] = (inputs, keys, mate_out)
            out.update(mate_out)
        for gone in set(self._inputs) - heard:  # a teammate no longer heard of
            del self._inputs[gone]
            del self._predictions[gone]
            self._last.pop(gone, None)
        return out

    def estimator(
        self,
        models: Mapping[int, PerformanceModel],
        *,
        capabilities: Mapping[int, frozenset[str]],
    ) -> Estimator:
        """As :func:`d2caf.allocation.base.plans_estimator` (with the cache's plan parameters),
        remembering its answers per vehicle while the vehicle's model and capabilities stay."""
        fresh = plans_estimator(models, capabilities=capabilities, plan_params=self.plan_params)
        if len(self._task_numbers) > ESTIMATES_PER_VEHICLE:
            # numbers of long-finished tasks: start afresh, and the tables keyed by them too
            # (new objects: an estimator handed out before keeps its own, consistent ones)
            self._task_numbers = {}
            self._estimates = {}
        tables: dict[int, dict[_EstimateKey, Prediction]] = {}
        for vehicle_id in models.keys() | capabilities.keys():
            signature = (models.get(vehicle_id), capabilities.get(vehicle_id, frozenset()))
            kept = self._estimates.get(vehicle_id)
            if kept is None or kept[0] != signature or len(kept[1]) > ESTIMATES_PER_VEHICLE:
                kept = self._estimates[vehicle_id] = (signature, {})
            tables[vehicle_id] = kept[1]
        for gone in self._estimates.keys() - tables.keys():
            del self._estimates[gone]

        numbers = self._task_numbers
        # per task object seen by this estimator, its definition's number (a chained plan asks
        # each task once per vehicle and start: hashing its definition every time was most of
        # the cost); the task is kept with it, so that its id() is never another's
        seen: dict[int, tuple[Task, int]] = {}

        def estimate(vehicle_id: int, east_m: float, north_m: float, task: Task) -> Prediction:
            table = tables.get(vehicle_id)
            if table is None:
                return fresh(vehicle_id, east_m, north_m, task)
            known = seen.get(id(task))
            if known is None or known[0] is not task:
                number = numbers.setdefault(_task_key(task), len(numbers))
                known = seen[id(task)] = (task, number)
            key = (east_m, north_m, known[1])
            prediction = table.get(key)
            if prediction is None:
                prediction = table[key] = fresh(vehicle_id, east_m, north_m, task)
            return prediction

        return estimate

    def _for_mate(
        self, vehicle_id: int, inputs: _MateInputs, open_tasks: int
    ) -> dict[_TaskKey, Prediction]:
        by_task = self._predictions.get(vehicle_id)
        if by_task is None or self._inputs.get(vehicle_id) != inputs:
            by_task = self._predictions[vehicle_id] = {}
            self._inputs[vehicle_id] = inputs
        elif len(by_task) > 2 * open_tasks + 16:
            # finished tasks: their predictions are never asked again
            by_task.clear()
        return by_task

    def _predict(
        self,
        task: Task,
        position: tuple[float, float],
        model: PerformanceModel,
        energy_left: float | None,
    ) -> Prediction:
        try:
            return predict_task(task, position, model, self.plan_params, energy_left_wh=energy_left)
        except UsageError as exc:
            return Prediction(False, reason=str(exc))
