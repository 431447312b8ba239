"""A small multi-agent testbed for allocators: point vehicles, real TaskManagers, real messages.

N vehicles move as points at their cruise speed. Each has its own :class:`~d2caf.tasks.TaskManager`,
:class:`~d2caf.collaborators.CollaboratorManager` and allocator, and they exchange the real
``d2caf.Task`` / ``d2caf.TaskUpdate`` dicts (``TaskManager`` transitions and ``update_message``,
merged with ``merge_update`` on the others) and a ``d2caf.Status``-shaped dict, over a broadcast
medium with a fixed delay, independent per-receiver loss (seeded) and an optional blackout.
Time advances in discrete steps. A task's real duration is its :mod:`d2caf.plans` prediction
(transit at cruise speed, then the plan's work), optionally with seeded noise on the work.

Measured: makespan (the last task done), tasks completed, duplicate effort (vehicle-seconds spent
on a task while another vehicle also works on it, transit included), messages sent and lost, and
the bytes on the link: what one vehicle sends in one step goes out in frames of the link layer
(:class:`~d2caf.link.frames.FrameConfig`: header and CRC around messages of their largest size,
packed first fit in sending order), as the CommunicationsManager counts them.
No wall clock; everything follows from the arguments and the seed.

:func:`small_instance` builds the seeded small instances the tests and the allocation benchmark
share (4 heterogeneous vehicles, 10 point tasks).
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from d2caf.adapter import Prediction, TaskPhase, TaskProgress
from d2caf.allocation.base import (
    DEFAULT_PLAN,
    HELD_STATES,
    AllocationView,
    Allocator,
    AllocatorMessage,
    Decision,
    DecisionKind,
    plans_estimator,
    prepare,
    teammate_predictions,
    teammates_from,
)
from d2caf.allocation.channel import collect, deliver
from d2caf.allocation.oracle import OracleTask, OracleVehicle
from d2caf.allocation.testbed_announce import Announcer
from d2caf.allocation.testbed_medium import MESSAGE_BITS, TestbedMedium
from d2caf.collaborators import CollaboratorManager
from d2caf.errors import UsageError
from d2caf.link.frames import FrameConfig
from d2caf.mcm_tasks import MCM_TASKS
from d2caf.plans import PerformanceModel, PlanParams, predict_task
from d2caf.tasks import (
    TASK_UPDATE_KEY,
    Change,
    Task,
    TaskId,
    TaskManager,
    TaskState,
    TaskTransition,
)

__all__ = [
    "MESSAGE_BITS",
    "SimTask",
    "SimVehicle",
    "TestbedResult",
    "oracle_instance",
    "run_testbed",
    "small_instance",
    "task_ids",
    "work_time_s",
]

_OPERATOR = 0
_STATUS_KEY = "d2caf.Status"
_REACQUIRE_ONLY = frozenset({"reacquire"})
_BOTH = frozenset({"reacquire", "identify"})


@dataclass(frozen=True)
class SimVehicle:
    """A point vehicle: id (1..63), start position, cruise speed, the task types it can do."""

    vehicle_id: int
    east_m: float
    north_m: float
    speed_mps: float
    capabilities: frozenset[str]

    @property
    def model(self) -> PerformanceModel:
        return PerformanceModel(cruise_speed_mps=self.speed_mps)


@dataclass(frozen=True)
class SimTask:
    """A point task of the MCM dictionary (reacquire, identify, neutralize)."""

    task_type: str
    east_m: float
    north_m: float
    priority: int = 0


def work_time_s(task: Task, vehicle: SimVehicle, plan_params: PlanParams = DEFAULT_PLAN) -> float:
    """The plan's duration once at the task (its path starts and ends at the task's point)."""
    return predict_task(task, (task.east_m, task.north_m), vehicle.model, plan_params).duration_s


def task_ids(tasks: Sequence[SimTask]) -> list[TaskId]:
    """The ids the testbed gives its tasks (created in order by instance 0)."""
    return [TaskId(_OPERATOR, sequence) for sequence in range(len(tasks))]


def oracle_instance(
    vehicles: Sequence[SimVehicle],
    tasks: Sequence[SimTask],
    plan_params: PlanParams = DEFAULT_PLAN,
) -> tuple[list[OracleVehicle], list[OracleTask]]:
    """The same instance for :func:`~d2caf.allocation.oracle.solve_makespan`."""
    operator = TaskManager(MCM_TASKS, _OPERATOR)
    oracle_vehicles = [
        OracleVehicle(v.vehicle_id, v.east_m, v.north_m, v.speed_mps, v.capabilities)
        for v in vehicles
    ]
    oracle_tasks = []
    for spec in tasks:
        task = operator.create(spec.task_type, spec.east_m, spec.north_m, now_s=0.0).task
        work = {
            v.vehicle_id: work_time_s(task, v, plan_params)
            for v in vehicles
            if spec.task_type in v.capabilities
        }
        oracle_tasks.append(OracleTask(task.id, task.task_type, task.east_m, task.north_m, work))
    return oracle_vehicles, oracle_tasks


@dataclass
class TestbedResult:
    """What one run measured."""

    makespan_s: float | None
    """When the last task was done (None: not every task was)."""
    completed: int
    total: int
    duplicate_effort_s: float
    """Vehicle-seconds spent on a task another vehicle worked on at the same time."""
    vehicle_time_s: float
    """Vehicles x makespan (or x the time simulated, if not finished)."""
    messages_sent: int
    deliveries_lost: int
    bytes_sent: int
    done_by: dict[TaskId, int] = field(default_factory=dict)
    allocators: dict[int, Allocator] = field(default_factory=dict)
    frames_sent: int = 0
    """Link-layer frames the messages went out in (one vehicle's messages of one step share)."""
    link_bytes_sent: int = 0
    """Bytes of those frames: headers, messages and CRC (what a link's statistics count)."""

    @property
    def duplicate_fraction(self) -> float:
        return self.duplicate_effort_s / self.vehicle_time_s if self.vehicle_time_s else 0.0

    @property
    def link_bytes_per_vehicle_per_min(self) -> float:
        """Frame bytes sent per vehicle per minute, over the makespan (or the time simulated)."""
        return self.link_bytes_sent * 60.0 / self.vehicle_time_s if self.vehicle_time_s else 0.0

    @property
    def message_bytes_per_vehicle_per_min(self) -> float:
        """Message bytes alone (:attr:`bytes_sent`, no framing) per vehicle per minute."""
        return self.bytes_sent * 60.0 / self.vehicle_time_s if self.vehicle_time_s else 0.0


@dataclass
class _Agent:
    spec: SimVehicle
    tasks: TaskManager
    collaborators: CollaboratorManager
    allocator: Allocator
    east_m: float
    north_m: float
    next_status_s: float
    running: TaskId | None = None
    started_s: float = 0.0
    work_left_s: float = 0.0
    predicted_s: float = 0.0
    recent: deque[TaskId] = field(default_factory=lambda: deque(maxlen=2))
    announcer: Announcer = field(default_factory=lambda: Announcer(0))
    seen_held: dict[tuple[int, TaskId], tuple[float, float]] = field(default_factory=dict)
    outbox: dict[str, AllocatorMessage] = field(default_factory=dict)


def run_testbed(
    vehicles: Sequence[SimVehicle],
    tasks: Sequence[SimTask],
    allocator_for: Callable[[SimVehicle], Allocator],
    *,
    loss: float = 0.0,
    delay_s: float = 2.0,
    announcement_period_s: float = 60.0,
    step_s: float = 5.0,
    seed: int = 0,
    max_time_s: float = 50_000.0,
    work_noise: float = 0.0,
    blackout: tuple[float, float] | None = None,
    plan_params: PlanParams = DEFAULT_PLAN,
    frame: FrameConfig | None = None,
    hold_allocator_messages: bool = True,
) -> TestbedResult:
    """Run the squad until every task is done or ``max_time_s``; see the module documentation.

    ``work_noise``: the real work time is the planned one times a uniform factor in
    [1 - noise, 1 + noise]. ``blackout``: (start_s, end_s) in which every delivery is lost.
    ``frame``: the link's frame layout the bytes on the link are counted with (default
    ``FrameConfig()``: 32-byte frames, CRC-16, no tag). ``hold_allocator_messages``: an
    allocator's own messages wait for the vehicle's next announcement and go out with its
    Status (the newest of each key), as an instance's queue holds them for its slot; False:
    they go out at once, each step's in frames of their own.
    """
    if not 0.0 <= loss <= 1.0:
        raise UsageError(f"loss must be in [0, 1], got {loss}")
    if step_s <= 0 or announcement_period_s <= 0:
        raise UsageError("step_s and announcement_period_s must be > 0")
    ids = [v.vehicle_id for v in vehicles]
    if len(set(ids)) != len(ids) or any(not 1 <= i <= 63 for i in ids):
        raise UsageError(f"vehicle ids must be distinct and in 1..63, got {ids}")
    rng = random.Random(seed)
    medium = TestbedMedium(random.Random(rng.random()), loss, delay_s, blackout, frame)
    settings = _Settings(
        announcement_period_s, step_s, work_noise, plan_params, hold_allocator_messages
    )
    return _Testbed(vehicles, tasks, allocator_for, medium, rng, settings).run(max_time_s)


@dataclass(frozen=True)
class _Settings:
    period_s: float
    step_s: float
    work_noise: float
    plan_params: PlanParams
    hold_allocator_messages: bool = True


class _Testbed:
    """One run of :func:`run_testbed`: its squad, its medium, its clock and what it measured."""

    def __init__(
        self,
        vehicles: Sequence[SimVehicle],
        tasks: Sequence[SimTask],
        allocator_for: Callable[[SimVehicle], Allocator],
        medium: TestbedMedium,
        rng: random.Random,
        settings: _Settings,
    ) -> None:
        self.vehicles = vehicles
        self.medium = medium
        self.period_s = settings.period_s
        self.step_s = settings.step_s
        self.work_noise = settings.work_noise
        self.plan_params = settings.plan_params
        self.hold_allocator_messages = settings.hold_allocator_messages
        self.ids = [v.vehicle_id for v in vehicles]
        operator = TaskManager(MCM_TASKS, _OPERATOR)
        self.created = [
            operator.create(t.task_type, t.east_m, t.north_m, now_s=0.0, priority=t.priority)
            for t in tasks
        ]
        self.models = {v.vehicle_id: v.model for v in vehicles}
        self.estimator = plans_estimator(
            self.models,
            capabilities={v.vehicle_id: v.capabilities for v in vehicles},
            plan_params=self.plan_params,
        )
        # the draws of rng in this order: each agent's first status time, then the noise seed
        self.agents = {spec.vehicle_id: self._agent(spec, allocator_for, rng) for spec in vehicles}
        self.noise = random.Random(rng.random())
        self.done_at: dict[TaskId, float] = {}
        self.done_by: dict[TaskId, int] = {}
        self.duplicate_s = 0.0
        self.now = 0.0

    def _agent(
        self,
        spec: SimVehicle,
        allocator_for: Callable[[SimVehicle], Allocator],
        rng: random.Random,
    ) -> _Agent:
        manager = TaskManager(MCM_TASKS, spec.vehicle_id)
        for transition in self.created:  # the task list is known to all at the start
            manager.merge_task(transition.message, source=_OPERATOR, now_s=0.0)
        period = self.period_s
        return _Agent(
            spec,
            manager,
            CollaboratorManager(
                spec.vehicle_id, stale_after_s=3 * period, lost_after_s=10 * period
            ),
            allocator_for(spec),
            spec.east_m,
            spec.north_m,
            next_status_s=rng.uniform(0.0, period),
            announcer=Announcer(spec.vehicle_id, period),
        )

    def run(self, max_time_s: float) -> TestbedResult:
        total = len(self.created)
        while self.now <= max_time_s and len(self.done_at) < total:
            self._deliver()
            self._work()
            self._announce()
            self._decide()
            self._count_duplicates()
            self.now += self.step_s
        return self._result()

    def _send(self, agent: _Agent, key: str, message: dict[str, Any]) -> None:
        self.medium.broadcast(self.now, agent.spec.vehicle_id, key, message, self.ids)

    def _send_all(self, agent: _Agent, transitions: list[TaskTransition]) -> None:
        for transition in transitions:
            self._send(agent, transition.key, transition.message)

    def _deliver(self) -> None:
        now = self.now
        for source, receiver, key, message in self.medium.due(now):
            agent = self.agents[receiver]
            agent.collaborators.heard(source, key, message, now)
            if deliver([agent.allocator], source, key, message, now):
                continue
            if key == _STATUS_KEY:
                agent.announcer.heard_status(
                    agent.running, message, source=source, now_s=now, tasks=agent.tasks
                )
            else:
                change = agent.tasks.merge(key, message, source=source, now_s=now)
                if change is not None:
                    _learn(agent, change, now, self.estimator)
                agent.announcer.heard_update(agent.tasks, message)

    def _work(self) -> None:
        """Physics and completion: each running vehicle moves and works for one step."""
        now = self.now
        for agent in self.agents.values():
            if agent.running is None:
                continue
            _advance(agent, self.step_s, agent.tasks.get(agent.running))
            if agent.work_left_s > 0:
                continue
            task_id, agent.running = agent.running, None
            task = agent.tasks.get(task_id)
            me = agent.spec.vehicle_id
            if task is not None and task.state in HELD_STATES and task.vehicle == me:
                self._send_all(agent, [agent.tasks.complete(task_id, now_s=now, vehicle=me)])
                agent.recent.append(task_id)
                agent.allocator.observe_outcome(
                    me, task.task_type, now - agent.started_s, predicted_s=agent.predicted_s
                )
                if task_id not in self.done_at:
                    self.done_at[task_id], self.done_by[task_id] = now, me

    def _announce(self) -> None:
        """Every period a Status and, in the same frame, at most one TaskUpdate
        (:class:`~d2caf.allocation.testbed_announce.Announcer`), then the allocator's messages
        held since the last announcement."""
        for agent in self.agents.values():
            if self.now < agent.next_status_s:
                continue
            agent.next_status_s += self.period_s
            self._send(agent, _STATUS_KEY, _status(agent))
            chosen = agent.announcer.choose(agent.recent, agent.running, self.now)
            update = agent.tasks.update_message(chosen) if chosen is not None else None
            if update is not None:
                self._send(agent, TASK_UPDATE_KEY, update)
            for out in agent.outbox.values():  # the allocator's, in the same frames if they fit
                self._send_allocator(agent, out)
            agent.outbox.clear()

    def _decide(self) -> None:
        now = self.now
        for agent in self.agents.values():
            view = _view(agent, now, self.period_s, self.estimator, self.models, self.plan_params)
            for decision in agent.allocator.decide(view):
                me = agent.spec.vehicle_id
                if decision.kind is DecisionKind.START:
                    if agent.running is not None:
                        continue  # an allocator must yield first: ignore a second start
                    self._start(agent, decision, view)
                elif decision.kind in (DecisionKind.YIELD, DecisionKind.GIVE_UP):
                    self._send_all(agent, prepare(decision, agent.tasks, vehicle_id=me, now_s=now))
                    if agent.running == decision.task_id:
                        agent.running = None
            for out in collect(agent.allocator, now):
                if self.hold_allocator_messages:
                    agent.outbox[out.key] = out  # a newer state replaces one not yet sent
                else:
                    self._send_allocator(agent, out)

    def _send_allocator(self, agent: _Agent, out: AllocatorMessage) -> None:
        self.medium.broadcast(
            self.now, agent.spec.vehicle_id, out.key, out.message, self.ids, out.bits
        )

    def _start(self, agent: _Agent, decision: Decision, view: AllocationView) -> None:
        now, me = self.now, agent.spec.vehicle_id
        transitions = prepare(decision, agent.tasks, vehicle_id=me, now_s=now)
        prediction = view.own_predictions[decision.task_id]
        transitions.append(
            agent.tasks.claim(
                decision.task_id,
                now_s=now,
                vehicle=me,
                remaining_s=min(prediction.duration_s, 15_300.0),
            )
        )
        transitions.append(agent.tasks.start(decision.task_id, now_s=now, vehicle=me))
        self._send_all(agent, transitions)
        task = agent.tasks.get(decision.task_id)
        if task is None:  # the start transition above made it known: never without it
            raise UsageError(f"testbed: task {decision.task_id} vanished as it started")
        agent.running = decision.task_id
        agent.started_s = now
        agent.predicted_s = prediction.duration_s
        work_noise = self.work_noise
        factor = 1.0 + self.noise.uniform(-work_noise, work_noise) if work_noise else 1.0
        agent.work_left_s = work_time_s(task, agent.spec, self.plan_params) * factor

    def _count_duplicates(self) -> None:
        working: dict[TaskId, int] = {}
        for agent in self.agents.values():
            if agent.running is not None:
                working[agent.running] = working.get(agent.running, 0) + 1
        self.duplicate_s += sum(n - 1 for n in working.values()) * self.step_s

    def _result(self) -> TestbedResult:
        done_at, total = self.done_at, len(self.created)
        makespan = max(done_at.values()) if len(done_at) == total else None
        horizon = makespan if makespan is not None else self.now
        frames_sent, link_bytes = self.medium.frame_totals()
        return TestbedResult(
            makespan_s=makespan,
            completed=len(done_at),
            total=total,
            duplicate_effort_s=self.duplicate_s,
            vehicle_time_s=len(self.vehicles) * horizon,
            messages_sent=self.medium.sent,
            deliveries_lost=self.medium.lost,
            bytes_sent=self.medium.bytes,
            done_by=self.done_by,
            allocators={a.spec.vehicle_id: a.allocator for a in self.agents.values()},
            frames_sent=frames_sent,
            link_bytes_sent=link_bytes,
        )


def small_instance(
    seed: int, *, vehicles: int = 4, tasks: int = 10, side_m: float = 1500.0
) -> tuple[list[SimVehicle], list[SimTask]]:
    """A seeded small instance: vehicles at 1, 1.5 or 2 m/s that reacquire and identify (every
    third of four reacquires only), point tasks (reacquire or identify), all placed uniformly in a
    ``side_m`` square. The same seed gives the same instance."""
    if not 1 <= vehicles <= 63 or tasks < 0 or not side_m > 0:
        raise UsageError(
            f"small_instance: need 1..63 vehicles, tasks >= 0, side_m > 0; got {vehicles}, "
            f"{tasks}, {side_m}"
        )
    rng = random.Random(seed)
    fleet = [
        SimVehicle(
            i + 1,
            rng.uniform(0, side_m),
            rng.uniform(0, side_m),
            rng.choice([1.0, 1.5, 2.0]),
            _REACQUIRE_ONLY if i % 4 == 2 else _BOTH,
        )
        for i in range(vehicles)
    ]
    points = [
        SimTask(
            rng.choice(["reacquire", "identify"]), rng.uniform(0, side_m), rng.uniform(0, side_m)
        )
        for _ in range(tasks)
    ]
    return fleet, points


def _learn(
    agent: _Agent,
    change: Change,
    now_s: float,
    estimator: Callable[[int, float, float, Task], Prediction],
) -> None:
    """A teammate's task outcome as this vehicle hears it: from first heard holding it to done."""
    task = change.task
    holder = task.vehicle
    if holder is None or holder == agent.spec.vehicle_id or task.pending:
        return
    key = (holder, task.id)
    if task.state in HELD_STATES and key not in agent.seen_held:
        mate = agent.collaborators.get(holder)
        # what the holder announced it needs (its claim's remaining_s), else a guess from
        # where it last said it was; neither: nothing to learn from (a bare duration would
        # carry this task's transit over to the next)
        predicted = task.remaining_s if task.remaining_s is not None else math.nan
        known = mate is not None and mate.east_m is not None and mate.north_m is not None
        if math.isnan(predicted) and known and mate is not None:
            predicted = estimator(holder, mate.east_m or 0.0, mate.north_m or 0.0, task).duration_s
        agent.seen_held[key] = (now_s, predicted)
    elif task.state is TaskState.DONE and key in agent.seen_held:
        first_s, predicted = agent.seen_held.pop(key)
        if not math.isfinite(predicted):
            return
        agent.allocator.observe_outcome(
            holder,
            task.task_type,
            now_s - first_s,
            predicted_s=predicted if math.isfinite(predicted) else None,
        )


def _advance(agent: _Agent, step_s: float, task: Task | None) -> None:
    if task is None:
        agent.work_left_s = 0.0
        return
    left = step_s
    distance = math.hypot(task.east_m - agent.east_m, task.north_m - agent.north_m)
    if distance > 0:
        travel = min(distance, agent.spec.speed_mps * left)
        agent.east_m += (task.east_m - agent.east_m) * travel / distance
        agent.north_m += (task.north_m - agent.north_m) * travel / distance
        left -= travel / agent.spec.speed_mps
        if travel < distance:
            return
    agent.work_left_s = max(0.0, agent.work_left_s - left)


def _status(agent: _Agent) -> dict[str, Any]:
    current = None
    if agent.running is not None:
        current = {"task_id": agent.running.to_message(), "progress_pct": 0.0}
    return {
        "sender": agent.spec.vehicle_id,
        "east_m": agent.east_m,
        "north_m": agent.north_m,
        "speed_mps": agent.spec.speed_mps,  # the speed it transits at
        "energy_pct": 100,
        "current_task": current,
        "capability_bits": MCM_TASKS.capability_bits(agent.spec.capabilities),
        "squad_size": 1 + len(agent.collaborators),
    }


def _view(
    agent: _Agent,
    now_s: float,
    period: float,
    estimator: Callable[[int, float, float, Task], Prediction],
    models: Mapping[int, PerformanceModel],
    plan_params: PlanParams,
) -> AllocationView:
    me = agent.spec.vehicle_id
    tasks = list(agent.tasks.tasks)
    own: dict[TaskId, Prediction] = {}
    for task in tasks:
        if task.task_type in agent.spec.capabilities and not task.state.terminal:
            own[task.id] = estimator(me, agent.east_m, agent.north_m, task)
    progress = TaskProgress()
    if agent.running is not None:
        progress = TaskProgress(agent.running, TaskPhase.RUNNING, started_s=agent.started_s)
    mates = teammates_from(
        agent.collaborators.collaborators(),
        MCM_TASKS,
        now_s,
        alive_within_s=agent.collaborators.lost_after_s,
    )
    predictions = teammate_predictions(mates, tasks, plan_params=plan_params)
    del models  # teammates are predicted from what they broadcast, as at sea
    return AllocationView(
        now_s=now_s,
        vehicle_id=me,
        tasks=tasks,
        own_predictions=own,
        own_progress=progress,
        teammates=mates,
        teammate_predictions=predictions,
        announcement_period_s=period,
        capabilities=agent.spec.capabilities,
        own_position=(agent.east_m, agent.north_m),
        estimate=estimator,
    )
