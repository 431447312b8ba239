"""Parallel execution in a short simulated mission: the reacquisition vehicle holds a reacquire
beside the identify it runs (MCM declares them concurrent), and both are done, on the real link."""

from __future__ import annotations

import dataclasses

import pytest

from d2caf.agent import Agent
from d2caf.tasks import TaskId, TaskManager, TaskState, TaskTransition
from d2caf_sitl.scenario import load_scenario, scenario_file
from d2caf_sitl.squad import SquadSimulation


def test_a_vehicle_holds_two_tasks_at_once_and_both_complete(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    scenario = dataclasses.replace(load_scenario(scenario_file("small_mission")), parallel=True)
    held: list[tuple[str, list[TaskId]]] = []
    fold = Agent.fold

    def watched(
        self: Agent, task_id: TaskId, tasks: TaskManager, now_s: float
    ) -> list[TaskTransition]:
        out = fold(self, task_id, tasks, now_s)
        held.append((self.name, [task.id for task in self.held(tasks)]))
        return out

    monkeypatch.setattr(Agent, "fold", watched)
    squad = SquadSimulation(scenario, seed=2)
    run = squad.run()
    assert run.mission_complete_s is not None
    assert held, "no vehicle held a task beside the one it ran"
    name, (primary, secondary) = held[0]
    assert name == "reacq-1"
    kinds = {squad.tasks[str(primary)].task_type, squad.tasks[str(secondary)].task_type}
    assert kinds == {"reacquire", "identify"}
    # both were done by that vehicle, the secondary after the primary (the plan folds it in),
    # and every instance agrees
    first, then = squad.tasks[str(primary)], squad.tasks[str(secondary)]
    assert first.done_s is not None and then.done_s is not None and first.done_s < then.done_s
    for app in squad.apps.values():
        assert app.tasks is not None
        for task_id in (primary, secondary):
            task = app.tasks.get(task_id)
            assert task is not None and task.state is TaskState.DONE and task.vehicle == 2
