"""The MAVLink 2 VehicleAdapter class: the hooks, the vehicle's frames, its status and progress.

See :mod:`d2caf_adapters.mavlink` for what the adapter does; the mission protocol is in
:mod:`~d2caf_adapters.mavlink.transfer`, the commands in :mod:`~d2caf_adapters.mavlink.commands`,
what the vehicle says of itself in :mod:`~d2caf_adapters.mavlink.telemetry`.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable
from typing import Any, ClassVar

from pymavlink.dialects.v20 import common as mavlink

from d2caf.adapter import Poll, Prediction, VehicleAdapter
from d2caf.errors import AdapterError, UsageError
from d2caf.plans import PerformanceModel, PlanParams, plan_task, predict_plan
from d2caf.tasks import FailReason, Task
from d2caf_adapters.links import Address, ByteLink
from d2caf_adapters.mavlink.commands import CommandQueue, PendingCommand, enum_name
from d2caf_adapters.mavlink.connection import VehicleConnection
from d2caf_adapters.mavlink.mission import home_is_item_0, mission_items
from d2caf_adapters.mavlink.modes import FlightModes
from d2caf_adapters.mavlink.run import MissionRun, Phase, Transfer, new_run, progress_of
from d2caf_adapters.mavlink.telemetry import VehicleTelemetry
from d2caf_adapters.mavlink.transfer import MissionTransfer

__all__ = ["MavlinkAdapter"]

M: Any = mavlink

_Handler = Callable[["MavlinkAdapter", Any, float, MissionRun], None]
_AnyRunHandler = Callable[["MavlinkAdapter", Any, float, "MissionRun | None"], None]
# frames from the vehicle that answer this ground station: ignored when meant for another one
_ADDRESSED = frozenset(
    {"MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_COUNT", "MISSION_ITEM_INT", "COMMAND_ACK"}
)
POSITION_INTERVAL = "position interval"
"""The label of the adapter's MAV_CMD_SET_MESSAGE_INTERVAL for GLOBAL_POSITION_INT."""


class MavlinkAdapter(VehicleAdapter):
    """A MAVLink 2 vehicle (ArduSub/ArduRover/PX4) over a :class:`ByteLink`."""

    def __init__(
        self,
        link: ByteLink,
        *,
        vehicle_id: int,
        name: str = "vehicle",
        datum_lat_deg: float,
        datum_lon_deg: float,
        target_system: int = 1,
        target_component: int = 1,
        gcs_system: int = 255,
        gcs_component: int = 190,
        performance: PerformanceModel | None = None,
        plan: PlanParams | None = None,
        capabilities: Iterable[str] = ("reacquire", "identify"),
        battery_wh: float | None = None,
        heartbeat_timeout_s: float = 5.0,
        position_timeout_s: float | None = None,
        position_interval_s: float = 1.0,
        upload_timeout_s: float = 1.5,
        upload_retries: int = 5,
        low_battery_pct: float = 20.0,
        gcs_heartbeat_period_s: float = 1.0,
        signing_key: bytes | None = None,
        signing_link_id: int = 0,
        stall_timeout_s: float = 600.0,
        first_item_is_home: bool | None = None,
    ) -> None:
        if first_item_is_home is not None and not isinstance(first_item_is_home, bool):
            raise UsageError(
                f"first_item_is_home: expected True, False or None, got {first_item_is_home!r}"
            )
        position_timeout = (
            2.0 * heartbeat_timeout_s if position_timeout_s is None else position_timeout_s
        )
        if not 0.0 < position_interval_s < position_timeout:
            raise UsageError(
                f"position_interval_s: expected above 0 and below position_timeout_s "
                f"({position_timeout:g} s), got {position_interval_s!r}"
            )
        self.position_interval_s = position_interval_s
        """How often the adapter asks the vehicle for GLOBAL_POSITION_INT (seconds)."""
        # the link timeout is the heartbeat's, kept here: the base class's would watch positions
        super().__init__(vehicle_id=vehicle_id, name=name, stall_timeout_s=stall_timeout_s)
        self.link = link
        self.datum = (float(datum_lat_deg), float(datum_lon_deg))
        self.target = (target_system, target_component)
        self.gcs = (gcs_system, gcs_component)
        self.performance = performance or PerformanceModel()
        self.plan_params = plan or PlanParams()
        self.task_types = frozenset(capabilities)
        self.battery_wh = battery_wh
        self.upload_timeout_s = upload_timeout_s
        self.upload_retries = upload_retries
        self.low_battery_pct = low_battery_pct
        self.first_item_is_home = first_item_is_home
        """Item 0 of a mission is the vehicle's home (None: from its HEARTBEAT's autopilot)."""
        self.connection = VehicleConnection(
            link,
            target=self.target,
            gcs=self.gcs,
            signing_key=signing_key,
            signing_link_id=signing_link_id,
            gcs_heartbeat_period_s=gcs_heartbeat_period_s,
        )
        self._commands = CommandQueue(
            self.connection, timeout_s=upload_timeout_s, retries=upload_retries
        )
        self._missions = MissionTransfer(
            self.connection, timeout_s=upload_timeout_s, retries=upload_retries
        )
        self.telemetry = VehicleTelemetry(
            self.datum,
            heartbeat_timeout_s=heartbeat_timeout_s,
            position_timeout_s=position_timeout,
        )
        """What the vehicle last said of itself (heartbeat, position, energy)."""
        self._run: MissionRun | None = None

    @property
    def heartbeat_timeout_s(self) -> float:
        """The link timeout: no HEARTBEAT for this long and the vehicle is lost."""
        return self.telemetry.heartbeat_timeout_s

    @property
    def position_timeout_s(self) -> float:
        """No GLOBAL_POSITION_INT for this long: the vehicle's position is unknown."""
        return self.telemetry.position_timeout_s

    @property
    def refused_frames(self) -> int:
        """Frames dropped as malformed or (with signing) unsigned or badly signed."""
        return self.connection.refused_frames

    @property
    def foreign_datagrams(self) -> int:
        """Datagrams ignored for coming from another address than the vehicle's (UDP)."""
        return self.connection.foreign_datagrams

    @property
    def vehicle_address(self) -> Address | None:
        """The vehicle's pinned UDP address (None: not heard yet, or not a datagram link)."""
        return self.connection.vehicle_address

    def reacquire_vehicle(self) -> None:
        """Forget the vehicle's address now: its next valid HEARTBEAT, from wherever it comes,
        pins it again. (Done on its own when no heartbeat came for ``heartbeat_timeout_s``.)"""
        self.connection.release_vehicle()

    @property
    def last_command_result(self) -> dict[str, int]:
        """The last MAV_RESULT the vehicle gave, by command label (``"arm"``, ...)."""
        return self._commands.last_result

    # -- hooks ------------------------------------------------------------------------------------
    def capabilities(self, now_s: float) -> frozenset[str]:
        energy = self.telemetry.energy_pct
        if energy is not None and energy < self.low_battery_pct:
            return frozenset()
        return self.task_types

    def predict(self, task: Task, now_s: float) -> Prediction:
        if task.task_type not in self.capabilities(now_s):
            return Prediction(False, reason=f"{self.name} cannot do {task.task_type} tasks now")
        start = self.telemetry.xy
        if start is None or not self.telemetry.has_position(now_s):
            return Prediction(False, reason=self.telemetry.no_position(now_s))
        try:
            plan = plan_task(task, self.plan_params)
        except UsageError as exc:
            return Prediction(False, reason=str(exc))
        energy_left = None
        if self.battery_wh is not None and self.telemetry.energy_pct is not None:
            energy_left = self.battery_wh * self.telemetry.energy_pct / 100.0
        return predict_plan(start, plan, self.performance, energy_left_wh=energy_left)

    def start_task(self, task: Task, now_s: float) -> None:
        run = self._new_run(task, Phase.UPLOAD, now_s)
        self._commands.drop_run_commands()
        self._run = run
        self._build_items(run)
        self._missions.send_count(run)  # without a heartbeat yet: sent once one has come

    def stop_task(self, now_s: float) -> None:
        self._run = None
        self._commands.drop_run_commands()
        self._commands.add(
            PendingCommand(M.MAV_CMD_DO_SET_MODE, "hold", mode="hold", for_run=False)
        )
        self._commands.pump(now_s, self.telemetry.modes)

    def reattach(self, task: Task, now_s: float) -> bool:
        """Trust the vehicle for now and download its mission; :meth:`poll` fails the task if
        the mission is not the task's."""
        run = self._new_run(task, Phase.VERIFY, now_s)
        run.reattached = True
        self._commands.drop_run_commands()
        self._run = run
        self._build_items(run)
        self._missions.request_list(run)
        return True

    def poll(self, now_s: float) -> Poll:
        messages = self.connection.receive(now_s)
        for msg in messages:
            self._handle(msg, now_s)
        self._timers(now_s)
        status = self.telemetry.status(now_s, self.low_battery_pct) if messages else None
        run = self._run
        details = self._details(now_s)
        if run is None:
            return Poll(status=status, details=details)
        if run.failure is None and (lost := self.telemetry.lost(run.started_s, now_s)) is not None:
            run.fail(*lost)
        if run.failure is not None:
            self._run = None
            # the failed run's arm/auto/start must not go on: the vehicle would fly it anyway
            self._commands.drop_run_commands()
            reason, code = run.failure
            if run.failure_is_ours and self.telemetry.in_auto():
                reason += self._hold_after_failure(now_s)
            return Poll(status=status, failed_reason=reason, fail_code=code, details=details)
        if run.finished:
            self._run = None
            return Poll(status=status, finished=True, progress_pct=100.0, remaining_s=0.0)
        if run.phase in (Phase.RUNNING, Phase.VERIFY) and run.mission_current_seen:
            pct, remaining = progress_of(run, self.telemetry.xy, now_s)
            return Poll(status=status, progress_pct=pct, remaining_s=remaining, details=details)
        return Poll(status=status, details=details)

    def release(self) -> None:
        with contextlib.suppress(AdapterError):  # best effort: the adapter is gone either way
            self.link.close()

    # -- runs -------------------------------------------------------------------------------------
    def _new_run(self, task: Task, phase: Phase, now_s: float) -> MissionRun:
        try:
            plan = plan_task(task, self.plan_params)
        except UsageError as exc:
            raise AdapterError(f"{self.name}: {exc}") from exc
        if not plan:
            raise AdapterError(f"{self.name}: task {task.id} has no waypoints")
        speed = self.performance.cruise_speed_mps
        run = new_run(task, plan, self.telemetry.xy, speed, phase, now_s)
        run.transfer = Transfer(now_s)  # the upload or the download starts now
        return run

    def _build_items(self, run: MissionRun) -> bool:
        """Build the run's mission once the home rule is known; True if built by this call."""
        if run.ready:
            return False
        home = home_is_item_0(self.first_item_is_home, self.telemetry.heartbeat)
        if home is None:
            return False
        placeholder = None
        if home:
            # ArduPilot never executes item 0 and reads its own home back there (AP_Mission
            # read_cmd_from_storage): the placeholder only fills the slot. Where the vehicle is
            # (or the first waypoint) is a sane home should an autopilot take it for one.
            if self.telemetry.position is not None:
                placeholder = self.telemetry.position[:3]
            else:
                first = run.plan[0]
                placeholder = (first.east_m, first.north_m, first.depth_m)
        run.items = mission_items(
            run.plan, self.datum, self.performance.cruise_speed_mps, home=placeholder
        )
        run.home = home
        return True

    # -- frames from the vehicle ------------------------------------------------------------------
    def _handle(self, msg: Any, now_s: float) -> None:
        kind = msg.get_type()
        run = self._run
        telemetry = self._TELEMETRY.get(kind)
        if telemetry is not None:
            telemetry(self, msg, now_s, run)
        elif run is None:
            if kind == "COMMAND_ACK" and self.connection.addressed_to_us(msg):
                self._commands.on_ack(msg, now_s, None, self.telemetry.modes)
        elif run.ready:  # else no mission is built yet: nothing of the vehicle's can be ours
            handler = self._MISSION.get(kind)
            if handler is not None and (
                kind not in _ADDRESSED or self.connection.addressed_to_us(msg)
            ):
                handler(self, msg, now_s, run)

    def _on_position(self, msg: Any, now_s: float, run: MissionRun | None) -> None:
        previous_s = self.telemetry.position_s
        self.telemetry.on_position(msg, now_s)
        if previous_s is not None and now_s - previous_s <= 1.5 * self.position_interval_s:
            # its ACK overdue (resent once), but positions at the rate asked: the request took
            self._commands.confirm(lambda c: c.label == POSITION_INTERVAL and c.attempts > 0, run)

    def _on_battery(self, msg: Any, now_s: float, run: MissionRun | None) -> None:
        if not self.telemetry.on_battery(msg):
            return  # the vehicle does not know
        energy = self.telemetry.energy_pct
        if run is not None and energy is not None and energy < self.low_battery_pct:
            run.fail(
                f"low battery: {energy:.0f}% (below {self.low_battery_pct:.0f}%)",
                FailReason.LOW_ENERGY,
            )

    def _on_heartbeat(self, msg: Any, now_s: float, run: MissionRun | None) -> None:
        appeared = not self.telemetry.alive(now_s)  # first heard, or back after the link timeout
        modes = self.telemetry.on_heartbeat(msg, now_s)
        if appeared:
            self._ask_position_interval(now_s)
        if run is not None and self._build_items(run):  # it waited for this heartbeat
            if run.phase is Phase.UPLOAD:
                self._missions.send_count(run)
            elif run.phase is Phase.VERIFY:
                self._missions.request_list(run)
            if run.transfer is not None:
                run.transfer.sent_s, run.transfer.retries = now_s, 0
        if modes is None:
            return
        armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        # an ACK may be lost where the command was not: the heartbeat shows it done
        self._commands.confirm(
            lambda c: (
                (c.command == M.MAV_CMD_COMPONENT_ARM_DISARM and armed)
                or (c.mode == "auto" and msg.custom_mode == modes.auto)
                or (c.mode == "hold" and msg.custom_mode == modes.hold)
            ),
            run,
        )
        if run is not None:
            self._judge_mode(run, msg.custom_mode, armed, modes)

    def _judge_mode(
        self, run: MissionRun, custom_mode: int, armed: bool, modes: FlightModes
    ) -> None:
        """Fail the run when the vehicle has left auto mode or been disarmed under it."""
        # before MISSION_START is acknowledged the vehicle is not in auto yet; links keep order,
        # so every heartbeat read after that ACK says the mode the vehicle is in now
        if run.phase in (Phase.UPLOAD, Phase.COMMANDS):
            return
        if run.finished or run.reached_s.get(run.last_seq) is not None:
            return  # some autopilots switch to hold when the mission ends
        if run.mission_state == M.MISSION_STATE_COMPLETE:
            return
        if custom_mode == modes.auto and armed:
            run.seen_auto = True
            return
        if run.reattached and not run.seen_auto and not run.mission_current_seen:
            return  # judge once the mission state is known (it may have ended meanwhile)
        what = (
            f"left auto mode (now {modes.name(custom_mode)})"
            if custom_mode != modes.auto
            else "was disarmed"
        )
        run.fail(f"the vehicle {what}", FailReason.VEHICLE_FAULT)

    def _on_mission_current(self, msg: Any, now_s: float, run: MissionRun) -> None:
        if run.phase is Phase.UPLOAD:
            return  # the old mission's
        total = getattr(msg, "total", 0)
        state = getattr(msg, "mission_state", 0)
        if state == M.MISSION_STATE_ACTIVE and not self._commands.waiting(
            lambda c: c.command == M.MAV_CMD_COMPONENT_ARM_DISARM or c.mode == "auto"
        ):
            self._commands.confirm(lambda c: c.command == M.MAV_CMD_MISSION_START, run)
        run.mission_current_seen = True
        if state:
            run.mission_state = state
        if (total and not run.total_matches(total)) or state == M.MISSION_STATE_NO_MISSION:
            run.preempt(f"the vehicle's mission now has {total} items, not our {run.vehicle_total}")
            return
        if msg.seq < run.max_seq:
            run.preempt(f"the vehicle's mission restarted (item {msg.seq} after {run.max_seq})")
            return
        run.current_seq = run.max_seq = msg.seq
        if state == M.MISSION_STATE_COMPLETE and msg.seq == run.last_seq:
            run.finished = True
        if msg.seq > run.first_waypoint_seq and self.telemetry.in_auto(armed=True):
            self._mission_started(run)  # past a waypoint of ours: the mission is flown

    def _on_item_reached(self, msg: Any, now_s: float, run: MissionRun) -> None:
        if msg.seq >= run.first_waypoint_seq:
            self._mission_started(run)  # a waypoint of ours reached: the mission is flown
        run.reached_s.setdefault(msg.seq, now_s)
        run.max_seq = max(run.max_seq, msg.seq)
        run.current_seq = max(run.current_seq, msg.seq)
        if msg.seq == run.last_seq and run.mission_state == 0 and run.hold_s[-1] <= 0:
            run.finished = True  # no mission state from this vehicle: reached is done

    def _on_mission_ack(self, msg: Any, now_s: float, run: MissionRun) -> None:
        if not self._missions.on_ack(msg, now_s, run):
            return
        self._commands.add(
            PendingCommand(M.MAV_CMD_COMPONENT_ARM_DISARM, "arm", params=(1.0,)),
            PendingCommand(M.MAV_CMD_DO_SET_MODE, "set auto mode", mode="auto"),
            PendingCommand(M.MAV_CMD_MISSION_START, "mission start", params=(0.0, 0.0)),
        )
        self._commands.pump(now_s, self.telemetry.modes)

    def _on_mission_request(self, msg: Any, now_s: float, run: MissionRun) -> None:
        self._missions.on_request(msg, now_s, run)

    def _on_mission_count(self, msg: Any, now_s: float, run: MissionRun) -> None:
        self._missions.on_count(msg, now_s, run)

    def _on_mission_item(self, msg: Any, now_s: float, run: MissionRun) -> None:
        self._missions.on_item(msg, now_s, run)

    def _on_command_ack(self, msg: Any, now_s: float, run: MissionRun) -> None:
        self._commands.on_ack(msg, now_s, run, self.telemetry.modes)

    _TELEMETRY: ClassVar[dict[str, _AnyRunHandler]] = {
        "HEARTBEAT": _on_heartbeat,
        "GLOBAL_POSITION_INT": _on_position,
        "BATTERY_STATUS": _on_battery,
        "SYS_STATUS": _on_battery,
    }
    _MISSION: ClassVar[dict[str, _Handler]] = {
        "MISSION_CURRENT": _on_mission_current,
        "MISSION_ITEM_REACHED": _on_item_reached,
        "MISSION_ACK": _on_mission_ack,
        "MISSION_REQUEST_INT": _on_mission_request,
        "MISSION_REQUEST": _on_mission_request,
        "MISSION_COUNT": _on_mission_count,
        "MISSION_ITEM_INT": _on_mission_item,
        "COMMAND_ACK": _on_command_ack,
    }

    # -- the vehicle's own evidence ------------------------------------------------------------
    def _mission_started(self, run: MissionRun) -> None:
        """The vehicle shows the mission under way: a MISSION_START waiting for its ACK is done."""
        if self._commands.confirm(lambda c: c.command == M.MAV_CMD_MISSION_START, run):
            run.unacknowledged.append("mission start")

    def _unanswered(self, command: PendingCommand, run: MissionRun | None, now_s: float) -> None:
        """``command`` got no answer after every retry: decide from the vehicle's evidence."""
        if not command.for_run or run is None:
            return
        if command.command == M.MAV_CMD_MISSION_START:
            # MAVLink's AUTO (ArduPilot) and AUTO_MISSION (PX4) fly the mission: in that mode,
            # armed, with our mission current and not reported "not started", it runs
            state = run.mission_state
            if (
                self.telemetry.in_auto(armed=True)
                and run.mission_current_seen
                and state in (0, M.MISSION_STATE_ACTIVE)
            ):
                self._commands.done_without_ack(command, run)
                run.unacknowledged.append(command.label)
                return
            seen = enum_name("MISSION_STATE", state) if state else "nothing"
            why = (
                f"the vehicle did not start the mission: no COMMAND_ACK for mission start"
                f" after {command.attempts} tries, and its MISSION_CURRENT says {seen}"
            )
        else:
            why = f"no COMMAND_ACK from the vehicle for {command.label} after {command.attempts} tries"
        # a vehicle whose heartbeats come is there: it did not do what it was told
        code = FailReason.VEHICLE_FAULT if self.telemetry.alive(now_s) else FailReason.UNREACHABLE
        run.fail(why, code)
        self._commands.drop_run_commands()

    def _ask_position_interval(self, now_s: float) -> None:
        """Ask for GLOBAL_POSITION_INT every ``position_interval_s`` (MAVLink common set:
        MAV_CMD_SET_MESSAGE_INTERVAL, param1 the message id, param2 the interval in
        microseconds): autopilots stream it at rates of their own configuration, slower or not
        at all on a link they were not set up for. Resent until acknowledged (or the positions
        come at that rate); a refusal is kept in ``last_command_result``, the vehicle's own
        rate is then all there is."""
        if self._commands.waiting(lambda c: c.label == POSITION_INTERVAL):
            return
        interval_us = round(self.position_interval_s * 1e6)
        params = (float(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT), float(interval_us))
        self._commands.add(
            PendingCommand(
                M.MAV_CMD_SET_MESSAGE_INTERVAL, POSITION_INTERVAL, params=params, for_run=False
            )
        )
        self._commands.pump(now_s, self.telemetry.modes)

    def _hold_after_failure(self, now_s: float) -> str:
        """Put a vehicle left in auto on a failed task in its hold mode; say so (the reason's
        tail)."""
        modes = self.telemetry.modes
        assert modes is not None  # in auto: the heartbeat gave the modes
        if not self._commands.waiting(lambda c: c.mode == "hold"):
            self._commands.add(
                PendingCommand(M.MAV_CMD_DO_SET_MODE, "hold", mode="hold", for_run=False)
            )
            self._commands.pump(now_s, modes)
        return f"; the vehicle is told to hold ({modes.hold_name})"

    # -- time -------------------------------------------------------------------------------------
    def _timers(self, now_s: float) -> None:
        if self.connection.vehicle_address is not None and not self.telemetry.alive(now_s):
            self.connection.release_vehicle()  # silent past the link timeout: it may have moved
        self.connection.send_gcs_heartbeat(now_s)
        run = self._run
        if run is not None:
            self._missions.tick(run, now_s)
        modes = self.telemetry.modes
        given_up = self._commands.tick(now_s, run, modes)
        if given_up is not None:
            self._unanswered(given_up, run, now_s)
            self._commands.pump(now_s, modes)
        if (
            run is not None
            and not run.finished
            and run.mission_state == 0
            and (reached := run.reached_s.get(run.last_seq)) is not None
            and now_s - reached >= run.hold_s[-1]
        ):
            run.finished = True  # no mission state from this vehicle: the last hold is over

    def _details(self, now_s: float) -> dict[str, Any]:
        out: dict[str, Any] = {"refused_frames": self.refused_frames}
        address = self.connection.vehicle_address
        if address is not None:
            out["vehicle_address"] = f"{address[0]}:{address[1]}"
        if self.connection.foreign_datagrams:
            out["foreign_datagrams"] = self.connection.foreign_datagrams
        if not self.telemetry.has_position(now_s):
            out["position"] = self.telemetry.no_position(now_s)
        mode = self.telemetry.mode_name()
        if mode is not None:
            out["mode"] = mode
        run = self._run
        if run is not None:
            out["phase"] = run.phase.value
            out["mission_seq"] = run.current_seq
            if run.unacknowledged:
                out["unacknowledged"] = list(run.unacknowledged)
        return out
