"""The detached CCL adapter class: the hooks, the commands resent until the vehicle's state
confirms them, and the vehicle followed on its plan.

See :mod:`d2caf_adapters.detached_ccl` for what the adapter does; the redirects are built in
:mod:`~d2caf_adapters.detached_ccl.redirects`, the states read in
:mod:`~d2caf_adapters.detached_ccl.state`.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, replace
from typing import Any

from d2caf.adapter import Poll, Prediction, VehicleAdapter, VehicleStatus
from d2caf.errors import AdapterError, ConfigError, D2cafError, TransportError
from d2caf.plans import Avoidance, PerformanceModel, PlanParams, Waypoint, predict_plan
from d2caf.tasks import FailReason, Task
from d2caf.transport import Received, Transport
from d2caf_adapters.detached_ccl.redirects import (
    MAX_SPEED_CODE,
    RedirectPlanner,
    RedirectRun,
    RedirectStep,
    distance_m,
)
from d2caf_adapters.detached_ccl.settings import check_settings
from d2caf_adapters.detached_ccl.state import (
    ABORTED,
    COMPLETED,
    RUNNING,
    VehicleState,
    vehicle_state,
)
from d2caf_codecs.ccl_messages import ccl_message_set

__all__ = ["CCL_FRAME_BYTES", "PLANNABLE", "CclAdapter"]


CCL_FRAME_BYTES = 32
PLANNABLE = frozenset({"survey", "reacquire", "identify", "neutralize"})


@dataclass
class _Command:
    """The one command waiting for the vehicle's confirmation."""

    what: str
    frame: bytes
    step: int | None = None
    """The plan step of a redirect (None for an abort)."""
    generation: int = 0
    attempts: int = 0
    due_s: float = -math.inf
    last_sent_s: float | None = None
    missed_attempt: int = 0
    """The attempt a state proved lost (the number changes before the next attempt)."""


class CclAdapter(VehicleAdapter):
    """A detached vehicle tasked over CCL (see the module documentation).

    ``transport`` reaches the vehicle's modem ``vehicle_node`` (frames from other nodes are
    ignored). ``performance``/``plan``/``battery_wh`` cost and shape tasks; ``home_east_m``/
    ``home_north_m`` is where the vehicle is taken to be before its first state.
    ``state_period_s`` (how often it sends ``MDAT_STATE``) and ``one_way_delay_s`` give the
    defaults: ``resend_base_s`` twice and ``link_timeout_s`` four times ``state_period_s + 2 *
    one_way_delay_s``. ``match_tolerance_m``: how close a reported goal must be to a commanded
    one (CCL positions step by about 2.4 m).
    """

    def __init__(
        self,
        transport: Transport,
        *,
        vehicle_id: int,
        vehicle_node: int,
        datum_lat_deg: float,
        datum_lon_deg: float,
        name: str = "ccl",
        capabilities: Iterable[str] = ("reacquire",),
        performance: PerformanceModel | None = None,
        plan: PlanParams | None = None,
        battery_wh: float | None = None,
        home_east_m: float = 0.0,
        home_north_m: float = 0.0,
        state_period_s: float = 30.0,
        one_way_delay_s: float = 5.0,
        resend_base_s: float | None = None,
        resend_backoff: float = 2.0,
        resend_max_s: float = 600.0,
        max_attempts: int = 8,
        match_tolerance_m: float = 6.0,
        link_timeout_s: float | None = None,
        stall_timeout_s: float = 1800.0,
    ) -> None:
        check_settings(
            state_period_s=state_period_s,
            resend_max_s=resend_max_s,
            match_tolerance_m=match_tolerance_m,
            stall_timeout_s=stall_timeout_s,
            one_way_delay_s=one_way_delay_s,
            resend_base_s=resend_base_s,
            link_timeout_s=link_timeout_s,
            battery_wh=battery_wh,
            home_east_m=home_east_m,
            home_north_m=home_north_m,
            resend_backoff=resend_backoff,
            max_attempts=max_attempts,
            datum_lat_deg=datum_lat_deg,
            datum_lon_deg=datum_lon_deg,
        )
        caps = frozenset(capabilities)
        unknown = sorted(caps - PLANNABLE)
        if unknown:
            raise ConfigError(
                f"capabilities: {unknown[0]!r} has no CCL plan (known: {', '.join(sorted(PLANNABLE))})"
            )
        if transport.frame_bytes < CCL_FRAME_BYTES:
            raise ConfigError(
                f"transport: frames of {transport.frame_bytes} bytes cannot carry CCL's 32"
            )
        round_trip_s = state_period_s + 2.0 * one_way_delay_s
        super().__init__(
            vehicle_id=vehicle_id,
            name=name,
            stall_timeout_s=stall_timeout_s,
            link_timeout_s=(link_timeout_s if link_timeout_s is not None else 4.0 * round_trip_s),
        )
        self.transport = transport
        self.vehicle_node = vehicle_node
        self.datum_lat_deg = float(datum_lat_deg)
        self.datum_lon_deg = float(datum_lon_deg)
        self.performance = performance if performance is not None else PerformanceModel()
        self.plan = plan if plan is not None else PlanParams()
        self.battery_wh = battery_wh
        self.home = (float(home_east_m), float(home_north_m))
        self.state_period_s = state_period_s
        self.one_way_delay_s = one_way_delay_s
        self.resend_base_s = resend_base_s if resend_base_s is not None else 2.0 * round_trip_s
        self.resend_backoff = float(resend_backoff)
        self.resend_max_s = resend_max_s
        self.max_attempts = max_attempts
        self.match_tolerance_m = match_tolerance_m
        self.step_overhead_s = state_period_s / 2.0 + 2.0 * one_way_delay_s
        """What each redirect adds to a task: the wait for a state, and the frames' travel."""
        speed_code = round(self.performance.cruise_speed_mps * 30.0)
        if not 1 <= speed_code <= MAX_SPEED_CODE:
            raise ConfigError(
                f"cruise_speed_mps: {self.performance.cruise_speed_mps} m/s does not fit a CCL"
                f" speed code (up to {MAX_SPEED_CODE / 30:.2f} m/s)"
            )
        self._capabilities = caps
        self._ccl = ccl_message_set()
        self._planner = RedirectPlanner(
            self._ccl["MDAT_REDIRECT"],
            datum_lat_deg=self.datum_lat_deg,
            datum_lon_deg=self.datum_lon_deg,
            plan=self.plan,
            speed_code=speed_code,
        )
        self._abort_frame = self._ccl["MDAT_COMMAND"].encode(
            {"spare": b"\0", "command": "abort_immediately", "parameter": bytes(28)}
        )
        self._run: RedirectRun | None = None
        self._command: _Command | None = None
        self._last_state: VehicleState | None = None
        self._seen_one_way_s = 0.0
        self.sent = 0
        """CCL frames sent (first copies and resends)."""
        self.ignored: Counter[str] = Counter()
        """Frames from the vehicle's node that were not a state, by reason."""
        self.gave_up: list[str] = []
        """Commands given up after ``max_attempts`` sends."""

    def set_avoidance(self, avoid: Avoidance | None) -> None:
        """Route every redirect's legs through ``avoid`` (``d2caf.waterspace``)."""
        self.plan = self._planner.plan = replace(self.plan, avoid=avoid)

    # -- the hooks ---------------------------------------------------------------------------------
    def capabilities(self, now_s: float) -> frozenset[str]:
        return self._capabilities

    def predict(self, task: Task, now_s: float) -> Prediction:
        if task.task_type not in self._capabilities:
            return Prediction(False, reason=f"{self.name} cannot do {task.task_type} tasks")
        try:
            steps = self._planner.steps(task)
        except (D2cafError, ValueError) as exc:
            return Prediction(False, reason=f"no CCL redirect for this task: {exc}")
        waypoints = [
            Waypoint(east, north, self.plan.depth_m, step.hold_s if i == len(step.legs) - 1 else 0)
            for step in steps
            for i, (east, north) in enumerate(step.legs)
        ]
        energy_left_wh = None
        if self.battery_wh is not None and self._status is not None:
            energy_left_wh = self.battery_wh * self._status.energy_pct / 100.0
        predicted = predict_plan(
            self._position(), waypoints, self.performance, energy_left_wh=energy_left_wh
        )
        overhead_s = self.step_overhead_s * len(steps)
        return replace(
            predicted,
            duration_s=predicted.duration_s + overhead_s,
            energy_wh=predicted.energy_wh + overhead_s * self.performance.hotel_w / 3600.0,
        )

    def start_task(self, task: Task, now_s: float) -> None:
        try:
            steps = self._planner.steps(task)
        except (D2cafError, ValueError) as exc:
            raise AdapterError(f"{self.name}: no CCL redirect for {task}: {exc}") from exc
        self._run = RedirectRun.new(task, steps, self._position())
        self._command_step(self._run, 0)
        self._send_due(now_s)

    def stop_task(self, now_s: float) -> None:
        self._run = None
        self._command = _Command("abort_immediately", self._abort_frame)
        self._send_due(now_s)

    def reattach(self, task: Task, now_s: float) -> bool:
        """Accept ``task`` for now: the first ``MDAT_STATE`` heard decides (see the module)."""
        try:
            steps = self._planner.steps(task)
        except (D2cafError, ValueError):
            return False
        self._command = None
        self._run = RedirectRun.new(task, steps, self._position())
        self._run.phase = "reattach"
        return True

    def poll(self, now_s: float) -> Poll:
        if self._run is not None and not self.busy:
            # the base class gave the task up (link lost, stalled): stop commanding it
            self._run = None
            if self._command is not None and self._command.step is not None:
                self._command = None
        status: VehicleStatus | None = None
        for received in self.transport.receive(now_s):
            state = self._read(received)
            if state is None:
                continue
            status = state.status
            self._last_state = state
            self._on_state(state)
        self._send_due(now_s)
        run = self._run
        if run is None:
            return Poll(status=status)
        details: dict[str, Any] = {"step": f"{run.step + 1}/{len(run.steps)}", "phase": run.phase}
        if self._last_state is not None:
            details["mission_mode"] = self._last_state.mode
            details["mission_leg"] = self._last_state.leg
        if self._command is not None:
            details["command"] = self._command.what
            details["attempts"] = self._command.attempts
        if run.failed is not None or run.finished:
            self._run = None
            if run.failed is not None:
                self._command = None
            return Poll(
                status=status,
                finished=run.finished,
                failed_reason=run.failed,
                fail_code=run.fail_code,
                details=details,
            )
        total_s = run.total_s
        pct = 100.0 * run.done_s / total_s if total_s > 0 else 0.0
        remaining_s = max(0.0, total_s - run.done_s) + self.step_overhead_s * (
            len(run.steps) - run.step - (0 if run.phase == "command" else 1)
        )
        return Poll(
            status=status,
            progress_pct=min(99.0, pct),
            remaining_s=remaining_s,
            details=details,
        )

    def release(self) -> None:
        self.transport.close()

    # -- commands ----------------------------------------------------------------------------------
    def _command_step(self, run: RedirectRun, step: int) -> None:
        run.step, run.leg, run.phase, run.hold_since_s = step, 0, "command", None
        frame = self._planner.frame(run, step, 0)
        self._command = _Command(f"redirect {step + 1}/{len(run.steps)}", frame, step=step)

    def _send_due(self, now_s: float) -> None:
        command = self._command
        if command is None or now_s < command.due_s:
            return
        if command.attempts >= self.max_attempts:
            self._command = None
            self.gave_up.append(command.what)
            run = self._run
            if command.step is not None and run is not None:
                run.failed = (
                    f"the vehicle did not confirm {command.what} after {command.attempts} sends"
                )
                run.fail_code = FailReason.UNREACHABLE
            return
        transport = self.transport
        if transport.next_send_s(now_s) > now_s or transport.in_blackout(now_s):
            return
        try:
            transport.send(command.frame, now_s)
        except TransportError:
            return  # the modem refused (busy, slot): try again at the next poll
        self.sent += 1
        command.attempts += 1
        command.last_sent_s = now_s
        backoff = self.resend_backoff ** (command.attempts - 1)
        command.due_s = now_s + min(self.resend_base_s * backoff, self.resend_max_s)

    # -- states ------------------------------------------------------------------------------------
    def _read(self, received: Received) -> VehicleState | None:
        if received.source is not None and received.source != self.vehicle_node:
            self.ignored["other_node"] += 1
            return None
        try:
            key, fields = self._ccl.decode_any(bytes(received.data))
        except (D2cafError, ValueError):
            self.ignored["undecodable"] += 1
            return None
        if not key.endswith(".MDAT_STATE"):
            self.ignored[key.rsplit(".", 1)[-1]] += 1
            return None
        if received.sent_s is not None:
            self._seen_one_way_s = max(self._seen_one_way_s, received.arrival_s - received.sent_s)
            time_s = received.sent_s
        else:
            time_s = received.arrival_s - self.one_way_delay_s
        return vehicle_state(fields, time_s, (self.datum_lat_deg, self.datum_lon_deg))

    def _near(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        return distance_m(a, b) <= self.match_tolerance_m

    def _on_state(self, state: VehicleState) -> None:
        command = self._command
        if command is not None and command.step is None:
            if state.mode == ABORTED:
                self._command = None  # the abort is confirmed
            return
        run = self._run
        if run is None or run.failed is not None or run.finished:
            return
        if state.mode == "fault":
            self._fail(run, "the vehicle reports a fault", FailReason.VEHICLE_FAULT)
            return
        if run.phase == "reattach":
            self._reattach_to(run, state)
            return
        step = run.steps[run.step]
        if run.phase == "command":
            if self._obeys(step, state):
                self._command = None
                run.phase = "fly"
            else:
                self._check_missed(state)
                self._progress_at_end_of_previous(run)
                return
        if state.mode == ABORTED:
            self._fail(run, "the vehicle left the mission (manual mode)", FailReason.VEHICLE_FAULT)
        elif not self._obeys(step, state):
            self._fail(
                run, "the vehicle flies to a goal that is not on the task", FailReason.VEHICLE_FAULT
            )
        elif run.phase == "hold" or (
            state.mode == COMPLETED and self._near(state.goal, step.legs[-1])
        ):
            self._at_end(run, state)
        else:
            run.leg = self._leg_index(step, state, run.leg)
            self._progress_in_leg(run, state)

    def _obeys(self, step: RedirectStep, state: VehicleState) -> bool:
        """Whether the state shows the vehicle on this redirect (flying it, or at its end)."""
        if state.mode == RUNNING:
            return any(self._near(state.goal, leg) for leg in step.legs)
        return state.mode == COMPLETED and self._near(state.goal, step.legs[-1])

    def _check_missed(self, state: VehicleState) -> None:
        command = self._command
        if command is None or command.last_sent_s is None or command.step is None:
            return
        one_way_s = max(self._seen_one_way_s, self.one_way_delay_s) + 1.0
        if (
            state.time_s >= command.last_sent_s + one_way_s
            and command.missed_attempt < command.attempts
        ):
            # The last copy had arrived when this state left, and the vehicle does not obey it:
            # it was lost, or taken for a repeat of an older redirect. A new number is safe
            # either way. The vehicle is heard, so the link is not gone: no need to back off
            # further than the base interval.
            command.missed_attempt = command.attempts
            command.generation += 1
            command.due_s = min(command.due_s, command.last_sent_s + self.resend_base_s)
            run = self._run
            if run is not None:
                command.frame = self._planner.frame(run, command.step, command.generation)

    def _leg_index(self, step: RedirectStep, state: VehicleState, current: int) -> int:
        if 0 <= state.leg < len(step.legs) and self._near(state.goal, step.legs[state.leg]):
            return state.leg
        for index in range(current, len(step.legs)):
            if self._near(state.goal, step.legs[index]):
                return index
        return current

    def _progress_in_leg(self, run: RedirectRun, state: VehicleState) -> None:
        step = run.steps[run.step]
        legs_s = run.leg_s[run.step]
        left_s = distance_m((state.east_m, state.north_m), step.legs[run.leg]) / step.speed_mps
        within_s = max(0.0, legs_s[run.leg] - left_s)
        done = run.step_start_s(run.step) + sum(legs_s[: run.leg]) + within_s
        run.done_s = max(run.done_s, done)

    def _progress_at_end_of_previous(self, run: RedirectRun) -> None:
        run.done_s = max(run.done_s, run.step_start_s(run.step))

    def _at_end(self, run: RedirectRun, state: VehicleState) -> None:
        step = run.steps[run.step]
        if run.hold_since_s is None:
            run.phase, run.hold_since_s = "hold", state.time_s
        held_s = min(step.hold_s, state.time_s - run.hold_since_s)
        run.done_s = max(
            run.done_s,
            run.step_start_s(run.step) + sum(run.leg_s[run.step]) + held_s,
        )
        if held_s < step.hold_s:
            return
        if run.step + 1 < len(run.steps):
            self._command_step(run, run.step + 1)
        else:
            run.finished = True

    def _reattach_to(self, run: RedirectRun, state: VehicleState) -> None:
        if state.mode not in (RUNNING, COMPLETED):
            self._fail(
                run,
                f"after a restart the vehicle is in {state.mode}, not on the task",
                FailReason.VEHICLE_FAULT,
            )
            return
        hint_s = run.total_s * self._progress.progress_pct / 100.0
        candidates: list[tuple[float, int, int]] = []
        for k, step in enumerate(run.steps):
            for i, leg in enumerate(step.legs):
                at_end = i == len(step.legs) - 1
                if self._near(state.goal, leg) and (state.mode == RUNNING or at_end):
                    at_s = run.step_start_s(k) + sum(run.leg_s[k][: i + 1])
                    candidates.append((abs(at_s - hint_s), k, i))
        if not candidates:
            self._fail(
                run,
                "after a restart the vehicle flies to a goal that is not on the task",
                FailReason.VEHICLE_FAULT,
            )
            return
        _, k, i = min(candidates)
        run.step, run.leg = k, i
        run.done_s = run.step_start_s(k) + sum(run.leg_s[k][:i])
        if state.mode == COMPLETED:
            run.phase = "fly"
            self._at_end(run, state)
        else:
            run.phase = "fly"
            self._progress_in_leg(run, state)

    def _fail(self, run: RedirectRun, reason: str, code: int) -> None:
        run.failed, run.fail_code = reason, code
        if self._command is not None and self._command.step is not None:
            self._command = None

    def _position(self) -> tuple[float, float]:
        if self._status is not None:
            return (self._status.east_m, self._status.north_m)
        return self.home
