"""The report of a squad of processes (``d2caf squad``): their counts, in the one format.

:func:`process_report` asks the running squad what happened (every instance's task list and link
statistics over JSON-RPC, the world process's state file, the broker's statistics, the
supervisor's process table and the fault runner's record) and hands the counts to
:func:`d2caf_sitl.report.build_report`, which ``d2caf sim`` uses too. A task's state is the most
advanced any instance held when the world last looked (it polls them all along, and once more as
it stops).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from d2caf.errors import TransportError
from d2caf_sitl.report import (
    AcousticFacts,
    FaultFacts,
    MineFacts,
    ProcessFacts,
    RunFacts,
    VehicleFacts,
    build_report,
    most_advanced,
)

if TYPE_CHECKING:
    from d2caf_sitl.supervisor import Squad

__all__ = ["NOTES", "mission_counts", "process_report"]

NOTES = (
    "distance and energy come from the vehicles' reports polled by the world process;"
    " energy uses the stubs' default batteries for MAVLink and CAN",
    "busy_s and duplicate_effort_s are sampled at the world's poll period",
)
"""What the processes' figures simplify (with the layout's own notes, in the report)."""


def process_report(
    squad: Squad,
    *,
    sim_time_s: float,
    wall_time_s: float,
    counts_at_end: Mapping[str, Mapping[str, int] | None] | None = None,
) -> dict[str, Any]:
    """The report of ``squad`` (the ``d2caf squad --report`` JSON), whose mission ran for
    ``sim_time_s``. The tasks are the world's table as it last wrote it: stop the world process
    first, so that it looks at every instance's tasks once more and writes the table that its
    ``mission_complete_s`` was decided on. ``counts_at_end``: each instance's link counts when
    the mission ended (:meth:`~d2caf_sitl.supervisor.Squad.link_counts`; default: now), so that
    the acoustic figures count the mission's ``sim_time_s`` only, as the simulator's do."""
    layout = squad.layout
    world = squad.world_state()
    mission_link = mission_counts(
        squad.counts_at_mission_start,
        squad.link_counts() if counts_at_end is None else counts_at_end,
    )
    link = {name: squad.rpc(name, "link.stats") for name in squad.instances()}
    try:
        broker = squad.broker({"stats": True})
    except TransportError:
        broker = {}
    tasks = world.get("tasks", {})
    mines = world.get("mines", {})
    channel = broker.get("channel", {})
    return build_report(
        RunFacts(
            scenario=layout.scenario.name,
            seed=layout.scenario.seed,
            allocator=layout.options.allocator,
            sim_time_s=sim_time_s,
            wall_time_s=wall_time_s,
            mission_complete_s=world.get("mission_complete_s"),
            tasks=[
                (task["type"], most_advanced([task.get("state", "open")]))
                for task in tasks.values()
            ],
            mines=MineFacts(
                mines.get("true"),
                mines.get("detected"),
                mines.get("identified"),
                mines.get("contacts"),
                mines.get("neutralized"),
            ),
            duplicate_effort_s=world.get("duplicate_effort_s"),
            busy_s=world.get("busy_s"),
            acoustic=AcousticFacts(
                bytes_sent=sum(counts["bytes_sent"] for counts in mission_link.values()),
                instances=len(squad.instances()),
                frames_sent=channel.get("transmissions"),
                frames_lost=channel.get("lost"),
                receptions=channel.get("receptions"),
            ),
            vehicles=_vehicles(squad, world),
            faults=_faults(squad, broker),
            log_digest=None,  # processes on a wall clock: no deterministic event log
            task_tree=world.get("task_tree"),  # the world's view of the instances' trees
            processes=ProcessFacts(
                count=len(squad.procs),
                dead=dict(squad.dead),
                restarts=dict(squad.restarts),
                startup_wall_s=squad.startup_wall_s,
                broker={k: v for k, v in broker.items() if k != "ok"},
                link_stats=link,
                collaborators=squad.rpc(layout.topside, "collaborators.list"),
                notes=[*layout.notes, *NOTES],
                modems=_modems(squad),
                mission_link=mission_link,
            ),
        )
    )


def _modems(squad: Squad) -> dict[str, Any]:
    """Each instance's emulated modem (``--modem``): its process, address, pseudo-terminal and
    rate, whether it runs and how often it was started again."""
    out: dict[str, Any] = {}
    for instance, modem in squad.layout.modems.items():
        process = squad.procs.get(modem["process"])
        out[instance] = {
            **modem,
            "kind": squad.layout.modem,
            "running": process is not None and process.poll() is None,
            "restarts": squad.restarts.get(modem["process"], 0),
        }
    return out


def mission_counts(
    at_start: Mapping[str, Mapping[str, int] | None],
    at_end: Mapping[str, Mapping[str, int] | None],
) -> dict[str, dict[str, int]]:
    """What each instance sent between the mission's start and end (bytes, frames, messages):
    its counts at the end less those at the start; an instance started again meanwhile counts
    from zero (its counts at the end are all the mission's; what it sent before it was killed is
    lost with it); one that did not answer at the end is left out."""
    out: dict[str, dict[str, int]] = {}
    for name, end in at_end.items():
        if end is None:
            continue
        start = at_start.get(name)
        restarted = start is None or any(end.get(k, 0) < v for k, v in start.items())
        out[name] = {
            key: value - (0 if restarted or start is None else start.get(key, 0))
            for key, value in end.items()
        }
    return out


def _vehicles(squad: Squad, world: Mapping[str, Any]) -> list[VehicleFacts]:
    """The vehicles the processes fly, in the scenario's order."""
    out = []
    measured_all = world.get("vehicles", {})
    for vehicle in squad.layout.scenario.vehicles:
        spec = squad.layout.vehicles.get(vehicle.name)
        if spec is None:
            continue
        measured = measured_all.get(vehicle.name, {})
        out.append(
            VehicleFacts(
                name=vehicle.name,
                node_id=spec["node"],
                adapter=spec["adapter"],
                d2caf=spec["d2caf"],
                tasks_completed=measured.get("tasks_completed", 0),
                distance_m=measured.get("distance_m"),
                energy_used_wh=measured.get("energy_used_wh"),
            )
        )
    return out


def _faults(squad: Squad, broker: Mapping[str, Any]) -> FaultFacts:
    layout = squad.layout
    names = {v.node_id: v.name for v in layout.scenario.vehicles}
    runner = squad.fault_runner
    return FaultFacts(
        plan=[fault.to_document(names) for fault in layout.scenario.faults],
        medium=broker.get("faults", {}),
        tasks_lost_with_instance=None,  # what a SIGKILLed process alone knew dies with it
        dead_at_end=[n for n in squad.dead if layout.processes[n].kind == "instance"],
        applied=[] if runner is None else list(runner.applied),
        not_reached=[] if runner is None else runner.not_begun(),
    )
