"""A clearance mission in the simulator (``mission: clearance``): one task, the squad does the rest.

At mission time 0 the operator injects one ``clearance`` of the scenario's area on the (first)
gateway. Every instance holds the squad's worker table (each vehicle's id, task types and
cruise speed, from the scenario: the ``workers`` section of its configuration, the performance
models a squad loads before it sails, :func:`squad_workers`), so
that any instance that decomposes the clearance makes the same survey boxes
(:mod:`d2caf.tasks.decomposition`). The survey boxes are recorded as the world's tasks when an
instance makes them; the contacts' reacquire and identify tasks join the clearance by their
position (the TaskManager adopts them); an identify of a true mine spawns ``neutralize`` when
some vehicle of the squad can neutralize, and a neutralize done removes its mine from the
world (:meth:`~d2caf_sitl.mcm_world.McmWorld.neutralize`).

Identification here is the truth (the reacquisition sensor's classification errors are the
only ones drawn): a mine-like contact that is a mine is identified as one.

The report's ``task_tree`` (:func:`tree_report`): per composite task its state and progress and
its children (type, state, who did it, when it was done), and the finish time of each survey
vehicle's box with their spread.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from d2caf.app import Application
from d2caf.tasks import Task, TaskArea, TaskId
from d2caf.tasks.decomposition import MAX_DERIVED_CHILDREN, Worker, derived_id
from d2caf_sitl.report import TASK_STATE_ORDER
from d2caf_sitl.scenario import Scenario

if TYPE_CHECKING:
    from d2caf_sitl.squad import SquadSimulation, _TaskRecord

__all__ = [
    "NEUTRALIZE",
    "clearance_params",
    "neutralize_follow_up",
    "record_children",
    "squad_workers",
    "start_clearance",
    "tree_report",
]

NEUTRALIZE = "neutralize"


def squad_workers(scenario: Scenario) -> list[Worker]:
    """The squad's worker table: every vehicle with a task type, at its cruise speed."""
    return [
        Worker(v.node_id, frozenset(v.capabilities), v.speed_mps)
        for v in scenario.vehicles
        if v.capabilities and v.speed_mps > 0
    ]


def clearance_params(scenario: Scenario, lane_spacing_m: float) -> dict[str, Any]:
    """The ``tasks.inject`` parameters of the one clearance (as the simulator injects it):
    the scenario's area, its survey legs north-south, the squad's lane spacing."""
    area = scenario.area
    return {
        "task_type": "clearance",
        "east_m": (area.east_min_m + area.east_max_m) / 2.0,
        "north_m": (area.north_min_m + area.north_max_m) / 2.0,
        "area": {"width_m": area.width_m, "length_m": area.height_m},
        "parameter": round(lane_spacing_m),
    }


def start_clearance(squad: SquadSimulation, app: Application, lane_spacing_m: float) -> Task:
    """Mission time 0: the one clearance task (every instance loaded the squad's worker table
    with its configuration, d2caf_sitl.squad_build), as ``d2caf squad``'s world injects it."""
    params = clearance_params(squad.scenario, lane_spacing_m)
    area = params["area"]
    return app.inject_task(
        params["task_type"],
        params["east_m"],
        params["north_m"],
        now_s=squad.sim.now_s,
        area=TaskArea(area["width_m"], area["length_m"]),
        parameter=params["parameter"],
    )


def record_children(squad: SquadSimulation, parents: list[TaskId]) -> None:
    """Record the derived children (survey boxes) of the clearances that some instance made."""
    for parent in parents:
        for offset in range(1, MAX_DERIVED_CHILDREN + 1):
            child_id = derived_id(parent, offset)
            if str(child_id) in squad.tasks:
                continue
            task = _known(squad, child_id)
            if task is not None and task.parent == parent:
                squad._record_task(task, None)


def _known(squad: SquadSimulation, task_id: TaskId) -> Task | None:
    for app in squad.apps.values():
        task = None if app.tasks is None else app.tasks.get(task_id)
        if task is not None:
            return task
    return None


def neutralize_follow_up(squad: SquadSimulation, app: Application, record: _TaskRecord) -> None:
    """A finished identify of a true mine spawns a neutralize (when a vehicle can); a finished
    neutralize removes its mine from the world."""
    contact = record.contact
    if contact is None or contact.object_id is None:
        return
    now_s = squad.sim.now_s
    if record.task_type == NEUTRALIZE:
        if squad.world.neutralize(contact.object_id):
            squad.sim.log("neutralized", contact=contact.id, object=contact.object_id)
        return
    if record.task_type != "identify" or not squad.world.object(contact.object_id).is_mine:
        return
    if not any(NEUTRALIZE in v.capabilities for v in squad.scenario.vehicles):
        return
    task = app.inject_task(
        NEUTRALIZE, contact.east_m, contact.north_m, now_s=now_s, parameter=contact.id % 1024
    )
    squad._record_task(task, contact)


def tree_report(squad: SquadSimulation) -> list[dict[str, Any]]:
    """The task trees of the run: each composite task the world created, its children, and
    the finish time of each survey vehicle's box (mission seconds)."""
    out: list[dict[str, Any]] = []
    for key, record in squad.tasks.items():
        parent = _known(squad, record.task_id)
        if parent is None or not parent.composite:
            continue
        children = []
        finish: dict[str, float | None] = {}
        for child in _children(squad, record.task_id):
            child_record = squad.tasks.get(str(child.id))
            done_s = None if child_record is None else child_record.done_s
            vehicle = _vehicle_name(squad, child.vehicle)
            children.append(
                {
                    "task": str(child.id),
                    "type": child.task_type,
                    "state": str(squad.final_state(child.id)),
                    "vehicle": vehicle,
                    "done_s": done_s,
                }
            )
            if child.task_type == "survey" and vehicle is not None:
                finish[vehicle] = done_s
        times = [t for t in finish.values() if t is not None]
        spread = (max(times) - min(times)) / max(times) * 100.0 if len(times) > 1 else None
        out.append(
            {
                "task": key,
                "type": record.task_type,
                "state": str(squad.final_state(record.task_id)),
                "progress_pct": round(parent.progress_pct, 1),
                "children": children,
                "box_finish_s": finish,
                "box_finish_spread_pct": None if spread is None else round(spread, 1),
            }
        )
    return out


def _children(squad: SquadSimulation, parent: TaskId) -> list[Task]:
    # the children any instance knows, each as the most advanced instance knows it
    best: dict[TaskId, Task] = {}
    for app in squad.apps.values():
        if app.tasks is None:
            continue
        for child in app.tasks.children(parent):
            known = best.get(child.id)
            if known is None or _rank(child) > _rank(known):  # the most advanced view
                best[child.id] = child
    return [best[task_id] for task_id in sorted(best)]


def _rank(task: Task) -> int:
    return TASK_STATE_ORDER.index(task.state)


def _vehicle_name(squad: SquadSimulation, vehicle_id: int | None) -> str | None:
    for v in squad.scenario.vehicles:
        if v.node_id == vehicle_id:
            return v.name
    return None
