"""L-ALLIANCE (Parker 1998), the default allocator: motivation grows with impatience until a
task's threshold is crossed; teammates heard on a task slow it down; a vehicle acquiesces when a
teammate takes over a task it is slow at, or gives up after too long.

For the own vehicle i and each task j, at every :meth:`LAllianceAllocator.decide`::

    m_j(t) = [m_j(t-1) + impatience_j * dt] * sensory_feedback * activity_suppression
             * impatience_reset * acquiescence          (rates per second, dt since last decide)

- ``impatience``: min over teammates k heard on j within τ and on j for at most φ(k) of
  ``δ_slow(k) = θ / task_time_i(k, j)``; otherwise ``δ_fast(j)``.
- ``δ_fast``: task times mapped onto [min_delay, max_delay] (time to reach θ): tasks i does best
  (its time, the teammates' availability included, is the smallest) on the lower half, longest
  first; the others on the upper half, shortest first (Parker's L-ALLIANCE ordering).
- ``impatience_reset``: 0 the first time a teammate is heard starting j.
- ``sensory_feedback``: j needs doing (not done or cancelled), i can do its type, i's adapter
  predicts it feasible. ``activity_suppression``: 0 while i is active on a task (one at a time).
- ``acquiescence`` (the active task): 0 once active longer than ψ = task_time_i(i, j) with a
  teammate heard on j within τ (yield), or longer than λ = lambda_factor·ψ (give up).
- Activate j when ``m_j >= θ``.

``task_time_i(k, j)``: with history, mean + one standard deviation of the last μ measured
durations of k on j's type (or, when :meth:`observe_outcome` is given the prediction too, of the
measured/predicted ratios, times the prediction: the task's geometry is kept); without history,
the prediction (the own adapter's for i, plans-based for teammates, or the duration the
announcer carried in its claim's ``remaining_s`` when longer) times ``1 + margin``. All windows
are multiples of the link's announcement period. With no teammate heard within
``alone_periods``, it degenerates to the :class:`~d2caf.allocation.solo.SoloScheduler`.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from d2caf.allocation.base import (
    HELD_STATES,
    AllocationView,
    Allocator,
    Decision,
    DecisionKind,
    Teammate,
    needs_doing,
)
from d2caf.allocation.lalliance_params import LALLIANCE_PARAMETERS, LAllianceParams
from d2caf.allocation.lalliance_plan import PlannedDue, SquadPlan, fast_delays, heard_on_tasks
from d2caf.allocation.lalliance_warmup import check_first_task
from d2caf.allocation.solo import SoloScheduler, lost_claim
from d2caf.allocation.trace import MotivationRecord
from d2caf.errors import ConfigError
from d2caf.parameters import declares
from d2caf.tasks import Task, TaskId

__all__ = ["LALLIANCE_PARAMETERS", "LAllianceAllocator", "LAllianceParams", "lalliance_allocator"]


_DEFAULT_PARAMS = LAllianceParams()


@dataclass
class _OnTask:
    """Teammate k heard on task j: since when, last when, what it announced."""

    first_s: float
    last_s: float
    expected_s: float | None


class LAllianceAllocator(Allocator):
    """L-ALLIANCE for one vehicle (see the module documentation)."""

    key = "lalliance"

    def __init__(self, params: LAllianceParams = _DEFAULT_PARAMS) -> None:
        super().__init__(trace_records=params.trace_records)
        self.params = params
        self.motivation: dict[TaskId, float] = {}
        self._last_s: float | None = None
        self._first_s: float | None = None
        self._started_any = False  # the warm-up ends with the first task started
        self._provisional: TaskId | None = None  # first task, taken before anyone was heard
        self._on: dict[tuple[int, TaskId], _OnTask] = {}
        self._durations: dict[tuple[int, str], deque[float]] = {}
        self._ratios: dict[tuple[int, str], deque[float]] = {}
        self._expected: dict[TaskId, float] = {}  # own task: expected duration at start
        self._planned_due = PlannedDue()  # others' planned tasks: when due
        self._solo = SoloScheduler(trace_records=params.trace_records)
        self._solo.trace = self.trace  # one trace for both modes
        self.solo_mode = False
        self._plan = SquadPlan(exact_max_tasks=params.exact_plan_tasks)

    # -- learning ------------------------------------------------------------------------------
    def observe_outcome(
        self,
        vehicle_id: int,
        task_type: str,
        duration_s: float,
        *,
        predicted_s: float | None = None,
    ) -> None:
        """Learn a measured duration of ``vehicle_id`` on a task of ``task_type`` (and its
        ratio to ``predicted_s`` when given: then the task time keeps the geometry)."""
        if not (math.isfinite(duration_s) and duration_s >= 0):
            return
        key = (vehicle_id, task_type)
        self._durations.setdefault(key, deque(maxlen=self.params.mu)).append(duration_s)
        if predicted_s is not None and predicted_s > 0 and math.isfinite(predicted_s):
            ratios = self._ratios.setdefault(key, deque(maxlen=self.params.mu))
            ratios.append(duration_s / predicted_s)

    def task_time(self, vehicle_id: int, task: Task, predicted_s: float | None) -> float:
        """task_time_i(k, j): learned mean + std of the last μ, else the prediction with margin."""
        key = (vehicle_id, task.task_type)
        ratios = self._ratios.get(key)
        if ratios and predicted_s is not None and math.isfinite(predicted_s):
            return predicted_s * _mean_plus_std(ratios)
        durations = self._durations.get(key)
        if durations:
            return _mean_plus_std(durations)
        if predicted_s is None or not math.isfinite(predicted_s):
            return math.inf
        return predicted_s * (1.0 + self.params.margin)

    # -- deciding ------------------------------------------------------------------------------
    def decide(self, view: AllocationView) -> list[Decision]:
        p = self.params
        period = view.announcement_period_s
        now = view.now_s
        dt = 0.0 if self._last_s is None else max(0.0, now - self._last_s)
        self._last_s = now
        if self._first_s is None:
            self._first_s = now
        tau = p.tau_periods * period
        tasks = {t.id: t for t in view.tasks}
        live = [
            t
            for t in view.teammates
            if t.alive and now - t.last_heard_s <= p.alone_periods * period
        ]
        self._hear(view, tasks, tau)
        # alone: only once the window has passed since this allocator first ran (a vehicle
        # that just joined has not heard anyone yet)
        if not live and now - self._first_s >= p.alone_periods * period:
            if not self.solo_mode:
                self.solo_mode = True
                self._note_all(view, "solo", f"no teammate heard for {p.alone_periods:g} P")
            self.motivation.clear()
            return self._solo.decide_alone(view, live=())
        if self.solo_mode:
            self.solo_mode = False
            ids = ", ".join(str(t.vehicle_id) for t in live)
            self._note_all(view, "squad", f"teammates heard again ({ids}): L-ALLIANCE")

        running = view.running_task
        if running is not None:
            self._started_any = True
            if running == self._provisional and now - self._first_s >= p.warmup_periods * period:
                self._provisional = None
                switch = self._confirm(view, tasks, live, running)
                if switch is not None:
                    return [switch]
            return self._active(view, running, tasks, tau)
        if not live and not self._started_any:
            # nobody heard yet (the mission's start): rather than wait, take what the solo
            # scheduler would, at once, and check it against the squad plan after the warm-up
            holders = {t.vehicle for t in tasks.values() if t.state in HELD_STATES and t.vehicle}
            decisions = self._solo.decide_alone(view, live=holders - {view.vehicle_id})
            for decision in decisions:
                if decision.kind is DecisionKind.START:
                    self._provisional = decision.task_id
                    self._started_any = True
            return decisions
        if now - self._first_s < p.warmup_periods * period and not self._started_any:
            dt = 0.0  # listening first: motivation grows once the warm-up is over
        self._expected.clear()
        return self._idle(view, tasks, live, tau, dt)

    def _hear(self, view: AllocationView, tasks: Mapping[TaskId, Task], tau: float) -> None:
        """Update who is heard on which task (Status current_task and held TaskUpdates)."""
        now = view.now_s
        seen: set[tuple[int, TaskId]] = set()
        self._reset = set()
        heard_by = heard_on_tasks(view, tasks)
        for k, heard in heard_by.items():
            for task_id, heard_s in heard.items():
                heard_task = tasks.get(task_id)
                if heard_task is None or not needs_doing(heard_task):
                    continue
                key = (k, task_id)
                seen.add(key)
                record = self._on.get(key)
                if record is None:
                    self._on[key] = _OnTask(min(heard_s, now), heard_s, heard_task.remaining_s)
                    self.trace.event(
                        now, task_id, "reset", f"impatience reset: vehicle {k} heard starting it"
                    )
                    self._reset.add(task_id)  # impatience_reset = 0 at this update
                else:
                    record.last_s = max(record.last_s, heard_s)
        for key in list(self._on):
            if key not in seen:
                del self._on[key]

    def _confirm(
        self,
        view: AllocationView,
        tasks: Mapping[TaskId, Task],
        live: list[Teammate],
        running: TaskId,
    ) -> Decision | None:
        """After the warm-up, the first task taken alone against the squad plan: a YIELD when
        the plan with this vehicle free ends sooner by more than the margin than with it kept
        (:mod:`~d2caf.allocation.lalliance_warmup`; None: keep it)."""
        if not self.params.lookahead:
            return None
        check = check_first_task(
            view, tasks, live, running, exact_max_tasks=self.params.exact_plan_tasks
        )
        if check is None or not live:
            return None
        margin_s = self.params.replan_margin_periods * view.announcement_period_s
        gain = f"{check.kept_s - check.free_s:.0f} s"
        if not check.switch(margin_s):
            why = f"the squad plan gains {gain} by a switch (margin {margin_s:.0f} s)"
            self.trace.event(view.now_s, running, "keep", why)
            return None
        route = check.free_route
        first = f"starts this vehicle on {route[0]}" if route else "gives this vehicle nothing"
        reason = f"re-plan after the warm-up: the squad plan {first}, {gain} sooner"
        return self._log(view.now_s, Decision(DecisionKind.YIELD, running, reason))

    def _active(
        self, view: AllocationView, running: TaskId, tasks: Mapping[TaskId, Task], tau: float
    ) -> list[Decision]:
        now = view.now_s
        task = tasks.get(running)
        self.motivation.clear()  # activity suppression: every other motivation is 0
        why = lost_claim(task, view.vehicle_id)
        if why or task is None:
            return [self._log(now, Decision(DecisionKind.YIELD, running, why or "unknown task"))]
        started = view.own_progress.started_s
        active_s = 0.0 if started is None else now - started
        prediction = view.own_predictions.get(running)
        if running not in self._expected:
            # first seen running (restart): what is left now plus what was done
            left = prediction.duration_s if prediction is not None else math.inf
            self._expected[running] = left + active_s
        psi = max(
            self.task_time(view.vehicle_id, task, self._expected[running]),
            self._expected[running],
        )
        lam = self.params.lambda_factor * psi
        others = [
            k
            for (k, j), rec in self._on.items()
            if j == running and now - rec.last_s <= tau and k != view.vehicle_id
        ]
        factors = {"sensory_feedback": 1, "activity_suppression": 1, "impatience_reset": 1}
        if active_s > psi and others:
            self._sample(now, running, 0.0, 0.0, "-", {**factors, "acquiescence": 0})
            reason = (
                f"acquiescence: active {active_s:.0f} s > ψ={psi:.0f} s and vehicle "
                f"{min(others)} heard on it within τ={tau:.0f} s"
            )
            return [self._log(now, Decision(DecisionKind.YIELD, running, reason))]
        if active_s > lam:
            self._sample(now, running, 0.0, 0.0, "-", {**factors, "acquiescence": 0})
            reason = f"acquiescence: active {active_s:.0f} s > λ={lam:.0f} s: giving up"
            return [self._log(now, Decision(DecisionKind.GIVE_UP, running, reason))]
        self._sample(now, running, self.params.theta, 0.0, "-", {**factors, "acquiescence": 1})
        return [
            Decision(
                DecisionKind.KEEP,
                running,
                f"active {active_s:.0f} s, ψ={psi:.0f} s",
                psi - active_s,
            )
        ]

    def _idle(
        self,
        view: AllocationView,
        tasks: Mapping[TaskId, Task],
        live: list[Teammate],
        tau: float,
        dt: float,
    ) -> list[Decision]:
        doable = self._doable(view, tasks)
        for task_id in list(self.motivation):
            if task_id not in doable:
                del self.motivation[task_id]
        availability = {m.vehicle_id: self._availability(m, tasks, view) for m in live}
        slow: dict[TaskId, tuple[float, int, str]] = {}
        best: dict[TaskId, bool] = {}
        for task_id, own_time in doable.items():
            rate = self._slow_rate(tasks[task_id], view, tau)
            if rate is not None:
                slow[task_id] = rate
                continue
            rival = self._rival(tasks[task_id], live, availability, view)
            best[task_id] = (own_time, view.vehicle_id) < rival
        route: list[TaskId] | None = None
        waits: dict[TaskId, float] = {}
        changed = self._planned_due.squad(frozenset(m.vehicle_id for m in live))
        if changed:  # a member came back or left: the others' due times are planned afresh
            self._note_all(view, "replan", changed)
        if self.params.lookahead:
            planned = self._route(view, tasks, live, availability, tau)
            if planned is not None:
                route, waits = planned
                best = {j: j in route for j in doable if j not in slow}
        delays = self._fast_delays(doable, best, view.announcement_period_s, route)
        p, period = self.params, view.announcement_period_s
        middle_s = (p.min_delay_periods + p.max_delay_periods) / 2 * period
        # due with the margin of a predicted time: a member a little late is still waited for
        slack = {j: w * (1.0 + p.margin) for j, w in waits.items()}
        expected = self._planned_due.expected(view.now_s, slack, delays, best, middle_s)
        self._planned_due.drop(
            j for j in self._planned_due.due if j not in doable or j in slow or j in self._reset
        )
        crossing = self._motivate(view, doable, slow, expected, delays, best, dt)
        if not crossing:
            return []
        return [self._activate(view, tasks, min(crossing))]

    def _doable(self, view: AllocationView, tasks: Mapping[TaskId, Task]) -> dict[TaskId, float]:
        """Sensory feedback: the tasks that need doing and this vehicle can do, with its time."""
        doable: dict[TaskId, float] = {}
        for task in tasks.values():
            prediction = view.own_predictions.get(task.id)
            if (
                needs_doing(task)
                and task.task_type in view.capabilities
                and prediction is not None
                and prediction.feasible
            ):
                doable[task.id] = self.task_time(view.vehicle_id, task, prediction.duration_s)
        return doable

    def _slow_rate(
        self, task: Task, view: AllocationView, tau: float
    ) -> tuple[float, int, str] | None:
        """δ_slow: the slowest rate of the teammates heard on ``task`` within τ and on it for at
        most φ(k) (None: nobody is)."""
        now, theta = view.now_s, self.params.theta
        rates = []
        for (k, j), rec in self._on.items():
            if j != task.id or now - rec.last_s > tau:
                continue
            phi = self._phi(k, task, rec, view)
            if now - rec.first_s <= phi:
                rates.append((theta / phi, k, f"slow(k={k})"))
        return min(rates) if rates else None

    def _rival(
        self,
        task: Task,
        live: list[Teammate],
        availability: Mapping[int, float],
        view: AllocationView,
    ) -> tuple[float, int]:
        """The live teammate that would be done with ``task`` first: (when, its id)."""
        rival = (math.inf, 64)
        for mate in live:
            k = mate.vehicle_id
            prediction = view.teammate_predictions.get((k, task.id))
            if k == view.vehicle_id or prediction is None or not prediction.feasible:
                continue
            mate_time = self.task_time(k, task, prediction.duration_s)
            rival = min(rival, (availability[k] + mate_time, k))
        return rival

    def _motivate(
        self,
        view: AllocationView,
        doable: Mapping[TaskId, float],
        slow: Mapping[TaskId, tuple[float, int, str]],
        expected: Mapping[TaskId, float],
        delays: Mapping[TaskId, float],
        best: Mapping[TaskId, bool],
        dt: float,
    ) -> list[tuple[float, float, TaskId, str]]:
        """Grow every doable task's motivation by its impatience; the tasks whose m reaches θ."""
        theta = self.params.theta
        crossing: list[tuple[float, float, TaskId, str]] = []
        for task_id in doable:
            if task_id in slow:
                rate, _, mode = slow[task_id]
                note = "teammate on it"
            elif expected.get(task_id, 0.0) > 0.0:
                # the member the plan chose is expected to do it: no impatience until it is due
                rate, mode = 0.0, "planned"
                note = f"not best: planned for another, due in {expected[task_id]:.0f} s"
            else:
                rate = theta / delays[task_id]
                mode = "fast"
                note = f"{'best' if best[task_id] else 'not best'}, delay {delays[task_id]:.0f} s"
            reset = 0 if task_id in self._reset else 1
            m = (self.motivation.get(task_id, 0.0) + rate * dt) * reset
            self.motivation[task_id] = m
            factors = {
                "sensory_feedback": 1,
                "activity_suppression": 1,
                "impatience_reset": reset,
                "acquiescence": 1,
            }
            self._sample(view.now_s, task_id, m, rate, mode, factors, note)
            if m >= theta:
                crossing.append((-m, delays.get(task_id, math.inf), task_id, f"{mode}: {note}"))
        return crossing

    def _activate(
        self,
        view: AllocationView,
        tasks: Mapping[TaskId, Task],
        chosen: tuple[float, float, TaskId, str],
    ) -> Decision:
        """Start the task of highest motivation (then shortest delay, then lowest id)."""
        now, me = view.now_s, view.vehicle_id
        neg_m, _, task_id, why = chosen
        task = tasks[task_id]
        holder = ""
        if task.state in HELD_STATES and task.vehicle != me:
            on = self._on.get((task.vehicle, task_id)) if task.vehicle is not None else None
            heard = "never heard on it" if on is None else f"last heard {now - on.last_s:.0f} s ago"
            holder = f"; takeover from vehicle {task.vehicle} ({heard})"
        prediction = view.own_predictions[task_id]
        reason = f"m={-neg_m:.3f} >= θ={self.params.theta:g} ({why}){holder}"
        self.motivation.clear()
        self._expected[task_id] = prediction.duration_s
        if self._first_s is not None and now - self._first_s < self._warmup_s(view):
            self._provisional = task_id  # taken in the warm-up: checked at its end
        return self._log(now, Decision(DecisionKind.START, task_id, reason, prediction.duration_s))

    # -- pieces --------------------------------------------------------------------------------
    def _warmup_s(self, view: AllocationView) -> float:
        return self.params.warmup_periods * view.announcement_period_s

    def _mate_time(self, vehicle_id: int, task: Task, view: AllocationView) -> float:
        prediction = view.teammate_predictions.get((vehicle_id, task.id))
        if prediction is None or not prediction.feasible:
            return math.inf
        return self.task_time(vehicle_id, task, prediction.duration_s)

    def _phi(self, k: int, task: Task, rec: _OnTask, view: AllocationView) -> float:
        """φ(k) = task_time_i(k, j), never below what k announced (with the margin)."""
        phi = self._mate_time(k, task, view)
        if rec.expected_s is not None:
            announced = rec.expected_s * (1.0 + self.params.margin)
            phi = announced if not math.isfinite(phi) else max(phi, announced)
        if not math.isfinite(phi):
            phi = self.params.max_delay_periods * view.announcement_period_s
        return max(phi, 1e-6)

    def _availability(
        self, mate: Teammate, tasks: Mapping[TaskId, Task], view: AllocationView
    ) -> float:
        """How long until a teammate is free: what is left of the task it is on."""
        now = view.now_s
        left = 0.0
        for (k, j), rec in self._on.items():
            if k != mate.vehicle_id:
                continue
            task = tasks.get(j)
            if task is None:
                continue
            phi = self._phi(k, task, rec, view) / (1.0 + self.params.margin)
            left = max(left, phi - (now - rec.first_s))
        return left

    def _route(
        self,
        view: AllocationView,
        tasks: Mapping[TaskId, Task],
        live: list[Teammate],
        availability: Mapping[int, float],
        tau: float,
    ) -> tuple[list[TaskId], dict[TaskId, float]] | None:
        """The own route in the squad plan every member computes from common knowledge, and
        for every planned task how long until its member should be done with it (None: no
        estimator or own position in the view: no lookahead)."""
        if view.estimate is None or view.own_position is None:
            return None
        now = view.now_s
        committed: set[TaskId] = set()
        starts: dict[int, tuple[float, float]] = {}
        for (k, j), rec in self._on.items():
            task = tasks.get(j)
            if task is None or now - rec.last_s > tau:
                continue
            if now - rec.first_s <= self._phi(k, task, rec, view):
                committed.add(j)
                starts[k] = (task.east_m, task.north_m)  # it ends its task there
        return self._plan.own_route(view, tasks, live, availability, committed, starts)

    def _fast_delays(
        self,
        times: Mapping[TaskId, float],
        best: Mapping[TaskId, bool],
        period: float,
        route: list[TaskId] | None = None,
    ) -> dict[TaskId, float]:
        """Seconds to reach θ (see :func:`~d2caf.allocation.lalliance_plan.fast_delays`)."""
        p = self.params
        return fast_delays(
            times,
            best,
            (p.min_delay_periods * period, p.max_delay_periods * period),
            route,
            longest_first=p.longest_first,
        )

    def _sample(
        self,
        now: float,
        task_id: TaskId,
        m: float,
        rate: float,
        mode: str,
        factors: Mapping[str, int],
        note: str = "",
    ) -> None:
        self.trace.record(MotivationRecord(now, task_id, m, rate, mode, dict(factors), note))

    def _note_all(self, view: AllocationView, kind: str, reason: str) -> None:
        for task in view.tasks:
            if needs_doing(task) and task.task_type in view.capabilities:
                self.trace.event(view.now_s, task.id, kind, reason)


def _mean_plus_std(values: deque[float]) -> float:
    mean = statistics.fmean(values)
    std = statistics.pstdev(values) if len(values) > 1 else 0.0
    return mean + std


@declares(LALLIANCE_PARAMETERS)
def lalliance_allocator(params: Mapping[str, Any]) -> LAllianceAllocator:
    """Plugin ``lalliance`` (:data:`LALLIANCE_PARAMETERS`)."""
    values = LALLIANCE_PARAMETERS.validate(params, "allocator", error=ConfigError)
    return LAllianceAllocator(LAllianceParams(**values))
