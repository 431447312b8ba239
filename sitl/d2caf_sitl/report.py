"""The report of a run: one format for ``d2caf sim`` and ``d2caf squad``.

Both paths count what happened and hand the counts to :func:`build_report` as plain facts
(:class:`RunFacts`); it alone decides the keys, the rounding and the derived figures. The
simulator's counts come from :mod:`d2caf_sitl.squad_report` (its instances, stubs and world in
one process), the processes' from :mod:`d2caf_sitl.process_report` (the instances' JSON-RPC, the
world process's state, the broker's statistics). Both reports have the same keys, with the same
types, at every depth (a test runs one scenario both ways and compares them).

Fields only one path can know, ``None`` in the other:

- ``log_digest`` (simulator only): the digest of the kernel's event log, the same for a scenario
  and a seed every time; processes on a wall clock keep no such log.
- ``waterspace`` (simulator only, with a scenario's ``waterspace`` section): separation of
  every vehicle pair, intrusions into live reservations and no-go violations, from the true
  tracks (:mod:`d2caf_sitl.waterspace_watch`); the processes know no true track.
- ``faults.tasks_lost_with_instance`` (simulator only): tasks that died with their creator before
  any other instance heard of them. The simulator sees every instance's task table at the
  instant of a kill; a SIGKILLed process takes what it alone knew with it, and nobody can ask.
- ``processes`` (processes only): how many processes ran, which died (exit codes), which were
  restarted and how often (by the fault plan or ``--restart``), the wall time the squad took to
  come up, the broker's statistics, each instance's link statistics, the collaborators the
  topside heard, notes on what the processes simplify, each instance's bytes, frames and
  messages sent during the mission (``mission_link``: ``acoustic.bytes_sent`` is their bytes),
  and with ``--modem`` each instance's emulated modem (``modems``: process, address,
  pseudo-terminal, rate; empty without).

Fields both know, measured differently: a vehicle's ``distance_m`` (the simulator: its true
track; the processes: the positions it reported, polled), ``energy_used_wh`` (the processes: the
MAVLink and CAN stubs' default batteries), ``busy_s`` and ``duplicate_effort_s`` (the processes:
sampled at the world's poll period), ``acoustic.bytes_per_vehicle_per_min`` (per d2caf instance:
the processes have a topside instance too). ``sim_time_s`` and every mission time count from the
start of the mission (the operator's survey tasks); for the processes, that is once every
process is up, so start-up takes no mission time.

A mission is complete when every task the world created is done or cancelled; a task that died
with its creator is never done, so the mission is not complete.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from d2caf.tasks import TaskState

__all__ = [
    "ONLY_IN_PROCESSES",
    "ONLY_IN_SIMULATOR",
    "TASK_STATE_ORDER",
    "AcousticFacts",
    "FaultFacts",
    "MineFacts",
    "ProcessFacts",
    "RunFacts",
    "VehicleFacts",
    "build_report",
    "most_advanced",
    "outcome",
]

TASK_STATE_ORDER: tuple[TaskState, ...] = (
    TaskState.OPEN,
    TaskState.ABANDONED,
    TaskState.FAILED,
    TaskState.CLAIMED,
    TaskState.ACTIVE,
    TaskState.DONE,
    TaskState.CANCELLED,
)
"""Task states from the least to the most advanced: of the states several instances hold for
one task, the report counts the most advanced (done beats failed, a failed task may be retried
and done by another vehicle)."""

ONLY_IN_SIMULATOR: tuple[str, ...] = (
    "log_digest",
    "faults.tasks_lost_with_instance",
    "waterspace",
)
"""Report fields (dotted paths) that ``d2caf squad`` cannot know: ``None`` there (its processes
have no ground truth of positions for the waterspace measures)."""

ONLY_IN_PROCESSES: tuple[str, ...] = ("processes",)
"""Report fields (dotted paths) that ``d2caf sim`` cannot know: ``None`` there."""

_OUTCOMES = ("completed", "failed", "open")


def most_advanced(states: Iterable[TaskState | str]) -> TaskState:
    """The most advanced of the states several instances hold for one task (``open`` for none;
    a name that is not a task state counts as ``open``)."""
    best = TaskState.OPEN
    for state in states:
        known = _state(state)
        if TASK_STATE_ORDER.index(known) > TASK_STATE_ORDER.index(best):
            best = known
    return best


def _state(value: TaskState | str) -> TaskState:
    try:
        return TaskState(value)
    except ValueError:
        return TaskState.OPEN


def outcome(state: TaskState | str) -> str:
    """How the report counts a task in ``state``: ``completed``, ``failed`` or ``open``."""
    known = _state(state)
    if known is TaskState.DONE:
        return "completed"
    if known is TaskState.FAILED:
        return "failed"
    return "open"


@dataclass(frozen=True)
class VehicleFacts:
    """One vehicle of the scenario and what it did."""

    name: str
    node_id: int
    adapter: str
    d2caf: str
    tasks_completed: int
    distance_m: float | None
    energy_used_wh: float | None


@dataclass(frozen=True)
class MineFacts:
    """The ground truth's mines and what the squad found of them."""

    true: int | None
    detected: int | None
    identified: int | None
    contacts: int | None
    neutralized: int | None = None
    """Mines a neutralize task removed from the world."""


@dataclass(frozen=True)
class AcousticFacts:
    """What the d2caf instances sent and what the channel did with it."""

    bytes_sent: int
    instances: int
    """The d2caf instances that sent them (the per-instance rate divides by this)."""
    frames_sent: int | None
    frames_lost: int | None
    receptions: int | None


@dataclass(frozen=True)
class FaultFacts:
    """The fault plan and what came of it."""

    plan: list[dict[str, Any]]
    """Each fault as a scenario's ``faults`` entry."""
    medium: Mapping[str, int]
    """Frames partitioned, dropped, duplicated, reordered (only the counts that are not 0)."""
    tasks_lost_with_instance: int | None
    dead_at_end: list[str]
    applied: list[dict[str, Any]]
    """Each start and end of a fault carried out: ``fault``, ``planned_s``, ``mission_s``."""
    not_reached: list[str]
    """The faults whose time the run ended before."""


@dataclass(frozen=True)
class ProcessFacts:
    """What only a squad of OS processes has (``processes`` in the report)."""

    count: int
    dead: Mapping[str, int]
    """Children that exited and were not started again, with their exit code."""
    restarts: Mapping[str, int]
    """Children started again (by the fault plan or the restart policy), how many times."""
    startup_wall_s: float | None
    """Wall time from the first start to every process up and the mission begun."""
    broker: Mapping[str, Any]
    link_stats: Mapping[str, Any]
    collaborators: Sequence[Any] | None
    notes: Sequence[str]
    modems: Mapping[str, Any] = field(default_factory=dict)
    """``d2caf squad --modem``: each instance's emulated modem (process, address, port, ...)."""
    mission_link: Mapping[str, Any] = field(default_factory=dict)
    """Each instance's bytes, frames and messages sent during the mission (``link_stats``
    count from the process's start)."""


@dataclass(frozen=True)
class RunFacts:
    """Everything a report is made of (see the module documentation)."""

    scenario: str
    seed: int
    allocator: str
    sim_time_s: float
    wall_time_s: float
    mission_complete_s: float | None
    tasks: Sequence[tuple[str, TaskState | str]]
    """Every task the world created: its type and its most advanced state."""
    mines: MineFacts
    duplicate_effort_s: float | None
    busy_s: float | None
    acoustic: AcousticFacts
    vehicles: Sequence[VehicleFacts]
    faults: FaultFacts
    log_digest: str | None = None
    processes: ProcessFacts | None = None
    task_tree: Sequence[Mapping[str, Any]] | None = None
    """Each composite task, its state, its children and its survey boxes' finish times
    (:func:`d2caf_sitl.clearance.tree_report`; in processes the world process's view of the
    instances' trees, :mod:`d2caf_sitl.clearance_process`)."""
    waterspace: Mapping[str, Any] | None = None
    """The waterspace measures (:mod:`d2caf_sitl.waterspace_watch`) of a scenario with a
    ``waterspace`` section, simulator only."""


def build_report(facts: RunFacts) -> dict[str, Any]:
    """The report (the ``--report`` JSON) of a run."""
    minutes = max(facts.sim_time_s, 1.0) / 60.0
    acoustic = facts.acoustic
    return {
        "scenario": facts.scenario,
        "seed": facts.seed,
        "allocator": facts.allocator,
        "sim_time_s": round(facts.sim_time_s, 3),
        "wall_time_s": round(facts.wall_time_s, 3),
        "speedup": round(facts.sim_time_s / facts.wall_time_s, 1) if facts.wall_time_s else None,
        "mission_complete_s": facts.mission_complete_s,
        "tasks": _task_counts(facts.tasks),
        "mines": {
            "true": facts.mines.true,
            "detected": facts.mines.detected,
            "identified": facts.mines.identified,
            "contacts": facts.mines.contacts,
            "neutralized": facts.mines.neutralized,
        },
        "duplicate_effort_s": _round(facts.duplicate_effort_s, 1),
        "busy_s": _round(facts.busy_s, 1),
        "acoustic": {
            "bytes_sent": acoustic.bytes_sent,
            "bytes_per_vehicle_per_min": round(
                acoustic.bytes_sent / max(1, acoustic.instances) / minutes, 2
            ),
            "frames_sent": acoustic.frames_sent,
            "frames_lost": acoustic.frames_lost,
            "receptions": acoustic.receptions,
        },
        "vehicles": [
            {
                "name": v.name,
                "id": v.node_id,
                "adapter": v.adapter,
                "d2caf": v.d2caf,
                "tasks_completed": v.tasks_completed,
                "distance_m": _round(v.distance_m, 1),
                "energy_used_wh": _round(v.energy_used_wh, 1),
            }
            for v in facts.vehicles
        ],
        "log_digest": facts.log_digest,
        "faults": {
            "plan": list(facts.faults.plan),
            "medium": {k: v for k, v in sorted(facts.faults.medium.items()) if v},
            "tasks_lost_with_instance": facts.faults.tasks_lost_with_instance,
            "dead_at_end": sorted(facts.faults.dead_at_end),
            "applied": list(facts.faults.applied),
            "not_reached": list(facts.faults.not_reached),
        },
        "processes": None if facts.processes is None else _processes(facts.processes),
        "task_tree": None if facts.task_tree is None else [dict(t) for t in facts.task_tree],
        "waterspace": None if facts.waterspace is None else dict(facts.waterspace),
    }


def _task_counts(tasks: Sequence[tuple[str, TaskState | str]]) -> dict[str, Any]:
    totals = {"total": 0, "completed": 0, "failed": 0, "open": 0}
    by_type: dict[str, dict[str, int]] = {}
    for task_type, state in tasks:
        bucket = outcome(state)
        counts = by_type.setdefault(task_type, {"total": 0, **dict.fromkeys(_OUTCOMES, 0)})
        for row in (totals, counts):
            row["total"] += 1
            row[bucket] += 1
    return {**totals, "by_type": by_type}


def _processes(facts: ProcessFacts) -> dict[str, Any]:
    return {
        "count": facts.count,
        "dead": dict(facts.dead),
        "restarts": dict(facts.restarts),
        "startup_wall_s": _round(facts.startup_wall_s, 3),
        "broker": dict(facts.broker),
        "link_stats": dict(facts.link_stats),
        "collaborators": None if facts.collaborators is None else list(facts.collaborators),
        "notes": list(facts.notes),
        "modems": dict(facts.modems),
        "mission_link": dict(facts.mission_link),
    }


def _round(value: float | None, digits: int) -> float | None:
    return None if value is None else round(float(value), digits)
