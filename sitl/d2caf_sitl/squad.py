"""A whole squad in the simulator: real d2caf instances, real adapters, stubs, channel, MCM world.

:class:`SquadSimulation` runs a :class:`~d2caf_sitl.scenario.Scenario` in four rooms:

- **build** (:mod:`d2caf_sitl.squad_build`): the acoustic channel
  (:class:`~d2caf_sitl.channel.AcousticChannel`) behind a :class:`~d2caf.transport.MediumHub`,
  one real :class:`~d2caf.app.Application` per vehicle that runs d2caf onboard and per gateway,
  and per vehicle its stub speaking its real protocol (MAVLink, CAN, CCL) to a real adapter;
- **faults** (:mod:`d2caf_sitl.squad_faults`): the fault plan (``faults=``, by default the
  scenario's ``faults``): instances killed as SIGKILL would and restarted from their stores,
  command links cut, and the medium's faults in a :class:`~d2caf_sitl.faults.FaultyMedium`;
- **run** (here): the stubs' physics, the instances' steps, and the MCM world: the survey sonar
  turns the survey vehicle's true track into contacts, which the survey vehicle's instance
  creates as ``reacquire`` tasks; a finished reacquire is classified by the reacquisition sensor
  at the vehicle's true position, and a mine-like one creates ``identify`` on the instance that
  did it. The mission is complete when every task created is done or cancelled;
- **report** (:mod:`d2caf_sitl.squad_report`, in the one format of :mod:`d2caf_sitl.report`).

Everything runs on the kernel's virtual clock (:class:`~d2caf_sitl.kernel.Simulation`) with one
random stream per component: a scenario and a seed give the same event log every time.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from d2caf.adapter import TaskPhase
from d2caf.app import Application
from d2caf.tasks import Task, TaskArea, TaskId, TaskState
from d2caf.transport import Medium, MediumHub
from d2caf.world import Store
from d2caf_sitl.channel import AcousticChannel
from d2caf_sitl.clearance import neutralize_follow_up, record_children, start_clearance
from d2caf_sitl.faults import Fault, FaultyMedium
from d2caf_sitl.kernel import Simulation, derive_seed
from d2caf_sitl.mcm_world import Contact, McmWorld, TrackSegment
from d2caf_sitl.report import most_advanced
from d2caf_sitl.scenario import Scenario
from d2caf_sitl.scenario_bounds import contact_parameter
from d2caf_sitl.squad_build import (
    DATUM,
    SimNode,
    SquadBuilder,
    SquadOptions,
    instance_agents,
    instance_document,
)
from d2caf_sitl.squad_faults import SimFaults
from d2caf_sitl.waterspace_watch import bodies, watch_for

__all__ = [
    "DATUM",
    "SquadOptions",
    "SquadRun",
    "SquadSimulation",
    "instance_agents",
    "instance_document",
]


@dataclass
class _TaskRecord:
    task_id: TaskId
    task_type: str
    contact: Contact | None
    created_s: float
    done_s: float | None = None


@dataclass
class SquadRun:
    """What a run produced (the report is made of it)."""

    sim_time_s: float
    wall_time_s: float
    mission_complete_s: float | None
    log_digest: str
    tasks: dict[str, _TaskRecord] = field(default_factory=dict)


class SquadSimulation:
    """A scenario's squad on the simulator; :meth:`run` it, then read the results."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        seed: int | None = None,
        options: SquadOptions | None = None,
        faults: Sequence[Fault] | None = None,
    ) -> None:
        """``faults``: the fault plan (default: the scenario's ``faults``); faults of the medium
        wrap the acoustic channel in a :class:`~d2caf_sitl.faults.FaultyMedium`, the others
        (restart, kill, cut) are put on the kernel by :meth:`start`."""
        self.scenario = scenario
        self.seed = scenario.seed if seed is None else seed
        self.options = options = options or SquadOptions()
        self.sim = Simulation(self.seed)
        self.channel = AcousticChannel(scenario.channel, seed=derive_seed(self.seed, "channel"))
        self.faults: tuple[Fault, ...] = tuple(scenario.faults if faults is None else faults)
        medium_faults = [m for m in (f.medium_fault() for f in self.faults) if m is not None]
        self.fault_medium: FaultyMedium | None = (
            FaultyMedium(self.channel, medium_faults, seed=derive_seed(self.seed, "medium-faults"))
            if medium_faults
            else None
        )
        self.medium: Medium = self.fault_medium or self.channel
        self.fault_control = SimFaults(self, self.faults)
        self.lost_with_instance: set[str] = self.fault_control.lost_with_instance
        """Tasks that died with their creator before any other instance heard of them."""
        self.dead: set[str] = self.fault_control.dead
        """Instances killed and not (yet) restarted."""
        self.hub = MediumHub(self.medium, frame_bytes=self.channel.modem.frame_bytes)
        self.world: McmWorld = scenario.build_world(self.sim.rng("world"))
        self.sonar = scenario.make_sonar()
        self.sensor = scenario.make_reacquisition_sensor()
        self.contacts: list[Contact] = []
        self.tasks: dict[str, _TaskRecord] = {}
        self.mission_complete_s: float | None = None
        self._last_track: dict[str, tuple[float, float, float]] = {}
        self._phases: dict[str, tuple[TaskId | None, TaskPhase]] = {}
        self._modes: dict[str, str] = {}
        self._started = False
        self._last_apps_s: float | None = None
        self.duplicate_effort_s = 0.0
        self.busy_s = 0.0
        self.tasks_completed_by: dict[str, int] = {}
        self.clearances: list[TaskId] = []
        """The clearance tasks of a ``mission: clearance`` (d2caf_sitl.clearance)."""
        self.builder = SquadBuilder(
            scenario,
            options,
            self.sim,
            self.channel,
            self.hub,
            frame_bytes=self.channel.modem.frame_bytes,
            dwell_s=self.sensor.dwell_s,
        )
        self.stores: dict[str, Store] = self.builder.stores
        """Each instance's world store, by instance name (it outlives a killed instance)."""
        self.nodes: dict[str, SimNode]
        self.apps: dict[str, Application]
        self.nodes, self.apps = self.builder.build()
        self.waterspace_watch = watch_for(scenario)
        """The waterspace measures, for a scenario with a ``waterspace`` section."""

    # -- faults (see d2caf_sitl.squad_faults) ---------------------------------------------------
    def kill(self, name: str) -> None:
        """Kill instance ``name`` as SIGKILL would (:meth:`SimFaults.kill`)."""
        self.fault_control.kill(name)

    def restart(self, name: str) -> Application:
        """Start killed instance ``name`` again from its store (:meth:`SimFaults.restart`)."""
        return self.fault_control.restart(name)

    def cut_command_link(self, vehicle: str, cut: bool = True) -> None:
        """Cut (or mend) a MAVLink or CAN vehicle's command link
        (:meth:`SimFaults.cut_command_link`)."""
        self.fault_control.cut_command_link(vehicle, cut)

    def forget_phase(self, vehicle: str) -> None:
        """Forget the task phase last seen of ``vehicle`` (its adapter is gone)."""
        self._phases.pop(vehicle, None)

    # -- running --------------------------------------------------------------------------------
    def start(self) -> None:
        """Put the squad's periodic work on the kernel (``run`` does it; a caller that drives
        ``sim.run`` itself, e.g. the topside server, calls this once first)."""
        if self._started:
            return
        self._started = True
        sim, options = self.sim, self.options
        for name, node in self.nodes.items():
            self._place(node)
            sim.every(options.physics_period_s, self._physics(node), label=f"physics:{name}")
        sim.every(options.app_period_s, self._step_apps, label="apps")
        sim.every(options.sensor_period_s, self._sense, label="sonar")
        sim.every(options.position_log_period_s, self._log_positions, label="positions")
        sim.schedule(0.0, self._start_mission, label="mission")
        self.fault_control.schedule()

    def _place(self, node: SimNode) -> None:
        """Where the vehicle's modem is: the channel's ranges and delays follow the vehicle."""
        # a CCL node places itself, on the channel itself only (not through a fault wrapper)
        places_itself = node.config.detached and self.medium is self.channel
        if node.vehicle is not None and not places_itself:
            s = node.vehicle.state
            self.channel.set_position(node.config.node_id, s.east_m, s.north_m, s.depth_m)

    def _physics(self, node: SimNode) -> Callable[[], None]:
        def step() -> None:
            node.step(self.sim.now_s)
            self._place(node)

        return step

    def _start_mission(self) -> None:
        """The operator's survey tasks, injected on the (first) gateway: the area cut into one
        strip per survey vehicle (east to west), so that each surveyor can take one."""
        area = self.scenario.area
        strips = max(1, sum(1 for v in self.scenario.vehicles if "survey" in v.capabilities))
        width = area.width_m / strips
        app = next(
            (self.apps[v.name] for v in self.scenario.vehicles if v.role == "gateway"),
            next(iter(self.apps.values())),
        )
        if self.scenario.mission == "clearance":  # one task; the squad decomposes it
            clearance = start_clearance(self, app, self.builder.lane_spacing_m)
            self.clearances.append(clearance.id)
            self._record_task(clearance, None)
            return
        for strip in range(strips):
            task = app.inject_task(
                "survey",
                area.east_min_m + width * (strip + 0.5),
                (area.north_min_m + area.north_max_m) / 2.0,
                now_s=self.sim.now_s,
                area=TaskArea(width, area.height_m),
                parameter=round(self.builder.lane_spacing_m),
            )
            self._record_task(task, None)

    def _record_task(self, task: Task, contact: Contact | None) -> None:
        self.tasks[str(task.id)] = _TaskRecord(task.id, task.task_type, contact, self.sim.now_s)
        self.sim.log(
            "task_created",
            task=str(task.id),
            type=task.task_type,
            contact=None if contact is None else contact.id,
        )

    def _step_apps(self) -> None:
        now_s = self.sim.now_s
        for name, app in self.apps.items():
            report = app.step(now_s)
            for error in report.errors:
                self.sim.log("error", node=name, error=error)
        record_children(self, self.clearances)
        self._count_effort(now_s)
        if self.waterspace_watch is not None:
            self.waterspace_watch.sample(now_s, bodies(self.nodes.values()), self.apps)
        self._watch_agents(now_s)
        self._check_complete(now_s)

    def _count_effort(self, now_s: float) -> None:
        """Vehicle time spent working, and the part of it spent on a task another works too."""
        dt_s = 0.0 if self._last_apps_s is None else now_s - self._last_apps_s
        self._last_apps_s = now_s
        working: dict[TaskId, int] = {}
        for node in self.nodes.values():
            adapter = node.adapter
            if adapter is not None and adapter.busy and adapter.progress.task_id is not None:
                task_id = adapter.progress.task_id
                working[task_id] = working.get(task_id, 0) + 1
        for count in working.values():
            self.busy_s += count * dt_s
            self.duplicate_effort_s += (count - 1) * dt_s

    def _watch_agents(self, now_s: float) -> None:
        for app in self.apps.values():
            for name, allocation in app.allocations.items():
                mode = "solo" if getattr(allocation.allocator, "solo_mode", False) else "squad"
                if self._modes.get(name, "squad") != mode:
                    self._modes[name] = mode
                    self.sim.log("allocation_mode", vehicle=name, mode=mode)
        for name, node in self.nodes.items():
            adapter = node.adapter
            if adapter is None:
                continue
            progress = adapter.progress
            key = (progress.task_id, progress.phase)
            previous = self._phases.get(name)
            if previous == key:
                continue
            self._phases[name] = key
            if previous is not None and previous[1] is TaskPhase.RUNNING:
                self._missed_done(node, previous[0], progress.task_id, now_s)
            self.sim.log(
                "vehicle_task",
                vehicle=name,
                task=None if progress.task_id is None else str(progress.task_id),
                phase=str(progress.phase),
                reason=progress.reason,
            )
            if progress.phase is TaskPhase.DONE and progress.task_id is not None:
                self.tasks_completed_by[name] = self.tasks_completed_by.get(name, 0) + 1
                self._finished(node, progress.task_id, now_s)

    def _missed_done(
        self, node: SimNode, was: TaskId | None, now: TaskId | None, now_s: float
    ) -> None:
        """A task finished and the next one started within one step: the watch saw it running,
        then the next; the instance knows it was done by this vehicle."""
        if was is None or was == now or node.app is None or node.app.tasks is None:
            return
        task = node.app.tasks.get(was)
        if task is None or task.state is not TaskState.DONE or task.vehicle != node.config.node_id:
            return
        name = node.config.name
        self.sim.log("vehicle_task", vehicle=name, task=str(was), phase="done", reason="")
        self.tasks_completed_by[name] = self.tasks_completed_by.get(name, 0) + 1
        self._finished(node, was, now_s)

    def _finished(self, node: SimNode, task_id: TaskId, now_s: float) -> None:
        record = self.tasks.get(str(task_id))
        if record is None or record.done_s is not None:
            return
        record.done_s = now_s
        if node.app is not None:
            neutralize_follow_up(self, node.app, record)
        if record.task_type != "reacquire" or record.contact is None or node.app is None:
            return
        vehicle = node.vehicle
        assert vehicle is not None
        position = (vehicle.state.east_m, vehicle.state.north_m)
        verdict = self.sensor.inspect(self.world, record.contact, position, self.sim.rng("sensor"))
        self.sim.log(
            "classified",
            vehicle=node.config.name,
            contact=record.contact.id,
            mine_like=verdict.mine_like,
            correct=verdict.correct,
            in_range=verdict.in_range,
        )
        if verdict.mine_like:
            task = node.app.inject_task(
                "identify",
                record.contact.east_m,
                record.contact.north_m,
                now_s=now_s,
                parameter=contact_parameter(record.contact.id),
            )
            self._record_task(task, record.contact)

    def _sense(self) -> None:
        now_s = self.sim.now_s
        for name, node in self.nodes.items():
            if node.config.role != "survey" or node.vehicle is None:
                continue
            state = node.vehicle.state
            last = self._last_track.get(name)
            self._last_track[name] = (state.east_m, state.north_m, now_s)
            adapter = node.adapter
            surveying = (
                adapter is not None
                and adapter.busy
                and adapter.progress.task_id is not None
                and self._type_of(adapter.progress.task_id) == "survey"
            )
            if last is None or not surveying or node.app is None:
                continue
            segment = TrackSegment(last[0], last[1], state.east_m, state.north_m, last[2], now_s)
            for contact in self.sonar.detect(self.world, segment, self.sim.rng("sonar")):
                if any(
                    math.hypot(c.east_m - contact.east_m, c.north_m - contact.north_m) < 10.0
                    for c in self.contacts
                ):
                    continue  # the vehicle's contact fusion: seen already
                self.contacts.append(contact)
                self.sim.log(
                    "contact",
                    id=contact.id,
                    object=contact.object_id,
                    east_m=round(contact.east_m, 1),
                    north_m=round(contact.north_m, 1),
                )
                task = node.app.inject_task(
                    "reacquire",
                    contact.east_m,
                    contact.north_m,
                    now_s=now_s,
                    parameter=contact_parameter(contact.id),
                )
                self._record_task(task, contact)

    def _type_of(self, task_id: TaskId) -> str | None:
        record = self.tasks.get(str(task_id))
        return None if record is None else record.task_type

    def _log_positions(self) -> None:
        for name, node in self.nodes.items():
            if node.vehicle is None:
                continue
            s = node.vehicle.state
            self.sim.log(
                "position",
                vehicle=name,
                east_m=round(s.east_m, 1),
                north_m=round(s.north_m, 1),
                energy_wh=round(s.energy_wh, 1),
            )

    def _check_complete(self, now_s: float) -> None:
        """Complete when every task created is done or cancelled somewhere; a task that died
        with its creator before anyone heard of it is neither, so the mission is not complete."""
        if self.mission_complete_s is not None or not self.tasks:
            return
        if all(self.final_state(record.task_id).terminal for record in self.tasks.values()):
            self.mission_complete_s = now_s
            self.sim.log("mission_complete", tasks=len(self.tasks))
            # run on a little so that the last outcomes reach every instance, then stop
            if math.isfinite(self.options.settle_s):  # inf: the caller decides when to stop
                self.sim.after(self.options.settle_s, self.sim.stop, label="settle")

    def final_state(self, task_id: TaskId) -> TaskState:
        """The most advanced state any instance knows for a task (done beats failed, ...)."""
        return most_advanced(
            task.state
            for task in (
                None if app.tasks is None else app.tasks.get(task_id) for app in self.apps.values()
            )
            if task is not None
        )

    def close(self) -> None:
        """Close the instances (and through them the adapters) and the stubs' buses."""
        for app in self.apps.values():
            app.close(self.sim.now_s)
        self.builder.close()

    # -- results --------------------------------------------------------------------------------
    def report(self, run: SquadRun) -> dict[str, Any]:
        """The report of a run (the ``d2caf sim --report`` JSON, :mod:`d2caf_sitl.report`)."""
        from d2caf_sitl.squad_report import simulation_report

        return simulation_report(self, run)

    def run(
        self,
        until_s: float | None = None,
        *,
        pace: float | None = None,
        on_progress: Callable[[float], None] | None = None,
    ) -> SquadRun:
        """Run to the mission's end or ``until_s`` (default: the scenario's duration)."""
        end_s = self.scenario.duration_s if until_s is None else until_s
        self.start()
        if on_progress is not None:
            report = on_progress
            self.sim.every(60.0, lambda: report(self.sim.now_s), label="progress")
        wall0 = time.perf_counter()
        self.sim.run(end_s, pace=pace)
        wall_s = time.perf_counter() - wall0
        self.close()
        return SquadRun(
            self.sim.now_s, wall_s, self.mission_complete_s, self.sim.log_digest(), self.tasks
        )
