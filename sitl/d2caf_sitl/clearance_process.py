"""A clearance mission in a squad of processes (``d2caf squad``, ``mission: clearance``).

What :mod:`d2caf_sitl.clearance` does in the simulator, done by the world process over the
instances' operator interface:

- mission time 0: the operator's one ``clearance`` of the scenario's area, injected on the
  mission instance (the first gateway) through ``tasks.inject``, as an operator would. Every
  instance loaded the squad's worker table with its configuration (``workers``, written by the
  layout from the scenario), so the instance that decomposes it sizes the boxes as the
  simulator does;
- the derived children (the survey boxes) join the world's table when some instance lists
  them (``tasks.list``: each task's ``parent``); the contacts' tasks join the clearance on the
  instances themselves (they are created inside its area);
- an identify of a true mine seen done spawns a ``neutralize`` (when a vehicle of the squad
  can neutralize), and a neutralize seen done removes its mine from the world;
- the report's ``task_tree``: per clearance its state, progress and children, and the finish
  time of each survey vehicle's box with their spread (the simulator's keys).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from d2caf_sitl.clearance import NEUTRALIZE, clearance_params
from d2caf_sitl.report import TASK_STATE_ORDER
from d2caf_sitl.scenario import Scenario

__all__ = ["TreeWatch", "can_neutralize", "clearance_params"]


def can_neutralize(scenario: Scenario) -> bool:
    """Whether some vehicle of the squad can neutralize (else no neutralize is created)."""
    return any(NEUTRALIZE in v.capabilities for v in scenario.vehicles)


class TreeWatch:
    """The task trees as the instances list them: the most advanced view of each task."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.seen: dict[str, Mapping[str, Any]] = {}
        """Every task some instance listed, as the most advanced instance lists it."""

    def heard(self, listed: Iterable[Mapping[str, Any]]) -> None:
        """One instance's ``tasks.list``."""
        for task in listed:
            key = str(task["id"])
            known = self.seen.get(key)
            if known is None or _rank(task) >= _rank(known):
                self.seen[key] = task

    def new_children(self, recorded: Mapping[str, Mapping[str, Any]]) -> list[tuple[str, str]]:
        """The children (id, type) of the clearances in the world's table ``recorded`` that
        are not in it yet."""
        clearances = _clearances(recorded)
        return [
            (key, str(task["task_type"]))
            for key, task in self.seen.items()
            if task.get("parent") in clearances and key not in recorded
        ]

    def report(
        self, tasks: Mapping[str, Mapping[str, Any]], states: Mapping[str, str]
    ) -> list[dict[str, Any]]:
        """The report's ``task_tree`` (:func:`d2caf_sitl.clearance.tree_report`'s keys);
        ``tasks``/``states``: the world's table and each task's state."""
        names = {v.node_id: v.name for v in self.scenario.vehicles}
        out: list[dict[str, Any]] = []
        for parent in _clearances(tasks):
            view = self.seen.get(parent, {})
            children = []
            finish: dict[str, float | None] = {}
            for key, child in sorted(self.seen.items(), key=lambda item: _order(item[0])):
                if child.get("parent") != parent:
                    continue
                vehicle = names.get(child.get("vehicle"))  # type: ignore[arg-type]
                done_s = tasks.get(key, {}).get("done_s")
                children.append(
                    {
                        "task": key,
                        "type": child["task_type"],
                        "state": states.get(key, str(child["state"])),
                        "vehicle": vehicle,
                        "done_s": done_s,
                    }
                )
                if child["task_type"] == "survey" and vehicle is not None:
                    finish[vehicle] = done_s
            times = [t for t in finish.values() if t is not None]
            spread = (max(times) - min(times)) / max(times) * 100.0 if len(times) > 1 else None
            out.append(
                {
                    "task": parent,
                    "type": "clearance",
                    "state": states.get(parent, "open"),
                    "progress_pct": round(float(view.get("progress_pct", 0.0)), 1),
                    "children": children,
                    "box_finish_s": finish,
                    "box_finish_spread_pct": None if spread is None else round(spread, 1),
                }
            )
        return out


def _clearances(tasks: Mapping[str, Mapping[str, Any]]) -> list[str]:
    # the clearance tasks the world injected
    return [key for key, task in tasks.items() if task["type"] == "clearance"]


def _rank(task: Mapping[str, Any]) -> int:
    return [str(s) for s in TASK_STATE_ORDER].index(str(task["state"]))


def _order(key: str) -> tuple[int, int]:
    creator, _, sequence = key.partition("/")
    return int(creator), int(sequence)
