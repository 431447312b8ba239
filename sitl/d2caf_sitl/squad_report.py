"""The report of a simulated run (``d2caf sim``): the simulation's counts, in the one format.

:func:`simulation_report` reads what a :class:`~d2caf_sitl.squad.SquadSimulation` counted (its
task records and every live instance's view of them, the world's mines and the sonar's
contacts, the instances' link statistics, the channel's, the vehicles' true tracks and
batteries, the fault plan) and hands them to :func:`d2caf_sitl.report.build_report`, which
``d2caf squad`` uses too.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from d2caf.tasks import TaskState
from d2caf_sitl.clearance import tree_report
from d2caf_sitl.report import (
    AcousticFacts,
    FaultFacts,
    MineFacts,
    RunFacts,
    VehicleFacts,
    build_report,
)

if TYPE_CHECKING:
    from d2caf_sitl.squad import SquadRun, SquadSimulation

__all__ = ["simulation_report"]


def simulation_report(squad: SquadSimulation, run: SquadRun) -> dict[str, Any]:
    """The report of ``run`` of ``squad`` (the ``d2caf sim --report`` JSON)."""
    states = {key: squad.final_state(record.task_id) for key, record in squad.tasks.items()}
    return build_report(
        RunFacts(
            scenario=squad.scenario.name,
            seed=squad.seed,
            allocator=squad.options.allocator,
            sim_time_s=run.sim_time_s,
            wall_time_s=run.wall_time_s,
            mission_complete_s=run.mission_complete_s,
            tasks=[(record.task_type, states[key]) for key, record in squad.tasks.items()],
            mines=_mines(squad, states),
            duplicate_effort_s=squad.duplicate_effort_s,
            busy_s=squad.busy_s,
            acoustic=_acoustic(squad),
            vehicles=_vehicles(squad),
            faults=_faults(squad, run.sim_time_s),
            log_digest=run.log_digest,
            task_tree=tree_report(squad),
            waterspace=None if squad.waterspace_watch is None else squad.waterspace_watch.summary(),
        )
    )


def _mines(squad: SquadSimulation, states: dict[str, TaskState]) -> MineFacts:
    mines = {obj.id for obj in squad.world.mines}
    detected = {c.object_id for c in squad.contacts if c.object_id in mines}
    identified = {
        record.contact.object_id
        for key, record in squad.tasks.items()
        if record.task_type == "identify"
        and record.contact is not None
        and record.contact.object_id in mines
        and states[key] is TaskState.DONE
    }
    neutralized = len(squad.world.neutralized)
    return MineFacts(len(mines), len(detected), len(identified), len(squad.contacts), neutralized)


def _acoustic(squad: SquadSimulation) -> AcousticFacts:
    sent = sum(
        stats.bytes_sent for app in squad.apps.values() for stats in app.comms.stats().values()
    )
    channel = squad.channel.stats()
    return AcousticFacts(
        bytes_sent=sent,
        instances=len(squad.apps),
        frames_sent=channel.transmissions,
        frames_lost=channel.total.lost_total,
        receptions=channel.total.sent,
    )


def _vehicles(squad: SquadSimulation) -> list[VehicleFacts]:
    out = []
    for name, node in squad.nodes.items():
        vehicle = node.vehicle
        assert vehicle is not None
        out.append(
            VehicleFacts(
                name=name,
                node_id=node.config.node_id,
                adapter=node.config.adapter,
                d2caf=node.config.d2caf,
                tasks_completed=squad.tasks_completed_by.get(name, 0),
                distance_m=vehicle.state.distance_m,
                energy_used_wh=vehicle.spec.battery_wh - vehicle.state.energy_wh,
            )
        )
    return out


def _faults(squad: SquadSimulation, until_s: float) -> FaultFacts:
    names = {v.node_id: v.name for v in squad.scenario.vehicles}
    applied, not_reached = squad.fault_control.carried_out(until_s)
    return FaultFacts(
        plan=[fault.to_document(names) for fault in squad.faults],
        medium=dict(squad.fault_medium.stats) if squad.fault_medium else {},
        tasks_lost_with_instance=len(squad.lost_with_instance),
        dead_at_end=sorted(squad.dead),
        applied=applied,
        not_reached=not_reached,
    )
