"""Two read-only views of one instance for the operator (the RPC methods ``tasks.tree`` and
``waterspace.status``, and the topside page): its task trees, and its waterspace.

Part of the functional core, like :mod:`d2caf.operator`: plain JSON data from the
:class:`~d2caf.app.Application`'s managers, the time passed in. A composite task's state and
progress are the ones its TaskManager derives from its children (:mod:`d2caf.tasks.trees`),
never recomputed here; the waterspace is what :class:`~d2caf.waterspace.Waterspace` holds live.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any

from d2caf.app import Application
from d2caf.tasks import Task, TaskId, TaskManager
from d2caf.waterspace import Reservation, Waterspace, winner
from d2caf.waterspace_config import zone_document

__all__ = ["task_tree", "waterspace_view"]


def task_tree(app: Application) -> list[dict[str, Any]]:
    """Every task tree this instance knows: each composite task that is no child of a known
    task, as its task document (``tasks.get``'s) with ``children``, a list of the same, by id.
    A leaf's ``children`` is empty. A task appears once even if a malformed tree names a cycle."""
    tasks = app.tasks
    if tasks is None:
        return []
    seen: set[TaskId] = set()
    roots = []
    for task_id in tasks.composite_ids():
        task = tasks.get(task_id)
        if task is None or (task.parent is not None and tasks.get(task.parent) is not None):
            continue
        roots.append(_node(tasks, task, seen))
    return roots


def _node(tasks: TaskManager, task: Task, seen: set[TaskId]) -> dict[str, Any]:
    seen.add(task.id)
    node = task.as_dict()
    children = []
    for child in tasks.children(task.id):
        current = tasks.get(child.id)  # the list's entry: the latest view of it
        if child.id in seen or current is None:
            continue
        children.append(_node(tasks, current, seen))
    node["children"] = children
    return node


def waterspace_view(app: Application, now_s: float) -> dict[str, Any]:
    """The instance's waterspace at ``now_s``: ``managed`` (it has a ``waterspace`` section),
    ``enabled``, the live ``reservations`` (its own vehicles' and those heard), the ``no_go``
    zones, the ``depth_limits``, its ``conflicts`` (two vehicles holding overlapping water: who
    keeps it by the yield rule) and its ``counts``. Times are the instance's clock; a time that
    never comes (our own vehicle's reservation lives while held) is ``None``."""
    waterspace = app.waterspace
    if waterspace is None:
        return {"managed": False, "enabled": False, "reservations": [], "no_go": [],
                "depth_limits": None, "conflicts": [], "counts": None}  # fmt: skip
    settings = waterspace.settings
    own = {held.vehicle for held in waterspace.held()}
    live = waterspace.live(now_s) if settings.enabled else []
    return {
        "managed": True,
        "enabled": settings.enabled,
        "reservations": [_reservation(waterspace, r, now_s, r.vehicle in own) for r in live],
        "no_go": [zone_document(zone) for zone in settings.no_go],
        "depth_limits": {"min_depth_m": settings.min_depth_m, "max_depth_m": settings.max_depth_m},
        "conflicts": _conflicts(live),
        "counts": dataclasses.asdict(waterspace.counts),
    }


def _reservation(
    waterspace: Waterspace, reservation: Reservation, now_s: float, own: bool
) -> dict[str, Any]:
    box, band = reservation.box, reservation.band
    dies_s = waterspace.lives_until_s(reservation)
    return {
        "vehicle": reservation.vehicle,
        "task_id": str(reservation.task_id),
        "own": own,
        "east_min_m": box.east_min_m,
        "north_min_m": box.north_min_m,
        "east_max_m": box.east_max_m,
        "north_max_m": box.north_max_m,
        "top_m": band.top_m,
        "bottom_m": band.bottom_m,
        "priority": reservation.priority,
        "ends_s": reservation.ends_s,
        "ends_in_s": max(0.0, reservation.ends_s - now_s),
        "expires_s": dies_s if math.isfinite(dies_s) else None,
        "expires_in_s": max(0.0, dies_s - now_s) if math.isfinite(dies_s) else None,
    }


def _conflicts(live: list[Reservation]) -> list[dict[str, Any]]:
    """Pairs of live reservations of two vehicles, for two tasks, whose boxes and depth bands
    overlap, with the one the yield rule keeps (:func:`d2caf.waterspace.winner`)."""
    out = []
    for a, b in itertools.combinations(live, 2):
        if a.vehicle == b.vehicle or a.task_id == b.task_id:
            continue
        if not (a.box.overlaps(b.box) and a.band.overlaps(b.band)):
            continue
        keeps = winner(a, b)
        yields = b if keeps is a else a
        out.append(
            {
                "keeps": {"vehicle": keeps.vehicle, "task_id": str(keeps.task_id)},
                "yields": {"vehicle": yields.vehicle, "task_id": str(yields.task_id)},
            }
        )
    return out
