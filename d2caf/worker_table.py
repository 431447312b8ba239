"""The squad's worker table in an instance configuration: the ``workers`` section.

A decomposition sizes its children to the workers' rates (:mod:`d2caf.tasks.decomposition`):
a survey box per survey vehicle, with lanes in proportion to its cruise speed. Every instance
that may decompose a task must hold the same table, or two of them that decompose at once make
different children. The table is therefore part of the mission plan that every instance of the
squad loads with its configuration, not something announced on the link: it costs no byte.

Shape (one entry per vehicle of the squad that does work; the instance's own agents too)::

    workers:
      - {vehicle_id: 1, capabilities: [survey], cruise_speed_mps: 2.0}
      - {vehicle_id: 2, capabilities: [survey], cruise_speed_mps: 1.5}
      - {vehicle_id: 3, capabilities: [reacquire, identify, neutralize], cruise_speed_mps: 1.5}

The order of the entries does not matter (a split takes the workers by vehicle id). A vehicle
id appears once; a capability must be a type of the instance's task dictionary when it has one.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable

from d2caf.errors import D2cafError
from d2caf.plugins import PluginRegistry
from d2caf.tasks.decomposition import Worker
from d2caf.validation import Integer, Node, Real, Text

__all__ = ["WORKER_KEYS", "dictionary_types", "read_workers", "workers_document"]

WORKER_KEYS = frozenset({"vehicle_id", "capabilities", "cruise_speed_mps"})
_VEHICLE_ID = Integer(at_least=0, at_most=62)
_SPEED = Real(above=0)


def read_workers(node: Node, task_types: Collection[str] | None = None) -> tuple[Worker, ...]:
    """The table of a ``workers`` node (a list), by vehicle id; problems are reported on the
    node's document with their key paths. ``task_types``: the dictionary's type names, which
    every capability must be one of (None: not checked)."""
    workers: dict[int, Worker] = {}
    for item in node.elements():
        doc = item.mapping(known=WORKER_KEYS, required=True)
        vehicle_id = doc["vehicle_id"].read(_VEHICLE_ID)
        speed_mps = doc["cruise_speed_mps"].read(_SPEED)
        names: list[str] = []
        for capability in doc["capabilities"].elements():
            name = capability.read(Text())
            if name and task_types is not None and name not in task_types:
                known = ", ".join(sorted(task_types))
                capability.fail(f"{name!r} is not a task type of the dictionary; known: {known}")
            names.append(name)
        if vehicle_id in workers:
            doc["vehicle_id"].fail(f"vehicle {vehicle_id} is listed twice")
            continue
        if speed_mps > 0:  # a wrong speed was reported; its placeholder makes no worker
            workers[vehicle_id] = Worker(vehicle_id, frozenset(n for n in names if n), speed_mps)
    return tuple(workers[vehicle_id] for vehicle_id in sorted(workers))


def dictionary_types(key: str | None, plugins: PluginRegistry) -> Collection[str] | None:
    """The type names of the task dictionary ``key`` (None: no dictionary, or one that does
    not load, which the configuration reports where it names it)."""
    if key is None:
        return None
    try:
        return frozenset(plugins.load("tasks", key).names)
    except D2cafError:
        return None


def workers_document(workers: Iterable[Worker]) -> list[dict[str, object]]:
    """The ``workers`` section that :func:`read_workers` reads back as ``workers``."""
    return [
        {
            "vehicle_id": worker.vehicle_id,
            "capabilities": sorted(worker.capabilities),
            "cruise_speed_mps": worker.cruise_speed_mps,
        }
        for worker in sorted(workers, key=lambda w: w.vehicle_id)
    ]
