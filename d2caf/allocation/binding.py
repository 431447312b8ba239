"""One agent's allocation loop: build the view, ask the allocator, act on its decisions.

:class:`AgentAllocation` sits between an :class:`~d2caf.agent.Agent` and its
:class:`~d2caf.allocation.base.Allocator` inside an instance. At every step it builds the
:class:`~d2caf.allocation.base.AllocationView` from the instance's task manager, its collaborator
records and the agent's adapter; turns START / YIELD / GIVE_UP into task transitions (which the
instance records, then sends) and vehicle commands; and tells the allocator how long tasks took,
own or teammates', for L-ALLIANCE's learning. Pure: time comes in, transitions go out.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from d2caf.adapter import Prediction
from d2caf.agent import Agent
from d2caf.allocation.base import (
    AllocationView,
    Allocator,
    DecisionKind,
    needs_doing,
    prepare,
)
from d2caf.allocation.parallel import offer_folds
from d2caf.allocation.prediction_cache import PredictionCache
from d2caf.allocation.teammate_cache import TeammateCache
from d2caf.collaborators import CollaboratorManager
from d2caf.errors import D2cafError
from d2caf.plans import PerformanceModel
from d2caf.tasks import TaskDictionary, TaskId, TaskManager, TaskState, TaskTransition
from d2caf.waterspace import Waterspace, plan_params_of

__all__ = ["AgentAllocation", "AllocationStep"]

_MAX_CRUISE_MPS = 5.0
_MIN_CRUISE_MPS = 0.3
_DEFAULT_MPS = 1.5
"""Reported speeds above this are not believed as a teammate's cruise speed."""


@dataclass
class AllocationStep:
    """What one allocation step did: transitions to record and send, and errors."""

    transitions: list[TaskTransition] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)


class AgentAllocation:
    """The allocation loop of one agent (see the module documentation)."""

    def __init__(
        self,
        agent: Agent,
        allocator: Allocator,
        dictionary: TaskDictionary,
        *,
        announcement_period_s: float,
        alive_within_s: float,
        exclude: frozenset[int] = frozenset(),
        period_s: float = 10.0,
    ) -> None:
        self.agent = agent
        self.allocator = allocator
        self.dictionary = dictionary
        self.announcement_period_s = announcement_period_s
        self.alive_within_s = alive_within_s
        self.exclude = exclude | {agent.vehicle_id}
        self._cruise_mps: dict[int, float] = {}
        self._started: dict[TaskId, tuple[float, float | None]] = {}
        self._learned: set[TaskId] = set()
        self.period_s = period_s
        self._last_s: float | None = None
        self.predictions = PredictionCache()
        self._teammates = TeammateCache(
            dictionary, alive_within_s=alive_within_s, exclude=self.exclude
        )
        """Teammates kept between steps (rebuilt only from the records that changed)."""
        self._models: dict[float, PerformanceModel] = {}
        """Teammate predictions kept between steps (recomputed only for what changed)."""
        self.waterspace: Waterspace | None = None
        """Screens starts into others' waterspace and yields by its rule (d2caf.waterspace)."""

    def _own_model(self) -> PerformanceModel:
        model = getattr(self.agent.adapter, "performance", None)
        return model if isinstance(model, PerformanceModel) else PerformanceModel()

    def _learn(self, tasks: TaskManager, now_s: float) -> None:
        """Task times for L-ALLIANCE: from the first time a task was seen active to done."""
        for task in tasks.tasks:
            if task.state is TaskState.ACTIVE and task.id not in self._started:
                self._started[task.id] = (now_s, task.remaining_s)
            elif task.state is TaskState.DONE and task.id not in self._learned:
                self._learned.add(task.id)
                started = self._started.pop(task.id, None)
                if started is not None and task.vehicle is not None:
                    self.allocator.observe_outcome(
                        task.vehicle, task.task_type, now_s - started[0], predicted_s=started[1]
                    )

    def view(
        self, tasks: TaskManager, collaborators: CollaboratorManager, now_s: float
    ) -> AllocationView:
        adapter = self.agent.adapter
        capabilities = adapter.capabilities(now_s)
        known = [task for task in tasks.tasks if not task.pending]
        own: dict[TaskId, Prediction] = {}
        for task in known:
            if needs_doing(task) and task.task_type in capabilities:
                try:
                    own[task.id] = adapter.predict(task, now_s)
                except D2cafError as exc:
                    own[task.id] = Prediction(False, reason=str(exc))
        if self.waterspace is not None:  # no start into another vehicle's water
            vehicle, running = self.agent.vehicle_id, adapter.progress.task_id
            params = plan_params_of(adapter)
            own = self.waterspace.screen(vehicle, own, known, params, now_s, running=running)
        mates = self._teammates.teammates(collaborators.collaborators(), now_s)
        for mate in mates:
            if mate.speed_mps is not None and 0.0 < mate.speed_mps <= _MAX_CRUISE_MPS:
                seen = self._cruise_mps.get(mate.vehicle_id, 0.0)
                self._cruise_mps[mate.vehicle_id] = max(seen, mate.speed_mps)
        # a teammate never seen under way is costed at the default cruise speed, like the
        # plans-based teammate predictions (an idle vehicle reports ~0 m/s)
        models = {}
        for mate in mates:
            seen_mps = self._cruise_mps.get(mate.vehicle_id, 0.0)
            cruise_mps = seen_mps if seen_mps >= _MIN_CRUISE_MPS else _DEFAULT_MPS
            model = self._models.get(cruise_mps)
            if model is None:  # one model per speed seen, not one per teammate and step
                model = self._models[cruise_mps] = PerformanceModel(cruise_speed_mps=cruise_mps)
            models[mate.vehicle_id] = model
        own_id = self.agent.vehicle_id
        models[own_id] = self._own_model()
        capability_map = {mate.vehicle_id: mate.capabilities for mate in mates}
        capability_map[own_id] = capabilities
        status = adapter.status
        return AllocationView(
            now_s=now_s,
            vehicle_id=own_id,
            tasks=known,
            own_predictions=own,
            own_progress=adapter.progress,
            teammates=mates,
            teammate_predictions=self.predictions.teammate_predictions(mates, known, models=models),
            announcement_period_s=self.announcement_period_s,
            capabilities=capabilities,
            own_position=None if status is None else (status.east_m, status.north_m),
            estimate=self.predictions.estimator(models, capabilities=capability_map),
            concurrent=self.dictionary.concurrent if self.agent.parallel else None,
        )

    def step(
        self, tasks: TaskManager, collaborators: CollaboratorManager, now_s: float
    ) -> AllocationStep:
        out = AllocationStep()
        self._learn(tasks, now_s)
        if self.agent.adapter.status is None:
            return out  # the vehicle has not spoken yet: nothing to decide from
        if self._last_s is not None and now_s - self._last_s < self.period_s:
            return out
        self._last_s = now_s
        try:
            decisions = []
            if self.waterspace is not None:
                running = self.agent.adapter.progress.task_id
                decisions = self.waterspace.yields(self.agent.vehicle_id, running, now_s)
            if not decisions:
                view = self.view(tasks, collaborators, now_s)
                decisions = self.allocator.decide(view)
                decisions += offer_folds(self.allocator, self.agent, view, tasks, decisions)
        except D2cafError as exc:
            out.errors.append(f"{self.agent.name}: allocator: {exc}")
            return out
        for decision in decisions:
            if decision.kind is DecisionKind.KEEP:
                continue
            try:
                out.transitions.extend(
                    prepare(decision, tasks, vehicle_id=self.agent.vehicle_id, now_s=now_s)
                )
                if decision.kind is DecisionKind.START:
                    out.transitions.extend(self.agent.execute(decision.task_id, tasks, now_s))
                elif decision.kind is DecisionKind.FOLD:
                    out.transitions.extend(self.agent.fold(decision.task_id, tasks, now_s))
                else:
                    self.agent.stop(now_s, reason=f"{decision.kind}: {decision.reason}")
            except D2cafError as exc:
                out.errors.append(f"{self.agent.name}: {decision.kind} {decision.task_id}: {exc}")
        return out
